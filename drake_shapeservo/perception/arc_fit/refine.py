"""Geometric refinement: Gauss-Newton with a Levenberg-Marquardt fallback.

`Refine` minimises the (weighted) sum of squared residuals of
circle.Residuals over the six local increments, with the analytic
Jacobian: the orthogonal distances of the points to the circle, or for a
tube of radius rho ``dist - rho`` of its surface points. Robust losses
reweight the points at every step (robust.Weights, IRLS).

Noise bias of the tube fit (`NoiseCorrectedTube`). Orthogonal-distance fits
are not consistent under noise (the position of each point on the surface
is a nuisance parameter): a surface point at distance rho from the
centreline plus isotropic noise sigma per coordinate lies, on average, at
``E[dist] = rho + sigma^2 / (2 rho) ~ sqrt(rho^2 + sigma^2)`` from it (the
noise component tangent to the cross-section adds in quadrature). With the
whole tube visible this only offsets the residuals; with one side visible
the fit moves the centreline towards the camera to shorten the distances,
by ``delta = (sigma^2 / (2 rho)) E[cos phi] / E[cos^2 phi] = (4 / pi)
sigma^2 / (2 rho) ~ 0.64 sigma^2 / rho`` for a visible half (phi: angle of
the surface normal from the viewing direction), independent of N. For
rho = 1 cm and sigma = 2 mm that is 0.25 mm (measured: 0.27 +- 0.01 mm),
for sigma = 0.5 mm 0.016 mm. Refitting with the tube radius
``sqrt(rho^2 + s^2)`` (s from the residuals) removes the bias to second
order (measured: 0.02 +- 0.01 mm at sigma = 2 mm; at sigma / rho = 0.4 a
third of the bias remains). The same effect on the plain fit of centreline
points, ~ sigma^2 / (2 r) on the radius, is negligible for r >> sigma.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.perception.arc_fit.circle import (
    NUM_PARAMS,
    Apply,
    CircleState,
    Residuals,
)
from drake_shapeservo.perception.arc_fit.result import ArcFitError
from drake_shapeservo.perception.arc_fit.robust import RobustScale, Weights

# Step-norm ratio above which linear convergence is assumed (see Refine).
_ACCEL_RATIO = 0.25
# Relative predicted cost decrease of a Gauss-Newton step below which it is
# the last one (see Refine): such a step moves the parameters by at most
# ~sqrt(_PRED_TOL N) of their standard errors, and the error left after it
# is smaller still (measured: < 1e-3 sigma on 30 deg arcs, < 1e-6 sigma on
# 180 deg ones; the reference-solver test checks 1e-8 m).
_PRED_TOL = 1e-10
# Damping increases tried per iteration before the minimum is assumed.
_MAX_DAMPING_TRIES = 40


@dataclasses.dataclass
class Refinement:
    """A converged refinement.

    Attributes:
        state: the fitted circle.
        iterations: Gauss-Newton/LM iterations taken.
        H: the normal matrix ``J^T W J`` (6, 6) at the solution.
        weights: IRLS weights (N,) at the solution, None for "linear".
        residuals: residuals (c, N) at the solution.
    """

    state: CircleState
    iterations: int
    H: np.ndarray
    weights: np.ndarray | None
    residuals: np.ndarray


def Cost(res, w):
    """Weighted sum of squared residuals (w None: unweighted)."""
    rf = res.ravel()
    if w is None:
        return float(rf @ rf)
    return float(w @ (res * res).sum(axis=0))


def _NormalEquations(J, res, w):
    """``(J^T W J, J^T W r)``."""
    rf = res.ravel()
    if w is None:
        return J @ J.T, J @ rf
    Jw = J * (w if res.shape[0] == 1 else np.tile(w, res.shape[0]))
    return Jw @ J.T, Jw @ rf


@dataclasses.dataclass
class _Step:
    # The outcome of _TryStep: an accepted trial (with its residuals,
    # Jacobian and cost), or the final state (accepted False).
    state: CircleState
    accepted: bool
    lam: float
    delta: np.ndarray | None = None
    step_norm: float = math.nan
    res: np.ndarray | None = None
    J: np.ndarray | None = None
    cost: float = math.nan


def _TryStep(state, PT, tube, w, H, grad, cost, lam, w_change, step_scale):
    """One iteration's step: Gauss-Newton (lam = 0) or damped until the
    cost does not increase.

    Convergence: before a Gauss-Newton step is applied, its predicted cost
    decrease ``-grad . delta = delta^T H delta`` is compared with the cost;
    below ``_PRED_TOL`` (relative) the step is the last one: it is taken
    without re-evaluating the residuals (it changes them by less than
    ``_PRED_TOL`` relative), saving one evaluation per fit.
    """
    diag = None
    for _ in range(_MAX_DAMPING_TRIES):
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
                return _Step(state=Apply(state, delta), accepted=False, lam=lam)
        trial = Apply(state, delta)
        res_t, J_t = Residuals(trial, PT, tube, True)
        cost_t = Cost(res_t, w)
        if cost_t <= cost:
            return _Step(trial, True, lam, delta, step_norm, res_t, J_t, cost_t)
        lam = max(4.0 * lam, 1e-4)
    # No decrease possible: at the minimum to round-off.
    return _Step(state=state, accepted=False, lam=lam)


def _Extrapolate(state, step, PT, tube, w):
    """Gauss-Newton converges only linearly when the residual's
    second-order term is not negligible (short, noisy arcs: the plane tilt
    about the chord). Doubles the step while the cost keeps decreasing;
    returns the step, updated."""
    alpha = 1.0
    extrapolated = False
    for _ in range(6):
        trial2 = Apply(state, 2.0 * alpha * step.delta)
        res2, _ = Residuals(trial2, PT, tube, False)
        cost2 = Cost(res2, w)
        if cost2 >= step.cost:
            break
        alpha *= 2.0
        step.state, step.cost = trial2, cost2
        extrapolated = True
    if extrapolated:
        step.res, step.J = Residuals(step.state, PT, tube, True)
    return step


def Refine(state, PT, tube, loss, length_scale, max_iterations) -> Refinement:
    """Gauss-Newton with Levenberg-Marquardt fallback (IRLS for robust
    losses), from ``state`` on the points PT (3, N).

    Args:
        length_scale: the points' RMS distance from their centroid (m),
            which makes the step norm dimensionless.

    Raises:
        ArcFitError: no convergence in ``max_iterations``.
    """
    res, J = Residuals(state, PT, tube, True)
    scale = RobustScale(res) if loss != "linear" else 1.0
    w = Weights(res, loss, scale)
    # Dimensionless step: lengths / L, angles, curvature * L.
    step_scale = np.array([1.0 / length_scale] * 2 + [1.0] * 3 + [length_scale])
    lam = 0.0
    prev_step = math.inf
    w_change = 0.0
    for it in range(1, max_iterations + 1):
        H, grad = _NormalEquations(J, res, w)
        cost = Cost(res, w)
        step = _TryStep(
            state, PT, tube, w, H, grad, cost, lam, w_change, step_scale
        )
        lam = step.lam
        if not step.accepted:
            return Refinement(step.state, it, H, w, res)
        if lam == 0.0 and step.step_norm > _ACCEL_RATIO * prev_step:
            step = _Extrapolate(state, step, PT, tube, w)
        prev_step = step.step_norm
        state = step.state
        lam = 0.0 if lam < 1e-6 else lam / 10.0
        res, J = step.res, step.J
        if loss != "linear":
            w_new = Weights(res, loss, RobustScale(res))
            w_change = float(np.abs(w_new - w).max())
            w = w_new
        if w_change < 1e-6 and (
            step.step_norm < 1e-12 or cost - step.cost <= _PRED_TOL * cost
        ):
            # Fallback when the prediction is off.
            H, _ = _NormalEquations(J, res, w)
            return Refinement(state, it, H, w, res)
    raise ArcFitError(
        f"FitArc: Levenberg-Marquardt did not converge in "
        f"{max_iterations} iterations; the points may not lie on an arc. "
        "Check the cloud, or pass a robust loss / ransac=True."
    )


def NoiseCorrectedTube(fit: Refinement, tube: float) -> float | None:
    """The tube radius ``sqrt(tube^2 + s^2)`` that removes the tube fit's
    noise bias (module docstring), s^2 the residual variance of ``fit``;
    None when the fit has no redundancy to estimate s from."""
    res, w = fit.residuals, fit.weights
    n_used = res.shape[1] if w is None else float(w.sum())
    if n_used <= NUM_PARAMS:
        return None
    sigma2 = Cost(res, w) / (n_used - NUM_PARAMS)
    return math.sqrt(tube * tube + sigma2)
