"""Inverse kinematics of the UR3's grasp frame: joint angles for a pose.

A user says where the gripper should be, ``X_WG`` (the pose of the grasp
frame G, ``grasp`` in the model, in the world W); :class:`Ur3GraspIk` finds
the six joint angles that put it there, within the joint limits and nearest
to a seed configuration.

The solve is Drake's ``InverseKinematics`` on the controller plant
(:func:`~drake_shapeservo.robot.ur3.MakeUr3ControllerPlant`): G's origin is
constrained to the desired position, its orientation to the desired one
(``theta_bound`` 0), the joints to their limits, and the cost is
``|q - q_seed|^2`` with the seed as the initial guess, so the local solver
settles on the configuration (elbow, wrist and shoulder branch, and the
multiple of 2 pi of each joint) nearest the seed. The trace-based orientation
constraint is degenerate at theta = 0 (the solver stops about 1e-2 deg short),
so the solution is then polished with a few Gauss-Newton steps on the pose
error, which converge quadratically from there. Only if the seeded solve
fails are random restarts tried (a fixed generator: the answer is
deterministic), keeping the accepted solution nearest the seed.

When no configuration is accepted, the pose is taken as unreachable and the
best attempt, the minimiser of ``|p error|^2 + (ORIENTATION_LENGTH *
angle)^2`` over the same starts, says how far off it stays.

Frames: W the world, B the UR3 base (``base_link``, at ``X_WBase``), G the
grasp frame (E in :mod:`drake_shapeservo.robot.ur3`: origin at the grasped
rod end, +z along the rod's tangent), S the shoulder point.
"""

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ur3 import (
    GRASP_DEPTH,
    GRASP_FRAME_NAME,
    UR3_GRASP_REACH,
    UR3_JOINT_POSITION_LIMITS,
    UR3_NUM_JOINTS,
    UR3_REACH,
    UR3_SHOULDER_POSITION,
    MakeUr3ControllerPlant,
    Ur3ConfigurationError,
)

IK_POSITION_TOLERANCE = 1e-6
"""Largest position error |p_WG(q) - p_WG_desired| of an accepted IK
solution, m (polished solutions are at about 1e-12 m)."""

IK_ORIENTATION_TOLERANCE = 1e-6
"""Largest orientation error (angle of R_WG(q)^T R_WG_desired) of an
accepted IK solution, rad (about 6e-5 deg)."""

IK_NUM_RESTARTS = 12
"""Random initial guesses tried when the seeded solve fails."""

IK_RESTART_SEED = 0
"""Seed of the restarts' random generator: a pose always resolves to the
same joints, whatever the scenario's own seed."""

ORIENTATION_LENGTH = 0.1
"""Length that weighs an orientation error against a position error in the
best attempt at an unreachable pose, m/rad: 1 rad counts as 0.1 m."""

_POLISH_ITERATIONS = 8
_POLISH_DONE = 1e-13
# Polishing is a local refinement of a solve that nearly converged, never a
# second search: it starts only this close to the pose (m, rad).
_POLISH_FROM_POSITION = 1e-3
_POLISH_FROM_ORIENTATION = 1e-2


class Ur3IkError(ShapeServoError, ValueError):
    """No joint configuration within the limits puts G at the given pose.

    Attributes:
        best: The best attempt (an :class:`IkSolution`): how far from the
            pose the arm still stays, position (m) and orientation (rad).
    """

    def __init__(self, message: str, *, best: "IkSolution"):
        super().__init__(message)
        self.best = best


@dc.dataclass(frozen=True)
class IkSolution:
    """A joint configuration and how well it attains the desired pose.

    Attributes:
        q: The six joint angles, rad.
        position_error: |p_WG(q) - p_WG_desired|, m.
        orientation_error: The angle of R_WG(q)^T R_WG_desired, rad.
    """

    q: np.ndarray
    position_error: float
    orientation_error: float

    def IsAccepted(self) -> bool:
        """Whether both errors are within the IK tolerances."""
        return (
            self.position_error <= IK_POSITION_TOLERANCE
            and self.orientation_error <= IK_ORIENTATION_TOLERANCE
        )


def _CheckLimits(q_lower, q_upper) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array(
        UR3_JOINT_POSITION_LIMITS[0] if q_lower is None else q_lower, float
    )
    hi = np.array(
        UR3_JOINT_POSITION_LIMITS[1] if q_upper is None else q_upper, float
    )
    n = UR3_NUM_JOINTS
    if lo.shape != (n,) or hi.shape != (n,):
        raise Ur3ConfigurationError(
            f"q_lower and q_upper must each have shape ({n},), got "
            f"{lo.shape} and {hi.shape}."
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise Ur3ConfigurationError(
            f"Joint limits must be finite, got {lo} and {hi}."
        )
    if not np.all(lo < hi):
        raise Ur3ConfigurationError(
            f"Every lower joint limit must be below the upper one, got "
            f"q_lower={lo} and q_upper={hi}."
        )
    return lo, hi


class Ur3GraspIk:
    """Joint angles that put the UR3's grasp frame G at a pose X_WG.

    Holds its own controller plant (arm and gripper, base at ``X_WBase``)
    and a context for forward kinematics; it is not a System and not
    thread-safe.

    Args:
        X_WBase: Pose of the UR3 base frame in the world; None means the
            identity.
        q_lower: Lower joint limits (6,), rad; None means the UR3's own.
        q_upper: Upper joint limits (6,), rad; None means the UR3's own.

    Raises:
        Ur3ConfigurationError: If the limits are not six finite numbers each
            with every lower limit below its upper one.
    """

    def __init__(
        self,
        *,
        X_WBase: RigidTransform | None = None,
        q_lower=None,
        q_upper=None,
    ):
        self._q_lower, self._q_upper = _CheckLimits(q_lower, q_upper)
        self._X_WBase = RigidTransform() if X_WBase is None else X_WBase
        self._plant = MakeUr3ControllerPlant(X_WBase=self._X_WBase)
        self._context = self._plant.CreateDefaultContext()
        self._frame_G = self._plant.GetFrameByName(GRASP_FRAME_NAME)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint limits the solutions respect, rad."""
        return self._q_lower.copy(), self._q_upper.copy()

    def CalcX_WG(self, q) -> RigidTransform:
        """Forward kinematics: the pose of G in W at joint angles q (rad).

        Raises:
            Ur3ConfigurationError: If q is not six finite numbers.
        """
        self._plant.SetPositions(self._context, self._CheckQ(q, "q"))
        return self._plant.CalcRelativeTransform(
            self._context, self._plant.world_frame(), self._frame_G
        )

    def Solve(self, X_WG: RigidTransform, *, q_seed) -> np.ndarray:
        """The joint angles nearest ``q_seed`` that put G at ``X_WG``.

        Nearest as a local solver finds it: the minimum of |q - q_seed|
        reached from the seed (or, if the seeded solve fails, the nearest of
        those reached from the restarts).

        Args:
            X_WG: The desired pose of the grasp frame G in the world.
            q_seed: Six joint angles, rad: the initial guess, and the
                configuration the solution is nearest to.

        Returns:
            q (6,), rad, within the joint limits, with G within
            IK_POSITION_TOLERANCE and IK_ORIENTATION_TOLERANCE of X_WG.

        Raises:
            Ur3IkError: If no such q is found; the message says how far the
                best attempt stays from X_WG and how far the UR3 reaches.
            Ur3ConfigurationError: If q_seed is not six finite numbers.
        """
        if not isinstance(X_WG, RigidTransform):
            raise Ur3ConfigurationError(
                f"X_WG must be a RigidTransform, got {type(X_WG).__name__}."
            )
        q_seed = self._CheckQ(q_seed, "q_seed")
        guess = np.clip(q_seed, self._q_lower, self._q_upper)
        accepted = self._SolveConstrained(X_WG, q_seed, guess)
        if accepted is not None:
            return accepted.q
        starts = self._RestartGuesses()
        candidates = [
            c
            for c in (self._SolveConstrained(X_WG, q_seed, g) for g in starts)
            if c is not None
        ]
        if candidates:
            return min(candidates, key=lambda c: np.linalg.norm(c.q - q_seed)).q
        best = self._BestAttempt(X_WG, [guess, *starts])
        # A least-squares minimum at zero error is a solution too.
        if best.IsAccepted():
            return best.q
        raise Ur3IkError(self._UnreachableMessage(X_WG, best), best=best)

    def _CheckQ(self, q, name: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (UR3_NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise Ur3ConfigurationError(
                f"{name} must be {UR3_NUM_JOINTS} finite joint angles in "
                f"radians, got {q}."
            )
        return q

    def _Evaluate(self, q, X_WG: RigidTransform) -> IkSolution:
        X = self.CalcX_WG(q)
        angle = (
            RotationMatrix(X.rotation().inverse() @ X_WG.rotation())
            .ToAngleAxis()
            .angle()
        )
        return IkSolution(
            q=np.array(q, dtype=float),
            position_error=float(
                np.linalg.norm(X.translation() - X_WG.translation())
            ),
            orientation_error=float(abs(angle)),
        )

    def _NewProgram(self, guess):
        ik = InverseKinematics(self._plant, with_joint_limits=False)
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(self._q_lower, self._q_upper, ik.q())
        prog.SetInitialGuess(ik.q(), guess)
        return ik, prog

    def _SolveConstrained(self, X_WG, q_seed, guess) -> IkSolution | None:
        ik, prog = self._NewProgram(guess)
        W = self._plant.world_frame()
        p = X_WG.translation()
        ik.AddPositionConstraint(self._frame_G, np.zeros(3), W, p, p)
        ik.AddOrientationConstraint(
            W, X_WG.rotation(), self._frame_G, RotationMatrix(), 0.0
        )
        prog.AddQuadraticErrorCost(np.eye(UR3_NUM_JOINTS), q_seed, ik.q())
        result = Solve(prog)
        # The solver's success flag is not trusted either way: a solve that
        # stalls on the degenerate orientation constraint is often a few
        # polish steps from exact, and success is judged by the pose.
        solution = self._Polish(result.GetSolution(ik.q()), X_WG)
        return solution if solution.IsAccepted() else None

    def _Polish(self, q, X_WG: RigidTransform) -> IkSolution:
        """Gauss-Newton steps on the pose error, kept within the limits,
        from a solver's result that is already close to X_WG."""
        q = np.clip(q, self._q_lower, self._q_upper)
        start = self._Evaluate(q, X_WG)
        if (
            start.position_error > _POLISH_FROM_POSITION
            or start.orientation_error > _POLISH_FROM_ORIENTATION
        ):
            return start
        W = self._plant.world_frame()
        for _ in range(_POLISH_ITERATIONS):
            X = self.CalcX_WG(q)
            aa = RotationMatrix(
                X_WG.rotation() @ X.rotation().inverse()
            ).ToAngleAxis()
            error = np.concatenate(
                [aa.angle() * aa.axis(), X_WG.translation() - X.translation()]
            )
            if np.linalg.norm(error) < _POLISH_DONE:
                break
            J = self._plant.CalcJacobianSpatialVelocity(
                self._context,
                JacobianWrtVariable.kQDot,
                self._frame_G,
                np.zeros(3),
                W,
                W,
            )
            dq = np.linalg.lstsq(J, error, rcond=1e-9)[0]
            q = np.clip(q + dq, self._q_lower, self._q_upper)
        return self._Evaluate(q, X_WG)

    def _RestartGuesses(self) -> list[np.ndarray]:
        rng = np.random.default_rng(IK_RESTART_SEED)
        return [
            rng.uniform(self._q_lower, self._q_upper)
            for _ in range(IK_NUM_RESTARTS)
        ]

    def _BestAttempt(self, X_WG, guesses) -> IkSolution:
        """The least-squares attempt: smallest weighted pose error."""

        def weighted(s: IkSolution) -> float:
            return (
                s.position_error**2
                + (ORIENTATION_LENGTH * s.orientation_error) ** 2
            )

        attempts = []
        W = self._plant.world_frame()
        for guess in guesses:
            ik, prog = self._NewProgram(guess)
            ik.AddPositionCost(
                W, X_WG.translation(), self._frame_G, np.zeros(3), np.eye(3)
            )
            # c (1 - cos theta) ~ (c / 2) theta^2 for small theta.
            ik.AddOrientationCost(
                W,
                X_WG.rotation(),
                self._frame_G,
                RotationMatrix(),
                2 * ORIENTATION_LENGTH**2,
            )
            result = Solve(prog)
            attempts.append(self._Polish(result.GetSolution(ik.q()), X_WG))
        return min(attempts, key=weighted)

    def _UnreachableMessage(self, X_WG, best: IkSolution) -> str:
        p_WS = self._X_WBase.multiply(UR3_SHOULDER_POSITION)
        distance = np.linalg.norm(X_WG.translation() - p_WS)
        return (
            f"the UR3 cannot put its grasp frame G at p_WG = "
            f"{np.round(X_WG.translation(), 4).tolist()} m with that "
            f"orientation within the joint limits: the best attempt (q = "
            f"{np.round(best.q, 4).tolist()} rad) stays "
            f"{best.position_error:.4f} m and "
            f"{np.rad2deg(best.orientation_error):.2f} deg away. The pose is "
            f"{distance:.3f} m from the shoulder (p_WS = "
            f"{np.round(p_WS, 4).tolist()} m); the UR3 reaches "
            f"{UR3_REACH:.2f} m from it to the flange, "
            f"{UR3_GRASP_REACH:.2f} m to G with the gripper's "
            f"{GRASP_DEPTH:.2f} m. Move the pose closer to the shoulder, "
            "turn it so that the wrist can follow, or widen the joint limits."
        )
