"""The rest shape's Jacobian with respect to the grasp pose (docs/design.md
3, The shape Jacobian).

At a rest shape q* of the rod held at X_WG, with the end wrench w = [tau;
f] the grasp applies (in W, at G), the statics read

    F(q, w) = K q - tau_g(q) - J_G(q)^T w = 0,      X_WG(q) = X_WG*,

J_G the (6 x n) Jacobian of G's spatial velocity [w_WG; v_WG] in W. Moving
the grasp with the twist V = [w; v] (spatial velocity of G in W, angular
first, v at G's origin: the controller's `V_WE` convention, docs/design.md
Conventions) and differentiating both equations (implicit function theorem):

    [ S   -J_G^T ] [ dq ]   [ 0 ]
    [ J_G   0    ] [ dw ] = [ V ],      S = dF/dq at fixed w,

S the rod's stiffness under its load: K, minus the change of the gravity
and end-wrench moments about every joint as the rod turns. S is analytic
here (`CalcRodLoadedStiffness`); the system is solved once for the six
unit twists. The M centreline points' Jacobian (`rod_kinematics`) then
maps dq to the (3 M x 6) shape Jacobian.

On the null space of J_G, S is also the Hessian of the Newton steps that
solve the statics (`rod_statics`): `rod_statics.TrackRodEquilibrium`
follows a rest shape to a nearby grasp in a few of them (no SLSQP), so
that a controller can keep the rest shape, and with it this Jacobian,
current every frame.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform

from drake_shapeservo.mechanics.rod_kinematics import (
    GRAVITY_W,
    CalcCenterlinePointJacobian,
    CalcCenterlinePoints,
    CalcRodEndJacobian,
    CalcRodKinematics,
    CenterlineArcLengths,
    RodModelError,
)
from drake_shapeservo.mechanics.rod_statics import (
    RodEquilibriumSolution,
)
from drake_shapeservo.mechanics.rod_stiffness import (
    CalcRodLoadedStiffness,
)
from drake_shapeservo.scenario.rod import RodConfig

__all__ = [
    "DEFAULT_NUM_CENTERLINE_POINTS",
    "CalcRestShapeDerivatives",
    "CalcRodLoadedStiffness",
    "CalcRodShapeJacobian",
    "RodShapeJacobian",
    "SingularRestShapeError",
]

_MOVED_TO_ROD_STATICS = ("TrackRodEquilibrium",)
"""Names this module exported until they moved to rod_statics: still
importable from here, with a DeprecationWarning, until version 0.2.0."""


def __getattr__(name: str):
    # PEP 562: only names not defined here reach this; the moved ones are
    # looked up in rod_statics at the call, so they are the same objects.
    if name in _MOVED_TO_ROD_STATICS:
        import warnings

        from drake_shapeservo.mechanics import rod_statics

        warnings.warn(
            f"drake_shapeservo.mechanics.shape_jacobian.{name} moved to "
            f"drake_shapeservo.mechanics.rod_statics.{name}; import it from "
            "there (this alias goes in 0.2.0).",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(rod_statics, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


DEFAULT_NUM_CENTERLINE_POINTS = 10
"""M, the centreline points of the shape Jacobian (issue 11's default)."""


class SingularRestShapeError(RodModelError):
    """The rest shape's statics cannot be differentiated (the KKT matrix is
    singular: the rod is at a bifurcation, or its end Jacobian has lost
    rank)."""


@dataclasses.dataclass(frozen=True)
class RodShapeJacobian:
    """The derivatives of a rest shape with respect to the grasp twist.

    The twist V = [w_WG; v_WG] (6,) is G's spatial velocity in W, angular
    velocity [rad/s] first, then the velocity [m/s] of G's origin.

    Attributes:
        arc_lengths: s_k = k L / M [m], k = 1 ... M: the points, F (fixed)
            excluded, G the last one.
        p_WP: The points at the rest shape [m], shape (M, 3).
        J: d p_WP / d V, (3 M, 6), the points stacked (x, y, z of point 1,
            then point 2, ...); angular columns in m/rad, linear in m/m.
        dq_dV: d q* / d V [rad per unit twist], (3 (N+1), 6).
        dwrench_dV: d w / d V, (6, 6), of the end wrench [tau; f] in W
            that the grasp applies to the rod (`RodEquilibriumSolution.
            end_wrench`).
    """

    arc_lengths: np.ndarray
    p_WP: np.ndarray
    J: np.ndarray
    dq_dV: np.ndarray
    dwrench_dV: np.ndarray


def CalcRestShapeDerivatives(
    config: RodConfig,
    X_WF: RigidTransform,
    q: np.ndarray,
    end_wrench: np.ndarray,
    *,
    gravity: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """d q* / d V (n, 6) and d w / d V (6, 6) at a rest shape (the KKT
    system in the module docstring).

    Args:
        config: The rod.
        X_WF: Pose of the clamp frame F in W.
        q: Rest joint angles [rad] (`RodEquilibriumSolution.q`).
        end_wrench: Its end wrench [tau; f] in W
            (`RodEquilibriumSolution.end_wrench`).
        gravity: Whether gravity acts (as in the solve).

    Raises:
        SingularRestShapeError: The KKT matrix is singular.
    """
    kinematics = CalcRodKinematics(config, X_WF, q)
    return _RestShapeDerivatives(config, kinematics, end_wrench, gravity)


# The KKT matrix (rows equilibrated) is refused as singular above this
# 1-norm condition number; well-posed rest shapes of the default rod
# measure 1e4 to 1e6.
_MAX_KKT_CONDITION = 1e12


def _RestShapeDerivatives(config, kinematics, end_wrench, gravity):
    g_W = GRAVITY_W if gravity else np.zeros(3)
    S = CalcRodLoadedStiffness(config, kinematics, end_wrench, g_W)
    J_G = CalcRodEndJacobian(kinematics)
    inverse, row_scale = _KktInverse(S, J_G)
    n = S.shape[0]
    # The right-hand side is [0; I6]: the last six columns, row-scaled.
    solution = inverse[:, n:] * row_scale[n:][None, :]
    return solution[:n], solution[n:]


def _KktInverse(S, J_G):
    """(inverse of the row-equilibrated KKT matrix, the row scales).

    Raises:
        SingularRestShapeError: The KKT matrix is singular.
    """
    n = S.shape[0]
    kkt = np.zeros((n + 6, n + 6))
    kkt[:n, :n] = S
    kkt[:n, n:] = -J_G.T
    kkt[n:, :n] = J_G
    # Joint rows in N m, end rows in m or rad: equilibrate the rows so
    # that the condition number measures the geometry, not the units.
    row_max = np.abs(kkt).max(axis=1)
    condition = np.inf
    if np.all(row_max > 0.0):
        row_scale = 1.0 / row_max
        kkt *= row_scale[:, None]
        try:
            inverse = np.linalg.inv(kkt)
            condition = np.linalg.norm(kkt, 1) * np.linalg.norm(inverse, 1)
        except np.linalg.LinAlgError:
            pass
    if not condition <= _MAX_KKT_CONDITION:
        raise SingularRestShapeError(
            "The rest shape's statics are singular (KKT condition number "
            f"{condition:.3g}): the rod is at a bifurcation or its end "
            "cannot move in every direction. Move the grasp away from "
            "this pose."
        )
    return inverse, row_scale


def CalcRodShapeJacobian(
    config: RodConfig,
    X_WF: RigidTransform,
    solution: RodEquilibriumSolution,
    *,
    gravity: bool = True,
    num_points: int = DEFAULT_NUM_CENTERLINE_POINTS,
) -> RodShapeJacobian:
    """The (3 M x 6) Jacobian of M centreline points with respect to the
    grasp twist, at a rest shape (implicit function theorem; no solve).

    Args:
        config: The rod (as solved).
        X_WF: Pose of the clamp frame F in W (as solved).
        solution: A rest shape from `SolveRodEquilibrium` with a held end.
        gravity: Whether gravity acts (as in the solve).
        num_points: M, points at s_k = k L / M, k = 1 ... M.

    Returns:
        The points, their Jacobian and the rest shape's derivatives.

    Raises:
        RodModelError: num_points is not a positive integer.
        SingularRestShapeError: The rest shape cannot be differentiated.
    """
    s = CenterlineArcLengths(config, num_points)
    kinematics = CalcRodKinematics(config, X_WF, solution.q)
    dq_dV, dwrench_dV = _RestShapeDerivatives(
        config, kinematics, solution.end_wrench, gravity
    )
    P = CalcCenterlinePointJacobian(config, kinematics, s)
    return RodShapeJacobian(
        arc_lengths=s,
        p_WP=CalcCenterlinePoints(config, kinematics, s),
        J=P @ dq_dV,
        dq_dV=dq_dV,
        dwrench_dV=dwrench_dV,
    )
