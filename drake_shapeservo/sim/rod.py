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
`AddRodGraspWeld` welds a grasp adapter to it, whose rotational inertia
keeps SAP's weld stiff (`GRASP_ADAPTER_ROTATIONAL_INERTIA`).

Frames: segment i's body frame has its origin at node i on the centreline
and z along the segment (towards G). F: origin at the clamped end, z the
tangent into the rod. G (`rod_end_frame`): origin at the free/grasped end,
z the tangent continuing the direction F -> G.
"""

import dataclasses
import math

import numpy as np
from pydrake.geometry import Cylinder
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    DiscreteContactApproximation,
    MultibodyPlant,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    Frame,
    ModelInstanceIndex,
    MultibodyConstraintId,
    RevoluteJoint,
    RevoluteSpring,
    RigidBody,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.framework import Context

# The rod's pure mechanics (kinematics, statics) live in mechanics/, one
# layer below control, so that a controller can use the model; the names
# are re-exported here for the plant's users (docs/design.md 1, 3).
from drake_shapeservo.mechanics.rod_kinematics import (
    END_BODY_MASS_FRACTION,
    RodJointPositionsForCenterline,
    RodJointStiffnesses,
    RodModelError,
)
from drake_shapeservo.mechanics.rod_statics import (
    DEFAULT_EQUILIBRIUM_TOLERANCE,
    RodEquilibrium,
    RodEquilibriumError,
    RodEquilibriumSolution,
    SolveRodEquilibrium,
)
from drake_shapeservo.scenario.rod import RodConfig, RodConfigError

__all__ = [
    "DEFAULT_EQUILIBRIUM_TOLERANCE",
    "AddRod",
    "AddRodGraspWeld",
    "RodEquilibrium",
    "RodEquilibriumError",
    "RodEquilibriumSolution",
    "RodJointDampings",
    "RodJointPositionsForCenterline",
    "RodJointStiffnesses",
    "RodModel",
    "RodModelError",
    "SolveRodEquilibrium",
]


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
    m_end = END_BODY_MASS_FRACTION * M_segment.get_mass()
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


GRASP_ADAPTER_ROTATIONAL_INERTIA = 2.0e-3
"""Rotational inertia [kg m^2] about G of the grasp adapter (isotropic).

SAP makes a weld near-rigid with a regularisation proportional to the
held bodies' mobility (its Delassus estimate, one number for all six
equations of the weld, so rotational mobility softens translation too;
beta = 0.1, not exposed in pydrake 1.51.1) and to h^2. The rod's end body
has ~1e-10 kg m^2 of its own; what resists its rotation is node N's
implicit joint damping, h d = h tau 2 k_b (7.8e-5 kg m^2 for a 6 mm rod
at h = 2 ms). So the weld gave in proportion to the end reaction: 7.5 mm
under 73 N (shape-30 task 13 held at its taught q; the 1 cm a closed loop
reached there is that: 10 mm under 94 N), 2.1 mm under 108 N (the
default rod pulled to a 0.9 L chord, world-fixed grasp), and it halved
with h. The end body's mass hardly mattered (1000 times heavier: 2.1 ->
1.96 mm); rotational inertia at G does: 1e-4 / 1e-3 / 1e-2 kg m^2 gave
3.0 / 0.60 / 0.10 mm at task 13. With 2e-3 kg m^2: 0.35 mm there, 0.41 mm
for the default rod at 108 N, 0.07 mm at paper_bend (was 0.32 mm).

The adapter is welded to the end body by a tree weld (exact), its centre
of mass at G, and has the end body's mass (milligrams: its weight is
below 1e-4 N), so neither the rod's rest shape (a load on a held end
only changes the grasp's reaction) nor the UR3's holding torques change
(tests/test_grasp_weld.py). Dynamically it is part of the gripper, +2e-3
kg m^2 about G (the wrist's own is ~5e-4 kg m^2 about the last axis; the
servos are overdamped, their pole kp / kd unchanged): paper_bend's loop
converges at 4.50 s instead of 4.63 s, its final errors within 0.06 mm
and 0.004 deg of before. docs/design.md 3, 7.
"""


def _AddGraspAdapter(plant: MultibodyPlant, rod_model: RodModel) -> RigidBody:
    """Welds the grasp adapter (GRASP_ADAPTER_ROTATIONAL_INERTIA) to the
    rod's end body, its centre of mass at G."""
    m = rod_model.end_body.default_mass()
    g = GRASP_ADAPTER_ROTATIONAL_INERTIA / m  # unit inertia [m^2]
    adapter = plant.AddRigidBody(
        f"{rod_model.end_body.name()}_grasp_adapter",
        rod_model.model_instance,
        SpatialInertia(m, np.zeros(3), UnitInertia(g, g, g)),
    )
    plant.WeldFrames(
        rod_model.end_body.body_frame(), adapter.body_frame(), RigidTransform()
    )
    return adapter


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
            A grasp adapter (`GRASP_ADAPTER_ROTATIONAL_INERTIA`) is welded
            to the rod's end body first, so that the SAP weld holds.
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
    _AddGraspAdapter(plant, rod_model)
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
