"""What a sweep worker computes once and reuses: the rod's rest shapes.

A task builds three stations (sim.station.MakeSimulatedStation): one to
measure the taught target at q_taught, one to measure the initial shape at
q0 and the loop's own, again at q0. Each solves the rod's rest shape
(sim.rod.SolveRodEquilibrium, an SLSQP solve and a stability check, about
a third of a station's build), so the one at q0 is solved twice per task
(benchmarks/task_breakdown.py measures it).

:func:`InstallWorkerCaches` makes the station builds of this process solve
rest shapes through a memo (sim.station.SetRestShapeSolver, the station's
own hook for this). It is safe: the solve is a pure, deterministic function
of its arguments (the rod's config, the clamp and grasp poses, gravity and
the solver options), the memo is keyed by their exact values (every float
by its repr, the poses by their matrices, bit for bit), and each call gets
its own deep copy of the solution, so no caller can change another's. A
failed solve raises as before and is not kept. The memo holds the
:data:`MAX_REST_SHAPES` most recent solutions.

The scene's models need no cache here: a station parses its SDF models
from their texts (sim.station.SdfModelTexts), about 1 ms each. A worker's
imports need no code here either: the forkserver preloads the closed loop
(sweep.executors), so every worker starts with them done.
"""

import collections
import copy
import dataclasses as dc
import threading

import numpy as np
from pydrake.math import RigidTransform

MAX_REST_SHAPES = 16
"""Rest shapes kept (a task needs 2 or 3; a few tasks' worth)."""


class _RestShapeMemo:
    """A bounded memo of SolveRodEquilibrium (see the module docstring)."""

    def __init__(self, solve, max_size: int):
        self._solve = solve
        self._max_size = max_size
        self._solutions = collections.OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def __call__(self, config, X_WF, X_WG, **kwargs):
        key = _Key(config, X_WF, X_WG, kwargs)
        with self._lock:
            solution = self._solutions.get(key)
            if solution is not None:
                self._solutions.move_to_end(key)
                self.hits += 1
                return copy.deepcopy(solution)
            self.misses += 1
        solution = self._solve(config, X_WF, X_WG, **kwargs)
        with self._lock:
            self._solutions[key] = copy.deepcopy(solution)
            while len(self._solutions) > self._max_size:
                self._solutions.popitem(last=False)
        return solution

    def Clear(self) -> None:
        with self._lock:
            self._solutions.clear()
            self.hits = self.misses = 0


def _Key(config, X_WF, X_WG, kwargs) -> tuple:
    return (
        type(config).__qualname__,
        repr(dc.asdict(config)),
        _PoseKey(X_WF),
        _PoseKey(X_WG),
        repr(sorted((k, _ValueKey(v)) for k, v in kwargs.items())),
    )


def _PoseKey(X) -> bytes | None:
    if X is None:
        return None
    return np.asarray(X.GetAsMatrix34(), dtype=float).tobytes()


def _ValueKey(value):
    if isinstance(value, RigidTransform):
        return _PoseKey(value)
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    return repr(value)


_memo: _RestShapeMemo | None = None


def InstallWorkerCaches() -> _RestShapeMemo:
    """Makes this process's station builds solve rest shapes through the
    memo (once; later calls return the installed memo). Returns it
    (``hits``, ``misses``, ``Clear()``)."""
    global _memo
    if _memo is not None:
        return _memo
    from drake_shapeservo.sim.rod import SolveRodEquilibrium
    from drake_shapeservo.sim.station import SetRestShapeSolver

    _memo = _RestShapeMemo(SolveRodEquilibrium, MAX_REST_SHAPES)
    SetRestShapeSolver(_memo)
    return _memo
