import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.control.kinematics import GripperPoseFromJoints
from drake_shapeservo.control.pose_integrator import (
    AddGripperPoseController,
    IntegratePose,
    MakeUr3DiffIkParameters,
    PoseIntegrator,
    PoseIntegratorError,
)
from drake_shapeservo.robot.ur3 import (
    UR3_HOME_Q,
    UR3_JOINT_POSITION_LIMITS,
    UR3_JOINT_VELOCITY_LIMITS,
    MakeUr3ControllerPlant,
    Ur3DhForwardKinematics,
    X_Tool0Grasp,
)
from drake_shapeservo.scenario.controller import (
    ControllerConfig,
    ControllerConfigError,
)
from drake_shapeservo.scenario.robot import RobotConfig

_PLANT = MakeUr3ControllerPlant()
_X0 = RigidTransform(RotationMatrix.MakeYRotation(0.4), [0.3, -0.2, 0.3])


def _PoseController(builder, *, period, robot=None, **kwargs):
    """AddGripperPoseController on the UR3 plant with a controller period,
    s (the robot config defaulted)."""
    return AddGripperPoseController(
        builder,
        controller_plant=_PLANT,
        robot=RobotConfig() if robot is None else robot,
        controller=ControllerConfig(period=period),
        **kwargs,
    )


def _Step(dut, context):
    discrete = context.get_discrete_state().Clone()
    dut.CalcForcedDiscreteVariableUpdate(context, discrete)
    context.SetDiscreteState(discrete)
    return dut.get_X_WE_desired_output_port().Eval(context)


def _Fk(q):
    return Ur3DhForwardKinematics(q) @ X_Tool0Grasp()


def _PoseError(X, Y):
    angle = X.rotation().InvertAndCompose(Y.rotation()).ToAngleAxis().angle()
    return np.linalg.norm(X.translation() - Y.translation()), abs(angle)


def _MakeIntegrator(**kwargs):
    dut = PoseIntegrator(ControllerConfig(period=0.1), **kwargs)
    context = dut.CreateDefaultContext()
    dut.get_X_WE_measured_input_port().FixValue(context, _X0)
    return dut, context


def test_ports():
    dut = PoseIntegrator(ControllerConfig(period=0.01))
    assert dut.period == 0.01
    assert PoseIntegrator(ControllerConfig()).period == 0.02
    assert dut.get_input_port(0).get_name() == "V_WE_commanded"
    assert dut.get_input_port(0).size() == 6
    assert dut.get_input_port(1).get_name() == "X_WE_measured"
    assert dut.get_output_port(0).get_name() == "X_WE_desired"
    with pytest.raises(ControllerConfigError, match="period"):
        PoseIntegrator(ControllerConfig(period=-1.0))
    with pytest.raises(PoseIntegratorError, match="ControllerConfig"):
        PoseIntegrator(0.1)
    with pytest.raises(PoseIntegratorError, match="max_lead_distance"):
        PoseIntegrator(ControllerConfig(), max_lead_distance=0.0)
    with pytest.raises(PoseIntegratorError, match="max_lead_angle"):
        PoseIntegrator(ControllerConfig(), max_lead_angle=np.inf)


def test_first_update_initialises_from_measured():
    dut, context = _MakeIntegrator()
    dut.get_V_WE_commanded_input_port().FixValue(context, np.ones(6))
    assert not dut.IsInitialized(context)
    X = _Step(dut, context)  # Initialises; does not integrate.
    assert dut.IsInitialized(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), _X0.GetAsMatrix4(), atol=1e-15)


def test_initialization_event_in_simulator():
    dut, _ = _MakeIntegrator()
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.get_X_WE_measured_input_port().FixValue(context, _X0)
    dut.get_V_WE_commanded_input_port().FixValue(context, np.zeros(6))
    simulator.Initialize()
    assert dut.IsInitialized(context)
    X = dut.get_X_WE_desired_output_port().Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), _X0.GetAsMatrix4(), atol=1e-15)


@settings(max_examples=25, deadline=None)
@example(w=[0.0, 0.0, 1e-9], v=[0.0, 0.0, 0.0], steps=11)
@given(
    w=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    v=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3),
    steps=st.integers(1, 30),
)
def test_constant_velocity_closed_form(w, v, steps):
    dut, context = _MakeIntegrator()
    dut.SetDesiredPose(context, _X0)
    V = np.concatenate([w, v])
    dut.get_V_WE_commanded_input_port().FixValue(context, V)
    for _ in range(steps):
        X = _Step(dut, context)
    T = steps * 0.1
    w = np.asarray(w)
    # Closed form: constant w about a fixed world axis, G moves in a line.
    # (Any w > 0 rotates: a cut-off at 1e-9 rad/s would hide up to 3e-9 rad.)
    angle = np.linalg.norm(w) * T
    R_w = (
        RotationMatrix.MakeFromOneVector(w / np.linalg.norm(w), 2)
        if angle > 0.0
        else RotationMatrix()
    )
    R_expected = (
        R_w @ RotationMatrix.MakeZRotation(angle) @ R_w.inverse()
    ) @ _X0.rotation()
    np.testing.assert_allclose(
        X.translation(), _X0.translation() + np.asarray(v) * T, atol=1e-12
    )
    np.testing.assert_allclose(
        X.rotation().matrix(), R_expected.matrix(), atol=1e-9
    )


def test_integrate_pose_matches_fine_euler():
    # Independent check of the exponential: many tiny Euler steps.
    V = np.array([0.3, -0.5, 0.8, 0.01, 0.02, -0.03])
    X = IntegratePose(_X0, V, 0.7)
    R, p = _X0.rotation().matrix(), _X0.translation().copy()
    n = 20000
    W = np.array([[0, -V[2], V[1]], [V[2], 0, -V[0]], [-V[1], V[0], 0]])
    for _ in range(n):
        R = R + (0.7 / n) * W @ R
        p = p + (0.7 / n) * V[3:]
    np.testing.assert_allclose(X.rotation().matrix(), R, atol=1e-4)
    np.testing.assert_allclose(X.translation(), p, atol=1e-12)


def test_nan_and_zero_command_hold():
    dut, context = _MakeIntegrator()
    dut.SetDesiredPose(context, _X0)
    X0 = dut.get_X_WE_desired_output_port().Eval(context).GetAsMatrix4()
    for V in (np.zeros(6), np.r_[np.nan, np.zeros(5)]):
        dut.get_V_WE_commanded_input_port().FixValue(context, V)
        X = _Step(dut, context)
        np.testing.assert_array_equal(X.GetAsMatrix4(), X0)


def test_leash():
    dut, context = _MakeIntegrator(max_lead_distance=0.055, max_lead_angle=0.2)
    dut.SetDesiredPose(context, _X0)
    # 1 cm and 0.06 rad per step; the measured pose stays at _X0.
    V = np.array([0.0, 0.0, 0.6, 0.1, 0.0, 0.0])
    dut.get_V_WE_commanded_input_port().FixValue(context, V)
    for _ in range(20):
        X = _Step(dut, context)
    dist, angle = _PoseError(X, _X0)
    assert dist == pytest.approx(0.05, abs=1e-12)  # 5 steps taken, then held.
    assert angle == pytest.approx(0.18, abs=1e-12)  # 3 steps; a 4th is 0.24.
    # Moving back towards the measured pose is always allowed.
    dut.get_V_WE_commanded_input_port().FixValue(context, -V)
    X = _Step(dut, context)
    dist, angle = _PoseError(X, _X0)
    assert dist == pytest.approx(0.04, abs=1e-12)
    assert angle == pytest.approx(0.12, abs=1e-12)


def _IdealRobotDiagram(*, desired, q0, time_step=0.01, robot=None):
    """DiffIK whose joint command is fed back as the measured position."""
    builder = DiagramBuilder()
    ports = _PoseController(builder, period=time_step, robot=robot)
    builder.Connect(ports.position_commanded, ports.position_measured)
    builder.ExportInput(ports.X_WE_desired, "X_WE_desired")
    builder.ExportOutput(ports.position_commanded, "ur3.position")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.get_input_port(0).FixValue(context, desired)
    ports.diff_ik.SetPositions(
        ports.diff_ik.GetMyMutableContextFromRoot(context), q0
    )
    simulator.Initialize()
    return diagram, simulator, ports


def test_diff_ik_ports_and_initialisation():
    builder = DiagramBuilder()
    ports = _PoseController(
        builder,
        period=0.01,
    )
    assert ports.diff_ik.get_parameters().get_time_step() == 0.01
    assert ports.X_WE_desired.get_name() == "X_AE_desired"
    assert ports.position_commanded.size() == 6
    assert ports.position_measured.size() == 6
    builder.ExportInput(ports.X_WE_desired, "X_WE_desired")
    builder.ExportInput(ports.position_measured, "ur3.position_measured")
    builder.ExportOutput(ports.position_commanded, "ur3.position")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.get_input_port(0).FixValue(context, _Fk(UR3_HOME_Q))
    diagram.get_input_port(1).FixValue(context, UR3_HOME_Q)
    simulator.Initialize()
    # The integrator starts at the measured joints.
    np.testing.assert_allclose(
        diagram.get_output_port(0).Eval(context), UR3_HOME_Q, atol=1e-12
    )
    simulator.AdvanceTo(0.1)
    np.testing.assert_allclose(
        diagram.get_output_port(0).Eval(context), UR3_HOME_Q, atol=1e-9
    )


def test_diff_ik_tracks_desired_pose():
    X_start = _Fk(UR3_HOME_Q)
    desired = RigidTransform(
        RotationMatrix.MakeZRotation(0.1) @ X_start.rotation(),
        X_start.translation() + [0.03, -0.02, 0.04],
    )
    diagram, simulator, _ = _IdealRobotDiagram(desired=desired, q0=UR3_HOME_Q)
    simulator.AdvanceTo(0.5)
    q = diagram.get_output_port(0).Eval(simulator.get_context())
    dist, angle = _PoseError(_Fk(q), desired)
    assert dist < 1e-6 and angle < 1e-6


def test_diff_ik_respects_velocity_limits():
    X_start = _Fk(UR3_HOME_Q)
    # Far away: needs more than one step at the speed limits.
    desired = RigidTransform(
        RotationMatrix.MakeXRotation(1.0) @ X_start.rotation(),
        X_start.translation() + [0.0, 0.0, 0.1],
    )
    dt = 0.01
    diagram, simulator, _ = _IdealRobotDiagram(
        desired=desired, q0=UR3_HOME_Q, time_step=dt
    )
    q_prev = UR3_HOME_Q.copy()
    max_ratio = 0.0
    for k in range(1, 80):
        simulator.AdvanceTo(k * dt)
        q = diagram.get_output_port(0).Eval(simulator.get_context()).copy()
        ratio = np.max(np.abs(q - q_prev) / (UR3_JOINT_VELOCITY_LIMITS * dt))
        max_ratio = max(max_ratio, ratio)
        q_prev = q
    assert max_ratio <= 1.0 + 1e-6
    assert max_ratio > 0.99  # The limit was active, so the test bites.
    dist, angle = _PoseError(_Fk(q_prev), desired)
    assert dist < 1e-4 and angle < 1e-4


def test_diff_ik_respects_joint_position_limits():
    X_start = _Fk(UR3_HOME_Q)
    # A yaw of the whole arm about the base z axis: a pure joint-1 motion of
    # +0.3 rad, but joint 1 may only move 0.05 rad.
    desired = RigidTransform(RotationMatrix.MakeZRotation(0.3)) @ X_start
    lower, upper = (a.copy() for a in UR3_JOINT_POSITION_LIMITS)
    upper[0] = UR3_HOME_Q[0] + 0.05
    dt = 0.01
    diagram, simulator, _ = _IdealRobotDiagram(
        desired=desired,
        q0=UR3_HOME_Q,
        time_step=dt,
        robot=RobotConfig(q_upper=list(upper)),
    )
    q_max = -np.inf
    for k in range(1, 60):
        simulator.AdvanceTo(k * dt)
        q = diagram.get_output_port(0).Eval(simulator.get_context())
        q_max = max(q_max, q[0])
        assert np.all(q <= upper + 1e-9) and np.all(q >= lower - 1e-9)
    assert q_max == pytest.approx(upper[0], abs=1e-3)  # Saturated there.
    dist, _ = _PoseError(_Fk(q), desired)
    assert dist > 0.01  # The unreachable target was not reached.


def test_integrator_and_diff_ik_follow_constant_velocity():
    # The whole chain with an ideal robot: V -> X_WE_desired -> q -> X_WE.
    builder = DiagramBuilder()
    dt = 0.01
    integrator = builder.AddNamedSystem(
        "pose_integrator", PoseIntegrator(ControllerConfig(period=dt))
    )
    fk = builder.AddNamedSystem(
        "fk", GripperPoseFromJoints(controller_plant=_PLANT)
    )
    ports = _PoseController(
        builder,
        period=dt,
    )
    builder.Connect(ports.position_commanded, ports.position_measured)
    builder.Connect(
        ports.position_commanded, fk.get_position_measured_input_port()
    )
    builder.Connect(
        fk.get_X_WE_output_port(), integrator.get_X_WE_measured_input_port()
    )
    builder.Connect(
        integrator.get_X_WE_desired_output_port(), ports.X_WE_desired
    )
    builder.ExportInput(integrator.get_V_WE_commanded_input_port(), "V")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    V = np.array([0.0, 0.0, 0.2, 0.02, 0.0, -0.01])
    diagram.get_input_port(0).FixValue(context, V)
    ports.diff_ik.SetPositions(
        ports.diff_ik.GetMyMutableContextFromRoot(context), UR3_HOME_Q
    )
    simulator.Initialize()
    X0 = _Fk(UR3_HOME_Q)
    simulator.AdvanceTo(0.5)
    fk_context = fk.GetMyContextFromRoot(context)
    X = fk.get_X_WE_output_port().Eval(fk_context)
    X_desired = integrator.get_X_WE_desired_output_port().Eval(
        integrator.GetMyContextFromRoot(context)
    )
    # The desired pose integrates V exactly, and the robot lags it by about
    # one DiffIK step (both update at the same instants; DiffIK is a
    # one-step linearisation).
    steps = round(
        np.linalg.norm(X_desired.translation() - X0.translation())
        / (np.linalg.norm(V[3:]) * dt)
    )
    expected = IntegratePose(X0, V, steps * dt)
    dist, angle = _PoseError(X_desired, expected)
    assert dist < 1e-12 and angle < 1e-12
    assert steps >= 45
    dist, angle = _PoseError(X, X_desired)
    assert dist <= 1.1 * np.linalg.norm(V[3:]) * dt
    assert angle <= 1.1 * 0.2 * dt


def test_diff_ik_parameters_come_from_the_configs():
    q_lower = [-1.0, -2.0, -2.5, -3.0, -3.0, -3.0]
    q_upper = [1.0, 2.0, 2.5, 3.0, 3.0, 3.0]
    params = MakeUr3DiffIkParameters(
        controller_plant=_PLANT,
        robot=RobotConfig(q_lower=q_lower, q_upper=q_upper),
        controller=ControllerConfig(period=0.03),
    )
    assert params.get_time_step() == 0.03
    lower, upper = params.get_joint_position_limits()
    np.testing.assert_array_equal(lower, q_lower)
    np.testing.assert_array_equal(upper, q_upper)
    v_lower, v_upper = params.get_joint_velocity_limits()
    np.testing.assert_array_equal(v_upper, UR3_JOINT_VELOCITY_LIMITS)
    np.testing.assert_array_equal(v_lower, -UR3_JOINT_VELOCITY_LIMITS)
    # The robot's defaults are the UR3's own limits; the period is 50 Hz.
    params = MakeUr3DiffIkParameters(
        controller_plant=_PLANT,
        robot=RobotConfig(),
        controller=ControllerConfig(),
    )
    assert params.get_time_step() == 0.02
    for got, want in zip(
        params.get_joint_position_limits(),
        UR3_JOINT_POSITION_LIMITS,
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(PoseIntegratorError, match="lower <= upper"):
        MakeUr3DiffIkParameters(
            controller_plant=_PLANT,
            robot=RobotConfig(q_lower=[1.0] * 6, q_upper=[0.5] * 6),
            controller=ControllerConfig(),
        )
    with pytest.raises(ControllerConfigError, match="period"):
        MakeUr3DiffIkParameters(
            controller_plant=_PLANT,
            robot=RobotConfig(),
            controller=ControllerConfig(period=0.0),
        )


def _StepWith(dut, context, V, X_measured):
    dut.get_V_WE_commanded_input_port().FixValue(context, V)
    dut.get_X_WE_measured_input_port().FixValue(context, X_measured)
    return _Step(dut, context).GetAsMatrix4()


def test_two_contexts_of_one_integrator_are_independent():
    # Alternate steps on two contexts of one system equal two systems'.
    V = [np.array([0.1, 0.0, 0.3, 0.01, 0.0, 0.0]), -np.ones(6) * 0.02]
    X = [_X0, RigidTransform([0.1, 0.2, 0.3])]
    dut = PoseIntegrator(ControllerConfig(period=0.1), max_lead_distance=0.03)
    contexts = [dut.CreateDefaultContext() for _ in V]
    references = [
        PoseIntegrator(ControllerConfig(period=0.1), max_lead_distance=0.03)
        for _ in V
    ]
    reference_contexts = [r.CreateDefaultContext() for r in references]
    for _ in range(4):
        for i in range(2):
            np.testing.assert_array_equal(
                _StepWith(dut, contexts[i], V[i], X[i]),
                _StepWith(references[i], reference_contexts[i], V[i], X[i]),
            )
    assert not np.allclose(
        dut.get_X_WE_desired_output_port().Eval(contexts[0]).GetAsMatrix4(),
        dut.get_X_WE_desired_output_port().Eval(contexts[1]).GetAsMatrix4(),
    )


def test_cloned_integrator_context_is_independent():
    dut, context = _MakeIntegrator()
    V = np.array([0.0, 0.2, 0.0, 0.0, 0.0, 0.05])
    X1 = _StepWith(dut, context, V, _X0)  # Initialises.
    X1 = _StepWith(dut, context, V, _X0)
    clone = context.Clone()
    np.testing.assert_array_equal(
        dut.get_X_WE_desired_output_port().Eval(clone).GetAsMatrix4(), X1
    )
    assert dut.IsInitialized(clone)
    np.testing.assert_array_equal(
        _StepWith(dut, clone, V, _X0), _StepWith(dut, context, V, _X0)
    )
    _StepWith(dut, clone, -V, _X0)
    _StepWith(dut, clone, -V, _X0)
    assert not np.allclose(
        dut.get_X_WE_desired_output_port().Eval(clone).GetAsMatrix4(),
        dut.get_X_WE_desired_output_port().Eval(context).GetAsMatrix4(),
    )


def test_object_and_column_commands_are_their_flat_float_arrays():
    V = np.array([0.3, -0.2, 0.5, 0.02, -0.01, 0.04])
    expected = IntegratePose(_X0, V, 0.1).GetAsMatrix4()
    for command in (V.astype(object), V.reshape(6, 1), list(V)):
        np.testing.assert_array_equal(
            IntegratePose(_X0, command, 0.1).GetAsMatrix4(), expected
        )


def test_output_has_no_direct_feedthrough():
    # The desired pose is state: it can close a loop through the robot
    # and back into X_WE_measured and V_WE_commanded.
    dut = PoseIntegrator(ControllerConfig())
    assert not dut.HasAnyDirectFeedthrough()


def test_output_normalises_the_state_quaternion():
    # The state is [p_WE; w, x, y, z] (the class docstring); a quaternion
    # written there at any length gives its rotation.
    dut, context = _MakeIntegrator()
    q = RotationMatrix.MakeZRotation(0.7).ToQuaternion().wxyz()
    context.SetDiscreteState(0, np.r_[[0.1, 0.2, 0.3], 2.0 * q])
    X = dut.get_X_WE_desired_output_port().Eval(context)
    np.testing.assert_allclose(
        X.rotation().matrix(),
        RotationMatrix.MakeZRotation(0.7).matrix(),
        atol=1e-15,
    )
    np.testing.assert_array_equal(X.translation(), [0.1, 0.2, 0.3])


def test_each_leash_works_alone():
    # 1 cm and 0.06 rad per step, the measured pose stays at _X0: each
    # leash holds its own component and leaves the other free.
    V = np.array([0.0, 0.0, 0.6, 0.1, 0.0, 0.0])
    for leash, held, free in (
        (dict(max_lead_distance=0.055), 0.05, 0.06 * 20),
        (dict(max_lead_angle=0.2), 0.18, 0.01 * 20),
    ):
        dut, context = _MakeIntegrator(**leash)
        dut.SetDesiredPose(context, _X0)
        dut.get_V_WE_commanded_input_port().FixValue(context, V)
        for _ in range(20):
            X = _Step(dut, context)
        dist, angle = _PoseError(X, _X0)
        if "max_lead_distance" in leash:
            assert dist == pytest.approx(held, abs=1e-12)
            assert angle == pytest.approx(free, abs=1e-12)
        else:
            assert angle == pytest.approx(held, abs=1e-12)
            assert dist == pytest.approx(free, abs=1e-12)


def test_position_leash_boundaries_are_strict():
    # Exact binary numbers: the measured origin at 0, steps of 1/8 s.
    dut = PoseIntegrator(
        ControllerConfig(period=0.125), max_lead_distance=0.125
    )
    context = dut.CreateDefaultContext()
    dut.get_X_WE_measured_input_port().FixValue(context, RigidTransform())
    dut.SetDesiredPose(context, RigidTransform())
    # A step to exactly the leash (0.125 m) is taken: not farther than it.
    dut.get_V_WE_commanded_input_port().FixValue(context, [0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(
        _Step(dut, context).translation(), [0.125, 0, 0]
    )
    # Beyond it, a step that keeps the distance (0.25 m on the other
    # side) is taken: not farther than before.
    dut.SetDesiredPose(context, RigidTransform([0.25, 0.0, 0.0]))
    dut.get_V_WE_commanded_input_port().FixValue(context, [0, 0, 0, -4, 0, 0])
    np.testing.assert_array_equal(
        _Step(dut, context).translation(), [-0.25, 0, 0]
    )
    # A step farther out is not.
    dut.get_V_WE_commanded_input_port().FixValue(context, [0, 0, 0, -1, 0, 0])
    np.testing.assert_array_equal(
        _Step(dut, context).translation(), [-0.25, 0, 0]
    )


def test_refusals_name_the_argument():
    with pytest.raises(
        PoseIntegratorError,
        match=r"^max_lead_distance must be positive and finite, got 0\.0\.$",
    ):
        PoseIntegrator(ControllerConfig(), max_lead_distance=0.0)
    with pytest.raises(
        PoseIntegratorError,
        match=r"^max_lead_angle must be positive and finite, got inf\.$",
    ):
        PoseIntegrator(ControllerConfig(), max_lead_angle=np.inf)
    with pytest.raises(
        PoseIntegratorError,
        match=r"^config must be a ControllerConfig, got float\.$",
    ):
        PoseIntegrator(0.1)


def test_a_joint_locked_by_equal_limits_is_accepted():
    lower, upper = (a.copy() for a in UR3_JOINT_POSITION_LIMITS)
    lower[5] = upper[5] = 0.0
    params = MakeUr3DiffIkParameters(
        controller_plant=_PLANT,
        robot=RobotConfig(q_lower=list(lower), q_upper=list(upper)),
        controller=ControllerConfig(),
    )
    got_lower, got_upper = params.get_joint_position_limits()
    assert got_lower[5] == got_upper[5] == 0.0


def test_diff_ik_default_name_and_frame_choice():
    builder = DiagramBuilder()
    ports = _PoseController(
        builder,
        period=0.01,
    )
    assert ports.diff_ik.get_name() == "diff_ik"
    # With frame_E="tool0" the integrator servoes tool0: at tool0's own
    # pose it stays put (the grasp frame, 0.1 m further, would move).
    X_tool0 = Ur3DhForwardKinematics(UR3_HOME_Q)
    for frame_E, moves in (("tool0", False), (None, True)):
        builder = DiagramBuilder()
        ports = _PoseController(
            builder,
            period=0.01,
            frame_E=frame_E,
            name="ik",
        )
        assert ports.diff_ik.get_name() == "ik"
        builder.ExportInput(ports.X_WE_desired, "X_WE_desired")
        builder.ExportInput(ports.position_measured, "ur3.position_measured")
        builder.ExportOutput(ports.position_commanded, "ur3.position")
        diagram = builder.Build()
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
        diagram.get_input_port(0).FixValue(context, X_tool0)
        diagram.get_input_port(1).FixValue(context, UR3_HOME_Q)
        simulator.Initialize()
        simulator.AdvanceTo(0.05)
        q = diagram.get_output_port(0).Eval(context)
        assert (np.abs(q - UR3_HOME_Q).max() > 1e-3) == moves
