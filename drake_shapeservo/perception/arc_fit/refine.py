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
from scipy.linalg.lapack import dgesv as _dgesv

from drake_shapeservo.perception.arc_fit.circle import (
    NUM_PARAMS,
    Apply,
    CircleState,
    Evaluation,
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


def _EvalCost(ev, w):
    """The cost of an Evaluation (its own unweighted one for w None)."""
    return ev.cost if w is None else Cost(ev.res, w)


def Solve(H, g):
    """``H^-1 g`` by LAPACK's gesv, as np.linalg.solve (same result) with
    a fifth of its overhead on a 6 x 6 system.

    Raises:
        np.linalg.LinAlgError: H is singular.
    """
    _, _, x, info = _dgesv(H, g)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return x


@dataclasses.dataclass
class _Step:
    # The outcome of _TryStep: an accepted trial (with its evaluation and
    # cost), or the final state (accepted False).
    state: CircleState
    accepted: bool
    lam: float
    delta: np.ndarray | None = None
    step_norm: float = math.nan
    ev: Evaluation | None = None
    cost: float = math.nan


def _TryStep(state, PT, tube, w, H, grad, cost, lam, w_change, step_scale):
    """One iteration's step: Gauss-Newton (lam = 0) or damped until the
    cost does not increase.

    Convergence: before a Gauss-Newton step is applied, its predicted cost
    decrease ``-grad . delta = delta^T H delta`` is compared with the cost;
    below ``_PRED_TOL`` (relative) the step is the last one: it is taken
    without re-evaluating the residuals (it changes them by less than
    ``_PRED_TOL`` relative), saving one evaluation per fit. A trial's
    Jacobian is built only once the trial is the next iterate (Refine).
    """
    diag = None
    for _ in range(_MAX_DAMPING_TRIES):
        try:
            if lam == 0.0:
                delta = -Solve(H, grad)
            else:
                if diag is None:
                    diag = H.diagonal()
                    diag = np.maximum(
                        diag, 1e-15 * max(float(diag.max()), 1e-300)
                    )
                delta = -Solve(H + np.diag(lam * diag), grad)
        except np.linalg.LinAlgError:
            lam = max(10.0 * lam, 1e-6)
            continue
        scaled = delta * step_scale
        step_norm = math.sqrt(float(scaled @ scaled))
        if lam == 0.0 and w_change < 1e-6:
            pred = -float(grad @ delta)
            if pred <= _PRED_TOL * cost or step_norm < 1e-12:
                return _Step(state=Apply(state, delta), accepted=False, lam=lam)
        trial = Apply(state, delta)
        ev_t = Evaluation(trial, PT, tube)
        cost_t = _EvalCost(ev_t, w)
        if cost_t <= cost:
            return _Step(trial, True, lam, delta, step_norm, ev_t, cost_t)
        lam = max(4.0 * lam, 1e-4)
    # No decrease possible: at the minimum to round-off.
    return _Step(state=state, accepted=False, lam=lam)


def _Extrapolate(state, step, PT, tube, w):
    """Gauss-Newton converges only linearly when the residual's
    second-order term is not negligible (short, noisy arcs: the plane tilt
    about the chord). Doubles the step while the cost keeps decreasing;
    returns the step, updated."""
    alpha = 1.0
    for _ in range(6):
        trial2 = Apply(state, 2.0 * alpha * step.delta)
        ev2 = Evaluation(trial2, PT, tube)
        cost2 = _EvalCost(ev2, w)
        if cost2 >= step.cost:
            break
        alpha *= 2.0
        step.state, step.ev, step.cost = trial2, ev2, cost2
    return step


def Refine(state, PT, tube, loss, length_scale, max_iterations) -> Refinement:
    """Gauss-Newton with Levenberg-Marquardt fallback (IRLS for robust
    losses), from ``state`` on the points PT (3, N).

    Every iterate's residuals are evaluated once (by the trial step that
    reached it) and its Jacobian once, for its normal equations.

    Args:
        length_scale: the points' RMS distance from their centroid (m),
            which makes the step norm dimensionless.

    Raises:
        ArcFitError: no convergence in ``max_iterations``.
    """
    ev = Evaluation(state, PT, tube)
    res = ev.res
    scale = RobustScale(res) if loss != "linear" else 1.0
    w = Weights(res, loss, scale)
    # Dimensionless step: lengths / L, angles, curvature * L.
    step_scale = np.array([1.0 / length_scale] * 2 + [1.0] * 3 + [length_scale])
    lam = 0.0
    prev_step = math.inf
    w_change = 0.0
    for it in range(1, max_iterations + 1):
        H, grad = ev.NormalEquations(w)
        cost = _EvalCost(ev, w)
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
        ev = step.ev
        res = ev.res
        if loss != "linear":
            w_new = Weights(res, loss, RobustScale(res))
            w_change = float(np.abs(w_new - w).max())
            w = w_new
        if w_change < 1e-6 and (
            step.step_norm < 1e-12 or cost - step.cost <= _PRED_TOL * cost
        ):
            # Fallback when the prediction is off.
            H, _ = ev.NormalEquations(w)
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
