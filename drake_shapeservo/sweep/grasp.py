"""Grasp poses to joint angles: the inverse kinematics behind a sampled task.

A spec gives the start and target grasps as poses (Transforms with random
parts); a scenario holds joint angles (``robot.q0``, ``target.q_taught``).
``GraspIk`` turns one into the other with Drake's InverseKinematics on the
UR3's controller plant, choosing the solution nearest a seed configuration
(the base scenario's q0 for the start, the start for the target), so a task
stays on the same arm branch as its base.
"""

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    MakeUr3ControllerPlant,
)

POSITION_TOLERANCE = 1e-6
"""Largest distance between the solved and the asked grasp position, m."""
ANGLE_TOLERANCE = 1e-5
"""Largest angle between the solved and the asked grasp orientation, rad."""


class GraspUnreachableError(ShapeServoError, ValueError):
    """No joint configuration within the limits puts the grasp there."""


class GraspIk:
    """Solves grasp poses X_WG to UR3 joint angles, nearest to a seed.

    Args:
      X_WBase: pose of the UR3 base in the world.
      q_lower, q_upper: joint limits (6,), rad (the scenario's
        ``robot.JointLimits()``).
    """

    def __init__(
        self,
        *,
        X_WBase: RigidTransform,
        q_lower: np.ndarray,
        q_upper: np.ndarray,
    ):
        self._plant = MakeUr3ControllerPlant(X_WBase=X_WBase)
        self._context = self._plant.CreateDefaultContext()
        self._grasp = self._plant.GetFrameByName(GRASP_FRAME_NAME)
        self._q_lower = np.asarray(q_lower, dtype=float)
        self._q_upper = np.asarray(q_upper, dtype=float)

    def GraspPose(self, q: np.ndarray) -> RigidTransform:
        """X_WG at joint angles q (6,), rad."""
        self._plant.SetPositions(self._context, np.asarray(q, dtype=float))
        return self._grasp.CalcPoseInWorld(self._context)

    def Solve(self, X_WG: RigidTransform, q_seed: np.ndarray) -> np.ndarray:
        """Joint angles (6,) that put the grasp frame at X_WG, rad.

        Args:
          X_WG: the grasp pose asked for.
          q_seed: the configuration the solution should stay near (the
            cost is |q - q_seed|^2, and the solver starts there).

        Raises:
          GraspUnreachableError: naming the pose, when no configuration
            within the joint limits reaches it to POSITION_TOLERANCE and
            ANGLE_TOLERANCE.
        """
        q_seed = np.clip(
            np.asarray(q_seed, dtype=float), self._q_lower, self._q_upper
        )
        ik = InverseKinematics(self._plant, with_joint_limits=True)
        world = self._plant.world_frame()
        p_WG = X_WG.translation()
        ik.AddPositionConstraint(
            frameB=self._grasp,
            p_BQ=np.zeros(3),
            frameA=world,
            p_AQ_lower=p_WG - POSITION_TOLERANCE,
            p_AQ_upper=p_WG + POSITION_TOLERANCE,
        )
        ik.AddOrientationConstraint(
            frameAbar=world,
            R_AbarA=X_WG.rotation(),
            frameBbar=self._grasp,
            R_BbarB=RotationMatrix(),
            theta_bound=ANGLE_TOLERANCE,
        )
        q = ik.q()
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(self._q_lower, self._q_upper, q)
        prog.AddQuadraticErrorCost(np.eye(q.size), q_seed, q)
        prog.SetInitialGuess(q, q_seed)
        result = Solve(prog)
        q_solved = result.GetSolution(q)
        if not result.is_success() or not self._Reaches(q_solved, X_WG):
            rpy = np.rad2deg(X_WG.rotation().ToRollPitchYaw().vector())
            raise GraspUnreachableError(
                "no UR3 configuration within the joint limits puts the "
                f"grasp at p_WG = {np.round(p_WG, 4).tolist()} m, rpy "
                f"{np.round(rpy, 1).tolist()} deg (solver: "
                f"{result.get_solution_result()}); narrow the sampled "
                "grasp poses."
            )
        return q_solved

    def _Reaches(self, q: np.ndarray, X_WG: RigidTransform) -> bool:
        X_err = self.GraspPose(q).InvertAndCompose(X_WG)
        angle = X_err.rotation().ToAngleAxis().angle()
        return bool(
            np.linalg.norm(X_err.translation()) <= 2 * POSITION_TOLERANCE
            and angle <= 2 * ANGLE_TOLERANCE
            and np.all(q >= self._q_lower - 1e-9)
            and np.all(q <= self._q_upper + 1e-9)
        )
