"""The centreline closed loop (docs/design.md 2.5): BuildShapeServoDiagram
with controller.feature centerline, simulated with Drake's Simulator on
paper_bend's set-up and its taught target."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_shapeservo.control.centreline.controller import (
    CentrelineServoController,
)
from drake_shapeservo.control.centreline.model_jacobian import (
    ModelShapeJacobian,
)
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.perception.arc_estimator import ArcEstimator
from drake_shapeservo.perception.centreline_estimator import (
    CentrelineEstimator,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.targets.centreline import (
    MeasureCentreline,
    ResolveCentrelineTarget,
)
from drake_shapeservo.targets.shapes import TargetError

EXPORTED = [
    "centreline",
    "centreline_status",
    "centreline_desired",
    "controller_status",
    "V_WE_commanded",
    "X_WE_measured",
    "ur3.position_measured",
    "ur3.position_commanded",
    "rod.centerline",
]


def _Centreline(scenario, jacobian="model", **faults):
    return dc.replace(
        scenario,
        controller=dc.replace(
            scenario.controller, feature="centerline", jacobian=jacobian
        ),
        faults=dc.replace(scenario.faults, **faults),
    )


@pytest.fixture(scope="module")
def scenario():
    return _Centreline(LoadScenario("paper_bend"))


@pytest.fixture(scope="module")
def target(scenario):
    return MeasureCentreline(scenario, np.asarray(scenario.target.q_taught))


def _Systems(diagram):
    return [diagram.GetSystems()[i] for i in range(len(diagram.GetSystems()))]


def test_taught_target_is_the_rod_at_the_taught_pose(scenario, target):
    M = scenario.controller.num_points
    assert target.points.shape == (3 * M,)
    # G is the last point; the estimate is near the true rod (its nodes at
    # s = k L / M: 20 segments, M = 10, every second node).
    np.testing.assert_allclose(
        target.points[-3:], target.X_WE.translation(), atol=1e-9
    )
    truth = target.centerline[2::2]
    error = np.linalg.norm(target.points.reshape(-1, 3) - truth, axis=1)
    assert error.max() < 3e-3
    assert np.all(target.points_std < 2e-3)


def test_explicit_arc_target_cannot_be_a_centreline(scenario):
    explicit = dc.replace(
        scenario,
        target=dc.replace(
            scenario.target, kind="explicit", y_desired=[0.1] * 7
        ),
    )
    with pytest.raises(TargetError, match="kind: taught"):
        ResolveCentrelineTarget(explicit)


def test_centreline_diagram_ports_and_systems(scenario, target):
    diagram, systems = BuildShapeServoDiagram(
        scenario, centreline_desired=target.points
    )
    names = [
        diagram.get_output_port(i).get_name()
        for i in range(diagram.num_output_ports())
    ]
    assert names == EXPORTED
    assert diagram.GetOutputPort("centreline").size() == 30
    assert diagram.GetOutputPort("centreline_desired").size() == 30
    kinds = [type(s) for s in _Systems(diagram)]
    assert ArcEstimator not in kinds
    assert isinstance(systems.estimator, CentrelineEstimator)
    assert isinstance(systems.controller, CentrelineServoController)
    assert isinstance(systems.shape_jacobian, ModelShapeJacobian)
    context = diagram.CreateDefaultContext()
    np.testing.assert_array_equal(
        diagram.GetOutputPort("centreline_desired").Eval(context),
        target.points,
    )
    # The controller side never reads the analysis port.
    analysis = systems.station.GetOutputPort("rod.centerline")
    for (dst, _), (src, port) in diagram.connection_map().items():
        if src is systems.station:
            assert port != analysis.get_index(), dst.get_name()
    # broyden needs no model.
    diagram, systems = BuildShapeServoDiagram(
        _Centreline(scenario, "broyden"), centreline_desired=target.points
    )
    assert systems.shape_jacobian is None
    assert ModelShapeJacobian not in [type(s) for s in _Systems(diagram)]
    with pytest.raises(ValueError, match="centreline_desired"):
        BuildShapeServoDiagram(scenario, centreline_desired=np.zeros(29))
    with pytest.raises(ValueError, match="y_desired"):
        BuildShapeServoDiagram(scenario, np.zeros(7))


def test_model_jacobian_loop_cuts_the_point_error(scenario, target):
    diagram, systems = BuildShapeServoDiagram(
        scenario, centreline_desired=target.points
    )
    simulator = Simulator(diagram)
    context = simulator.get_context()
    simulator.Initialize()
    statuses = []
    for t in (0.5, 3.0):
        simulator.AdvanceTo(t)
        statuses.append(
            diagram.GetOutputPort("controller_status").Eval(context)
        )
    start, end = statuses
    assert start.reason == end.reason == "ok"
    assert start.max_point_error > 0.03
    assert end.max_point_error < 0.05 * start.max_point_error
    # The task is observed in all five commanded directions.
    assert len(end.singular_values) == 5 and min(end.singular_values) > 0.01
    # The true rod (the analysis port) is at the target's true rod.
    nodes = diagram.GetOutputPort("rod.centerline").Eval(context)
    true_error = np.linalg.norm(
        np.reshape(nodes, (-1, 3)) - target.centerline, axis=1
    )
    assert true_error.max() < 3e-3
