"""Tests of the simulated station (plant + rod + camera)."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator

from drake_shapeservo.diagram import MakeShapeServoStation
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.robot.ur3 import (
    UR3_GRASP_REACH,
    UR3_NUM_JOINTS,
    UR3_SHOULDER_POSITION,
)
from drake_shapeservo.scenario import LoadScenario, LoadScenarioFromString
from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.sim.holding_torque import (
    CalcHoldingTorques,
    HoldingTorqueError,
)
from drake_shapeservo.sim.rod import AddRod
from drake_shapeservo.sim.station import (
    GraspPoseAt,
    MakeSimulatedStation,
    RodCenterlineOutput,
    StationBuildError,
    _CheckReach,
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


def test_station_records_the_holding_torque_ratio(scenario, built):
    _, parts = built
    expected = CalcHoldingTorques(scenario, scenario.robot.q0).max_ratio()
    assert parts.holding_torque_ratio == pytest.approx(expected, rel=1e-6)
    assert 0.2 < parts.holding_torque_ratio < 1.0


def test_station_refuses_a_rod_the_ur3_cannot_hold(scenario):
    # A stiff, thick rod bent into paper_bend's U (r = 0.16 m): the wrist
    # must apply ~51 N m, rated 12 N m. Refused before anything is built.
    stiff = dc.replace(
        scenario,
        rod=dc.replace(scenario.rod, youngs_modulus=5e8, radius=0.012),
    )
    with pytest.raises(
        HoldingTorqueError,
        match=r"holding the arm at robot\.q0 = \[.*\] rad needs 4\d\.\d N m "
        r"at wrist_2_joint, rated 12 N m",
    ):
        MakeSimulatedStation(stiff)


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


def test_reach_check_measures_from_the_shoulder_with_the_rated_reach():
    # The clamp F a hair inside / outside the grasp's rated reach plus the
    # rod's length from the UR3's shoulder, with the base moved and turned
    # (so the shoulder is found through X_WBase), and the grasp next to F
    # (so the rod itself is not pulled straight).
    scenario = LoadScenario("paper_bend")
    X_WBase = RigidTransform(RollPitchYaw(0.0, 0.0, 0.7), [0.2, -0.1, 0.05])
    scenario.robot.X_WBase = Transform(X_WBase)
    p_WShoulder = X_WBase.multiply(UR3_SHOULDER_POSITION)
    direction = np.array([0.6, -0.8, 0.0])
    L = scenario.rod.length
    X_WE = RigidTransform()
    for margin, out_of_reach in [(-1e-3, False), (1e-3, True)]:
        p_WF = p_WShoulder + (UR3_GRASP_REACH + L + margin) * direction
        X_WF = RigidTransform(p_WF)
        X_WE.set_translation(p_WF + [0.0, 0.0, 0.1])
        if out_of_reach:
            with pytest.raises(StationBuildError, match="out of reach"):
                _CheckReach(scenario, X_WF, X_WE)
        else:
            _CheckReach(scenario, X_WF, X_WE)


def test_ur3_command_becomes_the_servo_desired_state(scenario, built):
    dut, parts = built
    context = dut.CreateDefaultContext()
    q_commanded = np.linspace(-0.3, 0.3, UR3_NUM_JOINTS)
    dut.GetInputPort("ur3.position").FixValue(context, q_commanded)
    plant_context = parts.plant.GetMyContextFromRoot(context)
    desired = parts.plant.get_desired_state_input_port(parts.ur3).Eval(
        plant_context
    )
    np.testing.assert_array_equal(
        desired, np.concatenate([q_commanded, np.zeros(UR3_NUM_JOINTS)])
    )


def test_centerline_output_reads_only_its_contexts_input():
    plant = MultibodyPlant(0.0)
    rod = AddRod(plant, RodConfig(num_segments=4), X_PF=RigidTransform())
    plant.Finalize()
    dut = RodCenterlineOutput(rod)
    nodes = [*rod.segments, rod.end_body]
    assert dut.get_output_port().size() == 3 * len(nodes)

    def Poses(offset):
        return [
            RigidTransform([offset + i, 2.0 * i, -1.0])
            for i in range(plant.num_bodies())
        ]

    def Expected(offset):
        return np.concatenate(
            [Poses(offset)[int(b.index())].translation() for b in nodes]
        )

    first = dut.CreateDefaultContext()
    second = dut.CreateDefaultContext()
    dut.get_body_poses_input_port().FixValue(first, Poses(0.0))
    dut.get_body_poses_input_port().FixValue(second, Poses(10.0))
    np.testing.assert_array_equal(
        dut.get_output_port().Eval(first), Expected(0.0)
    )
    np.testing.assert_array_equal(
        dut.get_output_port().Eval(second), Expected(10.0)
    )
    clone = second.Clone()
    np.testing.assert_array_equal(
        dut.get_output_port().Eval(clone), Expected(10.0)
    )
    # Evaluating the others changed nothing the first context reads.
    np.testing.assert_array_equal(
        dut.get_output_port().Eval(first), Expected(0.0)
    )
