"""common.memory: the periodic memory update shared by the estimators and
the model Jacobian."""

import copy
import dataclasses

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from drake_shapeservo.common.memory import (
    DeclarePeriodicMemory,
    ImmutableMemory,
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
