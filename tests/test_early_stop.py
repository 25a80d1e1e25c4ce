"""The closed loop's opt-in early stop (closed_loop.simulate).

ConvergedSince on synthetic logs (fast), then paper_bend simulated with and
without the stop: the same convergence time, outcome and final errors.
"""

import types

import numpy as np
import pytest

from drake_shapeservo.closed_loop import (
    BuildClosedLoop,
    MeasureClosedLoop,
    SimulateClosedLoop,
)
from drake_shapeservo.closed_loop.errors import ClosedLoopArgumentError
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.closed_loop.simulate import (
    MIN_SETTLE_S,
    STOP_MARGIN,
    CheckSettleWindow,
    ConvergedSince,
)
from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES, RADIUS
from drake_shapeservo.scenario import LoadScenario

FPS = 30.0
Y_DESIRED = np.array([0.16, -0.2, 0.3, -0.1, 0.0, 1.0, 0.0])


def _Loop():
    """What ConvergedSince reads of a loop: the scenario and the target."""
    return types.SimpleNamespace(
        scenario=LoadScenario("paper_bend"), y_desired=Y_DESIRED
    )


def _Log(normalised_error, *, held=None, valid=None) -> ClosedLoopLog:
    """A log whose normalised error (radius only) is the given series."""
    e = np.asarray(normalised_error, dtype=float)
    K = e.size
    L = LoadScenario("paper_bend").rod.length
    y = np.tile(Y_DESIRED, (K, 1))
    y[:, RADIUS] += e * L
    assert y.shape[1] == NUM_ARC_FEATURES
    zeros = np.zeros((K, 6))
    return ClosedLoopLog(
        t=np.arange(1, K + 1) / FPS,
        y=y,
        valid=np.ones(K, bool) if valid is None else valid,
        fit_code=np.zeros(K, np.int64),
        p_WE=np.zeros((K, 3)),
        R_WE=np.tile(np.eye(3), (K, 1, 1)),
        V_WE=zeros,
        q=zeros,
        q_commanded=zeros,
        held=np.zeros(K, bool) if held is None else held,
        saturated=np.zeros(K, bool),
        controller_reason=np.full(K, "ok"),
        centerline=np.asarray([]),
        real_time_factor=1.0,
    )


def _Decay(seconds: float, rate: float = 2.0, floor: float = 0.0):
    t = np.arange(1, int(seconds * FPS) + 1) / FPS
    return 0.2 * np.exp(-rate * t) + floor


def test_converged_since_is_where_the_error_stays_under_half_its_threshold():
    e = _Decay(6.0)
    since = ConvergedSince(_Loop(), _Log(e))
    # 0.2 exp(-2 t) < 0.025 * 0.2 from t = ln(40) / 2 = 1.84 s on (the
    # trailing median of a monotone decay lags by half its 0.2 s window).
    assert since == pytest.approx(np.log(1 / (STOP_MARGIN * 0.05)) / 2, abs=0.2)


def test_not_converged_while_the_error_is_above_the_margin():
    # Below the threshold (5% of the start) but not half of it: the
    # convergence time could still move, so the run has not settled.
    e = _Decay(6.0, floor=0.2 * 0.04)
    assert ConvergedSince(_Loop(), _Log(e)) is None
    # Still decaying: above the threshold.
    assert ConvergedSince(_Loop(), _Log(_Decay(1.0))) is None


def test_not_converged_when_held_or_without_valid_frames():
    e = _Decay(6.0)
    held = np.ones(e.size, bool)
    assert ConvergedSince(_Loop(), _Log(e, held=held)) is None
    invalid = np.zeros(e.size, bool)
    assert ConvergedSince(_Loop(), _Log(e, valid=invalid)) is None
    assert ConvergedSince(_Loop(), _Log([])) is None


def test_a_run_that_starts_at_its_target_has_converged_from_its_start():
    # Regulation: the error starts and stays at noise level (below half
    # the at-target tolerance), so no relative decay is seen.
    rng = np.random.default_rng(3)
    e = 0.002 + 0.001 * rng.random(90)
    assert ConvergedSince(_Loop(), _Log(e)) == pytest.approx(1 / FPS)
    assert ConvergedSince(_Loop(), _Log(e + 0.004)) is None


def test_settle_window_must_be_a_second_or_more():
    assert CheckSettleWindow(None) is None
    assert CheckSettleWindow(MIN_SETTLE_S) == MIN_SETTLE_S
    for bad in (0.5, 0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ClosedLoopArgumentError, match="settle window"):
            CheckSettleWindow(bad)


FULL_S = 9.0
SETTLE_S = 1.0
"""paper_bend converges at 4.6 s and is under half its threshold from
about 6 s on: the early stop ends it at about 7 s."""


@pytest.fixture(scope="module")
def paper_bend_runs():
    scenario = LoadScenario("paper_bend")
    runs = {}
    for stop in (None, SETTLE_S):
        loop = BuildClosedLoop(scenario)
        log = SimulateClosedLoop(
            loop,
            duration=FULL_S,
            progress=False,
            stop_when_converged_for=stop,
        )
        runs[stop] = (log, MeasureClosedLoop(loop, log))
    return runs


def test_early_stop_reports_what_the_full_run_does(paper_bend_runs):
    full_log, full = paper_bend_runs[None]
    early_log, early = paper_bend_runs[SETTLE_S]
    assert full_log.t[-1] == pytest.approx(FULL_S)
    # It stopped early, at least SETTLE_S after converging.
    assert early_log.t[-1] < FULL_S - 1.5
    assert early["run_time_s"] == pytest.approx(early_log.t[-1])
    assert full["outcome"] == early["outcome"] == "converged"
    assert early["convergence_time_s"] == pytest.approx(
        full["convergence_time_s"], abs=1.01 / FPS
    )
    assert (
        early_log.t[-1] - early_log.t[0]
        >= early["convergence_time_s"] + SETTLE_S - 1e-6
    )
    # The frames both have are the same frames (the stop only ends it).
    K = early_log.t.size
    np.testing.assert_array_equal(early_log.y, full_log.y[:K])
    # Final errors within the benchmark's tolerance (4 mm, 6 mm, 2 deg),
    # and near each other: means over a last second that, 1 s after
    # settling, still holds some of the settling (0.8 mm against 0.25 mm
    # on the radius; random-100 settles for 3 s).
    for run in (full, early):
        final = run["final_error"]
        assert final["radius_m"] < 0.004
        assert final["center_m"] < 0.006
        assert final["normal_deg"] < 2.0
    for key, tol in (("radius_m", 1e-3), ("center_m", 1e-3)):
        assert early["final_error"][key] == pytest.approx(
            full["final_error"][key], abs=tol
        )
    assert early["final_error"]["normal_deg"] == pytest.approx(
        full["final_error"]["normal_deg"], abs=0.2
    )
