"""The closed-form start of the arc fit, and the start from a given circle.

The plane comes from the eigen-decomposition of the centred points' 3x3
scatter matrix (the smallest eigenvector is the normal), the circle in that
plane from Taubin's algebraic fit (Kasa's is biased on short arcs). Both
are exact for noise-free points on a circle and need no iteration.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dsyevd as _dsyevd

from drake_shapeservo.perception.arc_fit.circle import CircleState, Cross
from drake_shapeservo.perception.arc_fit.result import ArcFitError

# Relative collinearity tolerance on sqrt(lambda_2 / lambda_1): spread off
# the line below 1e-6 of the length (eigh's round-off is ~1e-8 here).
_COLLINEAR_TOL = 1e-6


def CentredScatter(P):
    """The points centred for conditioning, and their scatter.

    Args:
        P: points, shape (N, 3).

    Returns:
        ``(PT, origin, evals, evecs)``: the centred points as columns
        (3, N), their centroid (3,), and the ascending eigenvalues and the
        eigenvectors of the scatter matrix ``PT PT^T``.
    """
    PT = P.T.copy()
    origin = PT.sum(axis=1) / P.shape[0]
    PT -= origin[:, None]
    # np.linalg.eigh runs the same LAPACK routine (same result), with four
    # times its overhead on a 3 x 3 matrix.
    evals, evecs, info = _dsyevd(PT @ PT.T, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return PT, origin, evals, evecs


def PlaneChecks(evals):
    """The coincidence and collinearity checks on the ascending eigenvalues
    of the centred points' 3x3 scatter matrix.

    Raises:
        ArcFitError: all points coincide, or they lie on a line.
    """
    lam2, lam1 = evals[1], evals[2]
    if lam1 <= 0.0:
        raise ArcFitError(
            "FitArc: all points coincide; an arc needs points spread along "
            "the rod."
        )
    if math.sqrt(max(lam2, 0.0) / lam1) < _COLLINEAR_TOL:
        raise ArcFitError(
            "FitArc: the points lie on a straight line; a straight rod has no "
            "arc (radius unobservable). Treat the rod as straight upstream."
        )


def ClosedFormStart(PT, evals, evecs) -> CircleState:
    """Plane by scatter-matrix eigenvectors, Taubin circle in the plane.

    Args:
        PT: centred points as columns (3, N).
        evals, evecs: eigh of ``PT PT^T`` (CentredScatter's).

    Raises:
        ArcFitError: the points coincide, are collinear, or give a
            degenerate algebraic circle.
    """
    PlaneChecks(evals)
    # In-plane basis e1, e2 (largest spread first), normal e1 x e2.
    B = evecs[:, ::-1].copy()
    XY = B[:, :2].T @ PT
    B[:, 2] = Cross(B[:, 0], B[:, 1])
    Z = (XY * XY).sum(axis=0)
    zmean = float(Z.sum()) / Z.size
    z0 = (Z - zmean) * (0.5 / math.sqrt(zmean))
    # M^T M for M = [z0, X, Y]; X, Y are uncorrelated with variances
    # (sums of squares) lam1, lam2 since e1, e2 are scatter eigenvectors.
    zx, zy = XY @ z0
    MtM = np.array(
        ((z0 @ z0, zx, zy), (zx, evals[2], 0.0), (zy, 0.0, evals[1]))
    )
    A0, A1, A2 = np.linalg.eigh(MtM)[1][:, 0].tolist()
    A0 *= 0.5 / math.sqrt(zmean)
    D = -zmean * A0
    bc = math.hypot(A1, A2)
    q = math.sqrt(max(bc * bc - 4.0 * A0 * D, 0.0))
    if q == 0.0:
        raise ArcFitError("FitArc: degenerate algebraic circle fit.")
    k = 2.0 * A0 / q
    g1, g2 = (A1 / bc, A2 / bc) if bc > 0.0 else (1.0, 0.0)
    s = -2.0 * D / (bc + q)
    # In-plane direction g = (g1, g2) from the centroid to the circle's
    # nearest point P0 = s g; the frame at P0 is m = -g, t = m x n.
    R = B @ np.array(((-g2, -g1, 0.0), (g1, -g2, 0.0), (0.0, 0.0, 1.0)))
    return CircleState(p0=-s * R[:, 1], R=R, k=k)


def _Norm(v):
    # np.linalg.norm of a 3-vector (the same sqrt(v . v)), without its
    # overhead.
    return math.sqrt(float(v @ v))


def StartFromCircle(PT, center, radius, normal) -> CircleState:
    """State of a given circle; PT: centred points as columns (3, N), and
    the circle in the same (centred) coordinates."""
    n = normal / _Norm(normal)
    # P0: the circle point nearest the centroid (the origin), in the plane.
    v = -center
    v = v - (v @ n) * n
    if _Norm(v) < 1e-12 * radius:
        v = PT[:, 0] - center
        v = v - (v @ n) * n
    if _Norm(v) == 0.0:
        v = Cross(n, [1.0, 0.0, 0.0])
        if _Norm(v) < 0.1:
            v = Cross(n, [0.0, 1.0, 0.0])
    v = v / _Norm(v)
    p0 = center + radius * v
    m = -v
    t = Cross(m, n)
    R = np.empty((3, 3))
    R[:, 0] = t
    R[:, 1] = m
    R[:, 2] = n
    return CircleState(p0=p0, R=R, k=1.0 / radius)
