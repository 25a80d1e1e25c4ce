"""The run's log of a centreline loop (closed_loop.run_log), on a stand-in
loop Diagram that exports the centreline feature's ports (constants and a
ramp: fast, no station)."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_shapeservo.closed_loop.run_log import (
    CENTRELINE_CONTROLLER_REASONS,
    CONTROLLER_REASONS,
    AddRunLoggers,
    ReadRunLog,
)
from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode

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
    ]


def test_a_target_sequence_index_and_no_true_centreline_are_logged():
    log = _Run(_StandInStatus(), index=2, true_centerline=False)
    assert log.centreline_run.target_index.tolist() == [2] * 4
    assert log.centreline_run.target_index.dtype == np.int64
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
