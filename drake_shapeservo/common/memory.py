"""A LeafSystem's memory: one immutable abstract state, updated periodically.

The perception and model systems that run at a fixed rate
(``perception.ArcEstimator``, ``perception.CentrelineEstimator``,
``control.centreline.ModelShapeJacobian``) keep everything they remember
in one abstract state, a frozen dataclass replaced, never changed, by each
update. This module holds what they share:

- :class:`ImmutableMemory`, the base of such a dataclass: its copy is
  itself;
- :func:`DeclarePeriodicMemory`, which declares the state and the update
  that replaces it, periodic and the same as a forced event;
- :func:`ReadMemory`, the memory in a context;
- :func:`DeclareMemoryOutputPort`, an output port that reports one field
  of the memory, depending on the memory alone.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    AbstractStateIndex,
    BasicVector,
    Context,
    LeafSystem,
    OutputPort,
    State,
)

MemoryT = TypeVar("MemoryT", bound="ImmutableMemory")


class ImmutableMemory:
    """Base of a frozen dataclass held as a LeafSystem's abstract state.

    Drake copies a leaf's whole State twice per unrestricted update (into
    the update's scratch State and back), and a Python value's copy is a
    deepcopy. A memory is never changed once made (each update makes a new
    one; its fields are read, never written), so a copy may share it.
    """

    def __deepcopy__(self, memo):
        return self


def DeclarePeriodicMemory(
    system: LeafSystem,
    initial: MemoryT,
    *,
    period: float,
    offset: float,
    step: Callable[[Context, MemoryT], MemoryT],
) -> AbstractStateIndex:
    """Declares ``system``'s memory and the update that replaces it.

    The update sets the memory to ``step(context, memory)`` every
    ``period`` seconds from ``offset`` (a periodic unrestricted update) and
    on demand (the same as a forced unrestricted update, for tests and for
    callers that step the system by hand).

    Args:
        system: the LeafSystem, during its construction.
        initial: the memory in a new context.
        period: update period [s], > 0.
        offset: time of the first update [s], in [0, period).
        step: the new memory from the context (its inputs and time) and the
            old memory; must not change the old one.

    Returns:
        The index of the abstract state that holds the memory.
    """
    index = system.DeclareAbstractState(AbstractValue.Make(initial))

    def Update(context: Context, state: State) -> None:
        memory = context.get_abstract_state(index).get_value()
        state.get_mutable_abstract_state(index).set_value(step(context, memory))

    system.DeclarePeriodicUnrestrictedUpdateEvent(
        float(period), float(offset), Update
    )
    system.DeclareForcedUnrestrictedUpdateEvent(Update)
    return index


def ReadMemory(context: Context, index: AbstractStateIndex):
    """The memory held in abstract state ``index`` of ``context``."""
    return context.get_abstract_state(index).get_value()


def DeclareMemoryOutputPort(
    system: LeafSystem,
    index: AbstractStateIndex,
    name: str,
    read: Callable,
    *,
    size: int | None = None,
    model_value=None,
) -> OutputPort:
    """Declares an output port reporting ``read(memory)``: a vector port of
    ``size`` entries, or an abstract one of ``model_value``'s type.

    Args:
        system: the LeafSystem, during its construction.
        index: its memory (DeclarePeriodicMemory's result).
        name: the port's name.
        read: the port's value from the memory, without side effects: an
            array of ``size`` entries (any shape: it is flattened), or a
            value of ``model_value``'s type.
        size: the vector port's size.
        model_value: the abstract port's model value (its allocation).

    Returns:
        The port. Its only prerequisite is the memory, so it is not
        recomputed when an input changes between updates.

    Raises:
        TypeError: neither or both of ``size`` and ``model_value`` given.
    """
    if (size is None) == (model_value is None):
        raise TypeError(
            f"port '{name}': give size (a vector port) or model_value (an "
            "abstract one), not both or neither."
        )
    ticket = {system.abstract_state_ticket(index)}
    if size is not None:

        def CalcVector(context: Context, output: BasicVector) -> None:
            value = read(ReadMemory(context, index))
            output.SetFromVector(np.reshape(value, -1))

        return system.DeclareVectorOutputPort(
            name, int(size), CalcVector, prerequisites_of_calc=ticket
        )

    def CalcValue(context: Context, output: AbstractValue) -> None:
        output.set_value(read(ReadMemory(context, index)))

    return system.DeclareAbstractOutputPort(
        name,
        alloc=lambda: AbstractValue.Make(model_value),
        calc=CalcValue,
        prerequisites_of_calc=ticket,
    )


__all__ = [
    "DeclareMemoryOutputPort",
    "DeclarePeriodicMemory",
    "ImmutableMemory",
    "ReadMemory",
]
