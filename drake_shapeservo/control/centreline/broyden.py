"""Online Jacobian estimates from measured point motions (docs/design.md
2.5): Broyden's rank-one update, its model-anchored variant, and the
finite-difference start of the model-free one (Lagneau et al., RA-L'20).

Twists mix units (rad, m), so the updates measure a grasp displacement
``dx = [dtheta; dp]`` with the weight W = diag(l, l, l, 1, 1, 1), l a
length (the rod's): a turn of 1 rad counts as a motion of l. Broyden's
update is the smallest change of J, in the Frobenius norm of ``dJ W^-1``,
that makes J reproduce the measured motion (the secant condition
``J dx = ds``):

    J <- J + (ds - J dx) (W^2 dx)^T / (dx^T W^2 dx).

Pure numpy; poses as pydrake RigidTransforms.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.centreline.law import TwistHoldBasis


class BroydenInputError(ShapeServoError, ValueError):
    """Malformed arguments of a Jacobian update (shapes, lengths)."""


def _Weights(length_scale: float) -> np.ndarray:
    if not (np.isfinite(length_scale) and length_scale > 0):
        raise BroydenInputError(
            f"length_scale must be finite and > 0 [m], got {length_scale}."
        )
    return np.array([length_scale] * 3 + [1.0] * 3)


def TwistDisplacement(X_old: RigidTransform, X_new: RigidTransform):
    """The displacement [dtheta (3) rad; dp (3) m] in W from X_old to X_new:
    the rotation vector of ``R_new R_old^T`` and the change of the origin
    (the twist that moves X_old to X_new in unit time)."""
    turn = (X_new.rotation() @ X_old.rotation().inverse()).ToAngleAxis()
    return np.concatenate(
        [turn.angle() * turn.axis(), X_new.translation() - X_old.translation()]
    )


def InterpolatePose(
    X_a: RigidTransform, X_b: RigidTransform, fraction: float
) -> RigidTransform:
    """The pose a ``fraction`` in [0, 1] of the way from X_a to X_b: the
    origin on the straight line, the orientation turned that share of the
    rotation ``R_b R_a^T`` about its axis (a constant twist's pose)."""
    turn = (X_b.rotation() @ X_a.rotation().inverse()).ToAngleAxis()
    partial = RotationMatrix(AngleAxis(fraction * turn.angle(), turn.axis()))
    return RigidTransform(
        partial @ X_a.rotation(),
        X_a.translation() + fraction * (X_b.translation() - X_a.translation()),
    )


def MotionNorm(dx, *, length_scale: float) -> float:
    """``|W dx|`` = sqrt(l^2 |dtheta|^2 + |dp|^2) [m]."""
    return float(np.linalg.norm(_Weights(length_scale) * np.asarray(dx)))


def _Checked(J, dx, ds):
    J = np.asarray(J, dtype=float)
    dx = np.asarray(dx, dtype=float).reshape(-1)
    ds = np.asarray(ds, dtype=float).reshape(-1)
    if J.ndim != 2 or J.shape[1] != NUM_TWIST or dx.shape != (NUM_TWIST,):
        raise BroydenInputError(
            f"J must be (3 M, {NUM_TWIST}) and dx ({NUM_TWIST},); got "
            f"{J.shape} and {dx.shape}."
        )
    if ds.shape != (J.shape[0],):
        raise BroydenInputError(
            f"ds must have {J.shape[0]} entries (J's rows), got {ds.shape}."
        )
    return J, dx, ds


def BroydenUpdate(J, dx, ds, *, length_scale: float) -> np.ndarray:
    """Broyden's rank-one update of the module docstring.

    Args:
        J: (3 M, 6) the current estimate.
        dx: (6,) the grasp displacement ``[dtheta; dp]`` (TwistDisplacement).
        ds: (3 M,) the measured change of the stacked points [m].
        length_scale: l [m] of the weight W.

    Returns:
        The updated (3 M, 6) estimate (a new array); J itself when dx = 0.
    """
    J, dx, ds = _Checked(J, dx, ds)
    w2dx = _Weights(length_scale) ** 2 * dx
    denominator = float(dx @ w2dx)
    if denominator == 0.0:
        return J.copy()
    return J + np.outer(ds - J @ dx, w2dx) / denominator


def AdaptiveUpdate(
    J_model, correction, dx, ds, *, length_scale: float, forgetting: float
) -> np.ndarray:
    """The model-anchored update: the estimate is ``J_model + D``; D gets
    Broyden's update of that sum, then shrinks by ``forgetting`` (rho), so
    that without new motions the estimate decays back to the model:
    ``D <- rho (D + (ds - (J_model + D) dx) (W^2 dx)^T / (dx^T W^2 dx))``.

    Args:
        J_model: (3 M, 6) the model's Jacobian at the current grasp.
        correction: (3 M, 6) D, the current correction.
        dx, ds, length_scale: as BroydenUpdate's.
        forgetting: rho in (0, 1].

    Returns:
        The new correction D (3 M, 6).
    """
    if not 0.0 < forgetting <= 1.0:
        raise BroydenInputError(
            f"forgetting must lie in (0, 1], got {forgetting}."
        )
    J_model = np.asarray(J_model, dtype=float)
    correction = np.asarray(correction, dtype=float)
    if correction.shape != J_model.shape:
        raise BroydenInputError(
            f"correction {correction.shape} and J_model {J_model.shape} "
            "differ in shape."
        )
    updated = BroydenUpdate(
        J_model + correction, dx, ds, length_scale=length_scale
    )
    return forgetting * (updated - J_model)


def FiniteDifferenceJacobian(
    displacements, point_changes, *, rank: int = NUM_TWIST
) -> np.ndarray:
    """J (3 M, 6) by least squares from k measured motions:
    ``min_J sum_i |J dx_i - ds_i|^2``, the minimum-norm solution
    ``J = DS^T (DX^T)^+`` (J is zero on twists no motion had a part of).

    Args:
        displacements: (k, 6) the grasp displacements dx_i.
        point_changes: (k, 3 M) the measured point changes ds_i [m].
        rank: how many independent twist directions the motions must span
            (6; 5 for motions that leave out the turn about the tangent).

    Raises:
        BroydenInputError: fewer than ``rank`` motions, or motions that do
            not span ``rank`` twist directions.
    """
    DX = np.asarray(displacements, dtype=float)
    DS = np.asarray(point_changes, dtype=float)
    if DX.ndim != 2 or DX.shape[1] != NUM_TWIST or DS.ndim != 2:
        raise BroydenInputError(
            f"displacements must be (k, {NUM_TWIST}) and point_changes "
            f"(k, 3 M); got {DX.shape} and {DS.shape}."
        )
    if len(DX) != len(DS) or len(DX) < rank:
        raise BroydenInputError(
            f"need the same number (>= {rank}) of displacements and "
            f"point changes; got {len(DX)} and {len(DS)}."
        )
    if np.linalg.matrix_rank(DX) < rank:
        raise BroydenInputError(
            f"the motions do not span {rank} twist directions: move along "
            "each exploratory direction once."
        )
    solution, *_ = np.linalg.lstsq(DX, DS, rcond=None)
    return solution.T


def ExplorationDisplacements(
    *, linear_step: float, angular_step: float, tangent_W=None
) -> np.ndarray:
    """The exploratory grasp displacements, rows ``[dtheta; dp]``.

    Without a tangent: six, a turn of ``angular_step`` rad about each axis
    of W, then a move of ``linear_step`` m along each. With the grasp
    tangent t (3,) in W: five, the turns about the two axes normal to t
    (``law.TwistHoldBasis``) and the three moves, so that exploring does
    not wind the rod up about its own axis.
    """
    if tangent_W is None:
        return np.diag([angular_step] * 3 + [linear_step] * 3).astype(float)
    N = TwistHoldBasis(tangent_W)
    return (N * ([angular_step] * 2 + [linear_step] * 3)).T


__all__ = [
    "AdaptiveUpdate",
    "InterpolatePose",
    "BroydenInputError",
    "BroydenUpdate",
    "ExplorationDisplacements",
    "FiniteDifferenceJacobian",
    "MotionNorm",
    "TwistDisplacement",
]
