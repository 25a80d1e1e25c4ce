"""The joint torques a UR3 needs to hold a task's pose: part of its validity.

At joint positions q the arm, at rest, must carry its own weight and the
grasped rod's push on the gripper. With tau_g(q) the arm's gravity
generalized forces (Drake's CalcGravityGeneralizedForces on the controller
plant, gripper included) and w = [torque; force] the wrench the grasp
applies to the rod at G (in W; the rod's rest shape,
`RodEquilibriumSolution.end_wrench`), the rod pushes back with -w, and the
actuators must apply

    u = -tau_g(q) + J_G(q)^T w,

J_G the arm's spatial velocity Jacobian of the grasp frame at its origin,
expressed in W (rows [w; v], matching [torque; force]). The task is valid
only if |u_i| stays within the UR3's rated torque of every joint
(`UR3_JOINT_EFFORT_LIMITS`, docs/design.md 3): a stiff rod bent tight can
ask more of the wrists than their 12 N m.
"""

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    UR3_JOINT_EFFORT_LIMITS,
    UR3_JOINT_NAMES,
    UR3_NUM_JOINTS,
    MakeUr3ControllerPlant,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.faults import TrueClampPose
from drake_shapeservo.sim.rod import SolveRodEquilibrium


class HoldingTorqueError(ShapeServoError, ValueError):
    """A pose asks more torque of a UR3 joint than the joint is rated for.

    Attributes:
        joint: the joint's name.
        torque: the torque needed there, N m (signed).
        rating: the joint's rated torque, N m.
    """

    def __init__(
        self, message: str, *, joint: str, torque: float, rating: float
    ):
        super().__init__(message)
        self.joint = joint
        self.torque = torque
        self.rating = rating


@dc.dataclass(frozen=True)
class HoldingTorques:
    """The static joint torques that hold the UR3 at q, rod grasped.

    Attributes:
        q: the UR3's joint positions (6,), rad.
        torques: u = gravity + rod (6,), N m: what the actuators apply.
        gravity: -tau_g(q) (6,), N m: the part holding the arm's weight.
        rod: J_G^T w (6,), N m: the part holding the rod's push.
        end_wrench: w (6,), [N m, N]: the wrench the grasp applies to the
            rod at G in W.
        ratios: |torques| / the rated torques (6,).
    """

    q: np.ndarray
    torques: np.ndarray
    gravity: np.ndarray
    rod: np.ndarray
    end_wrench: np.ndarray
    ratios: np.ndarray

    def max_ratio(self) -> float:
        """The largest |torque| / rating over the joints."""
        return float(np.max(self.ratios))

    def worst_joint(self) -> str:
        """The name of the joint with the largest ratio."""
        return UR3_JOINT_NAMES[int(np.argmax(self.ratios))]


def CalcHoldingTorques(
    scenario: Scenario,
    q: np.ndarray,
    *,
    end_wrench: np.ndarray | None = None,
) -> HoldingTorques:
    """The static joint torques that hold the UR3 at q with the rod grasped.

    A pure function of the scenario (robot base, gravity, rod, clamp) and q.

    Args:
        scenario: the set-up.
        q: UR3 joint positions (6,), rad.
        end_wrench: the wrench [N m, N] the grasp applies to the rod at G in
            W, if already known (`RodEquilibriumSolution.end_wrench` of the
            rest shape with G at the grasp pose for q); None solves the
            rod's rest shape here.

    Returns:
        The torques, their parts and their ratios to the ratings.

    Raises:
        RodEquilibriumError: (end_wrench None) the rod has no rest shape
            with its end at the grasp pose for q.
    """
    q = np.asarray(q, dtype=float).reshape(UR3_NUM_JOINTS)
    plant = MakeUr3ControllerPlant(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue()
    )
    if not scenario.gravity:
        plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    frame_G = plant.GetFrameByName(GRASP_FRAME_NAME)
    if end_wrench is None:
        X_WG = plant.CalcRelativeTransform(
            context, plant.world_frame(), frame_G
        )
        end_wrench = SolveRodEquilibrium(
            scenario.rod,
            scenario.X_WF.GetDeterministicValue(),
            X_WG,
            gravity=scenario.gravity,
        ).end_wrench
    end_wrench = np.asarray(end_wrench, dtype=float).reshape(6)
    J_G = plant.CalcJacobianSpatialVelocity(
        context,
        JacobianWrtVariable.kV,
        frame_G,
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    gravity = -plant.CalcGravityGeneralizedForces(context)
    rod = J_G.T @ end_wrench
    torques = gravity + rod
    return HoldingTorques(
        q=q,
        torques=torques,
        gravity=gravity,
        rod=rod,
        end_wrench=end_wrench,
        ratios=np.abs(torques) / UR3_JOINT_EFFORT_LIMITS,
    )


def CalcTrueHoldingTorques(scenario: Scenario, q: np.ndarray) -> HoldingTorques:
    """The holding torques at q as the simulated station has them.

    `CalcHoldingTorques` with the rod's rest shape solved between the
    clamp where it truly is (sim.faults.TrueClampPose: X_WF moved by
    ``faults.clamp_position_error``) and the grasp pose for q, the rest
    shape `sim.station.MakeSimulatedStation` builds and checks (there at
    robot.q0; a taught target's measurement builds it at q_taught). A
    sweep's sampling calls it to keep only tasks the UR3 can hold.

    Raises:
        RodEquilibriumError: the rod has no rest shape with its end at the
            grasp pose for q.
    """
    q = np.asarray(q, dtype=float).reshape(UR3_NUM_JOINTS)
    plant = MakeUr3ControllerPlant(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue()
    )
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WG = plant.CalcRelativeTransform(
        context, plant.world_frame(), plant.GetFrameByName(GRASP_FRAME_NAME)
    )
    rest = SolveRodEquilibrium(
        scenario.rod,
        TrueClampPose(scenario),
        X_WG,
        gravity=scenario.gravity,
    )
    return CalcHoldingTorques(scenario, q, end_wrench=rest.end_wrench)


def CheckHoldingTorques(
    scenario: Scenario,
    q: np.ndarray,
    *,
    end_wrench: np.ndarray | None = None,
    where: str = "q",
) -> float:
    """Refuses a pose whose holding torques exceed a UR3 joint's rating.

    Args:
        scenario: the set-up.
        q: UR3 joint positions (6,), rad.
        end_wrench: as for `CalcHoldingTorques`.
        where: how the message names the pose (e.g. "robot.q0").

    Returns:
        The largest ratio of holding torque to rated torque (<= 1).

    Raises:
        HoldingTorqueError: a joint would need more than its rated torque;
            the message names the joint, the torque and the rating.
        RodEquilibriumError: as for `CalcHoldingTorques`.
    """
    dut = CalcHoldingTorques(scenario, q, end_wrench=end_wrench)
    if dut.max_ratio() <= 1.0:
        return dut.max_ratio()
    k = int(np.argmax(dut.ratios))
    joint, torque = UR3_JOINT_NAMES[k], float(dut.torques[k])
    rating = float(UR3_JOINT_EFFORT_LIMITS[k])
    raise HoldingTorqueError(
        f"scenario '{scenario.name}': holding the arm at {where} = "
        f"{np.round(dut.q, 3).tolist()} rad needs {abs(torque):.1f} N m at "
        f"{joint}, rated {rating:g} N m "
        f"({dut.ratios[k]:.2f} times its rating; the rod's push "
        f"{abs(dut.rod[k]):.1f} N m, the arm's weight "
        f"{abs(dut.gravity[k]):.1f} N m). A UR3 cannot hold this pose: use "
        "a softer or thinner rod, bend it less, or move the grasp.",
        joint=joint,
        torque=torque,
        rating=rating,
    )
