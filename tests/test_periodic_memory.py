"""common.memory: the periodic memory update shared by the estimators and
the model Jacobian."""

import copy
import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from drake_shapeservo.common.memory import (
    DeclareMemoryOutputPort,
    DeclarePeriodicMemory,
    ImmutableMemory,
    ReadMemory,
)


@dataclasses.dataclass(frozen=True)
class _Count(ImmutableMemory):
    count: int
    times: tuple


class _Counter(LeafSystem):
    def __init__(self, period, offset):
        super().__init__()
        self.index = DeclarePeriodicMemory(
            self,
            _Count(0, ()),
            period=period,
            offset=offset,
            step=lambda context, m: _Count(
                m.count + 1, m.times + (context.get_time(),)
            ),
        )


def _Memory(system, context):
    return context.get_abstract_state(system.index).get_value()


class _Reporter(_Counter):
    """A counter whose ports report its memory, and an input none uses."""

    def __init__(self):
        super().__init__(period=0.1, offset=0.0)
        self.unused = self.DeclareVectorInputPort("unused", 1)
        self.reads = 0
        self.counts = DeclareMemoryOutputPort(
            self, self.index, "counts", self._Read, size=4
        )
        self.times = DeclareMemoryOutputPort(
            self, self.index, "times", lambda m: m.times, model_value=()
        )

    def _Read(self, memory):
        self.reads += 1
        return np.full((2, 2), memory.count)


def test_copy_of_memory_is_itself():
    memory = _Count(1, (0.0,))
    assert copy.deepcopy(memory) is memory


def test_periodic_update_replaces_memory_at_period_from_offset():
    system = _Counter(period=0.1, offset=0.05)
    simulator = Simulator(system)
    simulator.AdvanceTo(0.31)
    memory = _Memory(system, simulator.get_context())
    assert memory.count == 3
    assert [round(t, 9) for t in memory.times] == [0.05, 0.15, 0.25]


def test_forced_update_is_the_same_step():
    system = _Counter(period=1.0, offset=0.0)
    context = system.CreateDefaultContext()
    context.SetTime(0.4)
    state = context.Clone().get_mutable_state()
    system.CalcForcedUnrestrictedUpdate(context, state)
    context.SetAbstractState(
        system.index, state.get_abstract_state(system.index).get_value()
    )
    memory = _Memory(system, context)
    assert (memory.count, memory.times) == (1, (0.4,))
    assert (
        _Count(0, ())
        == system.CreateDefaultContext()
        .get_abstract_state(system.index)
        .get_value()
    )


def test_memory_ports_report_their_field_and_depend_on_the_memory_alone():
    system = _Reporter()
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.unused.FixValue(context, [1.0])
    assert ReadMemory(context, system.index) == _Count(0, ())
    np.testing.assert_array_equal(system.counts.Eval(context), [0] * 4)
    assert system.times.Eval(context) == ()
    assert isinstance(system.times.Allocate(), AbstractValue)
    simulator.AdvanceTo(0.15)
    # Updates at 0 and 0.1: the ports follow the memory, flattened.
    np.testing.assert_array_equal(system.counts.Eval(context), [2] * 4)
    assert [round(t, 9) for t in system.times.Eval(context)] == [0.0, 0.1]
    # An input change leaves the memory's ports cached (the memory is
    # their only prerequisite); a memory change recomputes them.
    reads = system.reads
    system.unused.FixValue(context, [2.0])
    system.counts.Eval(context)
    assert system.reads == reads
    simulator.AdvanceTo(0.25)
    np.testing.assert_array_equal(system.counts.Eval(context), [3] * 4)
    assert system.reads == reads + 1


def test_a_memory_port_is_a_vector_or_an_abstract_one_not_both():
    system = _Counter(period=1.0, offset=0.0)
    for kwargs in ({}, {"size": 1, "model_value": 0}):
        with pytest.raises(TypeError, match="port 'x': give size"):
            DeclareMemoryOutputPort(
                system, system.index, "x", lambda m: m.count, **kwargs
            )
