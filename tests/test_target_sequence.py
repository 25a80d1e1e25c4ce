"""CentrelineTargetSequence (targets.centreline_sequence): ports, the
stepping rule, and a short simulation against an estimate that reaches
each shape."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.scenario.target import TargetConfig
from drake_shapeservo.targets.centreline_sequence import (
    CentrelineTargetSequence,
    CentrelineTargetSequenceError,
    NextSequenceState,
)

M = 4
PERIOD = 1 / 30
CONFIG = TargetConfig(
    kind="sequence", sequence_tolerance=0.003, sequence_dwell=0.1
)


def _Shapes(num=3):
    s = 0.5 * np.arange(1, M + 1) / M
    return np.stack(
        [np.column_stack([s, 0 * s, 0.05 * i * s]) for i in range(num)]
    )


def _Step(dut, context, t):
    context.SetTime(t)
    update = dut.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(update.get_vector().CopyToVector())


def test_ports_and_the_initial_shape():
    dut = CentrelineTargetSequence(_Shapes(), CONFIG, period=PERIOD)
    assert dut.num_input_ports() == 2 and dut.num_output_ports() == 3
    assert dut.get_centreline_input_port().size() == 3 * M
    assert dut.get_centreline_input_port().get_name() == "centreline"
    assert dut.get_centreline_status_input_port().get_name() == (
        "centreline_status"
    )
    assert dut.GetOutputPort("centreline_desired").size() == 3 * M
    assert dut.GetOutputPort("centreline_target_index").size() == 1
    context = dut.CreateDefaultContext()
    np.testing.assert_array_equal(
        dut.GetOutputPort("centreline_desired").Eval(context),
        _Shapes()[0].ravel(),
    )
    assert dut.GetOutputPort("centreline_target_index").Eval(context)[0] == 0
    assert dut.GetOutputPort("centreline_target_count").Eval(context)[0] == 3
    assert dut.num_shapes() == 3


def test_it_steps_after_the_dwell_within_tolerance_and_holds_the_last():
    shapes = _Shapes()
    dut = CentrelineTargetSequence(shapes.reshape(3, -1), CONFIG, period=PERIOD)
    context = dut.CreateDefaultContext()
    desired = dut.GetOutputPort("centreline_desired")
    index = dut.GetOutputPort("centreline_target_index")
    # 2 mm off every point of shape 0 (within 3 mm): the dwell of 0.1 s is
    # met at the 4th frame within (t = 0, 1/30, 2/30, 3/30).
    dut.get_centreline_input_port().FixValue(
        context, shapes[0].ravel() + 0.002 / math.sqrt(3)
    )
    for k in range(3):
        _Step(dut, context, k * PERIOD)
        assert index.Eval(context)[0] == 0, k
    _Step(dut, context, 3 * PERIOD)
    assert index.Eval(context)[0] == 1
    np.testing.assert_array_equal(desired.Eval(context), shapes[1].ravel())
    # Far from shape 1: no step however long.
    for k in range(4, 20):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 1
    # On shape 1, then the last one: held there.
    dut.get_centreline_input_port().FixValue(context, shapes[1].ravel())
    for k in range(20, 24):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 2
    dut.get_centreline_input_port().FixValue(context, shapes[2].ravel())
    for k in range(24, 40):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 2
    np.testing.assert_array_equal(desired.Eval(context), shapes[2].ravel())


def test_leaving_the_tolerance_or_an_invalid_estimate_restarts_the_dwell():
    shapes = _Shapes(2)
    dut = CentrelineTargetSequence(shapes, CONFIG, period=PERIOD)
    context = dut.CreateDefaultContext()
    port = dut.get_centreline_input_port()
    status = dut.get_centreline_status_input_port()
    index = dut.GetOutputPort("centreline_target_index")
    near, far = shapes[0].ravel(), shapes[0].ravel() + 0.01
    status.FixValue(context, AbstractValue.Make(FitStatus(valid=True)))
    # One point 4 mm off (the max counts, not the mean): not within.
    one_off = shapes[0].copy()
    one_off[2, 1] += 0.004
    port.FixValue(context, one_off.ravel())
    for k in range(6):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 0
    for k, value in enumerate([near, near, near, far, near, near, near]):
        port.FixValue(context, value)
        _Step(dut, context, (10 + k) * PERIOD)
    assert index.Eval(context)[0] == 0
    # An invalid estimate (the estimator holds its last value) restarts it.
    status.FixValue(context, AbstractValue.Make(FitStatus(valid=False)))
    port.FixValue(context, near)
    _Step(dut, context, 17 * PERIOD)
    status.FixValue(context, AbstractValue.Make(FitStatus(valid=True)))
    for k in range(18, 21):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 0
    _Step(dut, context, 21 * PERIOD)
    assert index.Eval(context)[0] == 1
    # NaN (no estimate yet) is never within.
    context = dut.CreateDefaultContext()
    port.FixValue(context, np.full(3 * M, np.nan))
    for k in range(10):
        _Step(dut, context, k * PERIOD)
    assert index.Eval(context)[0] == 0


def test_the_rule_as_a_pure_function():
    kw = dict(num_shapes=3, tolerance=0.003, dwell=0.2)
    assert NextSequenceState(
        0, math.nan, t=1.0, max_point_error=0.001, valid=True, **kw
    ) == (0, 1.0)
    assert NextSequenceState(
        0, 1.0, t=1.2, max_point_error=0.003, valid=True, **kw
    ) == (1, pytest.approx(math.nan, nan_ok=True))
    index, since = NextSequenceState(
        0, 1.0, t=1.1, max_point_error=0.0031, valid=True, **kw
    )
    assert index == 0 and math.isnan(since)
    assert NextSequenceState(
        2, 1.0, t=9.0, max_point_error=0.0, valid=True, **kw
    ) == (2, 1.0)
    # A dwell of 0 steps at the first frame within.
    index, _ = NextSequenceState(
        0,
        math.nan,
        t=1.0,
        max_point_error=0.0,
        valid=True,
        num_shapes=3,
        tolerance=0.003,
        dwell=0.0,
    )
    assert index == 1


class _Approach(LeafSystem):
    """An estimate that moves a fraction of the way to its target each
    frame (a stand-in for the loop), reading the sequence's output."""

    def __init__(self, start):
        super().__init__()
        self._target = self.DeclareVectorInputPort("desired", start.size)
        self._state = self.DeclareDiscreteState(start)
        self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._Update)
        self.DeclareStateOutputPort("y", self._state)

    def _Update(self, context, state):
        x = context.get_discrete_state(self._state).CopyToVector()
        d = self._target.Eval(context)
        state.get_mutable_vector(self._state).SetFromVector(x + 0.3 * (d - x))


def test_in_a_simulation_the_rod_passes_through_every_shape():
    shapes = _Shapes(3)
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem(
        "sequence", CentrelineTargetSequence(shapes, CONFIG, period=PERIOD)
    )
    rod = builder.AddNamedSystem("rod", _Approach(shapes[0].ravel() + 0.05))
    builder.Connect(
        dut.GetOutputPort("centreline_desired"), rod.get_input_port()
    )
    builder.Connect(rod.get_output_port(), dut.get_centreline_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    index = dut.GetOutputPort("centreline_target_index")
    seen = []
    for k in range(1, 120):
        simulator.AdvanceTo(k * PERIOD)
        seen.append(int(index.Eval(context)[0]))
    assert seen[0] == 0 and seen[-1] == 2
    assert sorted(set(seen)) == [0, 1, 2]
    assert set(np.diff(seen)) <= {0, 1}
    # Reset: the state lives in the context.
    fresh = diagram.CreateDefaultContext()
    assert (
        dut.GetOutputPort("centreline_target_index").Eval(
            dut.GetMyContextFromRoot(fresh)
        )[0]
        == 0
    )


@pytest.mark.parametrize(
    "shapes, period, match",
    [
        (np.zeros((0, M, 3)), PERIOD, "S, M >= 1"),
        (np.zeros((2, M, 2)), PERIOD, "must be"),
        (np.full((1, M, 3), np.nan), PERIOD, "finite"),
        (np.zeros((1, M, 3)), 0.0, "period"),
    ],
)
def test_malformed_shapes_are_refused(shapes, period, match):
    with pytest.raises(CentrelineTargetSequenceError, match=match) as e:
        CentrelineTargetSequence(shapes, CONFIG, period=period)
    assert isinstance(e.value, ShapeServoError)
