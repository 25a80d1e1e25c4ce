"""How a run ended (closed_loop.outcome) and the exit codes that follow it
(cli/simulate.py): the pure definitions, and the command line with the run
stood in for (fast; the closed-loop runs are in tests/test_closed_loop.py
and tests/test_my_setup.py)."""

import dataclasses as dc
import json
import types

import numpy as np
import pytest
from cli_testing import RunMain

from drake_shapeservo.analysis.metrics import RunMetrics
from drake_shapeservo.cli import simulate
from drake_shapeservo.cli.errors import (
    EXIT_HARDWARE_ERROR,
    EXIT_INPUT_ERROR,
    EXIT_NOT_CONVERGED,
    EXIT_SUCCESS,
)
from drake_shapeservo.closed_loop import ClosedLoopResult
from drake_shapeservo.closed_loop.measure import (
    CONVERGENCE_FRACTION,
    CONVERGENCE_SMOOTHING_S,
    ConvergenceError,
    ConvergenceErrorScales,
    ConvergenceThreshold,
)
from drake_shapeservo.closed_loop.outcome import (
    AT_TARGET_TOLERANCE,
    HELD_SHARE,
    OUTCOMES,
    DescribeOutcome,
    HoldReasonCounts,
    RunOutcome,
)
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.closed_loop.simulate import (
    ProgressError,
    ProgressOutcome,
)
from drake_shapeservo.scenario import LoadScenario

K = 100


def _Outcome(
    *,
    convergence_time_s=None,
    error=None,
    valid=None,
    held=None,
    link_lost=False,
):
    return RunOutcome(
        convergence_time_s=convergence_time_s,
        error=np.full(K, 0.2) if error is None else error,
        valid=np.ones(K, bool) if valid is None else valid,
        held=np.zeros(K, bool) if held is None else held,
        link_lost=link_lost,
    )


def test_outcomes_are_the_four_documented():
    assert OUTCOMES == ("converged", "not_converged", "held", "link_lost")


def test_converged_iff_a_convergence_time():
    assert _Outcome(convergence_time_s=4.6) == "converged"
    assert _Outcome(convergence_time_s=0.0) == "converged"
    assert _Outcome() == "not_converged"


def test_a_run_that_starts_and_stays_at_its_target_converged():
    # Regulation (target.kind initial): the error is noise from the start.
    rng = np.random.default_rng(1)
    noise = 5e-4 * (1 + rng.random(K))
    assert _Outcome(error=noise) == "converged"
    # Up to the tolerance, inclusive; invalid frames (NaN) do not count.
    at = np.full(K, AT_TARGET_TOLERANCE)
    at[10:20] = np.nan
    assert _Outcome(error=at) == "converged"
    # Leaving the tolerance once, or starting outside it, is not converged.
    left = noise.copy()
    left[50] = 1.5 * AT_TARGET_TOLERANCE
    assert _Outcome(error=left) == "not_converged"
    late = noise.copy()
    late[0] = 1.5 * AT_TARGET_TOLERANCE
    assert _Outcome(error=late) == "not_converged"
    # Frames before the first valid estimate do not count.
    valid = np.ones(K, bool)
    valid[:5] = False
    early = noise.copy()
    early[:5] = 1.0
    assert _Outcome(error=early, valid=valid) == "converged"
    # Without any valid frame nothing stayed at the target.
    assert (
        _Outcome(error=np.full(K, np.nan), valid=np.zeros(K, bool))
        == "not_converged"
    )


def test_held_counts_the_frames_from_the_first_valid_estimate():
    held = np.zeros(K, bool)
    valid = np.zeros(K, bool)
    valid[20:] = True
    # Before the first valid frame the controller always holds; from it
    # on, it held on 76 of 80 frames: HELD_SHARE.
    assert HELD_SHARE == 76 / 80
    held[:20] = True
    held[20:96] = True
    assert _Outcome(held=held, valid=valid) == "held"
    # Held beats converged: the controller did not servo.
    assert _Outcome(held=held, valid=valid, convergence_time_s=1.0) == "held"
    held[95] = False
    assert _Outcome(held=held, valid=valid) == "not_converged"
    # No valid frame at all: every frame counts.
    assert _Outcome(held=np.ones(K, bool), valid=np.zeros(K, bool)) == "held"


def test_a_lost_link_beats_everything():
    assert _Outcome(link_lost=True, convergence_time_s=1.0) == "link_lost"
    assert _Outcome(link_lost=True, held=np.ones(K, bool)) == "link_lost"


def test_outcome_needs_arrays_of_one_length():
    with pytest.raises(ValueError, match="one length"):
        RunOutcome(
            convergence_time_s=None,
            error=np.zeros(3),
            valid=np.ones(4, bool),
            held=np.zeros(4, bool),
        )


def test_hold_reasons_count_the_held_frames_most_first():
    held = np.array([1, 1, 1, 0, 1, 1, 0], bool)
    reason = np.array(
        [
            "not_started",
            "invalid_estimate",
            "invalid_estimate",
            "ok",
            "invalid_estimate",
            "stale_estimate",
            "ok",
        ]
    )
    counts = HoldReasonCounts(held, reason)
    assert counts == {
        "invalid_estimate": 3,
        "not_started": 1,
        "stale_estimate": 1,
    }
    assert list(counts)[0] == "invalid_estimate"
    assert HoldReasonCounts(np.zeros(7, bool), reason) == {}


def test_convergence_threshold_is_a_fraction_of_the_first_value():
    assert ConvergenceThreshold([np.nan, 0.4, 0.1]) == pytest.approx(
        CONVERGENCE_FRACTION * 0.4
    )
    assert np.isnan(ConvergenceThreshold([np.nan, np.nan]))


def _Metrics(outcome, **extra):
    metrics = {
        "outcome": outcome,
        "convergence_time_s": None,
        "run_time_s": 15.0,
        "held_fraction": 0.0,
        "hold_reasons": {},
        "final_error": {
            "radius_m": 0.00024,
            "center_m": 0.00038,
            "normal_deg": 0.06,
        },
        "convergence_error": {"final": 0.123, "threshold": 0.00943},
        "valid_fraction": 1.0,
        "real_time_factor": 1.1,
    }
    metrics.update(extra)
    return metrics


def test_the_outcome_in_words():
    assert (
        DescribeOutcome(_Metrics("converged", convergence_time_s=4.6))
        == "converged in 4.6 s: radius 0.24 mm, centre 0.38 mm, normal "
        "0.06 deg"
    )
    regulation = DescribeOutcome(_Metrics("converged"))
    assert regulation.startswith("converged: stayed within")
    assert str(AT_TARGET_TOLERANCE) in regulation
    assert DescribeOutcome(_Metrics("not_converged")) == (
        "NOT converged after 15.0 s: normalised error 0.123, converges "
        "below 0.00943; final error: radius 0.24 mm, centre 0.38 mm, "
        "normal 0.06 deg"
    )
    held = DescribeOutcome(
        _Metrics(
            "held",
            held_fraction=1.0,
            hold_reasons={"model_init_failed": 449, "not_started": 1},
        )
    )
    assert held.startswith(
        "NOT converged after 15.0 s: held on 100% of frames (reasons: "
        "model_init_failed 449, not_started 1); final error: radius"
    )
    lost = DescribeOutcome(_Metrics("link_lost", run_time_s=2.5))
    assert lost.startswith("NOT converged: robot link lost after 2.5 s")
    nan = _Metrics("not_converged")
    nan["final_error"]["radius_m"] = float("nan")
    nan["convergence_error"]["final"] = float("nan")
    assert "normalised error n/a" in DescribeOutcome(nan)
    assert "radius n/a" in DescribeOutcome(nan)


# ---- the command line -------------------------------------------------------


def _Result(metrics):
    return ClosedLoopResult(
        metrics=metrics,
        log={},
        y_desired=np.zeros(7),
        y_initial=np.zeros(7),
        output_files=[],
    )


@pytest.mark.parametrize(
    "outcome, code",
    [
        ("converged", EXIT_SUCCESS),
        ("not_converged", EXIT_NOT_CONVERGED),
        ("held", EXIT_NOT_CONVERGED),
    ],
)
def test_simulate_exits_by_the_outcome_and_says_it_first(
    outcome, code, capsys, monkeypatch, tmp_path
):
    metrics = _Metrics(
        outcome,
        convergence_time_s=4.6 if outcome == "converged" else None,
        held_fraction=1.0 if outcome == "held" else 0.0,
        hold_reasons={"jacobian_failed": 450} if outcome == "held" else {},
    )
    metrics["outcome_description"] = DescribeOutcome(metrics)
    monkeypatch.setattr(
        "drake_shapeservo.closed_loop.RunClosedLoop",
        lambda *a, **k: _Result(metrics),
    )
    argv = ["simulate", "--quiet", "--output", tmp_path]
    rc, out, err = RunMain(capsys, argv)
    assert (rc, err) == (code, "")
    lines = out.splitlines()
    assert lines[0] == metrics["outcome_description"]
    assert lines[1].split() == ["scenario", "paper_bend"]
    if outcome == "held":
        assert "jacobian_failed 450" in out
    # --json: the metrics for machines, the same code.
    rc, out, err = RunMain(capsys, [*argv, "--json"])
    assert rc == code
    assert json.loads(out)["outcome"] == outcome


def test_exit_codes():
    assert simulate.ExitCode("converged") == 0
    assert simulate.ExitCode("not_converged") == 4
    assert simulate.ExitCode("held") == 4
    assert simulate.ExitCode("link_lost") == 3
    assert {simulate.ExitCode(o) for o in OUTCOMES} == {0, 3, 4}
    assert EXIT_INPUT_ERROR == 2


def test_simulate_help_lists_the_exit_codes(capsys):
    rc, out, _ = RunMain(capsys, ["simulate", "--help"])
    assert rc == 0
    epilog = out[out.index("exit codes:") :]
    for code in (0, 2, 3, 4):
        assert f"\n  {code}  " in epilog
    for outcome in OUTCOMES:
        assert f'"{outcome}"' in epilog
    # The progress line's quantity, with the numbers that decide it.
    flat = " ".join(epilog.split())
    assert "normalised error" in flat
    assert f"over the last {CONVERGENCE_SMOOTHING_S:g} s" in flat
    assert f"below {100 * CONVERGENCE_FRACTION:g}% of its first" in flat


def test_a_link_lost_run_that_was_measured_says_where(
    capsys, monkeypatch, tmp_path
):
    from drake_shapeservo.closed_loop import HardwareLinkLostError

    def Lost(*args, **kwargs):
        error = HardwareLinkLostError("no robot status for 0.4 s")
        error.metrics = _Metrics("link_lost")
        raise error

    monkeypatch.setattr("drake_shapeservo.closed_loop.RunClosedLoop", Lost)
    rc, out, err = RunMain(
        capsys, ["simulate", "--hardware", "--quiet", "--output", tmp_path]
    )
    assert rc == EXIT_HARDWARE_ERROR and out == ""
    assert err.count("\n") == 1
    assert "no robot status for 0.4 s" in err
    assert f"{tmp_path}/metrics.json (outcome link_lost)" in err


# ---- the progress line and the convergence metric ---------------------------


def _Slice(log: ClosedLoopLog, num_frames: int) -> ClosedLoopLog:
    """The log as it stood after its first ``num_frames`` frames."""
    arrays = {name: value[:num_frames] for name, value in log.Arrays().items()}
    return dc.replace(log, **arrays)


def _DecayingRun(scenario, y_d):
    """A run's log whose shape decays to y_d at 2/s, with noise and
    invalid frames (camera rate, 10 s)."""
    t = np.arange(1, 301) / 30.0
    rng = np.random.default_rng(4)
    offset = np.array([0.02, 0.03, -0.02, 0.01, 0.0, 0.0, 0.0])
    y = y_d + np.exp(-2.0 * t)[:, None] * offset
    y[:, 4:] = [[np.sin(a), 0.0, np.cos(a)] for a in 0.4 * np.exp(-2.0 * t)]
    y[:, :4] += 2e-4 * rng.standard_normal((t.size, 4))
    valid = np.ones(t.size, bool)
    valid[[0, 40, 41, 150]] = False
    y[~valid] = np.nan
    num = t.size
    return ClosedLoopLog(
        t=t,
        y=y,
        valid=valid,
        fit_code=np.zeros(num, np.int64),
        p_WE=np.zeros((num, 3)),
        R_WE=np.tile(np.eye(3), (num, 1, 1)),
        V_WE=np.zeros((num, 6)),
        q=np.zeros((num, 6)),
        q_commanded=np.zeros((num, 6)),
        held=~valid,
        saturated=np.zeros(num, bool),
        controller_reason=np.where(valid, "ok", "invalid_estimate"),
        centerline=np.asarray([]),
        real_time_factor=1.0,
    )


def test_the_progress_shows_the_error_that_decides_convergence():
    scenario = LoadScenario("paper_bend")
    y_d = np.array([0.159, -0.21, 0.30, -0.08, 0.0, 0.0, 1.0])
    log = _DecayingRun(scenario, y_d)
    # What progress needs of a built loop: the scenario and the target.
    loop = types.SimpleNamespace(scenario=scenario, y_desired=y_d)
    metrics = RunMetrics(
        t=log.t,
        y=log.y,
        y_d=y_d,
        valid=log.valid,
        scenario=scenario.name,
        real_time_factor=None,
        scales=ConvergenceErrorScales(scenario),
        fraction=CONVERGENCE_FRACTION,
        smoothing_s=CONVERGENCE_SMOOTHING_S,
    )
    conv = metrics["convergence_time_s"]
    assert conv is not None and 1.0 < conv < 3.0
    k_conv = int(np.flatnonzero(np.isclose(log.t, log.t[0] + conv))[0])
    full = ConvergenceError(scenario, log.t, log.y, log.valid, y_d)
    threshold = ConvergenceThreshold(full)
    assert threshold == pytest.approx(
        CONVERGENCE_FRACTION * metrics["normalised_error"]["initial"]
    )
    # Frame by frame, progress shows the series the convergence time comes
    # from (before the first valid frame: nothing).
    assert all(np.isnan(ProgressError(loop, _Slice(log, 1))))
    for k in range(1, log.t.size):
        error, shown = ProgressError(loop, _Slice(log, k + 1))
        np.testing.assert_equal(error, full[k])
        assert shown == threshold
    # At the convergence time it is under the threshold, the frame before
    # over it (the old |e| of [r, p_C] in mm did not say that).
    assert ProgressError(loop, _Slice(log, k_conv + 1))[0] < threshold
    assert ProgressError(loop, _Slice(log, k_conv))[0] >= threshold
    assert ProgressOutcome(loop, log) == (
        f"converged in {conv:.2f} s [converged]"
    )
    assert ProgressOutcome(loop, _Slice(log, k_conv)) == (
        "NOT converged [not_converged]"
    )
    assert ProgressOutcome(loop, log, link_lost=True) == (
        "NOT converged: robot link lost [link_lost]"
    )


def test_a_run_whose_controller_holds_exits_4_and_says_why(capsys, tmp_path):
    # The paper's Jacobian is singular at paper_bend's half circle: the
    # controller holds on every frame with a model. Such a run used to
    # print "convergence time never" and exit 0.
    rc, out, err = RunMain(
        capsys,
        [
            "simulate",
            "--scenario",
            "paper_bend_paper_jacobian",
            "--duration",
            1,
            "--quiet",
            "--output",
            tmp_path,
        ],
    )
    assert (rc, err) == (EXIT_NOT_CONVERGED, "")
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["outcome"] == "held"
    assert set(metrics["hold_reasons"]) == {"jacobian_failed"}
    assert metrics["hold_reasons"]["jacobian_failed"] >= 29
    first = out.splitlines()[0]
    assert first == metrics["outcome_description"]
    assert first.startswith("NOT converged after 1.0 s: held on ")
    assert "(reasons: jacobian_failed " in first
    log = np.load(tmp_path / "log.npz")
    assert set(log["controller_reason"][log["held"]]) == {"jacobian_failed"}
