"""The circle model of the fit: curvature parametrisation and residuals.

Internally the circle is a point P0 on it, an orthonormal frame
``R = [t, m, n]`` at P0 (t tangent, m = n x t in-plane normal) and the
*signed* curvature k, so the centre is ``P0 + m / k``. A point with local
coordinates ``(a, b, z)`` in that frame has the in-plane residual
(Karimaki's form)

    e = (k (a^2 + b^2) - 2 b) / (1 + sqrt(1 - 2 k b + k^2 (a^2 + b^2))),

equal to +-(rho - r) (rho: in-plane distance to the centre) and smooth
through k = 0, where it becomes the distance to a line. The out-of-plane
residual is z. Nearly straight rods therefore stay well posed, and the
straightness decision is made on the fitted curvature and its uncertainty
rather than on a diverging radius.

The six local increments theta = (db, dz, w_t, w_m, w_n, dk) move P0 along
m and n, turn the frame by a small rotation about its own axes, and change
the curvature. The residuals are ``(z, e)`` per point for a plain fit and
``sqrt(z^2 + e^2) - rho`` for a tube of radius rho (surface points).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

NUM_PARAMS = 6
"""Parameters of a 3-D circle (the local increments theta)."""

CURVATURE = 5
"""Index of the curvature increment dk in theta."""


@dataclasses.dataclass
class CircleState:
    """A circle: P0 on it (3,), frame R = [t, m, n] (3, 3), curvature k.

    Coordinates are those of the (centred) points the fit works on.
    """

    p0: np.ndarray
    R: np.ndarray
    k: float

    def Center(self) -> np.ndarray:
        """The centre ``P0 + m / k`` (k must be non-zero)."""
        return self.p0 + self.R[:, 1] / self.k

    def Normal(self) -> np.ndarray:
        """The plane normal n, a copy."""
        return self.R[:, 2].copy()


# Row signs and scales of the Jacobian rows Evaluation.NormalEquations
# builds: its rows are J's divided by these (a sign or a power of two, so
# undoing them is exact), which saves the negations and halvings.
_ROW_SCALE = np.array([1.0, -1.0, -1.0, 1.0, 1.0, 0.5, 1.0])
_ROW_SCALE2 = np.outer(_ROW_SCALE, _ROW_SCALE)
_Min = np.minimum.reduce  # ndarray.min without its Python wrapper.


class Evaluation:
    """The residuals of the points at one circle, and what their Jacobian
    needs (built only on request: a rejected or superseded trial step
    never pays for it).

    Attributes:
        res: residuals, shape (c, N): c = 2 (plain: z and e) or 1 (tube).
        cost: their unweighted sum of squares.
    """

    __slots__ = ("res", "cost", "_loc", "_k", "_u", "_e", "_e2", "_s2", "_d")

    def __init__(self, state, PT, tube):
        RT = state.R.T
        loc = RT @ PT
        loc -= (RT @ state.p0)[:, None]
        b = loc[1]
        k = state.k
        sq = loc * loc  # a^2, b^2, z^2 in one call
        s2 = sq[0] + sq[1]
        g = s2 * k
        g -= b + b
        u = g * k
        u += 1.0
        if not _Min(u) >= 1e-24:  # Round-off at the centre (or NaN).
            np.maximum(u, 1e-24, out=u)
        np.sqrt(u, out=u)
        e = u + 1.0
        np.divide(g, e, out=e)
        e2 = e * e
        if tube > 0.0:
            d = sq[2]
            d += e2
            np.sqrt(d, out=d)
            res = (d - tube)[None, :]
        else:
            d = None
            res = np.empty((2, PT.shape[1]))
            res[0] = loc[2]
            res[1] = e
        rf = res.ravel()
        self.res = res
        self.cost = float(rf @ rf)
        self._loc, self._k, self._u = loc, k, u
        self._e, self._e2, self._s2, self._d = e, e2, s2, d

    def _ScaledJacobian(self):
        """``[J / _ROW_SCALE; r]``, shape (7, c * N): the Jacobian w.r.t.
        the 6 local increments, in the order of ``res.ravel()``, its rows
        divided by _ROW_SCALE, and the residuals as the last row."""
        a, b, z = self._loc
        k, u, e, s2 = self._k, self._u, self._e, self._s2
        n = a.shape[0]
        # e = g / (1 + u): (e_a, e_b) = (k a, k b - 1) / u and
        # e_k = (s2 - e^2) / (2 u). Chain rule through d(a, b, z)/dtheta
        # (see Apply for the increments): a: (0, 0, 0, -z, b, 0),
        # b: (-1, 0, z, 0, -a, 0), z: (0, -1, -b, a, 0, 0); so de/dw_n =
        # e_a b - e_b a = a / u.
        if self._d is not None:
            A = np.empty((7, n))
            d = self._d
            if not _Min(d) >= 1e-15:
                d = np.maximum(d, 1e-15)
            dinv = np.divide(1.0, d)
            cz = np.multiply(z, dinv, out=A[1])  # d(dist)/dz, row 1 * -1
            ce = np.multiply(e, dinv, out=dinv)  # d(dist)/de
            c = np.divide(ce, u, out=A[4])
            ck = c * k
            # Row 0: -ce e_b = c - ck b.
            np.multiply(ck, b, out=A[0])
            np.subtract(c, A[0], out=A[0])
            # Row 2 * -1: -(ce e_b z - cz b) = J0 z + cz b.
            np.multiply(A[0], z, out=A[2])
            A[2] += cz * b
            # Row 3: cz a - ce e_a z = a (cz - ck z).
            np.multiply(ck, z, out=ck)
            np.subtract(cz, ck, out=ck)
            np.multiply(ck, a, out=A[3])
            # Row 5 * 2: ce (s2 - e^2) / u.
            np.subtract(s2, self._e2, out=A[5])
            A[5] *= c
            # Row 4: ce a / u.
            A[4] *= a
            A[6] = self.res[0]
            return A
        A = np.zeros((7, 2 * n))
        inv_u = np.divide(1.0, u)
        ki = inv_u * k
        Az, Ae = A[:, :n], A[:, n:]
        Az[1] = 1.0  # Row 1 * -1 (z: -1).
        Az[2] = b  # Row 2 * -1 (z: -b).
        Az[3] = a
        # e: row 0 -e_b = 1/u - ki b; row 2 * -1: -e_b z; row 3 -e_a z;
        # row 4 a / u; row 5 * 2 (s2 - e^2) / u.
        np.multiply(ki, b, out=Ae[0])
        np.subtract(inv_u, Ae[0], out=Ae[0])
        np.multiply(Ae[0], z, out=Ae[2])
        np.multiply(z, -ki, out=Ae[3])
        Ae[3] *= a
        np.multiply(a, inv_u, out=Ae[4])
        np.subtract(s2, self._e2, out=Ae[5])
        Ae[5] *= inv_u
        A[6] = self.res.ravel()
        return A

    def Jacobian(self):
        """The Jacobian of ``res.ravel()`` w.r.t. the 6 local increments,
        shape (6, c * N)."""
        return self._ScaledJacobian()[:6] * _ROW_SCALE[:6, None]

    def NormalEquations(self, w):
        """``(J^T W J, J^T W r)`` with the weights w (N,), None for 1."""
        A = self._ScaledJacobian()
        if w is None:
            # A @ A.T would run BLAS's syrk, three times slower here on
            # a 7 x N matrix than gemm on a copy.
            M = A @ A.copy().T
        else:
            Aw = A * (w if self.res.shape[0] == 1 else np.tile(w, 2))
            M = Aw @ A.T
        M *= _ROW_SCALE2
        return M[:6, :6], M[:6, 6]


def Residuals(state, PT, tube, want_jac):
    """Residuals (and Jacobian w.r.t. the 6 local increments).

    PT holds the points as columns, shape (3, N). Returns r of shape
    (c, N) with c = 2 (plain: z and e) or 1 (tube), and J of shape
    (6, c, N) flattened to (6, c * N) in the same order as r.ravel(), or
    None when ``want_jac`` is false.
    """
    ev = Evaluation(state, PT, tube)
    return ev.res, (ev.Jacobian() if want_jac else None)


def Distances(res):
    """Per-point distance to the model from residuals of shape (c, N)."""
    if res.shape[0] == 1:
        return np.abs(res[0])
    return np.hypot(res[0], res[1])


def Cross(u, v):
    """Cross product of two 3-vectors (np.cross is slow for one pair)."""
    return np.array(
        (
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        )
    )


def _Rodrigues(wx, wy, wz):
    """Rotation matrix of the rotation vector w (exact, closed form), as
    three row tuples."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-24:
        sa, cb = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        sa, cb = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + sa K + cb K^2 with K = [w]x and K^2 = w w^T - th2 I.
    c = 1.0 - cb * th2
    return (
        (c + cb * wx * wx, cb * wx * wy - sa * wz, cb * wx * wz + sa * wy),
        (cb * wx * wy + sa * wz, c + cb * wy * wy, cb * wy * wz - sa * wx),
        (cb * wx * wz - sa * wy, cb * wy * wz + sa * wx, c + cb * wz * wz),
    )


def Apply(state, delta):
    """The increment of Residuals: P0 moves along the old m and n, the frame
    turns by the small rotation (w_t, w_m, w_n) about its own axes; the
    rotation is exact (Rodrigues), so R stays orthonormal to round-off.

    In Python floats: on 3-vectors and 3 x 3 matrices numpy's per-call
    overhead is most of the cost."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = state.R.tolist()
    d_m, d_n, w_t, w_m, w_n, d_k = delta.tolist()
    px, py, pz = state.p0.tolist()
    (q00, q01, q02), (q10, q11, q12), (q20, q21, q22) = _Rodrigues(
        r00 * w_t + r01 * w_m + r02 * w_n,
        r10 * w_t + r11 * w_m + r12 * w_n,
        r20 * w_t + r21 * w_m + r22 * w_n,
    )
    p0 = (
        px + r01 * d_m + r02 * d_n,
        py + r11 * d_m + r12 * d_n,
        pz + r21 * d_m + r22 * d_n,
    )
    R = (
        (
            q00 * r00 + q01 * r10 + q02 * r20,
            q00 * r01 + q01 * r11 + q02 * r21,
            q00 * r02 + q01 * r12 + q02 * r22,
        ),
        (
            q10 * r00 + q11 * r10 + q12 * r20,
            q10 * r01 + q11 * r11 + q12 * r21,
            q10 * r02 + q11 * r12 + q12 * r22,
        ),
        (
            q20 * r00 + q21 * r10 + q22 * r20,
            q20 * r01 + q21 * r11 + q22 * r21,
            q20 * r02 + q21 * r12 + q22 * r22,
        ),
    )
    return CircleState(p0=np.array(p0), R=np.array(R), k=state.k + d_k)
