"""End to end on the centreline path (docs/design.md 2.5): RunClosedLoop
on paper_bend's taught target with the model Jacobian (outcome, files,
true-shape error), and a points-file target and a two-shape sequence wired
into the loop Diagram and simulated briefly with Drake's Simulator; the
scenario refuses a centreline target for the arc feature."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_shapeservo.analysis.true_shape import TrueShapeError
from drake_shapeservo.closed_loop import BuildClosedLoop, RunClosedLoop
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.scenario import LoadScenario, LoadScenarioFromString
from drake_shapeservo.scenario.schema import ScenarioError
from drake_shapeservo.scenario.target import CentrelineShape
from drake_shapeservo.targets.centreline import (
    MeasureCentreline,
    ResolveCentrelineTargets,
)
from drake_shapeservo.targets.centreline_sequence import (
    CentrelineTargetSequence,
)


def _Centreline(scenario, **target):
    return dc.replace(
        scenario,
        controller=dc.replace(
            scenario.controller, feature="centerline", jacobian="model"
        ),
        target=dc.replace(scenario.target, **target),
    )


@pytest.fixture(scope="module")
def paper_bend():
    return _Centreline(LoadScenario("paper_bend"))


@pytest.fixture(scope="module")
def taught(paper_bend):
    """The taught target measured once: its true rest shape."""
    return MeasureCentreline(paper_bend, np.asarray(paper_bend.target.q_taught))


@pytest.fixture(scope="module")
def target_file(tmp_path_factory, taught):
    """The taught rest shape's nodes, F first, as a CSV points file."""
    path = tmp_path_factory.mktemp("targets") / "bend.csv"
    rows = ["x,y,z"] + [
        ",".join(f"{v:.9f}" for v in p) for p in taught.centerline
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_a_short_centreline_run_converges_and_writes_its_files(
    paper_bend, taught, tmp_path
):
    result = RunClosedLoop(
        paper_bend, duration=2.5, output_dir=tmp_path, progress=False
    )
    metrics = result.metrics
    assert metrics["outcome"] == "converged", metrics["outcome_description"]
    assert metrics["controller"] == {
        "feature": "centreline",
        "jacobian": "model",
    }
    assert metrics["convergence_time_s"] < 2.5
    assert metrics["true_shape_error_m"] < 3e-3
    for name in ("point_errors.png", "centreline_shapes.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "shape_errors.png").exists()
    written = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "outcome",
        "point_error",
        "convergence_time_s",
        "true_shape_error_m",
        "singular_values",
        "hold_reasons",
        "controller",
    ):
        assert key in written
    with np.load(tmp_path / "log.npz") as npz:
        logged = {key: npz[key] for key in npz.files}
    for key in (
        "t",
        "valid",
        "held",
        "centerline",
        "centreline_points",
        "centreline_points_desired",
        "centreline_singular_values",
    ):
        assert key in logged
    # The true rod's last frame against the target's rest shape.
    error = TrueShapeError(logged["centerline"], taught.centerline)[-1]
    assert error == pytest.approx(metrics["true_shape_error_m"], rel=1e-9)
    assert error < 3e-3


def test_a_points_file_target_is_the_loops_desired_centreline(
    paper_bend, taught, target_file
):
    scenario = _Centreline(
        paper_bend, kind="centreline_file", centreline_file=str(target_file)
    )
    targets = ResolveCentrelineTargets(scenario)
    assert targets.shapes.shape == (1, 3 * scenario.controller.num_points)
    assert targets.centerline is None
    # Resampled at s_k = k L / M from F: the rest shape's nodes 2, 4, ...
    np.testing.assert_allclose(
        targets.last.reshape(-1, 3), taught.centerline[2::2], atol=2e-3
    )
    diagram, systems = BuildShapeServoDiagram(
        scenario, centreline_desired=targets.shapes
    )
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.3)
    context = diagram.GetMyContextFromRoot(simulator.get_context())
    desired = diagram.GetOutputPort("centreline_desired").Eval(context)
    np.testing.assert_array_equal(desired, targets.last)
    assert not diagram.HasOutputPort("centreline_target_index")
    status = diagram.GetOutputPort("controller_status").Eval(context)
    assert status.reason == "ok" and not status.held
    # Moving towards it: the commanded twist is not zero.
    assert (
        np.linalg.norm(diagram.GetOutputPort("V_WE_commanded").Eval(context))
        > 0
    )


def test_a_two_shape_sequence_steps_to_its_last_shape(paper_bend, target_file):
    # First the start's shape (within tolerance at once), then the file's.
    scenario = _Centreline(
        paper_bend,
        kind="sequence",
        sequence=[
            CentrelineShape(q_taught=list(paper_bend.robot.q0)),
            CentrelineShape(centreline_file=str(target_file)),
        ],
        sequence_tolerance=0.006,
        sequence_dwell=0.1,
    )
    loop = BuildClosedLoop(scenario)
    targets = ResolveCentrelineTargets(scenario)
    assert targets.is_sequence and targets.shapes.shape[0] == 2
    assert loop.target_centerline is None  # the last shape is a file's
    np.testing.assert_allclose(loop.y_desired, targets.last)
    sequences = [
        s
        for s in (
            loop.shape_servo.GetSystems()[i]
            for i in range(len(loop.shape_servo.GetSystems()))
        )
        if isinstance(s, CentrelineTargetSequence)
    ]
    assert len(sequences) == 1
    simulator = Simulator(loop.diagram)
    context = loop.shape_servo.GetMyContextFromRoot(simulator.get_context())
    index = loop.shape_servo.GetOutputPort("centreline_target_index")
    count = loop.shape_servo.GetOutputPort("centreline_target_count")
    desired = loop.shape_servo.GetOutputPort("centreline_desired")
    assert index.Eval(context)[0] == 0 and count.Eval(context)[0] == 2
    np.testing.assert_allclose(desired.Eval(context), targets.shapes[0])
    simulator.AdvanceTo(0.4)
    assert index.Eval(context)[0] == 1
    np.testing.assert_allclose(desired.Eval(context), targets.shapes[1])


@pytest.mark.parametrize(
    "target",
    [
        "{kind: centreline_file, centreline_file: a.csv}",
        "{kind: sequence, sequence: [{centreline_file: a.csv}]}",
    ],
)
def test_a_centreline_target_needs_the_centreline_feature(target):
    text = f"s:\n  target: {target}\n"
    with pytest.raises(ScenarioError, match="controller.feature: centerline"):
        LoadScenarioFromString(text, "s")
    text = (
        "s:\n  controller: {feature: centerline, jacobian: model}\n"
        f"  target: {target}\n"
    )
    assert LoadScenarioFromString(text, "s").target.kind in (
        "centreline_file",
        "sequence",
    )
