"""Tests for drake_shapeservo.robot.ur3 (and the models package helpers)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.geometry import Cylinder
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import PackageMap
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    JacobianWrtVariable,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.common import models
from drake_shapeservo.robot.ur3 import (
    BASE_FRAME_NAME,
    GRASP_DEPTH,
    GRASP_FRAME_NAME,
    TOOL0_FRAME_NAME,
    UR3_BODY_NAMES,
    UR3_DH,
    UR3_GRASP_REACH,
    UR3_HOME_Q,
    UR3_JOINT_EFFORT_LIMITS,
    UR3_JOINT_NAMES,
    UR3_JOINT_POSITION_LIMITS,
    UR3_JOINT_VELOCITY_LIMITS,
    UR3_LINK_COMS,
    UR3_LINK_MASSES,
    UR3_POSITION_KP,
    UR3_REACH,
    UR3_SHOULDER_POSITION,
    AddUr3,
    MakeUr3ControllerPlant,
    SetUr3PositionControlGains,
    Ur3ConfigurationError,
    Ur3DhForwardKinematics,
    Ur3DhFrames,
    Ur3ModelError,
    X_Tool0Grasp,
)

_Q = arrays(
    np.float64,
    (6,),
    elements=st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False),
)

# One shared controller plant: building it takes a few ms, but hypothesis
# calls the tests many times.
_PLANT = MakeUr3ControllerPlant()
_INSTANCE = _PLANT.GetModelInstanceByName("ur3")


def _PlantContext(q):
    context = _PLANT.CreateDefaultContext()
    _PLANT.SetPositions(context, _INSTANCE, q)
    return context


def _DhByDrakePrimitives(q) -> RigidTransform:
    # The DH product written with Drake's own rotations, independent of the
    # hand-written 4x4 matrix in ur3.py.
    X = RigidTransform()
    for (theta0, a, d, alpha), qi in zip(UR3_DH, q, strict=True):
        X = (
            X
            @ RigidTransform(RotationMatrix.MakeZRotation(theta0 + qi))
            @ RigidTransform([0.0, 0.0, d])
            @ RigidTransform([a, 0.0, 0.0])
            @ RigidTransform(RotationMatrix.MakeXRotation(alpha))
        )
    return X


def test_dh_zero_configuration_closed_form():
    dut = Ur3DhForwardKinematics(np.zeros(6))
    # At q = 0 the arm is stretched along -x; tool0 z points along -y.
    a2, a3 = UR3_DH[1, 1], UR3_DH[2, 1]
    d1, d4, d5, d6 = UR3_DH[0, 2], UR3_DH[3, 2], UR3_DH[4, 2], UR3_DH[5, 2]
    np.testing.assert_allclose(
        dut.translation(), [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-15
    )
    np.testing.assert_allclose(
        dut.rotation().matrix(),
        [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
        atol=1e-15,
    )
    X_plant = _PLANT.CalcRelativeTransform(
        _PlantContext(np.zeros(6)),
        _PLANT.GetFrameByName(BASE_FRAME_NAME),
        _PLANT.GetFrameByName(TOOL0_FRAME_NAME),
    )
    np.testing.assert_allclose(
        X_plant.GetAsMatrix4(), dut.GetAsMatrix4(), atol=1e-15
    )


@settings(max_examples=60, deadline=None)
@given(q=_Q)
def test_plant_forward_kinematics_equals_dh_product(q):
    dut = _PLANT.CalcRelativeTransform(
        _PlantContext(q),
        _PLANT.GetFrameByName(BASE_FRAME_NAME),
        _PLANT.GetFrameByName(TOOL0_FRAME_NAME),
    )
    X_dh = Ur3DhForwardKinematics(q)
    np.testing.assert_allclose(
        dut.GetAsMatrix4(), X_dh.GetAsMatrix4(), atol=1e-12
    )
    np.testing.assert_allclose(
        X_dh.GetAsMatrix4(), _DhByDrakePrimitives(q).GetAsMatrix4(), atol=1e-12
    )


@settings(max_examples=30, deadline=None)
@given(q=_Q)
def test_link_masses_and_centres_of_mass_match_the_dh_table(q):
    context = _PlantContext(q)
    X_BDh = Ur3DhFrames(q)
    for i, body_name in enumerate(UR3_BODY_NAMES):
        body = _PLANT.GetBodyByName(body_name, _INSTANCE)
        assert body.default_mass() == pytest.approx(UR3_LINK_MASSES[i])
        dut = body.EvalPoseInWorld(context).multiply(
            body.CalcCenterOfMassInBodyFrame(context)
        )
        # Base frame = world frame in the controller plant.
        np.testing.assert_allclose(
            dut, X_BDh[i + 1].multiply(UR3_LINK_COMS[i]), atol=1e-12
        )
        M = body.CalcSpatialInertiaInBodyFrame(context)
        assert M.IsPhysicallyValid()


def test_whole_arm_centre_of_mass_matches_the_dh_table():
    plant = MakeUr3ControllerPlant(with_gripper=False)
    instance = plant.GetModelInstanceByName("ur3")
    q = UR3_HOME_Q
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, instance, q)
    X_BDh = Ur3DhFrames(q)
    base = plant.GetBodyByName(BASE_FRAME_NAME, instance)
    p_base = base.EvalPoseInWorld(context).multiply(
        base.CalcCenterOfMassInBodyFrame(context)
    )
    m_base = base.default_mass()
    expected = m_base * p_base
    for i in range(6):
        expected = expected + UR3_LINK_MASSES[i] * X_BDh[i + 1].multiply(
            UR3_LINK_COMS[i]
        )
    expected = expected / (m_base + UR3_LINK_MASSES.sum())
    dut = plant.CalcCenterOfMassPositionInWorld(context, [instance])
    np.testing.assert_allclose(dut, expected, atol=1e-12)


def test_effort_limits_are_the_ur3_ratings():
    # UR3 (CB3) user manual and ur_description/config/ur3/joint_limits.yaml:
    # size 3 joints (base, shoulder) 56 N m, size 2 (elbow) 28 N m, size 1
    # (wrists) 12 N m. The model's actuators, which clamp the PD servos,
    # carry exactly these, with and without the gripper.
    np.testing.assert_array_equal(
        UR3_JOINT_EFFORT_LIMITS, [56.0, 56.0, 28.0, 12.0, 12.0, 12.0]
    )
    for plant in (_PLANT, MakeUr3ControllerPlant(with_gripper=False)):
        actuators = map(
            plant.get_joint_actuator, plant.GetJointActuatorIndices()
        )
        by_joint = {a.joint().name(): a.effort_limit() for a in actuators}
        assert by_joint == dict(
            zip(UR3_JOINT_NAMES, UR3_JOINT_EFFORT_LIMITS, strict=True)
        )


def test_limits_actuators_and_damping():
    dut = _PLANT
    assert dut.num_positions() == 6
    assert dut.num_velocities() == 6
    assert dut.num_actuators() == 6
    np.testing.assert_allclose(
        dut.GetPositionLowerLimits(), UR3_JOINT_POSITION_LIMITS[0]
    )
    np.testing.assert_allclose(
        dut.GetPositionUpperLimits(), UR3_JOINT_POSITION_LIMITS[1]
    )
    np.testing.assert_allclose(UR3_JOINT_POSITION_LIMITS[1], 2 * np.pi)
    np.testing.assert_allclose(
        dut.GetVelocityUpperLimits(), UR3_JOINT_VELOCITY_LIMITS
    )
    np.testing.assert_allclose(
        dut.GetVelocityLowerLimits(), -UR3_JOINT_VELOCITY_LIMITS
    )
    np.testing.assert_allclose(
        np.rad2deg(UR3_JOINT_VELOCITY_LIMITS), [180, 180, 180, 360, 360, 360]
    )
    np.testing.assert_allclose(
        dut.GetEffortUpperLimits(), UR3_JOINT_EFFORT_LIMITS
    )
    np.testing.assert_allclose(
        dut.GetEffortLowerLimits(), -UR3_JOINT_EFFORT_LIMITS
    )
    for k, joint_name in enumerate(UR3_JOINT_NAMES):
        joint = dut.GetJointByName(joint_name, _INSTANCE)
        assert joint.position_start() == k
        assert 0 < joint.default_damping() <= 1.0
    actuated = {
        dut.get_joint_actuator(i).joint().name()
        for i in dut.GetJointActuatorIndices(_INSTANCE)
    }
    assert actuated == set(UR3_JOINT_NAMES)
    np.testing.assert_allclose(
        dut.gravity_field().gravity_vector(), [0, 0, -9.81]
    )
    assert dut.time_step() == 0.0


def test_grasp_frame_is_grasp_depth_along_tool0_z():
    context = _PlantContext(UR3_HOME_Q)
    dut = _PLANT.CalcRelativeTransform(
        context,
        _PLANT.GetFrameByName(TOOL0_FRAME_NAME),
        _PLANT.GetFrameByName(GRASP_FRAME_NAME),
    )
    np.testing.assert_allclose(
        dut.translation(), [0.0, 0.0, GRASP_DEPTH], atol=1e-15
    )
    assert 0.10 <= GRASP_DEPTH <= 0.12
    # Rod tangent at G (F towards G) = grasp +z = tool0 -z; x axes shared.
    np.testing.assert_allclose(
        dut.rotation().matrix(), np.diag([1.0, -1.0, -1.0]), atol=1e-15
    )
    np.testing.assert_allclose(
        dut.GetAsMatrix4(), X_Tool0Grasp().GetAsMatrix4(), atol=1e-15
    )


def _PlantPosesInBase(q) -> tuple[np.ndarray, np.ndarray]:
    """p_B of tool0 and of the grasp frame, from the plant."""
    context = _PlantContext(q)
    base = _PLANT.GetFrameByName(BASE_FRAME_NAME)
    return tuple(
        _PLANT.CalcRelativeTransform(
            context, base, _PLANT.GetFrameByName(name)
        ).translation()
        for name in (TOOL0_FRAME_NAME, GRASP_FRAME_NAME)
    )


@settings(max_examples=30, deadline=None)
@given(
    q=_Q,
    dq=arrays(np.float64, (2,), elements=st.floats(-3.0, 3.0)),
)
def test_shoulder_point_lies_on_the_first_two_joint_axes(q, dq):
    # Turning joint 1 or 2 rotates everything beyond it about an axis; the
    # distances from the shoulder point stay the same only if the point
    # lies on both axes (which meet there alone).
    S = UR3_SHOULDER_POSITION
    moved = np.array(q)
    moved[:2] += dq
    for before, after in zip(
        _PlantPosesInBase(q), _PlantPosesInBase(moved), strict=True
    ):
        assert np.linalg.norm(after - S) == pytest.approx(
            np.linalg.norm(before - S), abs=1e-12
        )
    np.testing.assert_allclose(Ur3DhFrames(q)[1].translation(), S, atol=1e-15)


def test_rated_reach_is_the_stretched_arms_flange_distance():
    # q = 0 is the stretched arm (DH zero configuration).
    p_tool0, p_grasp = _PlantPosesInBase(np.zeros(6))
    stretched = np.linalg.norm(p_tool0 - UR3_SHOULDER_POSITION)
    assert UR3_REACH <= stretched < UR3_REACH + 0.005  # 0.504 m, rounded
    assert UR3_GRASP_REACH == pytest.approx(
        UR3_REACH + np.linalg.norm(p_grasp - p_tool0), abs=1e-15
    )


def _RodToGripperDistances(rod_radius: float) -> list[tuple[str, float]]:
    # A rod of the given radius whose end is at G, running out of the
    # fingertips along the grasp frame's -z (i.e. arriving along +z), held
    # as world geometry at the home configuration. (Welding it to the
    # gripper would make Drake filter the very pairs measured here.)
    X_WE = _PLANT.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(
        _PlantContext(UR3_HOME_Q)
    )
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    instance = AddUr3(plant)
    rod_length = 0.3
    rod_id = plant.RegisterCollisionGeometry(
        plant.world_body(),
        X_WE @ RigidTransform([0, 0, -rod_length / 2]),
        Cylinder(rod_radius, rod_length),
        "rod",
        CoulombFriction(1.0, 1.0),
    )
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, instance, UR3_HOME_Q)
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    inspector = query.inspector()
    distances = []
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.05):
        if rod_id in (pair.id_A, pair.id_B):
            other = pair.id_B if pair.id_A == rod_id else pair.id_A
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(other))
            distances.append((body.name(), pair.distance))
    return distances


def test_rod_fits_between_the_fingers():
    dut = _RodToGripperDistances(0.01)
    finger_distances = [d for name, d in dut if "finger" in name]
    assert finger_distances, dut
    # Gap 2.5 cm: 2.5 mm clearance each side for a 1 cm radius rod.
    np.testing.assert_allclose(min(finger_distances), 0.0025, atol=1e-6)
    assert all(d > 0 for _, d in dut)


def test_no_self_contact_in_random_configurations():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=0.002), builder
    )
    instance = AddUr3(plant)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    rng = np.random.default_rng(0)
    for q in [np.zeros(6), UR3_HOME_Q, *rng.uniform(-np.pi, np.pi, (20, 6))]:
        plant.SetPositions(plant_context, instance, q)
        query = plant.get_geometry_query_input_port().Eval(plant_context)
        assert query.ComputePointPairPenetration() == []
    assert (
        len(
            plant.GetCollisionGeometriesForBody(
                plant.GetBodyByName("gripper_left_finger", instance)
            )
        )
        == 1
    )


def test_home_configuration_holds_gripper_in_front():
    X_WE = _PLANT.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(
        _PlantContext(UR3_HOME_Q)
    )
    np.testing.assert_allclose(X_WE.translation(), [0.3, -0.2, 0.3], atol=1e-3)
    R_WTool0 = Ur3DhForwardKinematics(UR3_HOME_Q).rotation().matrix()
    np.testing.assert_allclose(R_WTool0[:, 2], [1, 0, 0], atol=1e-3)
    np.testing.assert_allclose(R_WTool0[:, 0], [0, 1, 0], atol=1e-3)
    # Well away from singularities: the spatial Jacobian is well conditioned.
    J = _PLANT.CalcJacobianSpatialVelocity(
        _PlantContext(UR3_HOME_Q),
        JacobianWrtVariable.kV,
        _PLANT.GetFrameByName(GRASP_FRAME_NAME),
        [0, 0, 0],
        _PLANT.world_frame(),
        _PLANT.world_frame(),
    )
    assert np.linalg.svd(J, compute_uv=False).min() > 0.05


def _SimulateHold(q0, *, gravity_feedforward: bool, duration: float = 1.0):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=0.002, discrete_contact_approximation="sap"
        ),
        builder,
    )
    instance = AddUr3(plant)
    SetUr3PositionControlGains(plant, instance)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = plant.GetMyMutableContextFromRoot(
        simulator.get_mutable_context()
    )
    plant.SetPositions(plant_context, instance, q0)
    plant.get_desired_state_input_port(instance).FixValue(
        plant_context, np.concatenate([q0, np.zeros(6)])
    )
    tau_g = plant.CalcGravityGeneralizedForces(plant_context)
    u_ff = -tau_g if gravity_feedforward else np.zeros(6)
    plant.get_actuation_input_port(instance).FixValue(plant_context, u_ff)
    simulator.AdvanceTo(duration)
    q = plant.GetPositions(plant_context, instance)
    v = plant.GetVelocities(plant_context, instance)
    return q, v, tau_g


@pytest.mark.parametrize("q0", [UR3_HOME_Q, np.zeros(6)], ids=["home", "zero"])
def test_sap_pd_position_control_holds_under_gravity(q0):
    q, v, tau_g = _SimulateHold(q0, gravity_feedforward=False)
    np.testing.assert_allclose(v, 0.0, atol=1e-5)
    # Steady state of the PD servo: kp (q0 - q) + tau_g(q) = 0, so the sag
    # is tau_g / kp (to first order; the sag itself is ~1 mrad).
    np.testing.assert_allclose(q - q0, tau_g / UR3_POSITION_KP, atol=1e-4)
    assert np.abs(q - q0).max() < 3e-3
    X_WE0 = _PLANT.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(
        _PlantContext(q0)
    )
    X_WE = _PLANT.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(
        _PlantContext(q)
    )
    assert np.linalg.norm(X_WE.translation() - X_WE0.translation()) < 2e-3


def test_sap_pd_with_gravity_feedforward_holds_exactly():
    q, v, _ = _SimulateHold(UR3_HOME_Q, gravity_feedforward=True)
    np.testing.assert_allclose(q, UR3_HOME_Q, atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)


def test_add_ur3_pose_name_and_variants():
    plant = MultibodyPlant(time_step=0.0)
    X_WBase = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.5, -0.4, 0.2])
    dut = AddUr3(plant, X_WBase=X_WBase, name="left")
    bare = AddUr3(plant, name="right", with_gripper=False)
    plant.Finalize()
    assert plant.GetModelInstanceName(dut) == "left"
    assert plant.GetModelInstanceName(bare) == "right"
    assert plant.num_actuators() == 12
    assert plant.HasFrameNamed(GRASP_FRAME_NAME, dut)
    assert not plant.HasFrameNamed(GRASP_FRAME_NAME, bare)
    assert plant.HasFrameNamed(TOOL0_FRAME_NAME, bare)
    q = np.array([0.3, -1.0, 1.2, -0.4, 0.9, 2.0])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, dut, q)
    X_WTool0 = plant.GetFrameByName(TOOL0_FRAME_NAME, dut).CalcPoseInWorld(
        context
    )
    np.testing.assert_allclose(
        X_WTool0.GetAsMatrix4(),
        (X_WBase @ Ur3DhForwardKinematics(q)).GetAsMatrix4(),
        atol=1e-12,
    )
    gripper_mass = sum(
        plant.GetBodyByName(name, dut).default_mass()
        for name in (
            "gripper_palm",
            "gripper_left_finger",
            "gripper_right_finger",
        )
    )
    assert 0.2 < gripper_mass < 1.0


def test_add_ur3_errors():
    plant = MultibodyPlant(time_step=0.0)
    AddUr3(plant)
    with pytest.raises(Ur3ModelError, match="already has a model instance"):
        AddUr3(plant)
    plant.Finalize()
    with pytest.raises(Ur3ModelError, match="not finalized"):
        AddUr3(plant, name="other")


def test_gain_and_configuration_validation():
    plant = MultibodyPlant(time_step=0.002)
    instance = AddUr3(plant)
    with pytest.raises(Ur3ConfigurationError, match="shape"):
        SetUr3PositionControlGains(plant, instance, kp=np.ones(5))
    with pytest.raises(Ur3ConfigurationError, match="kp > 0"):
        SetUr3PositionControlGains(plant, instance, kp=-np.ones(6))
    plant.Finalize()
    with pytest.raises(Ur3ModelError, match="before plant.Finalize"):
        SetUr3PositionControlGains(plant, instance)
    with pytest.raises(Ur3ConfigurationError, match="shape"):
        Ur3DhForwardKinematics(np.zeros(7))
    with pytest.raises(Ur3ConfigurationError, match="finite"):
        Ur3DhForwardKinematics([0, 0, np.nan, 0, 0, 0])


def test_models_package_helpers():
    dut = models.ModelsDir()
    assert (dut / "package.xml").is_file()
    assert (dut / "ur3" / "ur3.urdf").is_file()
    package_map = PackageMap.MakeEmpty()
    models.AddProjectPackage(package_map)
    models.AddProjectPackage(package_map)  # Idempotent.
    assert package_map.GetPath("drake_shapeservo").rstrip("/") == str(dut)
    other = PackageMap.MakeEmpty()
    other.Add("drake_shapeservo", str(dut / "ur3"))
    with pytest.raises(ValueError, match="already maps"):
        models.AddProjectPackage(other)
    plant = MultibodyPlant(time_step=0.0)
    (instance,) = models.MakeParser(plant).AddModelsFromUrl(
        "package://drake_shapeservo/ur3/gripper.sdf"
    )
    assert plant.HasFrameNamed(GRASP_FRAME_NAME, instance)
