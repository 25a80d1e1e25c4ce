"""The run's log (closed_loop.run_log) and the simulate step's helpers, on
a stand-in loop Diagram (constant signals: fast, no station)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_shapeservo.closed_loop.errors import ClosedLoopArgumentError
from drake_shapeservo.closed_loop.run_log import (
    CONTROLLER_REASONS,
    AddRunLoggers,
    ReadRunLog,
)
from drake_shapeservo.closed_loop.simulate import ProgressFrames, RunDuration
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.control import controller, law
from drake_shapeservo.control.controller import ShapeServoControllerStatus
from drake_shapeservo.scenario import LoadScenario

FPS = 30.0
X_WE = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.1, -0.2, 0.3])


def _StandInLoop(*, centerline: bool, reason: str = "jacobian_failed"):
    """A Diagram exporting the loop's signals, each a constant."""
    builder = DiagramBuilder()
    abstract = {
        "fit_status": FitStatus(valid=False, code=FitStatusCode.JUMP),
        "controller_status": ShapeServoControllerStatus(
            held=False, saturated=True, reason=reason
        ),
        "X_WE_measured": X_WE,
    }
    vectors = {
        "shape_feature": np.arange(7.0),
        "V_WE_commanded": np.arange(6.0) + 10,
        "ur3.position_measured": np.arange(6.0) + 20,
        "ur3.position_commanded": np.arange(6.0) + 30,
    }
    if centerline:
        vectors["rod.centerline"] = np.arange(9.0) + 40
    for name, value in abstract.items():
        source = builder.AddNamedSystem(
            name, ConstantValueSource(AbstractValue.Make(value))
        )
        builder.ExportOutput(source.get_output_port(), name)
    for name, value in vectors.items():
        source = builder.AddNamedSystem(name, ConstantVectorSource(value))
        builder.ExportOutput(source.get_output_port(), name)
    loop = builder.Build()
    outer = DiagramBuilder()
    outer.AddSystem(loop)
    loggers = AddRunLoggers(outer, loop, 1.0 / FPS)
    return outer.Build(), loggers


@pytest.mark.parametrize("centerline", [True, False])
def test_the_log_decodes_every_signal_frame_by_frame(centerline):
    diagram, loggers = _StandInLoop(centerline=centerline)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(4 / FPS)
    log = ReadRunLog(
        loggers, simulator.get_context(), real_time_factor=np.float32(2.5)
    )
    # The sample at t = 0 (before the first frame) is left out.
    np.testing.assert_array_equal(log.t, np.arange(1, 5) / FPS)
    np.testing.assert_array_equal(log.y, np.tile(np.arange(7.0), (4, 1)))
    assert log.valid.dtype == bool and not log.valid.any()
    assert log.fit_code.dtype == np.int64
    assert np.all(log.fit_code == FitStatusCode.JUMP)
    assert log.held.dtype == bool and not log.held.any()
    assert log.saturated.dtype == bool and log.saturated.all()
    assert log.controller_reason.tolist() == ["jacobian_failed"] * 4
    for k in range(4):
        np.testing.assert_array_equal(log.p_WE[k], X_WE.translation())
        np.testing.assert_array_equal(log.R_WE[k], X_WE.rotation().matrix())
    np.testing.assert_array_equal(log.V_WE[-1], np.arange(6.0) + 10)
    np.testing.assert_array_equal(log.q[-1], np.arange(6.0) + 20)
    np.testing.assert_array_equal(log.q_commanded[-1], np.arange(6.0) + 30)
    if centerline:
        assert log.centerline.shape == (4, 3, 3)
        np.testing.assert_array_equal(
            log.centerline[2], np.arange(9.0).reshape(3, 3) + 40
        )
    else:
        # Over hardware (no true centreline): an empty array, as before.
        assert log.centerline.shape == (0,)
    assert log.real_time_factor == 2.5
    assert list(log.Arrays()) == [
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


def _Reasons(module) -> set[str]:
    return {
        value
        for name, value in vars(module).items()
        if name.startswith("REASON_") and isinstance(value, str)
    }


def test_the_log_numbers_every_reason_the_controller_gives():
    # The table must hold every reason of the law and the controller, or a
    # run would stop on a reason it cannot log.
    assert set(CONTROLLER_REASONS) == _Reasons(law) | _Reasons(controller)
    assert len(set(CONTROLLER_REASONS)) == len(CONTROLLER_REASONS)
    for reason in CONTROLLER_REASONS:
        diagram, loggers = _StandInLoop(centerline=False, reason=reason)
        simulator = Simulator(diagram)
        simulator.AdvanceTo(2 / FPS)
        log = ReadRunLog(loggers, simulator.get_context(), real_time_factor=1)
        assert log.controller_reason.tolist() == [reason] * 2
    diagram, loggers = _StandInLoop(centerline=False, reason="new_reason")
    with pytest.raises(RuntimeError, match="'new_reason' is not in"):
        Simulator(diagram).AdvanceTo(1 / FPS)


def test_the_log_does_not_depend_on_how_the_run_is_advanced():
    diagram, loggers = _StandInLoop(centerline=True)
    one = Simulator(diagram)
    one.AdvanceTo(10 / FPS)
    stepped = Simulator(diagram)
    for k in range(1, 11):
        stepped.AdvanceTo(k / FPS)
    a = ReadRunLog(loggers, one.get_context(), real_time_factor=1.0)
    b = ReadRunLog(loggers, stepped.get_context(), real_time_factor=1.0)
    for name, value in a.Arrays().items():
        np.testing.assert_array_equal(value, b.Arrays()[name], err_msg=name)


def test_progress_frames():
    assert ProgressFrames(450, 1 / 30) == [*range(1, 450, 15), 450]
    assert ProgressFrames(15, 1 / 30) == [1, 15]
    assert ProgressFrames(1, 1 / 30) == [1]
    assert ProgressFrames(0, 1 / 30) == []
    # Slow frames: every frame.
    assert ProgressFrames(3, 1.0) == [1, 2, 3]


def test_run_duration():
    scenario = LoadScenario("paper_bend")
    assert RunDuration(scenario, None) == scenario.duration
    assert RunDuration(scenario, 2) == 2.0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ClosedLoopArgumentError, match="duration") as e:
            RunDuration(scenario, bad)
        assert isinstance(e.value, ShapeServoError)
        assert isinstance(e.value, ValueError)
