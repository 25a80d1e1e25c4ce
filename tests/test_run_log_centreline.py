"""The run's log of a centreline loop (closed_loop.run_log), on a stand-in
loop Diagram that exports the centreline feature's ports (constants and a
ramp: fast, no station)."""

import dataclasses as dc
import io
import json

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.outputs import WriteClosedLoopOutputs
from drake_shapeservo.closed_loop.run import MeasureRun, TargetRestShape
from drake_shapeservo.closed_loop.run_log import (
    CENTRELINE_CONTROLLER_REASONS,
    CONTROLLER_REASONS,
    AddRunLoggers,
    ReadRunLog,
)
from drake_shapeservo.closed_loop.simulate import SimulateClosedLoop
from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.scenario import LoadScenario

FPS = 30.0
M = 4
X_WE = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.1, -0.2, 0.3])


@dc.dataclass(frozen=True)
class _StandInStatus:
    """The fields the agreed interface promises of the centreline
    controller's status (its real type lives on the controller's side)."""

    held: bool = True
    saturated: bool = False
    reason: str = "not_started"
    max_point_error: float = float("nan")
    rms_point_error: float = float("nan")
    singular_values: tuple = ()


class _Ramp(LeafSystem):
    """Output = base + t * slope (a signal that changes frame by frame)."""

    def __init__(self, base, slope):
        super().__init__()
        self._base = np.asarray(base, float)
        self._slope = np.asarray(slope, float)
        self.DeclareVectorOutputPort("y", self._base.size, self._Calc)

    def _Calc(self, context, output):
        output.SetFromVector(self._base + context.get_time() * self._slope)


def _Desired():
    return np.arange(3.0 * M) / 10.0


def _StandInLoop(status, *, index=None, true_centerline=True):
    builder = DiagramBuilder()
    abstract = {
        "centreline_status": FitStatus(valid=True, code=FitStatusCode.OK),
        "controller_status": status,
        "X_WE_measured": X_WE,
    }
    vectors = {
        "centreline_desired": _Desired(),
        "V_WE_commanded": np.arange(6.0) + 10,
        "ur3.position_measured": np.arange(6.0) + 20,
        "ur3.position_commanded": np.arange(6.0) + 30,
    }
    if true_centerline:
        vectors["rod.centerline"] = np.arange(9.0) + 40
    if index is not None:
        vectors["centreline_target_index"] = [float(index)]
        vectors["centreline_target_count"] = [3.0]
    for name, value in abstract.items():
        source = builder.AddNamedSystem(
            name, ConstantValueSource(AbstractValue.Make(value))
        )
        builder.ExportOutput(source.get_output_port(), name)
    for name, value in vectors.items():
        source = builder.AddNamedSystem(name, ConstantVectorSource(value))
        builder.ExportOutput(source.get_output_port(), name)
    ramp = builder.AddNamedSystem(
        "centreline", _Ramp(_Desired() + 1.0, np.ones(3 * M))
    )
    builder.ExportOutput(ramp.get_output_port(), "centreline")
    loop = builder.Build()
    outer = DiagramBuilder()
    outer.AddSystem(loop)
    loggers = AddRunLoggers(outer, loop, 1.0 / FPS)
    return outer.Build(), loggers


def _Run(status, num_frames=4, **kwargs):
    diagram, loggers = _StandInLoop(status, **kwargs)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(num_frames / FPS)
    return ReadRunLog(loggers, simulator.get_context(), real_time_factor=1.5)


def test_a_centreline_loop_logs_its_points_status_and_singular_values():
    status = _StandInStatus(
        held=False, saturated=True, reason="ok", singular_values=(3.0, 2.0)
    )
    log = _Run(status)
    assert log.is_centreline
    np.testing.assert_array_equal(log.t, np.arange(1, 5) / FPS)
    run = log.centreline_run
    assert run.points.shape == (4, M, 3)
    # Point-major: point k is entries 3k..3k+2; the logged value is the
    # one at the frame's time.
    for k, t in enumerate(log.t):
        np.testing.assert_allclose(
            run.points[k], (_Desired() + 1.0 + t).reshape(M, 3)
        )
    np.testing.assert_array_equal(
        run.points_desired, np.tile(_Desired().reshape(M, 3), (4, 1, 1))
    )
    assert run.singular_values.shape == (4, NUM_TWIST)
    np.testing.assert_array_equal(run.singular_values[:, :2], [[3, 2]] * 4)
    assert np.all(np.isnan(run.singular_values[:, 2:]))
    assert run.target_index.shape == (0,)
    assert run.target_count.shape == (0,)
    assert log.y.shape == (4, 0)
    assert log.valid.all() and np.all(log.fit_code == FitStatusCode.OK)
    assert not log.held.any() and log.saturated.all()
    assert log.controller_reason.tolist() == ["ok"] * 4
    np.testing.assert_array_equal(log.p_WE[0], X_WE.translation())
    np.testing.assert_array_equal(log.q[-1], np.arange(6.0) + 20)
    assert log.centerline.shape == (4, 3, 3)
    names = list(log.Arrays())
    assert names[:13] == [
        "t",
        "y",
        "valid",
        "fit_code",
        "p_WE",
        "R_WE",
        "V_WE",
        "q",
        "q_commanded",
        "held",
        "saturated",
        "controller_reason",
        "centerline",
    ]
    assert names[13:] == [
        "centreline_points",
        "centreline_points_desired",
        "centreline_singular_values",
        "centreline_target_index",
        "centreline_target_count",
    ]


def test_a_target_sequence_index_and_no_true_centreline_are_logged():
    log = _Run(_StandInStatus(), index=2, true_centerline=False)
    assert log.centreline_run.target_index.tolist() == [2] * 4
    assert log.centreline_run.target_index.dtype == np.int64
    assert log.centreline_run.target_count.tolist() == [3] * 4
    assert log.centerline.shape == (0,)
    # Before the first Jacobian: no singular value.
    assert np.all(np.isnan(log.centreline_run.singular_values))
    assert log.held.all()
    assert log.controller_reason.tolist() == ["not_started"] * 4


def test_the_centreline_reasons_include_the_arc_controllers():
    assert set(CONTROLLER_REASONS) <= set(CENTRELINE_CONTROLLER_REASONS)
    assert len(set(CENTRELINE_CONTROLLER_REASONS)) == len(
        CENTRELINE_CONTROLLER_REASONS
    )
    for reason in CENTRELINE_CONTROLLER_REASONS:
        log = _Run(_StandInStatus(reason=reason), num_frames=1)
        assert log.controller_reason.tolist() == [reason]


@pytest.mark.parametrize(
    "status, match",
    [
        (_StandInStatus(reason="new_reason"), "CENTRELINE_CONTROLLER_REASONS"),
        (_StandInStatus(singular_values=tuple(range(7))), "at most 6"),
        (FitStatus(), r"has no \['held', 'saturated', 'reason'"),
    ],
)
def test_a_status_the_log_cannot_read_stops_the_run(status, match):
    with pytest.raises(RuntimeError, match=match):
        _Run(status, num_frames=1)


class _Approach(LeafSystem):
    """Points = desired + offset exp(-rate t) along +z (a run that
    converges)."""

    def __init__(self, desired, offset, rate):
        super().__init__()
        self._desired = np.asarray(desired, float)
        self._offset = offset
        self._rate = rate
        self.DeclareVectorOutputPort("y", self._desired.size, self._Calc)

    def _Calc(self, context, output):
        shift = self._offset * np.exp(-self._rate * context.get_time())
        lift = np.tile([0.0, 0.0, shift], self._desired.size // 3)
        output.SetFromVector(self._desired + lift)


def _StandInClosedLoop(*, rate=4.0):
    """A ClosedLoop whose loop Diagram exports the centreline ports: the
    estimate approaches a straight 0.5 m rod along +x from F."""

    scenario = LoadScenario("paper_bend")
    p_WF = scenario.X_WF.GetDeterministicValue().translation()
    num = 10
    s = scenario.rod.length * np.arange(1, num + 1) / num
    desired = (p_WF + np.column_stack([s, 0 * s, 0 * s])).ravel()
    nodes = p_WF + np.column_stack(
        [np.linspace(0, scenario.rod.length, 21), np.zeros(21), np.zeros(21)]
    )
    builder = DiagramBuilder()
    status = _StandInStatus(
        held=False, reason="ok", singular_values=(0.8, 0.4, 0.2, 0.1, 0.05)
    )
    for name, value in {
        "centreline_status": FitStatus(valid=True, code=FitStatusCode.OK),
        "controller_status": status,
        "X_WE_measured": RigidTransform(nodes[-1]),
    }.items():
        source = builder.AddNamedSystem(
            name, ConstantValueSource(AbstractValue.Make(value))
        )
        builder.ExportOutput(source.get_output_port(), name)
    for name, value in {
        "centreline_desired": desired,
        "V_WE_commanded": np.zeros(6),
        "ur3.position_measured": scenario.robot.q0,
        "ur3.position_commanded": scenario.robot.q0,
        "rod.centerline": nodes.ravel(),
    }.items():
        source = builder.AddNamedSystem(name, ConstantVectorSource(value))
        builder.ExportOutput(source.get_output_port(), name)
    approach = builder.AddNamedSystem(
        "centreline", _Approach(desired, 0.02, rate)
    )
    builder.ExportOutput(approach.get_output_port(), "centreline")
    loop = builder.Build()
    outer = DiagramBuilder()
    outer.AddNamedSystem("shape_servo", loop)
    loggers = AddRunLoggers(outer, loop, 1.0 / scenario.camera.config.fps)
    return ClosedLoop(
        scenario=scenario,
        diagram=outer.Build(),
        shape_servo=loop,
        systems=None,
        loggers=loggers,
        initial=None,
        y_desired=desired,
        hardware=False,
        link_lost_timeout=None,
        meshcat=None,
    ), nodes


@pytest.mark.parametrize("rate, outcome", [(4.0, "converged"), (0.0, None)])
def test_a_centreline_run_is_simulated_measured_and_written(
    tmp_path, rate, outcome
):

    loop, nodes = _StandInClosedLoop(rate=rate)
    stream = io.StringIO()
    log = SimulateClosedLoop(
        loop, duration=2.0, progress=True, progress_stream=stream
    )
    assert log.is_centreline and log.t.size == 60
    lines = stream.getvalue().splitlines()
    assert "max_j |p_j - p_jd| / L" in lines[0]
    metrics = MeasureRun(loop, log)
    if outcome is None:
        # Stays 2 cm (4 % of L) away: no decay, above the at-target
        # tolerance (1 % of L).
        assert metrics["outcome"] == "not_converged"
        assert metrics["convergence_time_s"] is None
        assert "NOT converged" in lines[-1]
        assert metrics["outcome_description"].endswith(
            "max point error 20.00 mm, rms 20.00 mm"
        )
    else:
        assert metrics["outcome"] == "converged"
        # 0.02 exp(-4 t) falls under 5 % of its start at ln(20) / 4 =
        # 0.75 s (plus the median's lag, minus t[0]).
        assert 0.7 < metrics["convergence_time_s"] < 0.9
        assert lines[-1].startswith("outcome: converged in")
        assert metrics["outcome_description"].startswith("converged in")
    assert list(metrics)[:5] == [
        "outcome",
        "outcome_description",
        "hold_reasons",
        "run_time_s",
        "convergence_error",
    ]
    assert metrics["feature"] == "centreline"
    assert metrics["held_fraction"] == 0.0
    assert metrics["singular_values"]["min"] == 0.05
    assert metrics["singular_values"]["max"] == 0.8
    # The true rod is the target (straight): the estimate's error is the
    # lift, and no rest shape is known to this stand-in loop.
    assert metrics["true_point_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert metrics["estimate_error_m"]["final"] == pytest.approx(
        0.02 * np.exp(-rate * 2.0)
    )
    assert metrics["true_shape_error_m"] is None
    assert metrics["target_index_final"] is None
    files = WriteClosedLoopOutputs(tmp_path, loop, log, metrics)
    assert [f.name for f in files] == [
        "metrics.json",
        "point_errors.png",
        "centreline_shapes.png",
        "log.npz",
    ]
    for f in files[1:3]:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    written = json.loads(files[0].read_text())
    assert written["outcome"] == metrics["outcome"]
    with np.load(files[3]) as npz:
        assert "y_desired" not in npz
        assert npz["centreline_points"].shape == (60, 10, 3)
        np.testing.assert_array_equal(
            npz["centreline_points"], log.centreline_run.points
        )


def test_a_known_rest_shape_gives_the_true_shape_error():

    loop, nodes = _StandInClosedLoop()
    assert TargetRestShape(loop) is None

    @dc.dataclass(frozen=True)
    class _WithRestShape:
        # A loop that carries its target's rest shape (as a taught
        # centreline target's will).
        target_centerline: np.ndarray

    lifted = nodes + [0.0, 0.004, 0.0]
    np.testing.assert_array_equal(
        TargetRestShape(_WithRestShape(lifted.ravel())), lifted
    )
    log = SimulateClosedLoop(loop, duration=1.0, progress=False)

    class _Loop:
        def __init__(self, loop, rest):
            self._loop, self.target_centerline = loop, rest

        def __getattr__(self, name):
            return getattr(self._loop, name)

    metrics = MeasureRun(_Loop(loop, lifted), log)
    assert metrics["true_shape_error_m"] == pytest.approx(0.004)


def test_a_converged_centreline_run_stops_early_when_asked():
    loop, _ = _StandInClosedLoop(rate=4.0)
    log = SimulateClosedLoop(
        loop, duration=6.0, progress=False, stop_when_converged_for=1.0
    )
    # Converged at about 0.75 s, under half its threshold from about
    # 0.95 s: stopped at the first check a second after that, long before
    # the 6 s.
    assert 1.9 < log.t[-1] < 2.6
    metrics = MeasureRun(loop, log)
    assert metrics["outcome"] == "converged"
    full = MeasureRun(
        loop, SimulateClosedLoop(loop, duration=3.0, progress=False)
    )
    assert metrics["convergence_time_s"] == full["convergence_time_s"]
