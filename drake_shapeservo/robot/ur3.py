"""The UR3 (CB3) arm: DH kinematics, limits, and adding the model to a plant.

The model (models/ur3/ur3.urdf, with the gripper of models/ur3/gripper.sdf
merged in by models/ur3/ur3_with_gripper.sdf) is built so that forward
kinematics from ``base_link`` to ``tool0`` is exactly the standard
Denavit-Hartenberg product

    X_Base_Tool0(q) = prod_i Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)

for every q, and q = 0 is the DH zero configuration. Frames:

- ``base_link`` (B): DH frame 0, welded to the world at ``X_WBase``.
- ``tool0``: DH frame 6, the tool flange.
- ``grasp`` (E): the grasped rod end G, at the fingertip centre,
  :data:`GRASP_DEPTH` along tool0's +z. Its +z axis is the rod's tangent at
  G pointing from the clamped end F towards G; because the rod enters
  through the fingertips, that is tool0's -z: ``X_Tool0Grasp`` is a
  translation by GRASP_DEPTH along tool0 z followed by a rotation of pi
  about x (x axes coincide, y and z reversed).
"""

from xml.sax.saxutils import quoteattr

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    JointActuatorIndex,
    ModelInstanceIndex,
    PdControllerGains,
)

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.models import MakeParser, ModelsDir

UR3_NUM_JOINTS = 6

UR3_DH = np.array(
    [
        # theta offset, a, d, alpha  (rad, m, m, rad)
        [0.0, 0.0, 0.1519, np.pi / 2],
        [0.0, -0.24365, 0.0, 0.0],
        [0.0, -0.21325, 0.0, 0.0],
        [0.0, 0.0, 0.11235, np.pi / 2],
        [0.0, 0.0, 0.08535, -np.pi / 2],
        [0.0, 0.0, 0.0819, 0.0],
    ]
)
"""Standard DH table of the UR3 (CB3), one row per joint: (theta, a, d,
alpha) in rad, m, m, rad. theta is the offset added to the joint angle."""
UR3_DH.setflags(write=False)

UR3_LINK_MASSES = np.array([2.0, 3.42, 1.26, 0.8, 0.8, 0.35])
"""Masses of links 1..6 (shoulder .. wrist 3), kg."""
UR3_LINK_MASSES.setflags(write=False)

UR3_LINK_COMS = np.array(
    [
        [0.0, -0.02, 0.0],
        [0.13, 0.0, 0.1157],
        [0.05, 0.0, 0.0238],
        [0.0, 0.0, 0.01],
        [0.0, 0.0, 0.01],
        [0.0, 0.0, -0.02],
    ]
)
"""Centre of mass of link i, expressed in DH frame i (row i-1), m."""
UR3_LINK_COMS.setflags(write=False)

UR3_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
UR3_BODY_NAMES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
"""Names of the moving links 1..6 in the model."""

UR3_JOINT_POSITION_LIMITS = (
    np.full(UR3_NUM_JOINTS, -2 * np.pi),
    np.full(UR3_NUM_JOINTS, 2 * np.pi),
)
"""(lower, upper) joint position limits, rad."""
for _limit in UR3_JOINT_POSITION_LIMITS:
    _limit.setflags(write=False)

UR3_JOINT_VELOCITY_LIMITS = np.deg2rad([180.0, 180.0, 180.0, 360, 360, 360])
"""Symmetric joint speed limits |qdot_i| <= v_i, rad/s."""
UR3_JOINT_VELOCITY_LIMITS.setflags(write=False)

UR3_MAX_TOOL_SPEED = 1.0
"""The UR3's (CB3) tool speed, m/s: the maker's technical specification
gives "Tool: typical 1 m/s" next to the joint speeds above. The controller
refuses a faster ``controller.max_linear_speed`` (scenario.controller)."""

UR3_MAX_TOOL_ANGULAR_SPEED = float(np.max(UR3_JOINT_VELOCITY_LIMITS))
"""The fastest the UR3's tool turns, rad/s: 2 pi (360 deg/s), the wrist
joints' speed limit, i.e. a turn about one wrist axis with that joint at its
limit. The maker rates no tool angular speed; the controller refuses a
faster ``controller.max_angular_speed``."""

UR3_JOINT_EFFORT_LIMITS = np.array([56.0, 56.0, 28.0, 12.0, 12.0, 12.0])
"""The joints' rated torques, N m: the actuator effort limits of the model
(models/ur3/ur3.urdf carries the same numbers; tests/test_ur3.py checks the
parsed plant against these). The UR3 (CB3) user manual rates the base and
shoulder joints (size 3) at 56 N m, the elbow (size 2) at 28 N m and the
three wrist joints (size 1) at 12 N m, as does Universal Robots' ROS
description (ur_description/config/ur3/joint_limits.yaml, max_effort).
The PD servos' torques are clamped to these; `sim.holding_torque` refuses
poses that need more to stand still."""
UR3_JOINT_EFFORT_LIMITS.setflags(write=False)

UR3_POSITION_KP = np.array([1e4, 1e4, 5e3, 1e3, 1e3, 5e2])
"""Proportional gains of the joint PD position servos, N m / rad (see
:func:`SetUr3PositionControlGains`). In a 2 ms SAP plant they hold the home
configuration against gravity with a steady joint error of about 1.5 mrad
(about 1 mm at the grasp frame; zero with gravity feedforward on the
actuation input) and settle a 0.1 rad step within about 0.05 s without
overshoot (wrist 1: 2.6 mrad)."""
UR3_POSITION_KP.setflags(write=False)

UR3_POSITION_KD = np.array([200.0, 200.0, 100.0, 10.0, 10.0, 5.0])
"""Derivative gains of the joint PD position servos, N m s / rad."""
UR3_POSITION_KD.setflags(write=False)

UR3_HOME_Q = np.array([-0.5584, -1.5076, -1.6795, -3.0960, -2.1292, 0.0])
"""A home configuration, rad: elbow up, the grasp frame at about
p_BE = (0.3, -0.2, 0.3) m with tool0's z axis along the base's +x (gripper
pointing forward, horizontal) and tool0's x axis along the base's +y."""
UR3_HOME_Q.setflags(write=False)

BASE_FRAME_NAME = "base_link"
TOOL0_FRAME_NAME = "tool0"
GRASP_FRAME_NAME = "grasp"
GRASP_DEPTH = 0.11
"""Distance from tool0 to the grasp frame along tool0's +z, m."""

UR3_SHOULDER_POSITION = np.array([0.0, 0.0, UR3_DH[0, 2]])
"""p_BS: the shoulder point S in the base frame B, m. DH frame 1's origin,
where joint 1's axis (B's z) meets joint 2's axis; it stays put in B for
every q, so the arm's reach is measured from it."""
UR3_SHOULDER_POSITION.setflags(write=False)

UR3_REACH = 0.5
"""The UR3's (CB3) rated reach, m: the maker's 500 mm, from the shoulder S
to the tool flange. It is the flange's distance from S with the arm
stretched (q = 0: 0.504 m in the DH model) rounded down; with the wrist
folded outwards the flange can get up to 0.589 m from S, so checks that
use this figure reject a little more than the arm could just reach."""

UR3_GRASP_REACH = UR3_REACH + GRASP_DEPTH
"""The rated reach of the grasp frame E from the shoulder S, m: the
flange's plus the gripper's GRASP_DEPTH."""

_ARM_URL = "package://drake_shapeservo/ur3/ur3.urdf"
_WITH_GRIPPER_FILE = "ur3/ur3_with_gripper.sdf"
_WITH_GRIPPER_MODEL_TAG = '<model name="ur3">'
_ARM_WRAPPER_SDF = """<?xml version="1.0"?>
<sdf version="1.9">
  <model name={name}>
    <include merge="true"><uri>{url}</uri></include>
  </model>
</sdf>
"""


def _ModelSdf(*, name: str, with_gripper: bool) -> str:
    # The model is parsed from a string whose top-level model is called
    # `name`, so the instance has its name up front: renaming after parsing
    # breaks the merge-includes' name lookups, and two arms would clash on
    # "ur3". The gripper variant is its file's text, not a wrapper that
    # merge-includes it: pydrake 1.51 segfaults on a merge-include nested
    # inside a string-parsed model.
    if not with_gripper:
        return _ARM_WRAPPER_SDF.format(name=quoteattr(name), url=_ARM_URL)
    text = (ModelsDir() / _WITH_GRIPPER_FILE).read_text()
    if text.count(_WITH_GRIPPER_MODEL_TAG) != 1:
        raise Ur3ModelError(
            f"Expected exactly one {_WITH_GRIPPER_MODEL_TAG} in "
            f"models/{_WITH_GRIPPER_FILE}; restore that file's top-level "
            "model tag."
        )
    return text.replace(
        _WITH_GRIPPER_MODEL_TAG, f"<model name={quoteattr(name)}>"
    )


class Ur3ConfigurationError(ShapeServoError, ValueError):
    """A joint configuration or gain vector had the wrong size or values."""


class Ur3ModelError(ShapeServoError, RuntimeError):
    """The UR3 model could not be added to a plant in its current state."""


def X_Tool0Grasp() -> RigidTransform:
    """Returns the pose of the grasp frame E in tool0 (a new object)."""
    return RigidTransform(
        RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, GRASP_DEPTH]
    )


def _CheckQ(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (UR3_NUM_JOINTS,):
        raise Ur3ConfigurationError(
            f"Expected a UR3 joint vector of shape ({UR3_NUM_JOINTS},), got "
            f"shape {q.shape}. Pass the six joint angles in radians."
        )
    if not np.all(np.isfinite(q)):
        raise Ur3ConfigurationError(
            f"UR3 joint angles must be finite, got {q}."
        )
    return q


def _DhTransform(theta: float, a: float, d: float, alpha: float) -> np.ndarray:
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def Ur3DhFrameMatrices(q) -> np.ndarray:
    """The poses of all DH frames in the base frame, as 4x4 matrices.

    The array form of :func:`Ur3DhFrames`, for per-frame numpy work (the
    perception self filter) that would only unpack RigidTransforms again.

    Args:
        q: The six joint angles, rad.

    Returns:
        (7, 4, 4): entry i is X_Bi, the pose of DH frame i in the base frame
        B (= DH frame 0); entry 0 is the identity.

    Raises:
        Ur3ConfigurationError: If q is not six finite numbers.
    """
    q = _CheckQ(q)
    frames = np.empty((UR3_NUM_JOINTS + 1, 4, 4))
    frames[0] = np.eye(4)
    for i, ((theta0, a, d, alpha), qi) in enumerate(
        zip(UR3_DH, q, strict=True)
    ):
        frames[i + 1] = frames[i] @ _DhTransform(theta0 + qi, a, d, alpha)
    return frames


def Ur3DhFrames(q) -> list[RigidTransform]:
    """Computes the poses of all DH frames in the base frame.

    Args:
        q: The six joint angles, rad.

    Returns:
        ``[X_B0, X_B1, ..., X_B6]``: the pose of DH frame i in the base frame
        B (= DH frame 0), so X_B0 is the identity and X_B6 = X_Base_Tool0.

    Raises:
        Ur3ConfigurationError: If q is not six finite numbers.
    """
    return [RigidTransform(X) for X in Ur3DhFrameMatrices(q)]


def Ur3DhForwardKinematics(q) -> RigidTransform:
    """Computes X_Base_Tool0 by the plain standard-DH product (pure numpy).

    Args:
        q: The six joint angles, rad.

    Returns:
        The pose of tool0 (DH frame 6) in the base frame.

    Raises:
        Ur3ConfigurationError: If q is not six finite numbers.
    """
    return Ur3DhFrames(q)[-1]


def AddUr3(
    plant: MultibodyPlant,
    *,
    X_WBase: RigidTransform | None = None,
    name: str = "ur3",
    with_gripper: bool = True,
) -> ModelInstanceIndex:
    """Parses the UR3 into ``plant`` and welds its base to the world.

    Geometry is registered if the plant is registered with a SceneGraph.
    Self-collisions among the arm's (and gripper's) bodies are filtered.
    The six actuators have effort limits but no PD gains; call
    :func:`SetUr3PositionControlGains` for a position-controlled arm.

    Args:
        plant: A plant that is not finalized yet.
        X_WBase: Pose of the base frame B (DH frame 0) in the world; None
            means the identity (the world frame is the base frame).
        name: Name of the new model instance.
        with_gripper: Whether to add the two-finger gripper and the
            ``grasp`` frame (welded to tool0).

    Returns:
        The model instance holding the arm (and gripper).

    Raises:
        Ur3ModelError: If the plant is already finalized or already has a
            model instance called ``name``.
    """
    if plant.is_finalized():
        raise Ur3ModelError(
            "AddUr3 needs a plant that is not finalized yet; call it before "
            "plant.Finalize()."
        )
    if plant.HasModelInstanceNamed(name):
        raise Ur3ModelError(
            f"The plant already has a model instance named '{name}'; pass a "
            "different name= to AddUr3."
        )
    (instance,) = MakeParser(plant).AddModelsFromString(
        _ModelSdf(name=name, with_gripper=with_gripper), "sdf"
    )
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(BASE_FRAME_NAME, instance),
        RigidTransform() if X_WBase is None else X_WBase,
    )
    return instance


def SetUr3PositionControlGains(
    plant: MultibodyPlant,
    instance: ModelInstanceIndex,
    *,
    kp=UR3_POSITION_KP,
    kd=UR3_POSITION_KD,
) -> None:
    """Gives the arm's actuators joint PD position servos.

    In a discrete plant the PD law ``u = kp (q_d - q) + kd (v_d - v)`` is
    applied implicitly and clamped to the effort limits; the desired state
    comes from ``plant.get_desired_state_input_port(instance)``. Continuous
    plants do not support PD-controlled actuators.

    Args:
        plant: A plant holding the UR3, not finalized yet.
        instance: The UR3's model instance (from :func:`AddUr3`).
        kp: Six proportional gains, N m / rad.
        kd: Six derivative gains, N m s / rad.

    Raises:
        Ur3ConfigurationError: If a gain vector is not six positive (kp) or
            non-negative (kd) numbers.
        Ur3ModelError: If the plant is finalized.
    """
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    if kp.shape != (UR3_NUM_JOINTS,) or kd.shape != (UR3_NUM_JOINTS,):
        raise Ur3ConfigurationError(
            f"kp and kd must each have shape ({UR3_NUM_JOINTS},), got "
            f"{kp.shape} and {kd.shape}."
        )
    if not (np.all(kp > 0) and np.all(kd >= 0)):
        raise Ur3ConfigurationError(
            f"Need kp > 0 and kd >= 0 element-wise, got kp={kp}, kd={kd}."
        )
    if plant.is_finalized():
        raise Ur3ModelError("Set the UR3's PD gains before plant.Finalize().")
    # GetJointActuatorIndices(instance) is empty before Finalize(), so
    # look the actuators up among all of them.
    actuator_by_joint = {}
    for k in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(k))
        if actuator.model_instance() == instance:
            actuator_by_joint[actuator.joint().name()] = actuator.index()
    for joint_name, p, d in zip(UR3_JOINT_NAMES, kp, kd, strict=True):
        if joint_name not in actuator_by_joint:
            raise Ur3ModelError(
                f"Model instance {plant.GetModelInstanceName(instance)} has "
                f"no actuator on joint '{joint_name}'; pass the instance "
                "returned by AddUr3."
            )
        plant.get_mutable_joint_actuator(
            actuator_by_joint[joint_name]
        ).set_controller_gains(PdControllerGains(p=float(p), d=float(d)))


def MakeUr3ControllerPlant(
    *,
    X_WBase: RigidTransform | None = None,
    time_step: float = 0.0,
    with_gripper: bool = True,
) -> MultibodyPlant:
    """Makes a finalized plant holding only the UR3, for controllers.

    The plant has gravity on, no SceneGraph and no PD gains; its model
    instance is named ``ur3``. Use it for kinematics and dynamics inside
    controllers, never the simulation plant.

    Args:
        X_WBase: Pose of the base frame in the world, as in the station;
            None means the identity.
        time_step: The plant's time step, s (0 for a continuous plant).
        with_gripper: Whether to include the gripper and ``grasp`` frame.

    Returns:
        The finalized plant.
    """
    plant = MultibodyPlant(time_step=time_step)
    AddUr3(plant, X_WBase=X_WBase, with_gripper=with_gripper)
    plant.Finalize()
    return plant
