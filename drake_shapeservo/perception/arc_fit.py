"""Spatial arc (3-D circle) fitting of rod point clouds.

The shape feature of the rod is the arc ``y = [r, p_C (3), n (3)]``: radius
r (m), centre p_C (m) and unit plane normal n, all in the frame the points
are expressed in (normally the world frame W). `FitArc` is the maximum-
likelihood fit under isotropic Gaussian noise (docs/design.md 2.1):

1. Closed-form start: the plane from the eigen-decomposition of the 3x3
   scatter matrix, then the Taubin algebraic circle in that plane (Kasa is
   biased on short arcs).
2. Levenberg-Marquardt on the orthogonal (geometric) distance of every point
   to the 3-D circle with analytic derivatives, vectorised numpy only.

Curvature parametrisation. Internally the circle is a point P0 on it, an
orthonormal frame ``[t, m, n]`` at P0 (t tangent, m = n x t in-plane normal)
and the *signed* curvature k, so the centre is ``P0 + m / k``. A point with
local coordinates ``(a, b, z)`` in that frame has the in-plane residual
(Karimaki's form)

    e = (k (a^2 + b^2) - 2 b) / (1 + sqrt(1 - 2 k b + k^2 (a^2 + b^2))),

equal to +-(rho - r) (rho: in-plane distance to the centre) and smooth
through k = 0, where it becomes the distance to a line. The out-of-plane
residual is z. Nearly straight rods therefore stay well posed, and the
straightness decision is made on the fitted curvature and its uncertainty
rather than on a diverging radius.

Straightness test. After convergence the Gauss-Newton covariance
``Cov = s^2 (J^T W J)^-1`` (s^2 the residual variance estimate with 6
parameters removed) gives the curvature's standard deviation sigma_k. The rod
is declared too straight (ArcFitError) when ``|k| < min_curvature_snr *
sigma_k``, i.e. when the +-``min_curvature_snr`` sigma confidence interval of
the curvature contains zero (then the radius' relative uncertainty exceeds
``1 / min_curvature_snr``). This is the same as asking that the sagitta of
the observed arc be resolved above the noise: for an arc of chord length L
and N points, sigma_k ~ 27 s / (L^2 sqrt(N)), and the sagitta is k L^2 / 8.
With exactly three points (no redundancy) there is no noise estimate, and
only the exact-collinearity test applies. A tube fit (``tube_radius > 0``)
is also rejected when the fitted arc's sagitta over the observed points is
below the tube radius: a straight tube admits a spurious large circle that
runs beside it at distance rho, whose sagitta enters the residuals only at
second order and which the covariance does not flag.

Noise bias of the tube fit. Orthogonal-distance fits are not consistent
under noise (the position of each point on the surface is a nuisance
parameter): a surface point at distance rho from the centreline plus
isotropic noise sigma per coordinate lies, on average, at
``E[dist] = rho + sigma^2 / (2 rho) ~ sqrt(rho^2 + sigma^2)`` from it (the
noise component tangent to the cross-section adds in quadrature). With the
whole tube visible this only offsets the residuals; with one side visible
the fit moves the centreline towards the camera to shorten the distances,
by ``delta = (sigma^2 / (2 rho)) E[cos phi] / E[cos^2 phi] = (4 / pi)
sigma^2 / (2 rho) ~ 0.64 sigma^2 / rho`` for a visible half (phi: angle of
the surface normal from the viewing direction), independent of N. For
rho = 1 cm and sigma = 2 mm that is 0.25 mm (measured: 0.27 +- 0.01 mm),
for sigma = 0.5 mm 0.016 mm. ``noise_correction=True`` refits with the tube
radius ``sqrt(rho^2 + s^2)`` (s from the residuals), which removes the bias
to second order (measured: 0.02 +- 0.01 mm at sigma = 2 mm; at sigma / rho
= 0.4 a third of the bias remains). The same effect on the plain fit of
centreline points, ~ sigma^2 / (2 r) on the radius, is negligible for
r >> sigma.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError

__all__ = ["ArcFit", "ArcFitError", "FitArc"]

# Median of chi^2 with 2 degrees of freedom, divided by sigma^2 (2 ln 2): the
# orthogonal distance of a point to a circle has two Gaussian components.
_CHI2_2_MEDIAN = 2.0 * math.log(2.0)
# Inlier cut-offs equivalent to 3 sigma (99.73 %): scalar residual, and the
# norm of a two-component residual (sqrt of the chi^2_2 99.73 % quantile).
_CUT_1D = 3.0
_CUT_2D = math.sqrt(-2.0 * math.log(1.0 - 0.9973))
# Tuning constants (95 % efficiency on Gaussian noise).
_HUBER_C = 1.345
_CAUCHY_C = 2.3849
# Relative collinearity tolerance on sqrt(lambda_2 / lambda_1): spread off
# the line below 1e-6 of the length (eigh's round-off is ~1e-8 here).
_COLLINEAR_TOL = 1e-6
_NUM_PARAMS = 6
_E_K = np.eye(_NUM_PARAMS)[5]  # Selects the curvature increment.
# Step-norm ratio above which linear convergence is assumed (see _Lm).
_ACCEL_RATIO = 0.25
# Relative predicted cost decrease of a Gauss-Newton step below which it is
# the last one (see _Lm): such a step moves the parameters by at most
# ~sqrt(_PRED_TOL N) of their standard errors, and the error left after it
# is smaller still (measured: < 1e-3 sigma on 30 deg arcs, < 1e-6 sigma on
# 180 deg ones; the reference-solver test checks 1e-8 m).
_PRED_TOL = 1e-10


class ArcFitError(ShapeServoError, ValueError):
    """The points do not determine an arc (see the message for why)."""


@dataclasses.dataclass(frozen=True)
class ArcFit:
    """Result of `FitArc`. All lengths in metres, in the points' frame.

    Attributes:
        radius: Arc (centreline) radius r, m.
        center: Arc centre p_C, shape (3,), m.
        normal: Unit normal n of the arc plane, shape (3,). Its sign follows
            ``normal_hint`` (``n . normal_hint >= 0``), else the ``initial``
            fit's normal, else the convention that n's largest-magnitude
            component is positive.
        residual_mean: Mean over the inlier points s_j of the paper's Eq. 1
            per-point residual ``e_j = f1_j^2 + f2_j^2`` with
            ``f1 = n . (s_j - p_C)`` (m) and ``f2 = |s_j - p_C|^2 - r^2``
            (m^2), evaluated at the fitted y on the points as given (surface
            points when ``tube_radius > 0``). The sum mixes m^2 and m^4, as
            the paper's Table 1 does; it is reported for comparison with
            that table, not as a quality measure (use ``rms_distance``).
        residual_variance: Population variance (ddof=0) of the same e_j.
        rms_distance: RMS over the inliers of the orthogonal distance to the
            fitted circle (to the tube surface when ``tube_radius > 0``), m.
        inliers: Boolean mask, shape (N,), of the points used in the final
            fit (all True for the plain least-squares fit).
        iterations: Total Levenberg-Marquardt iterations (all stages).
        num_points: Number of input points N.
        swept_angle: Angle (rad) about the centre covered by the inlier
            points: 2 pi minus the largest angular gap between them.
        curvature_std: Gauss-Newton standard deviation of the curvature
            1/r, 1/m (NaN with no redundancy, e.g. three points).
        tube_radius: The tube radius the fit was made with, m.
    """

    radius: float
    center: np.ndarray
    normal: np.ndarray
    residual_mean: float
    residual_variance: float
    rms_distance: float
    inliers: np.ndarray
    iterations: int
    num_points: int
    swept_angle: float
    curvature_std: float
    tube_radius: float = 0.0

    @property
    def y(self) -> np.ndarray:
        """The shape feature ``[r, p_C (3), n (3)]``, shape (7,)."""
        return np.concatenate(([self.radius], self.center, self.normal))

    @property
    def curvature(self) -> float:
        """Curvature 1/r, 1/m."""
        return 1.0 / self.radius

    @property
    def radius_std(self) -> float:
        """Gauss-Newton standard deviation of the radius, m."""
        return self.curvature_std * self.radius**2

    @property
    def num_inliers(self) -> int:
        """Number of points in ``inliers``."""
        return int(np.count_nonzero(self.inliers))


# --------------------------------------------------------------------------
# Internal circle state: P0 on the circle, frame R = [t, m, n], curvature k.


@dataclasses.dataclass
class _State:
    p0: np.ndarray
    R: np.ndarray
    k: float


def _Residuals(state, PT, tube, want_jac):
    """Residuals (and Jacobian w.r.t. the 6 local increments).

    PT holds the points as columns, shape (3, N). Increments theta = (db, dz,
    w_t, w_m, w_n, dk): translation of P0 along m and n, small rotation of
    the frame about its own axes, curvature change. Returns r of shape
    (c, N) with c = 2 (plain: z and e) or 1 (tube), and J of shape
    (6, c, N) flattened to (6, c * N) in the same order as r.ravel().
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
    # Chain rule through d(a, b, z)/dtheta (see _Apply for the increments):
    # a: (0, 0, 0, -z, b, 0), b: (-1, 0, z, 0, -a, 0), z: (0, -1, -b, a, 0, 0).
    if tube > 0.0:
        dinv = 1.0 / np.maximum(d, 1e-15)
        cz = z * dinv
        ce = e * dinv
        J = np.empty((6, n))
        J[0] = -ce * e_b
        J[1] = -cz
        J[2] = ce * e_b * z - cz * b
        J[3] = cz * a - ce * e_a * z
        J[4] = ce * (e_a * b - e_b * a)
        J[5] = ce * e_k
        return res, J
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


def _Cross(u, v):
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


def _Apply(state, delta):
    """The increment of _Residuals: P0 moves along the old m and n, the frame
    turns by the small rotation (w_t, w_m, w_n) about its own axes; the
    rotation is exact (Rodrigues), so R stays orthonormal to round-off."""
    R = state.R
    return _State(
        p0=state.p0 + R[:, 1:] @ delta[:2],
        R=_Rodrigues(R @ delta[2:5]) @ R,
        k=state.k + float(delta[5]),
    )


def _Dist(res):
    """Per-point distance to the model from residuals of shape (c, N)."""
    if res.shape[0] == 1:
        return np.abs(res[0])
    return np.hypot(res[0], res[1])


def _Weights(res, loss, scale):
    if loss == "linear":
        return None
    x = _Dist(res) / max(scale, 1e-300)
    if loss == "huber":
        return np.minimum(1.0, _HUBER_C / np.maximum(x, 1e-300))
    return 1.0 / (1.0 + (x / _CAUCHY_C) ** 2)


def _RobustScale(res):
    """Robust noise sigma (per coordinate) from the median residual."""
    if res.shape[0] == 1:
        return 1.4826 * float(np.median(np.abs(res[0])))
    d2 = res[0] ** 2 + res[1] ** 2
    return math.sqrt(float(np.median(d2)) / _CHI2_2_MEDIAN)


def _Cost(res, w):
    rf = res.ravel()
    if w is None:
        return float(rf @ rf)
    return float(w @ (res * res).sum(axis=0))


def _Normal(J, res, w):
    rf = res.ravel()
    if w is None:
        return J @ J.T, J @ rf
    Jw = J * (w if res.shape[0] == 1 else np.tile(w, res.shape[0]))
    return Jw @ J.T, Jw @ rf


def _Lm(state, PT, tube, loss, length_scale, max_iterations):
    """Gauss-Newton with Levenberg-Marquardt fallback (IRLS for robust
    losses). Returns state, iterations, H = J^T W J, weights, residuals.

    Convergence: before a Gauss-Newton step is applied, its predicted cost
    decrease ``-grad . delta = delta^T H delta`` is compared with the cost;
    below ``_PRED_TOL`` (relative) the step is the last one: it is taken
    without re-evaluating the residuals (it changes them by less than
    ``_PRED_TOL`` relative), saving one evaluation per fit.
    """
    res, J = _Residuals(state, PT, tube, True)
    scale = _RobustScale(res) if loss != "linear" else 1.0
    w = _Weights(res, loss, scale)
    # Dimensionless step: lengths / L, angles, curvature * L.
    step_scale = np.array([1.0 / length_scale] * 2 + [1.0] * 3 + [length_scale])
    lam = 0.0
    prev_step = math.inf
    w_change = 0.0
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007
        H, grad = _Normal(J, res, w)
        cost = _Cost(res, w)
        diag = None
        accepted = False
        for _ in range(40):
            try:
                if lam == 0.0:
                    delta = -np.linalg.solve(H, grad)
                else:
                    if diag is None:
                        diag = H.diagonal()
                        diag = np.maximum(
                            diag, 1e-15 * max(float(diag.max()), 1e-300)
                        )
                    delta = -np.linalg.solve(H + np.diag(lam * diag), grad)
            except np.linalg.LinAlgError:
                lam = max(10.0 * lam, 1e-6)
                continue
            step_norm = math.sqrt(float(np.square(delta * step_scale).sum()))
            if lam == 0.0 and w_change < 1e-6:
                pred = -float(grad @ delta)
                if pred <= _PRED_TOL * cost or step_norm < 1e-12:
                    # Converged. Take the step (its effect on the residuals
                    # is below _PRED_TOL; they are not re-evaluated).
                    state = _Apply(state, delta)
                    break
            trial = _Apply(state, delta)
            res_t, J_t = _Residuals(trial, PT, tube, True)
            cost_t = _Cost(res_t, w)
            if cost_t <= cost:
                accepted = True
                break
            lam = max(4.0 * lam, 1e-4)
        if not accepted:
            # Tiny predicted decrease, or no decrease possible: at the
            # minimum to round-off.
            converged = True
            break
        if lam == 0.0 and step_norm > _ACCEL_RATIO * prev_step:
            # Gauss-Newton converges only linearly when the residual's
            # second-order term is not negligible (short, noisy arcs: the
            # plane tilt about the chord). Extrapolate along the step while
            # the cost keeps decreasing.
            alpha = 1.0
            extrapolated = False
            for _ in range(6):
                trial2 = _Apply(state, 2.0 * alpha * delta)
                res2, _ = _Residuals(trial2, PT, tube, False)
                cost2 = _Cost(res2, w)
                if cost2 >= cost_t:
                    break
                alpha *= 2.0
                trial, cost_t = trial2, cost2
                extrapolated = True
            if extrapolated:
                res_t, J_t = _Residuals(trial, PT, tube, True)
        prev_step = step_norm
        state = trial
        lam = 0.0 if lam < 1e-6 else lam / 10.0
        res, J = res_t, J_t
        if loss != "linear":
            scale = _RobustScale(res)
            w_new = _Weights(res, loss, scale)
            w_change = float(np.abs(w_new - w).max())
            w = w_new
        if w_change < 1e-6 and (
            step_norm < 1e-12 or cost - cost_t <= _PRED_TOL * cost
        ):
            converged = True  # Fallback when the prediction is off.
            H, _ = _Normal(J, res, w)
            break
    if not converged:
        raise ArcFitError(
            f"FitArc: Levenberg-Marquardt did not converge in "
            f"{max_iterations} iterations; the points may not lie on an arc. "
            "Check the cloud, or pass a robust loss / ransac=True."
        )
    return state, it, H, w, res


# --------------------------------------------------------------------------
# Starts.


def _PlaneChecks(evals):
    """The coincidence and collinearity checks on the ascending eigenvalues
    of the centred points' 3x3 scatter matrix."""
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


def _ClosedFormStart(PT, evals, evecs):
    """Plane by scatter-matrix eigenvectors, Taubin circle in the plane.

    PT: centred points as columns (3, N); evals, evecs: eigh of PT PT^T.
    """
    _PlaneChecks(evals)
    # In-plane basis e1, e2 (largest spread first), normal e1 x e2.
    B = evecs[:, ::-1].copy()
    XY = B[:, :2].T @ PT
    B[:, 2] = _Cross(B[:, 0], B[:, 1])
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
    return _State(p0=-s * R[:, 1], R=R, k=k)


def _StartFromCircle(PT, center, radius, normal):
    """State of a given circle; PT: centred points as columns (3, N)."""
    n = normal / np.linalg.norm(normal)
    # P0: the circle point nearest the centroid (the origin), in the plane.
    v = -center
    v = v - (v @ n) * n
    if np.linalg.norm(v) < 1e-12 * radius:
        v = PT[:, 0] - center
        v = v - (v @ n) * n
    if np.linalg.norm(v) == 0.0:
        v = _Cross(n, [1.0, 0.0, 0.0])
        if np.linalg.norm(v) < 0.1:
            v = _Cross(n, [0.0, 1.0, 0.0])
    v = v / np.linalg.norm(v)
    p0 = center + radius * v
    m = -v
    t = _Cross(m, n)
    return _State(p0=p0, R=np.stack((t, m, n), axis=1), k=1.0 / radius)


def _CircumCircles(A, B, C):
    """Circles through point triples, vectorised. Returns centres (K, 3),
    radii (K,), unit normals (K, 3) and a validity mask."""
    a = B - A
    b = C - A
    nvec = np.cross(a, b)
    nn = np.einsum("ij,ij->i", nvec, nvec)
    aa = np.einsum("ij,ij->i", a, a)
    bb = np.einsum("ij,ij->i", b, b)
    scale2 = np.maximum(aa, bb)
    valid = nn > 1e-12 * scale2 * scale2
    nn_safe = np.where(valid, nn, 1.0)
    num = np.cross(aa[:, None] * b - bb[:, None] * a, nvec)
    off = num / (2.0 * nn_safe[:, None])
    centers = A + off
    radii = np.linalg.norm(off, axis=1)
    normals = nvec / np.sqrt(nn_safe)[:, None]
    return centers, radii, normals, valid


def _CircleDistances(P, centers, radii, normals):
    """Orthogonal distances (K, M) of points P (M, 3) to K circles."""
    W = P[None, :, :] - centers[:, None, :]
    z = np.einsum("kmj,kj->km", W, normals)
    w2 = np.einsum("kmj,kmj->km", W, W)
    rho = np.sqrt(np.maximum(w2 - z * z, 0.0))
    return np.hypot(z, rho - radii[:, None])


def _Ransac(P, rng, iterations, tube):
    """LMedS-scored 3-point circle hypotheses. Returns (centre, r, n)."""
    n_pts = P.shape[0]
    idx = rng.integers(0, n_pts, size=(iterations, 3))
    centers, radii, normals, valid = _CircumCircles(
        P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    )
    valid &= radii > tube
    if not np.any(valid):
        raise ArcFitError(
            "FitArc: RANSAC found no non-collinear point triple; the points "
            "look like a straight line."
        )
    centers, radii, normals = centers[valid], radii[valid], normals[valid]
    sub = P if n_pts <= 1000 else P[rng.choice(n_pts, 1000, replace=False)]
    d = _CircleDistances(sub, centers, radii, normals)
    if tube > 0.0:
        d = np.abs(d - tube)
    score = np.median(d * d, axis=1)
    best = int(np.argmin(score))
    return centers[best], float(radii[best]), normals[best]


# --------------------------------------------------------------------------
# Public API.


def FitArc(
    points: np.ndarray,
    *,
    tube_radius: float = 0.0,
    normal_hint: np.ndarray | None = None,
    initial: ArcFit | None = None,
    loss: str = "linear",
    ransac: bool = False,
    ransac_iterations: int = 300,
    inlier_threshold: float | None = None,
    seed: int | None = None,
    min_curvature_snr: float = 5.0,
    max_iterations: int = 100,
    noise_correction: bool = False,
) -> ArcFit:
    """Fits a spatial arc (3-D circle) to rod points.

    Minimises the sum of squared orthogonal distances of the points to the
    circle (the maximum-likelihood fit under isotropic Gaussian noise), or,
    with ``tube_radius = rho > 0``, the squared residuals
    ``dist(point, circle) - rho`` of surface points of a tube of radius rho
    about the circle (the fitted circle is then the rod centreline).

    Args:
        points: Points, shape (N, 3), metres, in any frame (normally W).
        tube_radius: Rod (tube) radius rho, m. 0 fits the points themselves;
            > 0 treats them as points on the rod's surface.
        normal_hint: Reference normal, shape (3,); the result satisfies
            ``normal . normal_hint >= 0``.
        initial: A previous fit to warm-start from (the closed-form start is
            skipped). With no ``normal_hint`` the normal keeps continuity
            with ``initial.normal``.
        loss: "linear" (least squares), "huber" or "cauchy" (IRLS with the
            scale re-estimated from the residuals' median at every step).
        ransac: Start from the best of ``ransac_iterations`` random 3-point
            circles (least-median-of-squares score), then refine on the
            inliers (residual within 3 sigma, sigma from the median
            residual, or within ``inlier_threshold``), re-classifying the
            inliers after each refinement.
        ransac_iterations: Number of 3-point hypotheses.
        inlier_threshold: Fixed inlier cut-off on the point-to-model
            distance, m; default is the 3-sigma equivalent of the robust
            scale.
        seed: Seed for RANSAC sampling.
        min_curvature_snr: The straightness test's threshold: the fit is
            rejected when ``|1/r| < min_curvature_snr * curvature_std``.
        max_iterations: Levenberg-Marquardt iteration limit per stage.
        noise_correction: With ``tube_radius > 0``, remove the second-order
            noise bias of the surface fit (module docstring, "Noise bias"):
            after the fit, estimate the noise sigma from the residuals and
            refit with the tube radius ``sqrt(tube_radius^2 + sigma^2)``,
            the expected distance of a noisy surface point from the
            centreline. One more (warm-started) stage; ``rms_distance`` is
            then about that corrected surface. Ignored without a tube.

    Returns:
        The ArcFit.

    Raises:
        ArcFitError: Bad shape, non-finite coordinates, fewer than 3 points
            (6 with a tube), coincident or collinear points, a rod too
            straight for its radius to be determined, a fitted radius not
            larger than ``tube_radius``, or no convergence.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ArcFitError(
            f"FitArc: points must have shape (N, 3), got {P.shape}."
        )
    if not np.isfinite(P).all():
        n_bad = int(np.count_nonzero(~np.isfinite(P).all(axis=1)))
        raise ArcFitError(
            f"FitArc: {n_bad} of {P.shape[0]} points have non-finite "
            "coordinates (NaN/inf); drop them first, e.g. "
            "points[np.isfinite(points).all(axis=1)]."
        )
    n_pts = P.shape[0]
    if n_pts < 3:
        raise ArcFitError(
            f"FitArc: an arc needs at least 3 finite points, got {n_pts}."
        )
    tube = float(tube_radius)
    if not (math.isfinite(tube) and tube >= 0.0):
        raise ArcFitError(
            f"FitArc: tube_radius must be finite and >= 0, got {tube_radius}."
        )
    if tube > 0.0 and n_pts < _NUM_PARAMS:
        raise ArcFitError(
            f"FitArc: a tube fit needs at least {_NUM_PARAMS} points (one "
            f"scalar residual each), got {n_pts}."
        )
    if loss not in ("linear", "huber", "cauchy"):
        raise ArcFitError(
            f"FitArc: loss must be 'linear', 'huber' or 'cauchy', got {loss!r}."
        )
    if normal_hint is not None:
        hint = np.asarray(normal_hint, dtype=float).reshape(3)
        if not (np.isfinite(hint).all() and np.linalg.norm(hint) > 0.0):
            raise ArcFitError(
                "FitArc: normal_hint must be a finite non-zero 3-vector."
            )
    elif initial is not None:
        hint = np.asarray(initial.normal, dtype=float)
    else:
        hint = None

    # Shift to the centroid for conditioning; shift back at the end.
    PT = P.T.copy()
    origin = PT.sum(axis=1) / n_pts
    PT -= origin[:, None]
    evals, evecs = np.linalg.eigh(PT @ PT.T)
    length_scale = math.sqrt(float(evals.sum()) / n_pts)

    if initial is not None:
        _PlaneChecks(evals)
        state = _StartFromCircle(
            PT,
            np.asarray(initial.center, dtype=float) - origin,
            float(initial.radius),
            np.asarray(initial.normal, dtype=float),
        )
    else:
        state = _ClosedFormStart(PT, evals, evecs)

    total_iters = 0
    inliers = np.ones(n_pts, dtype=bool)
    if ransac:
        rng = np.random.default_rng(seed)
        c, r, nrm = _Ransac(PT.T, rng, ransac_iterations, tube)
        state = _StartFromCircle(PT, c, r, nrm)
        cut = _CUT_1D if tube > 0.0 else _CUT_2D
        for _ in range(5):
            res_all, _ = _Residuals(state, PT, tube, False)
            thr = (
                inlier_threshold
                if inlier_threshold is not None
                else cut * _RobustScale(res_all)
            )
            new_inliers = _Dist(res_all) <= thr
            if np.count_nonzero(new_inliers) < max(3, _NUM_PARAMS // 2 + 1):
                raise ArcFitError(
                    "FitArc: RANSAC kept fewer than 4 inliers; the cloud has "
                    "no dominant arc. Check the segmentation."
                )
            if total_iters > 0 and np.array_equal(new_inliers, inliers):
                break
            inliers = new_inliers
            state, it, H, w, res = _Lm(
                state,
                PT[:, inliers],
                tube,
                loss,
                length_scale,
                max_iterations,
            )
            total_iters += it
    else:
        state, it, H, w, res = _Lm(
            state, PT, tube, loss, length_scale, max_iterations
        )
        total_iters += it

    fit_tube = tube
    if tube > 0.0 and noise_correction:
        # E[dist] = sqrt(tube^2 + sigma^2) to second order (see the module
        # docstring); refit with that radius, sigma^2 from the residuals.
        n_used = res.shape[1] if w is None else float(w.sum())
        if n_used > _NUM_PARAMS:
            sigma2 = _Cost(res, w) / (n_used - _NUM_PARAMS)
            fit_tube = math.sqrt(tube * tube + sigma2)
            state, it, H, w, res = _Lm(
                state,
                PT[:, inliers] if ransac else PT,
                fit_tube,
                loss,
                length_scale,
                max_iterations,
            )
            total_iters += it
    if loss != "linear" and not ransac:
        cut = _CUT_1D if tube > 0.0 else _CUT_2D
        inliers = _Dist(res) <= cut * _RobustScale(res)

    # Curvature uncertainty and the straightness test.
    k = state.k
    ssr = _Cost(res, w)
    if w is None:
        dof = res.size - _NUM_PARAMS
    else:
        dof = float(w.sum()) * res.shape[0] - _NUM_PARAMS
    if dof > 0:
        try:
            cov_kk = float(np.linalg.solve(H, _E_K)[5])
        except np.linalg.LinAlgError:
            cov_kk = math.inf
        # cov_kk H_kk = 1 / (1 - R^2), R the curvature's correlation with
        # the other parameters: huge when the normal matrix is singular.
        if not (0.0 < cov_kk * H[5, 5] < 1e14):
            raise ArcFitError(
                "FitArc: the fit is degenerate (singular normal matrix): "
                "the points do not determine a unique arc. Check "
                "tube_radius (units) and that the points lie along one rod."
            )
        sigma_k = math.sqrt(max(ssr / dof * cov_kk, 0.0))
        if not math.isfinite(sigma_k) or abs(k) < min_curvature_snr * sigma_k:
            raise ArcFitError(
                f"FitArc: the rod is too straight for its radius to be "
                f"determined: curvature {k:.4g} +- {sigma_k:.3g} 1/m (1 "
                f"sigma), below the required {min_curvature_snr:g} sigma "
                f"(radius would be {1.0 / max(abs(k), 1e-300):.4g} m, "
                "unreliable). Treat the rod as straight, or observe more of "
                "its length."
            )
    else:
        sigma_k = math.nan
        if k == 0.0:
            raise ArcFitError("FitArc: the points lie on a straight line.")

    radius = 1.0 / abs(k)
    R = state.R
    normal = R[:, 2].copy()
    center = state.p0 + R[:, 1] / k
    if tube > 0.0 and radius <= tube:
        raise ArcFitError(
            f"FitArc: fitted radius {radius:.4g} m is not larger than the "
            f"tube radius {tube:.4g} m; check tube_radius and the units."
        )
    if hint is not None:
        if normal @ hint < 0.0:
            normal *= -1.0
    elif normal[np.argmax(np.abs(normal))] < 0.0:
        normal *= -1.0

    # Report statistics on the inliers, in the original coordinates.
    all_in = bool(inliers.all())
    ST = (PT if all_in else PT[:, inliers]) - center[:, None]
    f1 = normal @ ST
    f2 = (ST * ST).sum(axis=0) - radius**2
    e_paper = f1 * f1 + f2 * f2
    e_mean = float(e_paper.sum()) / e_paper.size
    e_paper -= e_mean
    e_var = float(e_paper @ e_paper) / e_paper.size
    # After RANSAC the last refinement ran on exactly the inliers.
    res_in = res if (ransac or all_in) else res[:, inliers]
    rms = math.sqrt(_Cost(res_in, None) / res_in.shape[1])
    swept = _SweptAngle(ST, normal)
    if tube > 0.0:
        # A tube fit has a spurious solution for a straight rod: a huge
        # circle passing beside the points at distance rho, where the
        # circle's sagitta only enters the residual at second order
        # (sagitta^2 / 2 rho) and hides in the noise; its covariance does
        # not flag it. A rod is only seen as bent if the centreline arc over
        # the observed points bulges by more than the rod's radius.
        sagitta = radius * (1.0 - math.cos(min(swept, math.pi) / 2.0))
        if sagitta < tube:
            raise ArcFitError(
                f"FitArc: the rod is too straight for its radius to be "
                f"determined: over the observed points the fitted arc "
                f"(radius {radius:.4g} m) bulges only {sagitta * 1e3:.3g} mm, "
                f"less than the rod radius {tube * 1e3:.3g} mm, so the tube "
                "fit cannot tell it from a straight rod. Treat the rod as "
                "straight, or observe more of its length."
            )

    center += origin
    for x in (center, normal, inliers):
        x.setflags(write=False)
    return ArcFit(
        radius=float(radius),
        center=center,
        normal=normal,
        residual_mean=e_mean,
        residual_variance=e_var,
        rms_distance=rms,
        inliers=inliers,
        iterations=int(total_iters),
        num_points=int(n_pts),
        swept_angle=swept,
        curvature_std=float(sigma_k),
        tube_radius=tube,
    )


def _SweptAngle(ST, normal):
    """2 pi minus the largest angular gap of the points (columns of ST,
    relative to the centre) about the normal."""
    if ST.shape[1] < 2:
        return 0.0
    s0 = ST[:, 0]
    u = s0 - (s0 @ normal) * normal
    u = u / np.linalg.norm(u)
    v = _Cross(normal, u)
    ang = np.sort(np.arctan2(v @ ST, u @ ST))
    gaps = np.diff(ang)
    wrap = 2.0 * math.pi - (ang[-1] - ang[0])
    max_gap = max(float(gaps.max()) if gaps.size else 0.0, wrap)
    return 2.0 * math.pi - max_gap
