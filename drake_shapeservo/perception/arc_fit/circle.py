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


def Residuals(state, PT, tube, want_jac):
    """Residuals (and Jacobian w.r.t. the 6 local increments).

    PT holds the points as columns, shape (3, N). Returns r of shape
    (c, N) with c = 2 (plain: z and e) or 1 (tube), and J of shape
    (6, c, N) flattened to (6, c * N) in the same order as r.ravel(), or
    None when ``want_jac`` is false.
    """
    RT = state.R.T
    loc = RT @ PT
    loc -= (RT @ state.p0)[:, None]
    a, b, z = loc
    k = state.k
    s2 = a * a + b * b
    g = k * s2 - 2.0 * b
    u = np.sqrt(np.maximum(1.0 + k * g, 1e-24))
    e = g / (1.0 + u)
    n = PT.shape[1]
    if tube > 0.0:
        d = np.sqrt(z * z + e * e)
        res = (d - tube)[None, :]
    else:
        res = np.empty((2, n))
        res[0] = z
        res[1] = e
    if not want_jac:
        return res, None
    inv_u = 1.0 / u
    # (e_a, e_b) = (k a, k b - 1) / u, e_k = (s2 - e^2) / (2 u).
    e_a, e_b = loc[:2] * (k * inv_u)
    e_b -= inv_u
    e_k = (s2 - e * e) * (0.5 * inv_u)
    # Chain rule through d(a, b, z)/dtheta (see Apply for the increments):
    # a: (0, 0, 0, -z, b, 0), b: (-1, 0, z, 0, -a, 0), z: (0, -1, -b, a, 0, 0).
    if tube > 0.0:
        return res, _TubeJacobian(a, b, z, d, e, e_a, e_b, e_k)
    J = np.zeros((6, 2, n))
    J[1, 0] = -1.0
    np.negative(b, out=J[2, 0])
    J[3, 0] = a
    np.negative(e_b, out=J[0, 1])
    np.multiply(e_b, z, out=J[2, 1])
    np.multiply(e_a, z, out=J[3, 1])
    J[3, 1] *= -1.0
    np.multiply(e_a, b, out=J[4, 1])
    J[4, 1] -= e_b * a
    J[5, 1] = e_k
    return res, J.reshape(6, 2 * n)


def _TubeJacobian(a, b, z, d, e, e_a, e_b, e_k):
    """Jacobian (6, N) of ``sqrt(z^2 + e^2) - rho`` from that of (z, e)."""
    dinv = 1.0 / np.maximum(d, 1e-15)
    cz = z * dinv
    ce = e * dinv
    J = np.empty((6, a.shape[0]))
    J[0] = -ce * e_b
    J[1] = -cz
    J[2] = ce * e_b * z - cz * b
    J[3] = cz * a - ce * e_a * z
    J[4] = ce * (e_a * b - e_b * a)
    J[5] = ce * e_k
    return J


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


def _Rodrigues(w):
    """Rotation matrix of the rotation vector w (exact, closed form)."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-24:
        sa, cb = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        sa, cb = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + sa K + cb K^2 with K = [w]x and K^2 = w w^T - th2 I.
    c = 1.0 - cb * th2
    return np.array(
        (
            (c + cb * wx * wx, cb * wx * wy - sa * wz, cb * wx * wz + sa * wy),
            (cb * wx * wy + sa * wz, c + cb * wy * wy, cb * wy * wz - sa * wx),
            (cb * wx * wz - sa * wy, cb * wy * wz + sa * wx, c + cb * wz * wz),
        )
    )


def Apply(state, delta):
    """The increment of Residuals: P0 moves along the old m and n, the frame
    turns by the small rotation (w_t, w_m, w_n) about its own axes; the
    rotation is exact (Rodrigues), so R stays orthonormal to round-off."""
    R = state.R
    return CircleState(
        p0=state.p0 + R[:, 1:] @ delta[:2],
        R=_Rodrigues(R @ delta[2:5]) @ R,
        k=state.k + float(delta[5]),
    )
