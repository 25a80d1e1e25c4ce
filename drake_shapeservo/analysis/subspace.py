"""Shape-subspace algebra: which shape directions the robot can produce.

The paper's Lyapunov argument assumes ``J_S^+ J_S = I``; with 7 features,
at most 4 admissible shape directions (|n| = 1 and the clamped end F on the
arc) and 6 pose DoF it is false (docs/design.md 2.3).
:func:`AchievableShapeSubspace` measures the shape directions the robot can
produce at a given y and how much of a shape error lies in them, which is
why not every target is reached.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drake_shapeservo.analysis.inputs import AnalysisInputError, AsFloatArray
from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES, NUM_TWIST


@dataclasses.dataclass(frozen=True)
class ShapeSubspace:
    """Shape directions the robot can produce at one configuration.

    Attributes:
        singular_values: (k,) singular values of ``J_S Q`` (descending),
            where Q (7, k) is an orthonormal basis of the admissible
            directions (the range of P). Units: pose rate per shape rate.
        admissible_dim: k = rank of P (4 for an arc through a fixed F).
        achievable_dim: numerical rank of ``J_S Q``: the number of
            admissible shape directions that move the gripper, i.e. that the
            robot can produce (and, conversely, command) to first order.
        basis: (7, achievable_dim) orthonormal basis of those directions.
        error_fraction: if a shape error was given, ``|B B^T e|^2 / |e|^2``
            (B = basis) in the unweighted y-space metric: the share of the
            error's squared norm that the robot can remove to first order.
            None otherwise.
    """

    singular_values: np.ndarray
    admissible_dim: int
    achievable_dim: int
    basis: np.ndarray
    error_fraction: float | None = None


def AchievableShapeSubspace(
    J_S, projector, *, shape_error=None, rtol: float = 1e-8
) -> ShapeSubspace:
    """Which shape directions the robot can actually produce.

    The law commands ``V_WE = J_S P u``. With k admissible directions (the
    range of the projector P: |n| = 1 and F on the arc, at most 4 for
    7 features) and J_S of rank at most 6, ``J_S^+ J_S`` is not the identity
    on R^7 (the paper's Lyapunov argument assumes it is). Shape error
    outside ``range(P)`` cannot be removed at all (to first order); error
    inside ``range(P)`` but in the null space of ``J_S`` produces no motion.
    The achievable subspace is therefore the row space of ``J_S Q`` mapped
    back into y-space by Q.

    Args:
        J_S: (6, 7) pose-shape Jacobian (rows [w_WE; v_WE]).
        projector: (7, 7) orthogonal projector onto admissible shape rates
            (e.g. ArcShapeModel.AdmissibleProjector(y)).
        shape_error: optional (7,) error y - y_d to decompose (metres for
            r and p_C, unitless for n; the metric is unweighted, so rescale
            the components first if another weighting is wanted).
        rtol: singular values below ``rtol * max(1, s_max)`` and projector
            eigenvalues below ``1 - 0.5`` are treated as zero (P's
            eigenvalues are 0 or 1).

    Returns:
        A :class:`ShapeSubspace`.

    Raises:
        AnalysisInputError: shapes wrong, non-finite entries, or P not a
            symmetric idempotent matrix.
    """
    J_S, P = _AsJacobianAndProjector(J_S, projector)
    eigenvalues, eigenvectors = np.linalg.eigh(P)
    Q = eigenvectors[:, eigenvalues > 0.5]
    k = Q.shape[1]
    if k == 0:
        singular = np.zeros(0)
        basis = np.zeros((NUM_ARC_FEATURES, 0))
    else:
        _, singular, Vt = np.linalg.svd(J_S @ Q, full_matrices=False)
        tol = rtol * max(1.0, singular[0] if singular.size else 0.0)
        rank = int(np.sum(singular > tol))
        basis = Q @ Vt[:rank].T
    return ShapeSubspace(
        singular_values=singular,
        admissible_dim=int(k),
        achievable_dim=int(basis.shape[1]),
        basis=basis,
        error_fraction=(
            None if shape_error is None else _ErrorFraction(basis, shape_error)
        ),
    )


def _AsJacobianAndProjector(J_S, projector) -> tuple[np.ndarray, np.ndarray]:
    J_S = AsFloatArray("J_S", J_S)
    P = AsFloatArray("projector", projector)
    n = NUM_ARC_FEATURES
    if J_S.shape != (NUM_TWIST, n) or P.shape != (n, n):
        raise AnalysisInputError(
            f"J_S must be ({NUM_TWIST}, {n}) and projector ({n}, {n}), got "
            f"{J_S.shape} and {P.shape}."
        )
    if not (np.all(np.isfinite(J_S)) and np.all(np.isfinite(P))):
        raise AnalysisInputError("J_S and projector must be finite.")
    if not np.allclose(P, P.T, atol=1e-8) or not np.allclose(
        P @ P, P, atol=1e-8
    ):
        raise AnalysisInputError(
            "projector must be an orthogonal projector (P = P^T = P P); use "
            "ArcShapeModel.AdmissibleProjector or I - pinv(C) C."
        )
    return J_S, P


def _ErrorFraction(basis: np.ndarray, shape_error) -> float:
    """``|B B^T e|^2 / |e|^2`` for the orthonormal basis B (NaN if e = 0)."""
    err = AsFloatArray("shape_error", shape_error)
    if err.shape != (NUM_ARC_FEATURES,) or not np.all(np.isfinite(err)):
        raise AnalysisInputError(
            f"shape_error must be a finite ({NUM_ARC_FEATURES},) vector, got "
            f"{err.shape}."
        )
    norm2 = float(err @ err)
    if norm2 == 0.0:
        return float("nan")
    inside = basis.T @ err
    return float(inside @ inside / norm2)
