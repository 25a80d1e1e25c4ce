"""Tests of the simulated station (plant + rod + camera)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_shapeservo.diagram import MakeShapeServoStation
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.scenario import LoadScenario, LoadScenarioFromString
from drake_shapeservo.sim.station import (
    GraspPoseAt,
    MakeSimulatedStation,
    StationBuildError,
)

CONTROLLER_PORTS_OUT = [
    "ur3.position_measured",
    "ur3.velocity_estimated",
    "camera0.depth_image",
    "camera0.X_WC",
]


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


@pytest.fixture(scope="module")
def built(scenario):
    return MakeSimulatedStation(scenario)


def test_ports(built):
    dut, _ = built
    assert dut.get_name() == "station"
    assert [dut.get_input_port(i).get_name() for i in range(1)] == [
        "ur3.position"
    ]
    names = [
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    ]
    assert names == [*CONTROLLER_PORTS_OUT, "rod.centerline"]
    assert dut.GetInputPort("ur3.position").size() == 6
    assert dut.GetOutputPort("ur3.position_measured").size() == 6


def test_initial_state_is_at_rest_with_the_rod_in_the_grasp(scenario, built):
    dut, parts = built
    context = dut.CreateDefaultContext()
    np.testing.assert_allclose(
        dut.GetOutputPort("ur3.position_measured").Eval(context),
        scenario.robot.q0,
    )
    nodes = dut.GetOutputPort("rod.centerline").Eval(context).reshape(-1, 3)
    assert nodes.shape == (scenario.rod.num_segments + 1, 3)
    X_WF = scenario.X_WF.GetDeterministicValue()
    np.testing.assert_allclose(nodes[0], X_WF.translation(), atol=1e-9)
    X_WE = GraspPoseAt(scenario, scenario.robot.q0)
    np.testing.assert_allclose(nodes[-1], X_WE.translation(), atol=1e-6)
    # paper_bend is a half circle of radius ~ L / pi.
    fit = FitArc(nodes)
    assert fit.radius == pytest.approx(scenario.rod.length / np.pi, rel=0.03)


def test_holding_still_keeps_rod_and_arm_still(scenario, built):
    dut, _ = built
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.GetInputPort("ur3.position").FixValue(context, scenario.robot.q0)
    nodes0 = dut.GetOutputPort("rod.centerline").Eval(context).reshape(-1, 3)
    nodes0 = nodes0.copy()
    simulator.AdvanceTo(0.3)
    nodes = dut.GetOutputPort("rod.centerline").Eval(context).reshape(-1, 3)
    # SAP's weld is slightly soft and the arm's PD servo sags a little under
    # the rod's pull: millimetres, not centimetres.
    assert np.max(np.linalg.norm(nodes - nodes0, axis=1)) < 4e-3
    q = dut.GetOutputPort("ur3.position_measured").Eval(context)
    np.testing.assert_allclose(q, scenario.robot.q0, atol=0.02)
    v = dut.GetOutputPort("ur3.velocity_estimated").Eval(context)
    assert np.max(np.abs(v)) < 0.05


def test_camera_renders_the_rod(scenario, built):
    dut, _ = built
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.GetInputPort("ur3.position").FixValue(context, scenario.robot.q0)
    simulator.AdvanceTo(0.05)
    image = dut.GetOutputPort("camera0.depth_image").Eval(context)
    cfg = scenario.camera.config
    assert (image.width(), image.height()) == (cfg.width, cfg.height)
    depth = np.asarray(image.data).squeeze()
    valid = depth[depth > 0]
    assert valid.size > 5000
    # The rod is about 0.6-0.7 m from the camera.
    assert 0.5 < np.median(valid) < 0.8
    X_WC = dut.GetOutputPort("camera0.X_WC").Eval(context)
    np.testing.assert_allclose(
        X_WC.GetAsMatrix4(), scenario.camera.CalcX_WC().GetAsMatrix4()
    )


def test_hardware_station_through_the_same_factory(scenario):
    dut = MakeShapeServoStation(scenario, hardware=True)
    names = [
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    ]
    for name in CONTROLLER_PORTS_OUT:
        assert name in names
    assert dut.GetInputPort("ur3.position").size() == 6


BASE = """
base: &base
  robot:
    q0: [2.11409, -2.45355, -1.25603, -4.14431, -1.57112, 3.68500]
  X_WF:
    translation: [-0.368, 0.30, 0.0]
    rotation: !Rpy { deg: [0.0, 180.0, 0.0] }
  camera:
    look_from: [-0.21, 0.95, 0.05]
    look_at: [-0.21, 0.30, -0.08]
"""


@pytest.mark.parametrize(
    "override, match",
    [
        # The grasp 0.318 m from F cannot hold a 0.3 m rod.
        ("rod: {length: 0.3}", "only 0.3 m long"),
        (
            "X_WF: {translation: [-1.6, 0.3, 0.0]}",
            "out of reach|only 0.5 m long",
        ),
        (
            "camera: {look_from: [-0.21, 0.95, 0.05], look_at: [2, 0.95, 0]}",
            "camera sees only",
        ),
    ],
)
def test_bad_scenarios_fail_at_build_time(override, match):
    scenario = LoadScenarioFromString(
        BASE + f"bad:\n  <<: *base\n  {override}\n", "bad"
    )
    with pytest.raises(StationBuildError, match=match):
        MakeSimulatedStation(scenario)


def test_meshcat_recording_saves_a_standalone_html(scenario, tmp_path):
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    empty = len(meshcat.StaticHtml())
    dut, _ = MakeSimulatedStation(scenario, meshcat=meshcat)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.GetInputPort("ur3.position").FixValue(context, scenario.robot.q0)
    meshcat.StartRecording()
    simulator.AdvanceTo(0.1)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    path = tmp_path / "replay.html"
    path.write_text(html)
    # The scene's geometry and the recorded animation are embedded.
    assert path.stat().st_size > empty + 100_000
    assert "animation" in html


def test_scene_directives_must_hold_the_three_models(tmp_path):
    scene = tmp_path / "scene.dmd.yaml"
    scene.write_text(
        "directives:\n"
        "- add_model:\n"
        "    name: ur3\n"
        "    file: package://drake_shapeservo/ur3/ur3_with_gripper.sdf\n"
    )
    scenario = LoadScenarioFromString(
        BASE + f"s:\n  <<: *base\n  scene: {scene}\n", "s"
    )
    with pytest.raises(StationBuildError, match="no model named 'rod_clamp'"):
        MakeSimulatedStation(scenario)
    missing = LoadScenarioFromString(
        BASE + f"s:\n  <<: *base\n  scene: {tmp_path / 'nope.dmd.yaml'}\n", "s"
    )
    with pytest.raises(StationBuildError, match="nope.dmd.yaml"):
        MakeSimulatedStation(missing)
