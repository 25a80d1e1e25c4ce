"""FitArc: the arc fit, from its pieces (docs/design.md 2.1).

1. Closed-form start (start.ClosedFormStart), or the ``initial`` fit, or
   the best RANSAC hypothesis (ransac.RansacStart).
2. Geometric refinement (refine.Refine), on the RANSAC inliers if asked,
   with a robust loss if asked (robust), and for a tube the noise-bias
   correction (refine.NoiseCorrectedTube).
3. The straightness test and the reported statistics (below).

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
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.common.choices import ARC_FIT_LOSSES, ArcFitLoss
from drake_shapeservo.perception.arc_fit.circle import (
    CURVATURE,
    NUM_PARAMS,
    CircleState,
    Cross,
)
from drake_shapeservo.perception.arc_fit.ransac import (
    RansacStart,
    RefineOnInliers,
)
from drake_shapeservo.perception.arc_fit.refine import (
    Cost,
    NoiseCorrectedTube,
    Refine,
    Refinement,
    Solve,
)
from drake_shapeservo.perception.arc_fit.result import ArcFit, ArcFitError
from drake_shapeservo.perception.arc_fit.robust import Inliers
from drake_shapeservo.perception.arc_fit.start import (
    CentredScatter,
    ClosedFormStart,
    PlaneChecks,
    StartFromCircle,
)

_E_K = np.eye(NUM_PARAMS)[CURVATURE]  # Selects the curvature increment.

DEFAULT_MAX_ITERATIONS = 500
"""FitArc's default Levenberg-Marquardt iteration limit per stage.

A cap against a refinement that never settles, not a time budget. Where
Gauss-Newton converges only linearly (a cloud that is not quite an arc:
random-100's task 33, whose crop box let gripper points in), the cost
falls by a near-constant factor per step, and the stopping rule (the
predicted decrease below 1e-10 of the cost) takes 150 to 190 steps; at
step 100 such a fit is within 10 micrometres of its minimum. The old cap
of 100 refused it ("did not converge"). 500 allows a contraction of 0.95 a
step; a warm-started frame of the loop takes under 20."""


def FitArc(
    points: np.ndarray,
    *,
    tube_radius: float = 0.0,
    normal_hint: np.ndarray | None = None,
    initial: ArcFit | None = None,
    loss: ArcFitLoss = "linear",
    ransac: bool = False,
    ransac_iterations: int = 300,
    inlier_threshold: float | None = None,
    seed: int | None = None,
    min_curvature_snr: float = 5.0,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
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
        loss: One of ARC_FIT_LOSSES: "linear" (least squares), "huber" or
            "cauchy" (IRLS with the scale re-estimated from the residuals'
            median at every step).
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
        max_iterations: Levenberg-Marquardt iteration limit per stage
            (DEFAULT_MAX_ITERATIONS).
        noise_correction: With ``tube_radius > 0``, remove the second-order
            noise bias of the surface fit (arc_fit.refine's docstring,
            "Noise bias"): after the fit, estimate the noise sigma from the
            residuals and refit with the tube radius
            ``sqrt(tube_radius^2 + sigma^2)``, the expected distance of a
            noisy surface point from the centreline. One more
            (warm-started) stage; ``rms_distance`` is then about that
            corrected surface. Ignored without a tube.

    Returns:
        The ArcFit.

    Raises:
        ArcFitError: Bad shape, non-finite coordinates, fewer than 3 points
            (6 with a tube), coincident or collinear points, a rod too
            straight for its radius to be determined, a fitted radius not
            larger than ``tube_radius``, or no convergence.
    """
    P, tube, hint = _CheckInputs(
        points, tube_radius, loss, normal_hint, initial
    )
    PT, origin, evals, evecs = CentredScatter(P)
    length_scale = math.sqrt(float(evals.sum()) / P.shape[0])
    state = _Start(PT, origin, evals, evecs, initial)
    refine = dict(
        tube=tube,
        loss=loss,
        length_scale=length_scale,
        max_iterations=max_iterations,
    )
    inliers = np.ones(P.shape[0], dtype=bool)
    if ransac:
        state = RansacStart(
            PT, np.random.default_rng(seed), ransac_iterations, tube
        )
        fit, inliers = RefineOnInliers(
            state, PT, inlier_threshold=inlier_threshold, **refine
        )
    else:
        fit = Refine(state, PT, **refine)
    if tube > 0.0 and noise_correction:
        fit = _NoiseCorrection(fit, PT[:, inliers] if ransac else PT, refine)
    if loss != "linear" and not ransac:
        inliers = Inliers(fit.residuals, tube)
    sigma_k = _CurvatureStd(fit, min_curvature_snr)
    return _Result(fit, PT, origin, inliers, hint, tube, sigma_k, ransac)


def _CheckInputs(points, tube_radius, loss, normal_hint, initial):
    """The points (N, 3), the tube radius and the normal reference (or
    None), checked.

    Raises:
        ArcFitError: naming what is wrong.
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
    if tube > 0.0 and n_pts < NUM_PARAMS:
        raise ArcFitError(
            f"FitArc: a tube fit needs at least {NUM_PARAMS} points (one "
            f"scalar residual each), got {n_pts}."
        )
    if loss not in ARC_FIT_LOSSES:
        raise ArcFitError(
            f"FitArc: loss must be one of {', '.join(ARC_FIT_LOSSES)}, got "
            f"{loss!r}."
        )
    if normal_hint is not None:
        hint = np.asarray(normal_hint, dtype=float).reshape(3)
        if not (np.isfinite(hint).all() and np.linalg.norm(hint) > 0.0):
            raise ArcFitError(
                "FitArc: normal_hint must be a finite non-zero 3-vector."
            )
        return P, tube, hint
    if initial is not None:
        return P, tube, np.asarray(initial.normal, dtype=float)
    return P, tube, None


def _Start(PT, origin, evals, evecs, initial) -> CircleState:
    """The closed-form start, or the ``initial`` fit's circle (warm start);
    either way the points' plane is checked first.

    Raises:
        ArcFitError: the points coincide or are collinear.
    """
    if initial is None:
        return ClosedFormStart(PT, evals, evecs)
    PlaneChecks(evals)
    return StartFromCircle(
        PT,
        np.asarray(initial.center, dtype=float) - origin,
        float(initial.radius),
        np.asarray(initial.normal, dtype=float),
    )


def _NoiseCorrection(fit: Refinement, PT, refine: dict) -> Refinement:
    """The tube fit refitted with the noise-corrected tube radius
    (E[dist] = sqrt(tube^2 + sigma^2) to second order, arc_fit.refine),
    warm-started from ``fit``; ``fit`` itself when sigma is unknown."""
    fit_tube = NoiseCorrectedTube(fit, refine["tube"])
    if fit_tube is None:
        return fit
    corrected = Refine(fit.state, PT, **dict(refine, tube=fit_tube))
    return dataclasses.replace(
        corrected, iterations=fit.iterations + corrected.iterations
    )


def _CurvatureStd(fit: Refinement, min_curvature_snr: float) -> float:
    """The curvature's Gauss-Newton standard deviation sigma_k (1/m), NaN
    without redundancy; the straightness test (module docstring).

    Raises:
        ArcFitError: a singular normal matrix, or a rod too straight.
    """
    res, w, H, k = fit.residuals, fit.weights, fit.H, fit.state.k
    if w is None:
        dof = res.size - NUM_PARAMS
    else:
        dof = float(w.sum()) * res.shape[0] - NUM_PARAMS
    if not dof > 0:
        if k == 0.0:
            raise ArcFitError("FitArc: the points lie on a straight line.")
        return math.nan
    try:
        cov_kk = float(Solve(H, _E_K)[CURVATURE])
    except np.linalg.LinAlgError:
        cov_kk = math.inf
    # cov_kk H_kk = 1 / (1 - R^2), R the curvature's correlation with
    # the other parameters: huge when the normal matrix is singular.
    if not (0.0 < cov_kk * H[CURVATURE, CURVATURE] < 1e14):
        raise ArcFitError(
            "FitArc: the fit is degenerate (singular normal matrix): "
            "the points do not determine a unique arc. Check "
            "tube_radius (units) and that the points lie along one rod."
        )
    sigma_k = math.sqrt(max(Cost(res, w) / dof * cov_kk, 0.0))
    if not math.isfinite(sigma_k) or abs(k) < min_curvature_snr * sigma_k:
        raise ArcFitError(
            f"FitArc: the rod is too straight for its radius to be "
            f"determined: curvature {k:.4g} +- {sigma_k:.3g} 1/m (1 "
            f"sigma), below the required {min_curvature_snr:g} sigma "
            f"(radius would be {1.0 / max(abs(k), 1e-300):.4g} m, "
            "unreliable). Treat the rod as straight, or observe more of "
            "its length."
        )
    return sigma_k


def _Result(fit, PT, origin, inliers, hint, tube, sigma_k, ransac) -> ArcFit:
    """The ArcFit of a converged, curved-enough fit, in the original
    coordinates, with its statistics on the inliers.

    Raises:
        ArcFitError: a tube fit's radius not above the tube radius, or its
            sagitta under the tube radius (too straight).
    """
    state: CircleState = fit.state
    radius = 1.0 / abs(state.k)
    normal = state.Normal()
    center = state.Center()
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
    all_in = bool(inliers.all())
    ST = (PT if all_in else PT[:, inliers]) - center[:, None]
    e_mean, e_var = _PaperResidualStats(ST, normal, radius)
    # After RANSAC the last refinement ran on exactly the inliers.
    res = fit.residuals
    res_in = res if (ransac or all_in) else res[:, inliers]
    rms = math.sqrt(Cost(res_in, None) / res_in.shape[1])
    swept = _SweptAngle(ST, normal)
    if tube > 0.0:
        _CheckTubeSagitta(radius, swept, tube)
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
        iterations=int(fit.iterations),
        num_points=int(PT.shape[1]),
        swept_angle=swept,
        curvature_std=float(sigma_k),
        tube_radius=tube,
    )


def _PaperResidualStats(ST, normal, radius):
    """Mean and population variance of the paper's Eq. 1 residual
    ``e = f1^2 + f2^2`` (ArcFit.residual_mean) of the points ST (3, M),
    relative to the centre."""
    f1 = normal @ ST
    f2 = (ST * ST).sum(axis=0) - radius**2
    e_paper = f1 * f1 + f2 * f2
    e_mean = float(e_paper.sum()) / e_paper.size
    e_paper -= e_mean
    e_var = float(e_paper @ e_paper) / e_paper.size
    return e_mean, e_var


def _CheckTubeSagitta(radius, swept, tube):
    """A tube fit has a spurious solution for a straight rod: a huge circle
    passing beside the points at distance rho, where the circle's sagitta
    only enters the residual at second order (sagitta^2 / 2 rho) and hides
    in the noise; its covariance does not flag it. A rod is only seen as
    bent if the centreline arc over the observed points bulges by more
    than the rod's radius.

    Raises:
        ArcFitError: it does not.
    """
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


def _SweptAngle(ST, normal):
    """2 pi minus the largest angular gap of the points (columns of ST,
    relative to the centre) about the normal."""
    if ST.shape[1] < 2:
        return 0.0
    s0 = ST[:, 0]
    u = s0 - (s0 @ normal) * normal
    u = u / math.sqrt(float(u @ u))
    v = Cross(normal, u)
    ang = np.sort(np.arctan2(v @ ST, u @ ST))
    gaps = np.diff(ang)
    wrap = 2.0 * math.pi - (ang[-1] - ang[0])
    max_gap = max(float(gaps.max()) if gaps.size else 0.0, wrap)
    return 2.0 * math.pi - max_gap
