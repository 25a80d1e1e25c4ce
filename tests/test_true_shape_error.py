"""The true-shape error (analysis.true_shape) and its place in a task's
record (sweep.task): the rod's true centreline against its rest shape at
the taught grasp."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from drake_shapeservo.analysis.inputs import AnalysisInputError
from drake_shapeservo.analysis.true_shape import TrueShapeError
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.faults import TrueClampPose
from drake_shapeservo.sim.rod import SolveRodEquilibrium
from drake_shapeservo.sim.station import GraspPoseAt
from drake_shapeservo.sweep import RunScenario, RunScenarioTask


def test_true_shape_error_is_the_largest_node_distance():
    target = np.zeros((4, 3))
    centerline = target.copy()
    centerline[2] = [0.003, 0.004, 0.0]  # 5 mm
    centerline[3] = [0.0, 0.0, -0.002]
    assert TrueShapeError(centerline, target) == pytest.approx(0.005)
    assert TrueShapeError(target, target) == 0.0
    # One per frame.
    frames = np.stack([target, centerline, 2 * centerline])
    np.testing.assert_allclose(
        TrueShapeError(frames, target), [0.0, 0.005, 0.010]
    )
    # Node to node: the same curve with its nodes moved along it is not
    # the same rod.
    line = np.outer(np.linspace(0, 1, 5), [1.0, 0, 0])
    shifted = np.outer(np.linspace(0.25, 1.25, 5), [1.0, 0, 0])
    assert TrueShapeError(shifted, line) == pytest.approx(0.25)
    bad = centerline.copy()
    bad[1, 0] = np.nan
    assert np.isnan(TrueShapeError(bad, target))


@pytest.mark.parametrize(
    "centerline, target, message",
    [
        (np.zeros((4, 3)), np.zeros((5, 3)), "centerline must have shape"),
        (np.zeros((2, 4, 2)), np.zeros((4, 2)), "target_centerline must"),
        (np.zeros(12), np.zeros((4, 3)), "centerline must have shape"),
        (np.zeros((4, 3)), np.zeros((1, 3)), "N >= 1"),
    ],
)
def test_true_shape_error_checks_its_shapes(centerline, target, message):
    with pytest.raises(AnalysisInputError, match=message):
        TrueShapeError(centerline, target)


def _RestCenterline(scenario, q) -> np.ndarray:
    """The rest shape at q by the rod's own solver (not the station's
    rod.centerline from the plant's body poses)."""
    return SolveRodEquilibrium(
        scenario.rod,
        TrueClampPose(scenario),
        GraspPoseAt(scenario, np.asarray(q)),
        gravity=scenario.gravity,
    ).centerline


def _Run(scenario) -> dict:
    return RunScenarioTask(yaml_dump_typed(scenario, child_name=scenario.name))


def test_a_target_taught_at_the_start_has_no_true_shape_error():
    base = LoadScenario("paper_bend")
    scenario = dc.replace(
        base,
        duration=1.0,
        target=dc.replace(base.target, q_taught=list(base.robot.q0)),
    )
    record = _Run(scenario)
    assert record["outcome"] != "crashed", record.get("traceback")
    # At its target from the start, up to the arm's sag under the rod as
    # the simulation starts (the gripper drops about 1 mm in the first
    # frame and the controller brings it back: 1.15 mm, then 0.23 mm at
    # 1 s on paper_bend).
    assert record["initial_true_shape_error_m"] < 2e-3
    assert record["true_shape_error_m"] < 0.5e-3


def test_true_shape_error_against_the_rest_shapes_solved_apart():
    base = LoadScenario("paper_bend")
    # A clamp fault moves the true rest shapes, which the error is about.
    scenario = dc.replace(
        base,
        duration=0.3,
        faults=dc.replace(base.faults, clamp_position_error=[0.004, 0, 0]),
    )
    run = RunScenario(scenario)
    log = run["log"]
    target = _RestCenterline(scenario, scenario.target.q_taught)
    # The final frame's centreline against the rest shape the rod's solver
    # gives (the record's comes from the station at q_taught).
    expected = np.max(np.linalg.norm(log.centerline[-1] - target, axis=1))
    assert run["true_shape_error_m"] == pytest.approx(expected, abs=1e-6)
    # The first frame: the rod still rests as at the start (up to the
    # arm's 1 mm sag), 5 cm out of the plane and 30 deg from the target.
    start = _RestCenterline(scenario, scenario.robot.q0)
    rest_to_rest = np.max(np.linalg.norm(start - target, axis=1))
    assert rest_to_rest > 0.03
    assert run["initial_true_shape_error_m"] == pytest.approx(
        rest_to_rest, abs=2e-3
    )
    # After 0.3 s of servoing the rod is closer to its target.
    assert run["true_shape_error_m"] < run["initial_true_shape_error_m"]
    # The record carries the same numbers.
    record = _Run(scenario)
    assert record["true_shape_error_m"] == pytest.approx(
        run["true_shape_error_m"], abs=1e-9
    )


def test_other_targets_have_no_true_shape_error():
    scenario = dc.replace(LoadScenario("paper_bend"), duration=0.1)
    scenario = dc.replace(
        scenario, target=dc.replace(scenario.target, kind="initial")
    )
    record = _Run(scenario)
    assert record["outcome"] != "crashed", record.get("traceback")
    assert record["true_shape_error_m"] is None
    assert record["initial_true_shape_error_m"] is None
