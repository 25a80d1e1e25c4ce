"""The sweep worker's rest-shape memo (sweep.worker_cache)."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_shapeservo.scenario import LoadScenario, RodConfig
from drake_shapeservo.sim import holding_torque, rod, station
from drake_shapeservo.sim.rod import RodEquilibriumError
from drake_shapeservo.sweep import worker_cache
from drake_shapeservo.sweep.worker_cache import InstallWorkerCaches

CONFIG = RodConfig(length=0.5, num_segments=8)
X_WF = RigidTransform(RollPitchYaw(0.0, np.pi, 0.0), [-0.368, 0.3, 0.0])
X_WG = RigidTransform(RollPitchYaw(0.0, 0.0, 0.0), [-0.05, 0.3, 0.0])


class _Counting:
    def __init__(self):
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return rod.SolveRodEquilibrium(*args, **kwargs)


def test_memo_solves_each_rest_shape_once_and_hands_out_copies():
    solve = _Counting()
    memo = worker_cache._RestShapeMemo(solve, max_size=2)
    first = memo(CONFIG, X_WF, X_WG, gravity=True)
    again = memo(CONFIG, X_WF, X_WG, gravity=True)
    assert solve.calls == 1 and (memo.hits, memo.misses) == (1, 1)
    np.testing.assert_array_equal(first.q, again.q)
    np.testing.assert_array_equal(first.centerline, again.centerline)
    # Each caller its own copy.
    again.q[:] = 0.0
    assert np.any(memo(CONFIG, X_WF, X_WG, gravity=True).q != 0.0)
    # The same as the solver's own answer.
    direct = rod.SolveRodEquilibrium(CONFIG, X_WF, X_WG, gravity=True)
    np.testing.assert_array_equal(first.q, direct.q)
    # Any other argument is another solve: gravity, the rod, a pose moved
    # by 1e-12 m.
    memo(CONFIG, X_WF, X_WG, gravity=False)
    memo(dc.replace(CONFIG, youngs_modulus=2e8), X_WF, X_WG, gravity=True)
    X_moved = RigidTransform(X_WG.rotation(), X_WG.translation() + 1e-12)
    memo(CONFIG, X_WF, X_moved, gravity=True)
    assert solve.calls == 4
    # Bounded: the oldest went first.
    assert len(memo._solutions) == 2
    memo(CONFIG, X_WF, X_WG, gravity=True)
    assert solve.calls == 5


def test_memo_keeps_no_failed_solve():
    solve = _Counting()
    memo = worker_cache._RestShapeMemo(solve, max_size=4)
    far = RigidTransform([0.6, 0.3, 0.0])
    for _ in range(2):
        with pytest.raises(RodEquilibriumError):
            memo(CONFIG, X_WF, far, gravity=True)
    assert solve.calls == 2 and not memo._solutions


def test_install_puts_the_memo_where_the_station_solves(monkeypatch):
    monkeypatch.setattr(worker_cache, "_memo", None)
    previous = station.SetRestShapeSolver(None)
    try:
        memo = InstallWorkerCaches()
        assert InstallWorkerCaches() is memo
        assert station.GetRestShapeSolver() is memo
        # Through the station's hook, not by replacing module attributes.
        assert station.SolveRodEquilibrium is rod.SolveRodEquilibrium
        assert holding_torque.SolveRodEquilibrium is rod.SolveRodEquilibrium
    finally:
        station.SetRestShapeSolver(previous)
    assert station.SetRestShapeSolver(None) is previous


def _StationState(scenario):
    """A station's initial state and what its build computed."""
    diagram, parts = station.MakeSimulatedStation(scenario)
    context = diagram.CreateDefaultContext()
    plant_context = parts.plant.GetMyContextFromRoot(context)
    return (
        parts.initial_rod_positions.tobytes(),
        parts.X_WE0.GetAsMatrix34().tobytes(),
        repr(parts.holding_torque_ratio),
        parts.plant.GetPositionsAndVelocities(plant_context).tobytes(),
    )


def test_stations_are_the_same_with_and_without_the_memo():
    scenario = LoadScenario("paper_bend")
    memo = worker_cache._RestShapeMemo(rod.SolveRodEquilibrium, max_size=4)
    without = _StationState(scenario)
    previous = station.SetRestShapeSolver(memo)
    try:
        first = _StationState(scenario)  # Solved, kept.
        second = _StationState(scenario)  # From the memo.
    finally:
        station.SetRestShapeSolver(previous)
    assert (memo.misses, memo.hits) == (1, 1)
    assert first == without and second == without
