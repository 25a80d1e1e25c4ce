"""Commanded gripper velocity -> desired gripper pose -> joint commands.

:class:`PoseIntegrator` integrates the controller's ``V_WE_commanded`` into a
desired pose X_WE_desired of the gripper frame E, starting from the measured
pose. :func:`AddGripperPoseController` adds Drake's
``DifferentialInverseKinematicsIntegrator`` (with the UR3 joint position and
velocity limits) that turns X_WE_desired into the ``ur3.position`` command.

Integration. Between two updates the command is held constant (the
controller is a zero-order hold), and the pose follows

    d/dt R_WE = [w_WE]x R_WE,    d/dt p_WE = v_WE,

w_WE the angular velocity of E in W and v_WE the velocity of E's origin
(the grasped end G) in W. With constant inputs that ODE has the exact
solution used here: ``R <- exp([w dt]x) R`` (Rodrigues) and
``p <- p + v dt``. (A constant *twist* screw motion would move G on a helix
instead; that is not what the controller commands: its v_WE is the velocity
of G itself.)

Leash (anti wind-up, optional). If the robot cannot follow (joint limits,
speed limits, contact), integrating an open-loop desired pose winds up: the
target runs away and the robot later lunges after it. With
``max_lead_distance`` (m) and/or ``max_lead_angle`` (rad) set, a step whose
result would be farther from the measured pose than the limit *and* farther
than before is not taken for that component (position and orientation are
leashed independently); steps that bring the target back are always taken.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    DiscreteValues,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import MatrixGain

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.checks import CheckPositiveFinite
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.kinematics import ResolveGripperFrame
from drake_shapeservo.robot.ur3 import UR3_JOINT_VELOCITY_LIMITS
from drake_shapeservo.scenario.controller import ControllerConfig
from drake_shapeservo.scenario.robot import RobotConfig


class PoseIntegratorError(ShapeServoError, ValueError):
    """Invalid arguments to PoseIntegrator or AddGripperPoseController."""


def IntegratePose(
    X_WE: RigidTransform, V_WE: np.ndarray, dt: float
) -> RigidTransform:
    """Advances X_WE by a constant [w_WE; v_WE] held for dt seconds.

    Exact for constant w_WE (rad/s, in W) and v_WE (m/s, velocity of E's
    origin, in W): ``R_WE <- exp([w dt]x) R_WE``, ``p_WE <- p_WE + v dt``.

    Args:
        X_WE: pose of E in W at the start of the step.
        V_WE: (6,) [w_WE; v_WE] in W.
        dt: step length, s.

    Returns:
        The pose at the end of the step.
    """
    V_WE = np.asarray(V_WE, dtype=float).reshape(-1)
    w, v = V_WE[:3], V_WE[3:]
    angle = float(np.linalg.norm(w)) * dt
    R = X_WE.rotation()
    if angle > 0.0:
        R = RotationMatrix(AngleAxis(angle, w / np.linalg.norm(w))) @ R
    return RigidTransform(R, X_WE.translation() + v * dt)


def _RotationAngle(R_AB: RotationMatrix, R_AC: RotationMatrix) -> float:
    return float(R_AB.InvertAndCompose(R_AC).ToAngleAxis().angle())


def _PoseToVector(X: RigidTransform) -> np.ndarray:
    return np.concatenate([X.translation(), X.rotation().ToQuaternion().wxyz()])


def _VectorToPose(x: np.ndarray) -> RigidTransform:
    q = np.asarray(x[3:7], dtype=float)
    return RigidTransform(Quaternion(q / np.linalg.norm(q)), x[:3])


class PoseIntegrator(LeafSystem):
    """Integrates a commanded gripper velocity into a desired gripper pose.

    Discrete state (updated every ``config.period`` from t = 0, the
    controller's period): the desired pose
    ``[p_WE (3, m); quaternion w, x, y, z (4)]`` and an ``initialized`` flag.
    The pose is set to ``X_WE_measured`` by an initialization event
    (Simulator.Initialize) or, failing that, by the first update, which then
    does not integrate; afterwards each update applies :func:`IntegratePose`
    with dt = config.period. A command with a NaN or infinity is treated as
    zero (the pose is held) because the controller upstream already holds on
    bad data and a desired pose must never become NaN.

    .. pydrake_system::
        name: PoseIntegrator
        input_ports:
        - V_WE_commanded
        - X_WE_measured
        output_ports:
        - X_WE_desired

    Ports: ``V_WE_commanded`` (6,) [w_WE (rad/s); v_WE (m/s)] in W;
    ``X_WE_measured`` and ``X_WE_desired`` abstract RigidTransforms of the
    gripper frame E in W.

    Args:
        config: the controller's configuration; the integrator updates
            every ``config.period`` seconds.
        max_lead_distance: position leash, m (None: off). See module docs.
        max_lead_angle: orientation leash, rad (None: off).

    Raises:
        ControllerConfigError: ``config`` is invalid.
        PoseIntegratorError: a leash is not positive and finite.
    """

    def __init__(
        self,
        config: ControllerConfig,
        *,
        max_lead_distance: float | None = None,
        max_lead_angle: float | None = None,
    ) -> None:
        super().__init__()
        _CheckControllerConfig(config)
        self._period = float(config.period)
        self._max_lead_distance = (
            None
            if max_lead_distance is None
            else _PositiveFinite("max_lead_distance", max_lead_distance)
        )
        self._max_lead_angle = (
            None
            if max_lead_angle is None
            else _PositiveFinite("max_lead_angle", max_lead_angle)
        )
        self._V_port = self.DeclareVectorInputPort("V_WE_commanded", NUM_TWIST)
        self._X_measured_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform())
        )
        self._pose_index = self.DeclareDiscreteState(
            _PoseToVector(RigidTransform())
        )
        self._initialized_index = self.DeclareDiscreteState(1)
        self._X_desired_port = self.DeclareAbstractOutputPort(
            "X_WE_desired",
            alloc=lambda: AbstractValue.Make(RigidTransform()),
            calc=self._CalcX_WE_desired,
            prerequisites_of_calc={
                self.discrete_state_ticket(self._pose_index)
            },
        )
        self.DeclareInitializationDiscreteUpdateEvent(self._Initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._Update)
        self.DeclareForcedDiscreteUpdateEvent(self._Update)

    @property
    def period(self) -> float:
        """Update period, s."""
        return self._period

    def get_V_WE_commanded_input_port(self) -> InputPort:
        return self._V_port

    def get_X_WE_measured_input_port(self) -> InputPort:
        return self._X_measured_port

    def get_X_WE_desired_output_port(self) -> OutputPort:
        return self._X_desired_port

    def SetDesiredPose(self, context: Context, X_WE: RigidTransform) -> None:
        """Sets the desired pose in ``context`` and marks it initialised."""
        context.SetDiscreteState(self._pose_index, _PoseToVector(X_WE))
        context.SetDiscreteState(self._initialized_index, [1.0])

    def IsInitialized(self, context: Context) -> bool:
        """Whether the desired pose in ``context`` has been initialised."""
        return bool(context.get_discrete_state(self._initialized_index)[0])

    def _CalcX_WE_desired(self, context: Context, output) -> None:
        x = context.get_discrete_state(self._pose_index).value()
        output.set_value(_VectorToPose(x))

    def _Initialize(self, context: Context, discrete: DiscreteValues) -> None:
        X_WE_measured = self._X_measured_port.Eval(context)
        discrete.set_value(self._pose_index, _PoseToVector(X_WE_measured))
        discrete.set_value(self._initialized_index, [1.0])

    def _Update(self, context: Context, discrete: DiscreteValues) -> None:
        if not self.IsInitialized(context):
            self._Initialize(context, discrete)
            return
        V = np.array(self._V_port.Eval(context), dtype=float)
        if not np.all(np.isfinite(V)) or not np.any(V):
            return  # Hold: the state is unchanged.
        X_old = _VectorToPose(
            context.get_discrete_state(self._pose_index).value()
        )
        X_new = IntegratePose(X_old, V, self._period)
        if self._max_lead_distance is not None or (
            self._max_lead_angle is not None
        ):
            X_new = self._Leash(context, X_old, X_new)
        discrete.set_value(self._pose_index, _PoseToVector(X_new))

    def _Leash(self, context, X_old, X_new) -> RigidTransform:
        X_meas = self._X_measured_port.Eval(context)
        p, R = X_new.translation(), X_new.rotation()
        if self._max_lead_distance is not None:
            lead_old = np.linalg.norm(
                X_old.translation() - X_meas.translation()
            )
            lead_new = np.linalg.norm(p - X_meas.translation())
            if lead_new > self._max_lead_distance and lead_new > lead_old:
                p = X_old.translation()
        if self._max_lead_angle is not None:
            lead_old = _RotationAngle(X_meas.rotation(), X_old.rotation())
            lead_new = _RotationAngle(X_meas.rotation(), R)
            if lead_new > self._max_lead_angle and lead_new > lead_old:
                R = X_old.rotation()
        return RigidTransform(R, p)


@dataclasses.dataclass(frozen=True)
class GripperPoseControllerPorts:
    """What :func:`AddGripperPoseController` added to the builder.

    Attributes:
        X_WE_desired: input (abstract RigidTransform): desired pose of E in W.
        position_measured: input (nq,): measured joint positions, rad (the
            station's ``ur3.position_measured``); initialises the integrator
            at Simulator.Initialize.
        position_commanded: output (nq,): joint position command, rad (for
            the station's ``ur3.position``).
        diff_ik: the DifferentialInverseKinematicsIntegrator.
    """

    X_WE_desired: InputPort
    position_measured: InputPort
    position_commanded: OutputPort
    diff_ik: DifferentialInverseKinematicsIntegrator


def MakeUr3DiffIkParameters(
    *,
    controller_plant: MultibodyPlant,
    robot: RobotConfig,
    controller: ControllerConfig,
) -> DifferentialInverseKinematicsParameters:
    """Returns DifferentialInverseKinematicsParameters with the UR3 limits.

    The joint speed caps are the UR3's own (``UR3_JOINT_VELOCITY_LIMITS``,
    rad/s); the position limits and the time step come from the configs.

    Args:
        controller_plant: the finalized controller plant.
        robot: the joint position limits (``robot.JointLimits()``, rad).
        controller: the time step (``controller.period``, s).

    Raises:
        ControllerConfigError: ``controller`` is invalid.
        PoseIntegratorError: a lower joint limit above its upper one.
    """
    _CheckControllerConfig(controller)
    nq = controller_plant.num_positions()
    nv = controller_plant.num_velocities()
    lower, upper = (np.asarray(a, dtype=float) for a in robot.JointLimits())
    v_max = np.asarray(UR3_JOINT_VELOCITY_LIMITS, dtype=float)
    if not np.all(lower <= upper):
        raise PoseIntegratorError(
            f"Joint position limits need lower <= upper: {lower}, {upper}; "
            "check RobotConfig.q_lower and q_upper."
        )
    params = DifferentialInverseKinematicsParameters(nq, nv)
    params.set_time_step(controller.period)
    params.set_joint_position_limits((lower, upper))
    params.set_joint_velocity_limits((-v_max, v_max))
    return params


def AddGripperPoseController(
    builder: DiagramBuilder,
    *,
    controller_plant: MultibodyPlant,
    robot: RobotConfig,
    controller: ControllerConfig,
    frame_E: Frame | str | None = None,
    name: str = "diff_ik",
) -> GripperPoseControllerPorts:
    """Adds differential IK from a desired gripper pose to joint commands.

    Drake's DifferentialInverseKinematicsIntegrator on the controller plant,
    with frame E (default "grasp"), the robot's joint position limits and
    the UR3's joint speed limits, updated every ``controller.period``. It
    integrates its own joint-position state open loop (the
    ``use_robot_state`` input is left unconnected: feeding measured
    positions back can make redundant joints oscillate, Drake #9773); the
    measured positions initialise that state when the Simulator initialises.
    Each step the joint velocity is clamped to the speed limits and the next
    position to the position limits; a target that would need more is
    approached only as far as the limits allow (the step is scaled).

    Two systems are added: ``{name}`` and ``{name}.robot_state`` (a gain
    padding the measured positions with zero velocities into the
    ``robot_state`` the integrator expects).

    Args:
        builder: the diagram builder.
        controller_plant: finalized arm-only controller plant; it must
            outlive the diagram.
        robot: the joint position limits (see MakeUr3DiffIkParameters).
        controller: the time step.
        frame_E: the gripper frame (Frame, name or None for "grasp").
        name: name of the DiffIK system.

    Returns:
        The ports to wire and the DiffIK system.
    """
    frame = ResolveGripperFrame(controller_plant, frame_E)
    params = MakeUr3DiffIkParameters(
        controller_plant=controller_plant, robot=robot, controller=controller
    )
    diff_ik = builder.AddNamedSystem(
        name,
        DifferentialInverseKinematicsIntegrator(
            controller_plant, frame, params.get_time_step(), params
        ),
    )
    nq = controller_plant.num_positions()
    nv = controller_plant.num_velocities()
    pad = builder.AddNamedSystem(
        f"{name}.robot_state",
        MatrixGain(np.vstack([np.eye(nq), np.zeros((nv, nq))])),
    )
    builder.Connect(pad.get_output_port(), diff_ik.GetInputPort("robot_state"))
    return GripperPoseControllerPorts(
        X_WE_desired=diff_ik.GetInputPort("X_AE_desired"),
        position_measured=pad.get_input_port(),
        position_commanded=diff_ik.GetOutputPort("joint_positions"),
        diff_ik=diff_ik,
    )


def _CheckControllerConfig(config: ControllerConfig) -> None:
    if not isinstance(config, ControllerConfig):
        raise PoseIntegratorError(
            f"config must be a ControllerConfig, got {type(config).__name__}."
        )
    config.Validate()


def _PositiveFinite(name: str, value: float) -> float:
    return CheckPositiveFinite(name, value, PoseIntegratorError)
