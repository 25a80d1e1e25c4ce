"""The elastic rod as a discretized beam in a MultibodyPlant.

The rod of length L is N rigid cylinder segments of length l = L / N. Each
of the N + 1 nodes (node 0 = the clamped end F, node N = the grasped end G)
carries three revolute joints, in the order z (twist about the tangent),
x, y (bending), each with a `RevoluteSpring` and joint damping. The z-x-y
order keeps every joint far from gimbal lock near the straight rest shape
(lock would need a 90 degree x bend at one node).

Stiffness from the material (rho = rod radius): bending k_b = E I / l,
twist k_t = G J / l, I = pi rho^4 / 4, J = pi rho^4 / 2, G = E / (2 (1 +
nu)). The two end nodes represent half a segment of rod each, so their
springs are twice as stiff (2 E I / l, 2 G J / l): with that the nodes of a
rod bent by a pure moment lie exactly on a circle and the discretization
error is second order in l (a single-sided first node would be first
order).

Damping is stiffness-proportional: every joint has damping d = tau k with
the common time constant tau = joint_damping / k_b. Springs are explicit
and joint damping is implicit in Drake's discrete solver; with proportional
damping every mode of the chain is stable when tau > h / 2 (h the plant
time step), whatever the (tiny) inertia of the mode. `AddRod` checks this.

Bodies: for node i the parent is frame F (i = 0) or the end of segment
i - 1; the z joint moves a massless body, the x joint another massless body,
and the y joint moves segment i (i < N) or, at node N, the end body, whose
frame is the rod end frame at G. Drake accepts the massless intermediate
bodies (they have massive outboard bodies), but rejects a massless terminal
body (its mass matrix block is singular), so the end body gets a tiny mass
and inertia (1e-3 of a segment's mass, a sphere of the rod's radius).

Frames: segment i's body frame has its origin at node i on the centreline
and z along the segment (towards G). F: origin at the clamped end, z the
tangent into the rod. G (`rod_end_frame`): origin at the free/grasped end,
z the tangent continuing the direction F -> G.
"""

import dataclasses
import math

import numpy as np
import scipy.optimize
from pydrake.geometry import Cylinder
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import (
    DiscreteContactApproximation,
    MultibodyPlant,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    Frame,
    JacobianWrtVariable,
    ModelInstanceIndex,
    MultibodyConstraintId,
    RevoluteJoint,
    RevoluteSpring,
    RigidBody,
    SpatialInertia,
)
from pydrake.systems.framework import Context

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario.rod import RodConfig, RodConfigError


class RodModelError(ShapeServoError, RuntimeError):
    """The rod model cannot be built or used as requested."""


class RodEquilibriumError(ShapeServoError, RuntimeError):
    """The static equilibrium solve did not reach a verified rest state."""


_END_BODY_MASS_FRACTION = 1e-3


def RodJointStiffnesses(config: RodConfig) -> np.ndarray:
    """Spring stiffness of every rod joint [N m/rad], shape (3 (N+1),).

    Ordered node by node (0 = F ... N = G), each node (z twist, x bend,
    y bend). The end nodes are twice as stiff as interior nodes.
    """
    config.Validate()
    node = np.array(
        [
            config.TwistStiffness(),
            config.BendingStiffness(),
            config.BendingStiffness(),
        ]
    )
    k = np.tile(node, (config.num_segments + 1, 1))
    k[0] *= 2.0
    k[-1] *= 2.0
    return k.reshape(-1)


def RodJointDampings(config: RodConfig) -> np.ndarray:
    """Damping of every rod joint [N m s/rad], ordered as the stiffnesses."""
    return config.DampingTimeConstant() * RodJointStiffnesses(config)


@dataclasses.dataclass(frozen=True, eq=False)
class RodModel:
    """Handles to a rod added to a MultibodyPlant by `AddRod`.

    Attributes:
        config: The rod's configuration.
        model_instance: The rod's model instance.
        segments: The N segment bodies, F to G.
        end_body: The (tiny-mass) body whose frame is the rod end frame G.
        joints: The 3 (N+1) revolute joints, node by node (z, x, y).
        springs: The matching RevoluteSpring force elements.
        rod_start_frame: Frame F at the clamped end.
        rod_end_frame: Frame G at the other end (end_body's body frame).
    """

    config: RodConfig
    model_instance: ModelInstanceIndex
    segments: tuple[RigidBody, ...]
    end_body: RigidBody
    joints: tuple[RevoluteJoint, ...]
    springs: tuple[RevoluteSpring, ...]
    rod_start_frame: Frame
    rod_end_frame: Frame

    def num_joint_positions(self) -> int:
        """3 (N + 1)."""
        return len(self.joints)

    def _PositionIndices(self) -> np.ndarray:
        return np.array([j.position_start() for j in self.joints])

    def GetPositions(
        self, plant: MultibodyPlant, context: Context
    ) -> np.ndarray:
        """Rod joint angles [rad] in the order of `joints`."""
        return plant.GetPositions(context)[self._PositionIndices()]

    def SetPositions(
        self, plant: MultibodyPlant, context: Context, q: np.ndarray
    ) -> None:
        """Sets the rod joint angles [rad] (order of `joints`).

        Raises:
            RodModelError: q has the wrong size.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.num_joint_positions(),):
            raise RodModelError(
                f"Expected {self.num_joint_positions()} rod joint angles; got "
                f"shape {q.shape}."
            )
        q_all = plant.GetPositions(context)
        q_all[self._PositionIndices()] = q
        plant.SetPositions(context, q_all)

    def SetVelocitiesToZero(
        self, plant: MultibodyPlant, context: Context
    ) -> None:
        """Zeroes the rod joint rates."""
        v_all = plant.GetVelocities(context)
        v_all[np.array([j.velocity_start() for j in self.joints])] = 0.0
        plant.SetVelocities(context, v_all)

    def CalcCenterline(
        self, plant: MultibodyPlant, context: Context
    ) -> np.ndarray:
        """Centreline node positions p_WNi [m], shape (N+1, 3), F to G."""
        points = [
            plant.EvalBodyPoseInWorld(context, body).translation()
            for body in (*self.segments, self.end_body)
        ]
        return np.array(points)

    def CalcEndPose(self, plant: MultibodyPlant, context: Context):
        """X_WG, the pose of the rod end frame G in the world."""
        return plant.EvalBodyPoseInWorld(context, self.end_body)


def AddRod(
    plant: MultibodyPlant,
    config: RodConfig,
    *,
    X_PF: RigidTransform,
    parent_frame: Frame | None = None,
    name: str = "rod",
) -> RodModel:
    """Adds the discretized rod to an unfinalized plant.

    The clamped end F is fixed to `parent_frame` at X_PF (F's origin on the
    centreline at the clamped end, z the tangent into the rod); the rod lies
    along F's +z axis at zero joint angles. Visual geometry (cylinders that
    overlap at the joints) is registered when the plant has a
    SceneGraph source; no collision geometry.

    Args:
        plant: The plant, not yet finalized.
        config: Rod configuration (validated here).
        X_PF: Pose of F in parent_frame P.
        parent_frame: Frame the clamp is attached to (world if None).
        name: Name of the new model instance; prefixes all element names.

    Returns:
        Handles to the rod's bodies, joints and frames.

    Raises:
        RodConfigError: Invalid config, or damping too small for the
            plant's time step.
        RodModelError: The plant is already finalized.
    """
    config.Validate()
    if plant.is_finalized():
        raise RodModelError("AddRod needs a plant that is not finalized yet.")
    _CheckDampingForTimeStep(config, plant.time_step())
    if parent_frame is None:
        parent_frame = plant.world_frame()
    instance = plant.AddModelInstance(name)
    frame_F = plant.AddFrame(FixedOffsetFrame(f"{name}_F", parent_frame, X_PF))
    M_segment = SpatialInertia.SolidCylinderWithDensityAboutEnd(
        config.density, config.radius, config.SegmentLength(), [0.0, 0.0, 1.0]
    )
    m_end = _END_BODY_MASS_FRACTION * M_segment.get_mass()
    M_end = SpatialInertia.SolidSphereWithMass(m_end, config.radius)
    segments = [
        plant.AddRigidBody(f"{name}_segment{i}", instance, M_segment)
        for i in range(config.num_segments)
    ]
    end_body = plant.AddRigidBody(f"{name}_end", instance, M_end)
    joints, springs = _AddNodeJoints(
        plant, config, instance, name, frame_F, segments, end_body
    )
    if plant.geometry_source_is_registered():
        _RegisterSegmentVisuals(plant, config, name, segments)
    return RodModel(
        config=config,
        model_instance=instance,
        segments=tuple(segments),
        end_body=end_body,
        joints=tuple(joints),
        springs=tuple(springs),
        rod_start_frame=frame_F,
        rod_end_frame=end_body.body_frame(),
    )


def _CheckDampingForTimeStep(config: RodConfig, h: float) -> None:
    """Refuses damping that a discrete plant of time step h [s] would let
    diverge (see the module docstring)."""
    if h > 0.0 and config.DampingTimeConstant() <= 0.5 * h:
        raise RodConfigError(
            f"RodConfig.joint_damping = {config.joint_damping} N m s/rad gives "
            f"a damping time constant {config.DampingTimeConstant():.3g} s, "
            f"not above half the plant time step ({h} s): the discrete "
            "simulation would diverge. Use joint_damping > "
            f"{0.5 * h * config.BendingStiffness():.3g} N m s/rad (or a "
            "smaller time step)."
        )


_JOINT_AXES = {"z": [0.0, 0.0, 1.0], "x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0]}


def _AddNodeJoints(
    plant: MultibodyPlant,
    config: RodConfig,
    instance: ModelInstanceIndex,
    name: str,
    frame_F: Frame,
    segments: list[RigidBody],
    end_body: RigidBody,
) -> tuple[list[RevoluteJoint], list[RevoluteSpring]]:
    """Adds the z, x, y joints (and springs) of every node, F to G.

    Node i's z and x joints move massless bodies; its y joint moves segment
    i, or the end body at node N.
    """
    N = config.num_segments
    l_seg = config.SegmentLength()
    stiffness = RodJointStiffnesses(config)
    damping = RodJointDampings(config)
    children = [*segments, end_body]
    joints, springs = [], []
    parent = frame_F
    for i in range(N + 1):
        for a, axis_name in enumerate(("z", "x", "y")):
            k = 3 * i + a
            if axis_name == "y":
                child = children[i]
            else:
                child = plant.AddRigidBody(
                    f"{name}_node{i}_{axis_name}_link",
                    instance,
                    SpatialInertia.Zero(),
                )
            joint = plant.AddJoint(
                RevoluteJoint(
                    f"{name}_node{i}_{axis_name}",
                    parent,
                    child.body_frame(),
                    _JOINT_AXES[axis_name],
                    damping[k],
                )
            )
            joints.append(joint)
            springs.append(
                plant.AddForceElement(
                    RevoluteSpring(joint, 0.0, float(stiffness[k]))
                )
            )
            parent = child.body_frame()
        if i < N:
            parent = plant.AddFrame(
                FixedOffsetFrame(
                    f"{name}_segment{i}_end",
                    segments[i].body_frame(),
                    RigidTransform([0.0, 0.0, l_seg]),
                )
            )
    return joints, springs


def _RegisterSegmentVisuals(
    plant: MultibodyPlant,
    config: RodConfig,
    name: str,
    segments: list[RigidBody],
) -> None:
    """Gives each segment a cylinder that overlaps its neighbours'."""
    N = config.num_segments
    l_seg = config.SegmentLength()
    rho = config.radius
    color = np.asarray(config.diffuse_color, dtype=float)
    # Each cylinder overhangs its nodes by rho tan(20 deg / 2), which
    # closes the wedge-shaped gap on the outside of a joint bent by up
    # to 20 degrees (a half circle of 20 segments bends 9 degrees per
    # node). Spheres at the joints would do the same but cost a
    # rendered depth frame about 10 ms more (VTK tessellates them
    # finely).
    overhang = rho * math.tan(math.radians(10.0))
    for i, body in enumerate(segments):
        start = 0.0 if i == 0 else -overhang
        end = l_seg if i == N - 1 else l_seg + overhang
        plant.RegisterVisualGeometry(
            body,
            RigidTransform([0.0, 0.0, 0.5 * (start + end)]),
            Cylinder(rho, end - start),
            f"{name}_segment{i}_visual",
            color,
        )


def AddRodGraspWeld(
    plant: MultibodyPlant,
    rod_model: RodModel,
    grasp_frame: Frame,
    X_GraspRodEnd: RigidTransform | None = None,
) -> MultibodyConstraintId:
    """Welds the rod end frame G to a grasp frame with a SAP weld constraint.

    Args:
        plant: Unfinalized discrete plant using SAP (e.g.
            MultibodyPlantConfig(time_step=0.002,
            discrete_contact_approximation="sap")).
        rod_model: The rod, from `AddRod` on this plant.
        grasp_frame: The frame holding the rod (e.g. the gripper frame E).
            If it is fixed on the world body, a tiny anchor body welded to
            the world is added to the rod's model instance to carry the
            constraint (a world-body weld constraint crashes pydrake 1.51).
        X_GraspRodEnd: Pose of the rod end frame G in grasp_frame
            (identity: G coincides with the grasp frame).

    Returns:
        The constraint id.

    Raises:
        RodModelError: The plant is continuous, not SAP, or finalized.
    """
    if plant.is_finalized():
        raise RodModelError(
            "AddRodGraspWeld needs a plant that is not finalized yet."
        )
    if plant.time_step() <= 0.0:
        raise RodModelError(
            "The grasp weld is a SAP constraint: the plant must be discrete "
            "(time_step > 0), e.g. MultibodyPlantConfig(time_step=0.002, "
            "discrete_contact_approximation='sap')."
        )
    if plant.get_discrete_contact_approximation() == (
        DiscreteContactApproximation.kTamsi
    ):
        raise RodModelError(
            "TAMSI does not support weld constraints; set "
            "discrete_contact_approximation='sap' in the MultibodyPlantConfig."
        )
    if X_GraspRodEnd is None:
        X_GraspRodEnd = RigidTransform()
    body_A = grasp_frame.body()
    X_AP = grasp_frame.GetFixedPoseInBodyFrame() @ X_GraspRodEnd
    if body_A.index() == plant.world_body().index():
        # pydrake 1.51.1 segfaults while simulating a weld constraint whose
        # body is the world itself; weld a tiny anchor body to the world
        # and constrain to that instead.
        anchor = plant.AddRigidBody(
            f"{rod_model.end_body.name()}_grasp_anchor",
            rod_model.model_instance,
            SpatialInertia.SolidSphereWithMass(
                rod_model.end_body.default_mass(), rod_model.config.radius
            ),
        )
        plant.WeldFrames(plant.world_frame(), anchor.body_frame(), X_AP)
        body_A, X_AP = anchor, RigidTransform()
    return plant.AddWeldConstraint(
        body_A, X_AP, rod_model.end_body, RigidTransform()
    )


def _Rz(a):
    return RotationMatrix.MakeZRotation(a).matrix()


def _Rx(a):
    return RotationMatrix.MakeXRotation(a).matrix()


def _Ry(a):
    return RotationMatrix.MakeYRotation(a).matrix()


def _DecomposeZXY(R: np.ndarray) -> tuple[float, float, float]:
    """Angles (a, b, c) with R = Rz(a) Rx(b) Ry(c)."""
    b = math.asin(float(np.clip(R[2, 1], -1.0, 1.0)))
    c = math.atan2(-R[2, 0], R[2, 2])
    a = math.atan2(-R[0, 1], R[1, 1])
    return a, b, c


def _MinimalRotation(z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector z_from to z_to."""
    axis = np.cross(z_from, z_to)
    s = np.linalg.norm(axis)
    c = float(np.dot(z_from, z_to))
    if s < 1e-14:
        if c > 0:
            return np.eye(3)
        raise RodModelError(
            "The target centreline reverses direction between two segments."
        )
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = math.atan2(s, c)
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def RodJointPositionsForCenterline(
    config: RodConfig,
    p_WN: np.ndarray,
    *,
    R_WF: RotationMatrix,
    R_WG: RotationMatrix | None = None,
) -> np.ndarray:
    """Joint angles that point each segment along a target polyline.

    Segment i is aimed along the chord p_WN[i+1] - p_WN[i]; the segment
    frames are carried along by parallel transport (no twist) from F. If
    R_WG is given, the end frame is turned to R_WG and the twist this needs
    is spread evenly over the twist joints. The segments are rigid, so the
    rod's nodes coincide with the targets only if every chord has length
    l = L / N (sample a curve at arc-length spacing l); the F end position
    comes from the plant, not from p_WN[0]. Use `SolveRodEquilibrium` to get
    the rest shape that meets a grasp pose exactly.

    Args:
        config: The rod.
        p_WN: Target node positions [m], shape (N+1, 3), F to G.
        R_WF: Orientation of the clamp frame F in W.
        R_WG: Desired orientation of the end frame G in W (optional).

    Returns:
        Joint angles [rad], shape (3 (N+1),), in `RodModel.joints` order.

    Raises:
        RodModelError: Wrong shape, repeated or reversing points.
    """
    config.Validate()
    N = config.num_segments
    p_WN = np.asarray(p_WN, dtype=float)
    if p_WN.shape != (N + 1, 3):
        raise RodModelError(
            f"p_WN must have shape ({N + 1}, 3); got {p_WN.shape}."
        )
    chords = np.diff(p_WN, axis=0)
    norms = np.linalg.norm(chords, axis=1)
    if np.any(norms < 1e-12):
        raise RodModelError("p_WN has repeated consecutive points.")
    directions = chords / norms[:, None]
    R_prev = R_WF.matrix()
    frames = []
    for i in range(N):
        R_i = _MinimalRotation(R_prev[:, 2], directions[i]) @ R_prev
        frames.append(R_i)
        R_prev = R_i
    if R_WG is not None:
        R_end = R_WG.matrix()
        # Twist of the transported frame needed at the end, about z_G.
        R_last = _MinimalRotation(frames[-1][:, 2], R_end[:, 2]) @ frames[-1]
        twist = _DecomposeZXY(R_last.T @ R_end)[0]
        frames = [
            R @ _Rz(twist * (i + 1) / (N + 1)) for i, R in enumerate(frames)
        ]
    else:
        R_end = frames[-1]
    q = []
    R_parent = R_WF.matrix()
    for R_child in (*frames, R_end):
        q.extend(_DecomposeZXY(R_parent.T @ R_child))
        R_parent = R_child
    return np.array(q)


@dataclasses.dataclass(frozen=True)
class RodEquilibriumSolution:
    """A verified static equilibrium of the discretized rod.

    Attributes:
        q: Rod joint angles [rad], `RodModel.joints` order.
        centerline: Node positions p_WN [m], shape (N+1, 3), F to G.
        X_WG: Pose of the rod end frame G at equilibrium.
        position_error: |p_WG - p_WG_desired| [m] (0 for a free end).
        orientation_error: Angle of R_WG_desired^T R_WG [rad] (0 if free).
        force_residual: Max |generalized force| left after the end
            constraint's reaction is removed [N m] (the static residual).
        force_scale: The load scale [N m] of the joint whose residual is
            largest against its own scale (see `relative_residual`).
        relative_residual: max over the joints of |residual| / load scale,
            the number `SolveRodEquilibrium` compares with its tolerance.
            A joint's load scale is what the rod itself puts through it:
            the bending moment scale EI / L, plus the moment of the
            weight of the rod beyond the joint (m' g l', m' the mass and
            l' the length of the rod beyond it; with gravity), plus the
            moment of the end reaction about the joint's node
            (|torque| + |force| times the node's distance from G).
        lowest_stiffness: The rod's lowest stiffness at the rest shape
            [N m/rad]: the smallest eigenvalue of the potential energy's
            Hessian over the joint-angle changes that keep the end pose
            (with the constraint's curvature). Positive: the rest shape is
            stable.
        end_wrench: Constraint reaction [torque (3) N m, force (3) N] in W
            at G, holding the rod end (zero for a free end): the wrench
            the grasp applies to the rod; the rod pushes back on the grasp
            with -end_wrench.
    """

    q: np.ndarray
    centerline: np.ndarray
    X_WG: RigidTransform
    position_error: float
    orientation_error: float
    force_residual: float
    force_scale: float
    relative_residual: float
    lowest_stiffness: float
    end_wrench: np.ndarray


class _RodStatics:
    """Potential energy, its gradient and end kinematics of a rod alone in a
    continuous plant, as functions of the rod joint angles."""

    def __init__(self, config: RodConfig, X_WF: RigidTransform, gravity: bool):
        self.config = config
        self.gravity = gravity
        self.plant = MultibodyPlant(0.0)
        self.rod = AddRod(self.plant, config, X_PF=X_WF)
        if not gravity:
            self.plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.index = self.rod._PositionIndices()
        self.stiffness = RodJointStiffnesses(config)
        self._q = None

    def Set(self, q):
        if self._q is None or not np.array_equal(q, self._q):
            q_all = np.zeros(self.plant.num_positions())
            q_all[self.index] = q
            self.plant.SetPositions(self.context, q_all)
            self._q = np.array(q)

    def Energy(self, q):
        self.Set(q)
        return self.plant.CalcPotentialEnergy(self.context)

    def Gradient(self, q):
        self.Set(q)
        tau_g = self.plant.CalcGravityGeneralizedForces(self.context)
        return self.stiffness * q - tau_g[self.index]

    def EndPose(self, q):
        self.Set(q)
        return self.rod.CalcEndPose(self.plant, self.context)

    def EndJacobian(self, q):
        """6 x n Jacobian [w; v] of frame G in W w.r.t. the rod angles."""
        self.Set(q)
        J = self.plant.CalcJacobianSpatialVelocity(
            self.context,
            JacobianWrtVariable.kQDot,
            self.rod.rod_end_frame,
            np.zeros(3),
            self.plant.world_frame(),
            self.plant.world_frame(),
        )
        return J[:, self.index]


def _Vee(A):
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def _HermiteGuess(config, X_WF, X_WG):
    """Nodes at arc-length spacing l along a cubic Hermite curve joining the
    end poses, with the tangent scale chosen so its length is L."""
    L, N = config.length, config.num_segments
    p0, p1 = X_WF.translation(), X_WG.translation()
    t0 = X_WF.rotation().matrix()[:, 2]
    t1 = X_WG.rotation().matrix()[:, 2]
    u = np.linspace(0.0, 1.0, 2001)[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2

    def curve(T):
        return h00 * p0 + h10 * T * t0 + h01 * p1 + h11 * T * t1

    def arc_length(T):
        return np.sum(np.linalg.norm(np.diff(curve(T), axis=0), axis=1))

    T_lo, T_hi = 0.0, 4.0 * L
    if arc_length(T_lo) > L or arc_length(T_hi) < L:
        T = L
    else:
        for _ in range(50):
            T = 0.5 * (T_lo + T_hi)
            if arc_length(T) < L:
                T_lo = T
            else:
                T_hi = T
    points = curve(T)
    s = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    )
    s_nodes = np.linspace(0.0, s[-1], N + 1)
    return np.stack(
        [np.interp(s_nodes, s, points[:, k]) for k in range(3)], axis=1
    )


DEFAULT_EQUILIBRIUM_TOLERANCE = 1e-6
"""Static residual accepted by `SolveRodEquilibrium`, relative to each
joint's own load scale (`RodEquilibriumSolution.relative_residual`).

Converged solves leave 1e-9 to 3e-8 of the load scale (SLSQP's floor with
ftol = 1e-15, measured over the property test's rods); a solve stopped
early leaves 1e-5 and more. A residual of 1e-6 of EI / L would turn the
rod by about 1e-6 rad and move it by about 1e-6 L: far below anything the
camera or the plant resolves."""


def SolveRodEquilibrium(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    *,
    gravity: bool = True,
    q_guess: np.ndarray | None = None,
    tolerance: float = DEFAULT_EQUILIBRIUM_TOLERANCE,
    exclusion_radius: float | None = None,
) -> RodEquilibriumSolution:
    """Static rest shape of the rod with F clamped and G clamped or free.

    Minimizes the potential energy of the same Drake model `AddRod` builds
    (springs + gravity, from MultibodyPlant.CalcPotentialEnergy, analytic
    gradient K q - tau_g) over the joint angles. With X_WG, the end frame
    is constrained to X_WG (position, and the Gibbs vector tan(theta / 2) k
    of R_WG*^T R_WG for orientation, which vanishes only at the target:
    the skew part sin(theta) k would also vanish a half turn away) and
    SLSQP solves the constrained problem; with X_WG = None (free end) BFGS
    solves the unconstrained one. The result is then verified: the end
    constraint must hold to 1e-9 m / 1e-8 rad, and at every joint the
    generalized force left after removing the best-fit end reaction (least
    squares over the constraint Jacobian) must be below `tolerance` times
    that joint's load scale (see `RodEquilibriumSolution`). The rest shape
    must also be stable (positive `lowest_stiffness`): a solve that ends on
    an unstable equilibrium restarts from it, displaced along its softest
    direction.

    Args:
        config: The rod.
        X_WF: Pose of the clamp frame F in W.
        X_WG: Desired pose of the end frame G in W (z = tangent continuing
            F -> G), or None for a free end.
        gravity: Whether gravity (0, 0, -9.81) m/s^2 in W acts.
        q_guess: Initial joint angles (default: a Hermite curve between the
            end poses, or straight for a free end).
        tolerance: Static residual accepted, relative to each joint's load
            scale.
        exclusion_radius: Radius [m] of the sphere about the clamp point F
            that the grasp point G must stay out of (default: the rod's
            diameter 2 rho, inside which the rod's two end sections would
            overlap). Ignored for a free end.

    Returns:
        The verified equilibrium.

    Raises:
        RodEquilibriumError: The grasp is out of the rod's reach (as far
            from the clamp as the rod is long, or inside the exclusion
            sphere), or the solve did not reach a verified, stable
            equilibrium.
    """
    config.Validate()
    if X_WG is not None:
        _CheckEndGap(config, X_WF, X_WG, exclusion_radius)
    statics = _RodStatics(config, X_WF, gravity)
    q_guess = _InitialGuess(
        config, X_WF, X_WG, q_guess, statics.rod.num_joint_positions()
    )
    minimize = _Minimizer(statics, X_WG)
    result = minimize(q_guess)
    # A solve can end on an unstable equilibrium, e.g. a planar S that a
    # planar guess and the problem's symmetry keep in its plane although
    # it would buckle out of it: step along the softest direction and
    # solve again until the rest shape is stable.
    lowest, direction = _LowestStiffness(statics, result.x, X_WG)
    for _ in range(_MAX_UNSTABLE_RESTARTS):
        if lowest >= -_UNSTABLE_STIFFNESS * config.BendingStiffness():
            break
        result = minimize(
            result.x + _RESTART_STEP * direction / np.abs(direction).max()
        )
        lowest, direction = _LowestStiffness(statics, result.x, X_WG)
    return _VerifyEquilibrium(
        statics, result.x, X_WG, tolerance, result.message, lowest
    )


# The stability check of SolveRodEquilibrium: an equilibrium whose lowest
# stiffness is below -_UNSTABLE_STIFFNESS k_b is unstable (the forward
# differences that estimate it err by ~1e-7 k_b); the solve restarts from
# it _RESTART_STEP rad (largest joint change) along the softest direction,
# at most _MAX_UNSTABLE_RESTARTS times.
_UNSTABLE_STIFFNESS = 1e-5
_RESTART_STEP = 0.05
_MAX_UNSTABLE_RESTARTS = 4


def _Minimizer(statics: _RodStatics, X_WG: RigidTransform | None):
    """A function q_start -> scipy result minimizing the potential energy,
    under the end pose constraint (SLSQP) or with a free end (BFGS)."""
    # Energies are O(1) J; scale so that the solvers' absolute tolerances
    # mean the same thing for any material.
    scale = 1.0 / max(statics.config.BendingStiffness(), 1e-300)

    def f(q):
        return scale * statics.Energy(q)

    def g(q):
        return scale * statics.Gradient(q)

    if X_WG is None:
        return lambda q0: scipy.optimize.minimize(
            f, q0, jac=g, method="BFGS", options={"gtol": 1e-12}
        )
    c, c_jac = _EndPoseConstraint(statics, X_WG)
    return lambda q0: scipy.optimize.minimize(
        f,
        q0,
        jac=g,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": c, "jac": c_jac}],
        options={"ftol": 1e-15, "maxiter": 1000},
    )


def _LowestStiffness(
    statics: _RodStatics, q: np.ndarray, X_WG: RigidTransform | None
) -> tuple[float, np.ndarray]:
    """The lowest stiffness [N m/rad] of the rod at the equilibrium q and
    its direction (unit joint-angle vector): the smallest eigenvalue of the
    Hessian of the Lagrangian V(q) - lambda . c(q), restricted to the
    directions that keep the end constraint (all directions for a free
    end). Negative: the equilibrium is unstable. The Hessian comes from
    forward differences of the Lagrangian's gradient."""
    n = len(q)
    if X_WG is None:

        def grad_L(x):
            return statics.Gradient(x)

        Z = np.eye(n)
    else:
        _, c_jac = _EndPoseConstraint(statics, X_WG)
        C = c_jac(q)
        multipliers, *_ = np.linalg.lstsq(C.T, statics.Gradient(q), rcond=None)

        def grad_L(x):
            return statics.Gradient(x) - c_jac(x).T @ multipliers

        # Orthonormal basis of the null space of the constraint Jacobian.
        Z = np.linalg.svd(C)[2][C.shape[0] :].T
    h = 1e-7
    g0 = grad_L(q)
    H = np.column_stack([(grad_L(q + h * e) - g0) / h for e in np.eye(n)])
    H = 0.5 * (H + H.T)
    eigenvalues, eigenvectors = np.linalg.eigh(Z.T @ H @ Z)
    return float(eigenvalues[0]), Z @ eigenvectors[:, 0]


def _CheckEndGap(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform,
    exclusion_radius: float | None,
) -> None:
    """Refuses end poses no rest shape can join: G as far from F as the rod
    is long, or G inside the exclusion sphere about F."""
    gap = float(np.linalg.norm(X_WG.translation() - X_WF.translation()))
    if gap >= config.length:
        raise RodEquilibriumError(
            f"The ends are {gap:.4g} m apart but the rod is "
            f"{config.length} m long: the grasp is out of the rod's reach. "
            "Move the grasp closer to the clamp."
        )
    if exclusion_radius is None:
        exclusion_radius = 2.0 * config.radius
        why = "the rod's diameter: the rod's two ends would overlap"
    else:
        why = "exclusion_radius"
    if gap < exclusion_radius:
        raise RodEquilibriumError(
            f"The ends are {gap:.4g} m apart: the clamp F is inside the "
            f"grasp's exclusion sphere of radius {exclusion_radius:.4g} m "
            f"({why}). Move the grasp away from the clamp."
        )


def _InitialGuess(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    q_guess: np.ndarray | None,
    n: int,
) -> np.ndarray:
    """The caller's q_guess (checked), else straight for a free end or the
    Hermite curve between the end poses."""
    if q_guess is None:
        if X_WG is None:
            q_guess = np.zeros(n)
        else:
            q_guess = RodJointPositionsForCenterline(
                config,
                _HermiteGuess(config, X_WF, X_WG),
                R_WF=X_WF.rotation(),
                R_WG=X_WG.rotation(),
            )
    q_guess = np.asarray(q_guess, dtype=float)
    if q_guess.shape != (n,):
        raise RodEquilibriumError(
            f"q_guess must have shape ({n},); got {q_guess.shape}."
        )
    return q_guess


def _EndPoseConstraint(statics: _RodStatics, X_WG: RigidTransform):
    """The equality constraint c(q) = 0 holding frame G at X_WG, and its
    Jacobian: [p_WG(q) - p_target; Gibbs vector of A = Rt^T R_WG(q)] (6,),
    Jacobian (6, n). The Gibbs vector vee(A - A^T) / (1 + tr A) =
    tan(theta / 2) k is zero only at A = I; the skew part alone,
    vee(A - A^T) / 2 = sin(theta) k, is also zero at theta = pi, and SLSQP
    did converge there (end orientation error 3.14 rad) for S-shaped
    grasps."""
    p_target = X_WG.translation()
    R_target = X_WG.rotation().matrix()

    def c(q):
        X = statics.EndPose(q)
        A = R_target.T @ X.rotation().matrix()
        gibbs = _Vee(A - A.T) / (1.0 + np.trace(A))
        return np.concatenate([X.translation() - p_target, gibbs])

    def c_jac(q):
        X = statics.EndPose(q)
        R = X.rotation().matrix()
        A = R_target.T @ R
        J = statics.EndJacobian(q)
        w = J[:3]
        # d/dt (Rt^T R) = Rt^T [w] R, one (3, 3) slice per joint angle.
        dA = np.einsum("ij,jkn,kl->iln", R_target.T, _SkewStack(w), R)
        skew = _Vee(A - A.T)
        d_skew = np.stack(
            [
                dA[2, 1] - dA[1, 2],
                dA[0, 2] - dA[2, 0],
                dA[1, 0] - dA[0, 1],
            ]
        )
        denominator = 1.0 + np.trace(A)
        d_trace = np.einsum("iin->n", dA)
        d_gibbs = (
            d_skew / denominator - np.outer(skew, d_trace) / denominator**2
        )
        return np.vstack([J[3:], d_gibbs])

    return c, c_jac


def _SkewStack(w: np.ndarray) -> np.ndarray:
    """(3, 3, n) stack of skew matrices of the columns of w (3, n)."""
    S = np.zeros((3, 3, w.shape[1]))
    S[0, 1], S[0, 2] = -w[2], w[1]
    S[1, 0], S[1, 2] = w[2], -w[0]
    S[2, 0], S[2, 1] = -w[1], w[0]
    return S


def _LoadScales(statics: _RodStatics, reaction: np.ndarray) -> np.ndarray:
    """The load scale [N m] of every rod joint, `RodModel.joints` order.

    At node i (arc length s_i = i L / N from F): the bending moment scale
    EI / L, plus the weight of the rod beyond the node times the length
    beyond it, mu g (L - s_i)^2 (with gravity; a bound on its moment), plus
    the end reaction's moment about the node, |torque| + |force| |p_G -
    p_Ni|. The node's three joints share it.
    """
    config = statics.config
    N, L = config.num_segments, config.length
    nodes = statics.rod.CalcCenterline(statics.plant, statics.context)
    beyond = L * (1.0 - np.arange(N + 1) / N)
    weight = config.MassPerLength() * 9.81 * beyond**2
    lever = np.linalg.norm(nodes[-1] - nodes, axis=1)
    moment = np.linalg.norm(reaction[:3]) + np.linalg.norm(reaction[3:]) * lever
    bending = config.youngs_modulus * config.SecondMomentOfArea() / L
    node_scale = bending + (weight if statics.gravity else 0.0) + moment
    return np.repeat(node_scale, 3)


def _VerifyEquilibrium(statics, q, X_WG, tolerance, message, lowest):
    grad = statics.Gradient(q)
    X = statics.EndPose(q)
    if X_WG is None:
        reaction = np.zeros(6)
        residual = grad
        position_error = orientation_error = 0.0
    else:
        J = statics.EndJacobian(q)
        # At rest K q - tau_g = J^T wrench: the end reaction wrench.
        reaction, *_ = np.linalg.lstsq(J.T, grad, rcond=None)
        residual = grad - J.T @ reaction
        position_error = float(
            np.linalg.norm(X.translation() - X_WG.translation())
        )
        orientation_error = float(
            (X_WG.rotation().inverse() @ X.rotation()).ToAngleAxis().angle()
        )
    scales = _LoadScales(statics, reaction)
    ratios = np.abs(residual) / scales
    worst = int(np.argmax(ratios))
    relative_residual = float(ratios[worst])
    if position_error > 1e-9 or orientation_error > 1e-8:
        raise RodEquilibriumError(
            "Rod equilibrium not reached: the rod's end is "
            f"{position_error:.3g} m and {orientation_error:.3g} rad from "
            f"the grasp pose (optimizer: {message}). Try a better q_guess "
            "or check that the grasp is reachable without kinking the rod."
        )
    if not relative_residual <= tolerance:
        joint = statics.rod.joints[worst].name()
        raise RodEquilibriumError(
            "Rod equilibrium not reached: the shape found is not at rest; "
            f"joint {joint} is left with an unbalanced torque of "
            f"{abs(residual[worst]):.3g} N m, {relative_residual:.2g} of the "
            f"load it carries ({scales[worst]:.3g} N m: bending, weight and "
            f"grasp reaction), above the tolerance {tolerance:.2g} "
            f"(optimizer: {message}). Try a better q_guess."
        )
    if lowest < -_UNSTABLE_STIFFNESS * statics.config.BendingStiffness():
        raise RodEquilibriumError(
            "Rod equilibrium not stable: every rest shape found for this "
            f"grasp is unstable (lowest stiffness {lowest:.3g} N m/rad): the "
            "rod would buckle or snap out of it. Try a q_guess near the "
            "shape you expect, or move the grasp."
        )
    statics.Set(q)
    centerline = statics.rod.CalcCenterline(statics.plant, statics.context)
    return RodEquilibriumSolution(
        q=np.array(q),
        centerline=centerline,
        X_WG=X,
        position_error=position_error,
        orientation_error=orientation_error,
        force_residual=float(np.max(np.abs(residual))),
        force_scale=float(scales[worst]),
        relative_residual=relative_residual,
        lowest_stiffness=lowest,
        end_wrench=reaction,
    )


def RodEquilibrium(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    *,
    gravity: bool = True,
) -> np.ndarray:
    """Rest centreline p_WN [m], shape (N+1, 3), for the given end poses.

    Shorthand for `SolveRodEquilibrium(...).centerline`; X_WG = None leaves
    the G end free (cantilever).
    """
    return SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity).centerline
