"""Branch of the arc: signed swept angle, direction and arc length.

docs/design.md 2.2. The rod runs along its fitted circle
``y = [r, p_C, n]`` from the clamped end F to the grasped end G, either
counter-clockwise about n (direction s = +1) or clockwise (s = -1). With
``f = p_F - p_C`` and ``d_C = p_G - p_C`` the signed swept angle

    theta(y, p_G) = atan2((f x d_C) . n, f . d_C)      in (-pi, pi]

and the arc length ``L = r sweep`` (sweep in (0, 2 pi), the angle from F to
G travelled in direction s) are tied by the smooth constraint
``wrap_to_pi(theta - s L / r) = 0``.

The paper (its Table 2) reaches the same decision with four cases built on
the unsigned ``arccos(f . d_C / r^2)`` and counts N1..N4 of observed points
in small cones around the vectors a1..a4; those are implemented here too
(``PaperBranchCounts``, ``PaperBranchCase``, ``PaperTableTheta``,
``PaperTableArcLength``) so the two can be compared. The table's theta
column equals ``s * arccos(...)``; the paper's ``arccos(...) - theta = 0`` is
therefore only consistent in its cases 1 and 2 (in 3 and 4 it needs
``|theta|``), and the arccos has an infinite derivative at theta = 0, pi.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import atan2, cos, sin

from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    RADIUS,
)
from drake_shapeservo.common.errors import ShapeServoError


class BranchDetectionError(ShapeServoError, ValueError):
    """The direction / branch of the arc cannot be decided from the data."""


def WrapToPi(angle):
    """Wraps an angle (rad) to (-pi, pi]; floats, arrays or AutoDiffXd.

    For AutoDiffXd the derivative is 1 (the wrap is piecewise a shift).
    """
    if isinstance(angle, AutoDiffXd):
        return atan2(sin(angle), cos(angle))
    a = np.asarray(angle, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def _Unpack(y):
    return y[RADIUS], np.asarray(y[CENTER]), np.asarray(y[NORMAL])


def SignedSweptAngle(y: np.ndarray, p_WG: np.ndarray, *, p_WF: np.ndarray):
    """Returns theta = atan2((f x d_C) . n, f . d_C) in (-pi, pi], radians.

    The angle from F to G about the arc normal n (positive counter-clockwise
    about n). Works on floats and AutoDiffXd.

    Args:
        y: Shape feature [r, p_C (3), n (3)], metres, world frame W.
        p_WG: Grasped end G in W (3,), metres.
        p_WF: Clamped end F in W (3,), metres.
    """
    _, p_C, n = _Unpack(y)
    f = np.asarray(p_WF) - p_C
    d_C = np.asarray(p_WG) - p_C
    return atan2(np.dot(np.cross(f, d_C), n), np.dot(f, d_C))


def SignedSweptAngleGradient(
    y: np.ndarray, p_WG: np.ndarray, *, p_WF: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The derivatives of :func:`SignedSweptAngle`, in closed form (floats).

    docs/design.md 2.3. With ``f = p_F - p_C``, ``d_C = p_G - p_C``,
    ``a = (f x d_C) . n``, ``b = f . d_C`` and ``q = a^2 + b^2``,
    theta = atan2(a, b) has ``dtheta = (b da - a db) / q``:

        dtheta/dr   = 0
        dtheta/dp_C = (b n x (d_C - f) + a (f + d_C)) / q
        dtheta/dn   = b (f x d_C) / q
        dtheta/dp_G = (b n x f - a f) / q

    n is used as given (not normalised), as SignedSweptAngle does. NaN
    where q = 0 (G on the arc's axis, or F or G at the centre), as
    autodiff gives.

    Args:
        y: Shape feature [r, p_C (3), n (3)], metres, world frame W.
        p_WG: Grasped end G in W (3,), metres.
        p_WF: Clamped end F in W (3,), metres.

    Returns:
        (dtheta/dy (7,) in rad per unit of y, dtheta/dp_WG (3,) in rad/m).
    """
    # Python floats: scalar arithmetic on them is cheaper than on numpy's.
    y = np.asarray(y, dtype=float)
    cx, cy, cz = y[CENTER].tolist()
    nx, ny, nz = y[NORMAL].tolist()
    Fx, Fy, Fz = np.asarray(p_WF, dtype=float).tolist()
    Gx, Gy, Gz = np.asarray(p_WG, dtype=float).tolist()
    fx, fy, fz = Fx - cx, Fy - cy, Fz - cz
    dx, dy, dz = Gx - cx, Gy - cy, Gz - cz
    # f x d_C, written out: np.cross costs tens of microseconds on 3-vectors.
    ux, uy, uz = fy * dz - fz * dy, fz * dx - fx * dz, fx * dy - fy * dx
    a = ux * nx + uy * ny + uz * nz
    b = fx * dx + fy * dy + fz * dz
    q = a * a + b * b
    if q == 0.0:
        # atan2's derivative at (0, 0) is 0 / 0: NaN, as autodiff gives.
        q = math.nan
    # n x (d_C - f) and n x f.
    ex, ey, ez = dx - fx, dy - fy, dz - fz
    grad_y = np.empty(NUM_ARC_FEATURES)
    grad_y[RADIUS] = 0.0
    grad_y[CENTER] = (
        b * (ny * ez - nz * ey) + a * (fx + dx),
        b * (nz * ex - nx * ez) + a * (fy + dy),
        b * (nx * ey - ny * ex) + a * (fz + dz),
    )
    grad_y[NORMAL] = (b * ux, b * uy, b * uz)
    grad_y /= q
    grad_G = np.array(
        (
            b * (ny * fz - nz * fy) - a * fx,
            b * (nz * fx - nx * fz) - a * fy,
            b * (nx * fy - ny * fx) - a * fz,
        )
    )
    grad_G /= q
    return grad_y, grad_G


def _Check(y, points_W=None):
    y = np.asarray(y, dtype=float).reshape(-1)
    if (
        y.shape != (NUM_ARC_FEATURES,)
        or not np.all(np.isfinite(y))
        or y[RADIUS] <= 0.0
    ):
        raise BranchDetectionError(
            f"y must be a finite [r > 0, p_C (3), n (3)], got {y}."
        )
    if np.linalg.norm(y[NORMAL]) == 0.0:
        raise BranchDetectionError("The arc normal n is zero.")
    if points_W is None:
        return y
    P = np.asarray(points_W, dtype=float)
    if P.ndim != 2 or 3 not in P.shape:
        raise BranchDetectionError(
            f"points_W must be (N, 3) or (3, N), got shape {P.shape}."
        )
    P = P if P.shape[1] == 3 else P.T
    P = P[np.all(np.isfinite(P), axis=1)]
    return y, P


def _CcwAngles(y, points, p_WF):
    """Angles in [0, 2 pi) of points about n, measured from F."""
    p_C = y[CENTER]
    n = y[NORMAL] / np.linalg.norm(y[NORMAL])
    f = np.asarray(p_WF, dtype=float) - p_C
    d = points - p_C
    a = np.arctan2(np.cross(f, d) @ n, d @ f)
    return np.mod(a, 2.0 * np.pi)


def DetectDirection(
    points_W: np.ndarray,
    y: np.ndarray,
    *,
    p_WF: np.ndarray,
    p_WG: np.ndarray,
    min_fraction: float = 0.75,
) -> int:
    """Decides the direction s in {+1, -1} from observed rod points.

    The points lie on the arc from F to G travelled in direction s: with phi
    the counter-clockwise angle (about n) from F, s = +1 puts them in
    (0, phi_G) and s = -1 in (phi_G, 2 pi). The side holding most points
    wins.

    Args:
        points_W: Rod centreline points (N, 3) in W, metres.
        y: Shape feature [r, p_C, n] in W.
        p_WF: Clamped end F in W.
        p_WG: Grasped end G in W.
        min_fraction: Required share of points on the winning side.

    Returns:
        +1 (counter-clockwise about n from F to G) or -1 (clockwise).

    Raises:
        BranchDetectionError: no usable points, G at F, or the points do not
            clearly lie on one side (fraction below min_fraction).
    """
    y, P = _Check(y, points_W)
    if P.shape[0] == 0:
        raise BranchDetectionError("No finite points to detect direction.")
    phi_G = float(_CcwAngles(y, np.asarray(p_WG, dtype=float)[None], p_WF)[0])
    if min(phi_G, 2.0 * np.pi - phi_G) < 1e-6:
        raise BranchDetectionError(
            "G coincides with F in angle: the arc direction is undefined."
        )
    phi = _CcwAngles(y, P, p_WF)
    ccw = np.count_nonzero((phi > 0.0) & (phi < phi_G))
    fraction = ccw / P.shape[0]
    if fraction >= min_fraction:
        return 1
    if 1.0 - fraction >= min_fraction:
        return -1
    raise BranchDetectionError(
        f"Ambiguous arc direction: {fraction:.0%} of {P.shape[0]} points lie "
        "counter-clockwise from F to G and the rest clockwise (need "
        f"{min_fraction:.0%}). Check the fit, F and G."
    )


def SweepAngle(
    y: np.ndarray, p_WG: np.ndarray, *, p_WF: np.ndarray, direction: int
) -> float:
    """Returns the angle in (0, 2 pi) from F to G travelled in direction s.

    n need not be a unit vector: it is normalised here (the signed angle's
    atan2 would otherwise scale its sine by |n|).

    Raises:
        BranchDetectionError: direction not +-1, or G at F.
    """
    if direction not in (1, -1):
        raise BranchDetectionError(f"direction must be +1 or -1: {direction}")
    y = _Check(y).copy()
    y[NORMAL] /= np.linalg.norm(y[NORMAL])
    theta = float(SignedSweptAngle(y, p_WG, p_WF=p_WF))
    sweep = float(np.mod(direction * theta, 2.0 * np.pi))
    if min(sweep, 2.0 * np.pi - sweep) < 1e-9:
        raise BranchDetectionError("G coincides with F: no arc to sweep.")
    return sweep


# --- The paper's Table 2 --------------------------------------------------


def PaperBranchCounts(
    points_W: np.ndarray,
    y: np.ndarray,
    *,
    p_WF: np.ndarray,
    p_WG: np.ndarray,
    delta: float = 0.1,
) -> tuple[int, int, int, int]:
    """Counts N1..N4 as in the paper (section "Analytical Jacobian Matrix").

    With ``v = n x CF``: ``a1 = CF + delta v`` (just counter-clockwise of F),
    ``a2 = CF - delta v`` (just clockwise), ``a3 = CF + d_C`` (bisector of
    the angle below pi between CF and d_C), ``a4 = -a3``. N_k is the number
    of points P with angle(CP, a_k) < delta.

    Raises:
        BranchDetectionError: CF and d_C antiparallel (a3 undefined).
    """
    y, P = _Check(y, points_W)
    r, p_C = y[RADIUS], y[CENTER]
    n = y[NORMAL] / np.linalg.norm(y[NORMAL])
    CF = np.asarray(p_WF, dtype=float) - p_C
    d_C = np.asarray(p_WG, dtype=float) - p_C
    # v has |v| = |CF| when CF is in the plane, so delta is an angle.
    v = np.cross(n, CF)
    a3 = CF + d_C
    if np.linalg.norm(a3) < 1e-9 * r:
        raise BranchDetectionError(
            "CF and CG are antiparallel (half circle): the paper's a3 = CF + "
            "d_C vanishes and its Table 2 is undefined."
        )
    axes = [CF + delta * v, CF - delta * v, a3, -a3]
    D = P - p_C
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    counts = []
    for a in axes:
        cos_angle = D @ (a / np.linalg.norm(a))
        counts.append(int(np.count_nonzero(cos_angle > np.cos(delta))))
    return tuple(counts)


def PaperBranchCase(counts: tuple[int, int, int, int]) -> int:
    """Returns the paper's case (1..4) from (N1, N2, N3, N4).

    Case 1: N1 > N2, N3 > N4; 2: N1 > N2, N3 < N4; 3: N1 < N2, N3 > N4;
    4: N1 < N2, N3 < N4.

    Raises:
        BranchDetectionError: a tie (the table is undefined).
    """
    n1, n2, n3, n4 = counts
    if n1 == n2 or n3 == n4:
        raise BranchDetectionError(
            f"The paper's Table 2 is undefined for counts {counts} (tie)."
        )
    ccw = n1 > n2
    minor = n3 > n4
    return {(True, True): 1, (True, False): 2, (False, True): 3}.get(
        (ccw, minor), 4
    )


def PaperCaseFromDirection(direction: int, sweep: float) -> int:
    """The paper's case implied by direction s and sweep = L / r (rad)."""
    minor = sweep < np.pi
    if direction == 1:
        return 1 if minor else 2
    return 3 if minor else 4


def PaperTableTheta(case: int, *, arc_length, r):
    """The theta column of the paper's Table 2 (rad); floats or AutoDiffXd.

    Case 1: L/r, 2: 2 pi - L/r, 3: -L/r, 4: -2 pi + L/r. This equals
    ``s * arccos(f . d_C / r^2)`` on consistent shapes.
    """
    q = arc_length / r
    return {1: q, 2: 2.0 * np.pi - q, 3: -q, 4: -2.0 * np.pi + q}[case]


def PaperTableArcLength(case: int, *, r0: float, cos_angle0: float) -> float:
    """The L column of the paper's Table 2 (metres).

    Args:
        case: 1..4.
        r0: Initial radius, metres.
        cos_angle0: ``C0F0 . C0G0 / r0^2``.
    """
    alpha = float(np.arccos(np.clip(cos_angle0, -1.0, 1.0)))
    return r0 * alpha if case in (1, 3) else 2.0 * np.pi * r0 - r0 * alpha
