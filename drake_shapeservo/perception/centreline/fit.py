"""`EstimateCentreline`: rod surface points -> M centreline points.

The steps (docs/design.md 2.5):

1. check the input; order the points (``ordering``), or refuse; the
   pieces of the cloud off the rod's path from F to G are clutter and are
   left out of the fit;
2. start: the anchored spline (``spline``) fitted, by linear least squares
   with the bending penalty, to the coarse centreline of the ordering;
3. tube fit: Gauss-Newton with IRLS weights on the residual
   ``e_i = |x_i - p(u_i)| - r`` of every point (u_i its foot on the curve),
   which is exact for a point anywhere on the surface of a tube of radius
   r about the curve, so the curve converges to the axis, not to the
   visible surface; the free control points are the unknowns and the
   anchors stay put;
4. checks: inlier share, length, self-contact; then the M points at equal
   arc length, the curve's length normalised to L.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from scipy.spatial import cKDTree

from drake_shapeservo.perception.arc_fit.robust import RobustScale, Weights
from drake_shapeservo.perception.centreline.errors import (
    CentrelineFitError,
    CentrelineInputError,
    TooFewCentrelinePointsError,
)
from drake_shapeservo.perception.centreline.ordering import OrderPoints
from drake_shapeservo.perception.centreline.params import CentrelineParams
from drake_shapeservo.perception.centreline.result import CentrelineEstimate
from drake_shapeservo.perception.centreline.spline import (
    AnchoredControlPoints,
    CumulativeLength,
    GrevilleAbscissae,
    ResampleByArcLength,
    SampledBasis,
    SecondDifferences,
)

# Inlier cut-off in robust sigmas (3 sigma of a scalar residual), and the
# smallest noise scale the weights use [m] (noise-free synthetic clouds).
_INLIER_SIGMAS = 3.0
_MIN_SCALE = 2e-5
# Damping of the steps along the curve (a reparametrisation), relative to
# the normal matrix's mean diagonal.
_SLIDING = 0.1
# The fit stops when an accepted step lowers the weighted cost by less than
# this share.
_COST_TOLERANCE = 1e-3
# The window (in samples either side) of the nearest-sample search after the
# first step.
_WINDOW = np.arange(-3, 4)


def EstimateCentreline(
    points_W,
    *,
    X_WF: RigidTransform,
    X_WG: RigidTransform,
    X_WC: RigidTransform,
    length: float,
    radius: float,
    params: CentrelineParams | None = None,
) -> CentrelineEstimate:
    """Estimates the rod's centreline from one frame's surface points.

    Args:
        points_W: (N, 3) rod points in W [m], as the loop's
            DepthCloudProcessor gives them (cropped, F and gripper
            excluded, outliers mostly removed).
        X_WF: the clamp frame F: origin on the centreline at the clamp, +z
            the rod's tangent into the rod (docs/design.md, Conventions).
        X_WG: the grasp frame G (= E in the loop): origin on the centreline
            at the grasped end, +z the tangent continuing F -> G.
        X_WC: the camera pose (only its position is used: the visible
            surface faces it).
        length: the rod length L [m].
        radius: the rod radius r [m].
        params: the estimator's parameters; None takes the defaults.

    Returns:
        The estimate: M points at s = k L / M, k = 1..M, and its quality.

    Raises:
        CentrelineInputError: malformed arguments.
        TooFewCentrelinePointsError: fewer than params.min_points points.
        CentrelineGapError: a stretch longer than max_gap L is unobserved.
        CentrelineOrderingError: the points cannot be ordered (contact,
            crossing, self-occlusion, clutter branching off the rod).
        CentrelineFitError: the fitted curve does not explain the points.
        (All are CentrelineError, with a CentrelineRefusal ``code``.)
    """
    params = CentrelineParams() if params is None else params
    params.Validate()
    points, ends, L, r = _CheckInput(
        points_W, X_WF, X_WG, X_WC, length, radius, params.max_length_error
    )
    p_WF, t_F, p_WG, t_G, p_WC = ends
    if len(points) < params.min_points:
        raise TooFewCentrelinePointsError(
            f"{len(points)} rod points, need at least {params.min_points} "
            "(occlusion or empty crop?)"
        )
    voxel = params.voxel_size if params.voxel_size > 0 else r
    ordering = OrderPoints(
        points,
        p_WF=p_WF,
        p_WG=p_WG,
        p_WC=p_WC,
        length=L,
        radius=r,
        voxel=voxel,
        link_factor=params.link_factor,
        max_gap=params.max_gap * L,
    )
    basis = SampledBasis.Make(params.num_intervals)
    P = AnchoredControlPoints(
        basis, p_WF=p_WF, t_F=t_F, p_WG=p_WG, t_G=t_G, length=L
    )
    P = _FitToSkeleton(basis, P, ordering.skeleton, params.smoothing)
    # Clutter the ordering dropped (pieces off the rod) stays out of the fit.
    rod_points = points[ordering.on_rod]
    stride = max(1, math.ceil(len(rod_points) / params.max_fit_points))
    fit = _TubeFit(basis, P, rod_points[::stride], r, params)
    return _Finish(basis, fit, ordering, L, r, len(points), params)


def _CheckInput(points_W, X_WF, X_WG, X_WC, length, radius, max_length_error):
    points = np.asarray(points_W, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        if points.size == 0:
            points = np.zeros((0, 3))
        else:
            raise CentrelineInputError(
                f"points_W must have shape (N, 3), got {points.shape}."
            )
    if not np.all(np.isfinite(points)):
        raise CentrelineInputError(
            "points_W holds non-finite coordinates; drop them upstream."
        )
    for name, X in (("X_WF", X_WF), ("X_WG", X_WG), ("X_WC", X_WC)):
        if not isinstance(X, RigidTransform):
            raise CentrelineInputError(
                f"{name} must be a pydrake RigidTransform, got {type(X)}."
            )
        if not np.all(np.isfinite(X.GetAsMatrix34())):
            raise CentrelineInputError(f"{name} is not finite.")
    values = []
    for name, value in (("length", length), ("radius", radius)):
        v = float(value)
        if not (math.isfinite(v) and v > 0):
            raise CentrelineInputError(
                f"{name} must be positive and finite [m], got {value!r}."
            )
        values.append(v)
    L, r = values
    if r >= 0.1 * L:
        raise CentrelineInputError(
            f"radius {r} m is not small against the length {L} m: the "
            "estimator models a slender rod (r < L / 10)."
        )
    p_WF, p_WG = X_WF.translation(), X_WG.translation()
    # A chord up to the length check's tolerance past L is a straight rod
    # whose true length is a little more than the one believed (a model's
    # length is uncertain; the weld gives under a taut rod's pull): the
    # fit, at least as long as the chord, is accepted by the same check.
    chord = float(np.linalg.norm(p_WG - p_WF))
    if chord > (1.0 + max_length_error) * L:
        raise CentrelineInputError(
            f"F and G are {chord:.3f} m apart, more than the rod length "
            f"{L} m allows (a straight rod, +{100 * max_length_error:.0f}%"
            "): check the frames and length."
        )
    ends = (
        p_WF,
        X_WF.rotation().col(2),
        p_WG,
        X_WG.rotation().col(2),
        X_WC.translation(),
    )
    return points, ends, L, r


def _Penalty(basis: SampledBasis, smoothing: float, num_data: float):
    """The bending penalty's (D_free, D_fixed-applied) pieces, weighted."""
    D = SecondDifferences(basis.num_control_points)
    # Scaled by the data count so that `smoothing` is independent of N: a
    # weight per row of D against a squared residual per point [m^2].
    weight = smoothing * num_data / len(D)
    return D, weight


def _FitToSkeleton(basis, P, skeleton, smoothing):
    """Linear least squares of the free control points to the coarse
    centreline (parametrised by its normalised length), anchors fixed."""
    s = CumulativeLength(skeleton)
    u = s / s[-1]
    inner = slice(1, len(skeleton) - 1)
    B = _BasisAt(basis, u[inner])
    free = basis.free
    fixed = np.ones(basis.num_control_points, dtype=bool)
    fixed[free] = False
    target = skeleton[inner] - B[:, fixed] @ P[fixed]
    D, weight = _Penalty(basis, max(smoothing, 1e-6), len(target))
    A = B[:, free].T @ B[:, free] + weight * D[:, free].T @ D[:, free]
    b = B[:, free].T @ target - weight * D[:, free].T @ (D[:, fixed] @ P[fixed])
    P = P.copy()
    P[free] = np.linalg.solve(A, b)
    return P


def _BasisAt(basis: SampledBasis, u: np.ndarray) -> np.ndarray:
    """(K, n) basis rows at u (linear interpolation between samples)."""
    x = np.clip(u, 0.0, 1.0) * (len(basis.u) - 1)
    k = np.minimum(x.astype(np.int64), len(basis.u) - 2)
    a = (x - k)[:, None]
    return (1.0 - a) * basis.B[k] + a * basis.B[k + 1]


def _Feet(samples: np.ndarray, x: np.ndarray, near=None):
    """Every point's foot on the sampled curve: (sample index k, fraction
    a) with the foot at ``(1 - a) samples[k] + a samples[k + 1]``.

    The nearest sample is searched among all samples (a k-d tree), or,
    given the previous nearest indices ``near``, within a window about
    them (the curve moves little between Gauss-Newton steps); then the
    point is projected onto the segment from it towards the nearer of its
    two neighbours."""
    S = len(samples)
    if near is None:
        _, k = cKDTree(samples).query(x)
    else:
        window = np.clip(near[:, None] + _WINDOW, 0, S - 1)
        gap = x[:, None, :] - samples[window]
        k = window[
            np.arange(len(x)), np.argmin(np.einsum("ijk,ijk->ij", gap, gap), 1)
        ]
    # The foot lies on the segment towards the nearer neighbour sample.
    k = np.clip(k, 1, S - 2)
    before = x - samples[k - 1]
    after = x - samples[k + 1]
    lo = np.where(
        np.einsum("ij,ij->i", before, before)
        < np.einsum("ij,ij->i", after, after),
        k - 1,
        k,
    )
    a = samples[lo]
    ab = samples[lo + 1] - a
    t = np.einsum("ij,ij->i", x - a, ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-300
    )
    return lo, np.clip(t, 0.0, 1.0)


def _Residuals(basis: SampledBasis, P: np.ndarray, x: np.ndarray, r, near):
    """(basis rows, unit normals, residuals e, nearest sample indices) of
    the points for curve P."""
    samples = basis.B @ P
    k, a = _Feet(samples, x, near)
    B = (1.0 - a)[:, None] * basis.B[k] + a[:, None] * basis.B[k + 1]
    delta = x - ((1.0 - a)[:, None] * samples[k] + a[:, None] * samples[k + 1])
    dist = np.linalg.norm(delta, axis=1)
    normal = delta / np.maximum(dist, 1e-300)[:, None]
    return B, normal, dist - r, k + np.rint(a).astype(np.int64)


class _TubeFitResult:
    def __init__(self, P, e, iterations):
        self.P, self.e, self.iterations = P, e, iterations


def _TubeFit(basis, P, x, r, params) -> _TubeFitResult:
    """Gauss-Newton with IRLS weights on e_i = |x_i - p(u_i)| - r over the
    free control points, with the bending penalty; steps halved while the
    weighted cost rises.

    Sliding a control point along the curve changes its parametrisation,
    not its shape, so the residuals hardly see it: that direction is
    damped (a penalty on each step's component along the curve's tangent
    at the control point's Greville abscissa), or Gauss-Newton would take
    large steps along it that buy nothing."""
    free = basis.free
    nf = basis.num_control_points - 4
    D, weight = _Penalty(basis, params.smoothing, len(x))
    Df = D[:, free]
    A_reg = weight * np.kron(Df.T @ Df, np.eye(3))
    at = _GrevilleSamples(basis)
    B, normal, e, near = _Residuals(basis, P, x, r, None)
    iterations = 0
    for iterations in range(1, params.max_iterations + 1):  # noqa: B007
        scale = max(RobustScale(e[None]), _MIN_SCALE)
        w = Weights(e[None], params.loss, scale)
        w = np.ones(len(e)) if w is None else w
        J = -(B[:, free, None] * normal[:, None, :]).reshape(len(e), 3 * nf)
        Jw = J * w[:, None]
        A = Jw.T @ J + A_reg
        A += _SlidingPenalty(basis.B[at] @ P, basis.B[at + 1] @ P, A)
        DP = D @ P
        g = Jw.T @ e + weight * (Df.T @ DP).reshape(-1)
        step = -np.linalg.solve(A, g).reshape(nf, 3)
        cost = np.dot(w, e * e) + weight * np.sum(DP * DP)
        for _ in range(4):
            P_new = P.copy()
            P_new[free] += step
            B_new, normal_new, e_new, near_new = _Residuals(
                basis, P_new, x, r, near
            )
            DP_new = D @ P_new
            new_cost = np.dot(w, e_new * e_new) + weight * np.sum(DP_new**2)
            if new_cost <= cost:
                break
            step *= 0.5
        else:
            break  # no descent left: converged to the noise
        P, B, normal, e, near = P_new, B_new, normal_new, e_new, near_new
        if np.max(np.abs(step)) < params.tolerance or (
            cost - new_cost <= _COST_TOLERANCE * cost
        ):
            break
    return _TubeFitResult(P, e, iterations)


def _GrevilleSamples(basis: SampledBasis) -> np.ndarray:
    """Indices of the samples at (just below) the free control points'
    Greville abscissae."""
    u = GrevilleAbscissae(basis.num_intervals)[basis.free]
    return np.minimum(
        np.round(u * (len(basis.u) - 1)).astype(np.int64), len(basis.u) - 2
    )


def _SlidingPenalty(p_a, p_b, A):
    """Block-diagonal penalty on the steps' components along t = p_b - p_a
    (unit), relative to the normal matrix's mean diagonal."""
    t = p_b - p_a
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    nf = len(t)
    out = np.zeros((nf, 3, nf, 3))
    index = np.arange(nf)
    out[index, :, index, :] = np.einsum("ji,jk->jik", t, t) * (
        _SLIDING * np.trace(A) / len(A)
    )
    return out.reshape(3 * nf, 3 * nf)


def _Finish(basis, fit, ordering, L, r, num_points, params):
    """Quality, the refusals of a fit, and the M points."""
    e = fit.e
    scale = max(RobustScale(e[None]), _MIN_SCALE)
    inliers = np.abs(e) <= _INLIER_SIGMAS * scale
    inlier_fraction = float(np.mean(inliers))
    rms = float(np.sqrt(np.mean(e[inliers] ** 2)))
    if inlier_fraction < params.min_inlier_fraction:
        raise CentrelineFitError(
            f"the fitted centreline explains only {100 * inlier_fraction:.0f}"
            f"% of the points (need {100 * params.min_inlier_fraction:.0f}%):"
            " the cloud is not one rod of the given radius."
        )
    samples = basis.B @ fit.P
    s = CumulativeLength(samples)
    if abs(s[-1] / L - 1.0) > params.max_length_error:
        raise CentrelineFitError(
            f"the fitted centreline is {s[-1]:.3f} m long, the rod {L:.3f} m "
            f"(more than {100 * params.max_length_error:.0f}% apart): the "
            "points do not follow one inextensible rod from F to G (check "
            "the rod length, the frames, or the ordering)."
        )
    _CheckNoContact(samples[::2], s[::2], (2.0 + params.contact_clearance) * r)
    M = params.num_points
    fractions = np.arange(1, M + 1) / M
    return CentrelineEstimate(
        points=ResampleByArcLength(samples, fractions),
        arc_lengths=fractions * L,
        length=float(s[-1]),
        rms_distance=rms,
        inlier_fraction=inlier_fraction,
        num_points=num_points,
        num_fit_points=len(e),
        iterations=fit.iterations,
        max_gap=ordering.max_gap,
        control_points=fit.P,
        num_clutter_points=ordering.num_clutter_points,
    )


def _CheckNoContact(samples, s, distance):
    """Raises if parts of the curve more than a half turn of diameter
    `distance` apart along it come closer than `distance`."""
    # The pairs within `distance` from a k-d tree, not all S^2 of them.
    pairs = cKDTree(samples).query_pairs(distance, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    chord = np.linalg.norm(samples[a] - samples[b], axis=1)
    close = (np.abs(s[a] - s[b]) > 0.5 * math.pi * distance) & (
        chord < distance
    )
    if np.any(close):
        # The first pair in row-major order, as a full distance matrix
        # would name it.
        first = np.lexsort((b[close], a[close]))[0]
        a, b, chord = a[close][first], b[close][first], chord[close][first]
        raise CentrelineFitError(
            f"the fitted centreline comes within {chord:.3f} m of "
            f"itself (at {s[a]:.3f} m and {s[b]:.3f} m along it; the rod is "
            f"{distance:.3f} m thick with clearance): the rod touches or "
            "crosses itself and its points cannot be told apart."
        )
