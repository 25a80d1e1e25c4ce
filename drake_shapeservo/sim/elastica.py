"""Planar Kirchhoff rod (elastica) with clamped ends, solved as a BVP.

This is the independent reference the discretized Drake rod
(:mod:`drake_shapeservo.sim.rod`) is validated against. It knows nothing about
Drake: an inextensible, unshearable planar rod of bending stiffness ``EI``,
arc length ``s`` in [0, L], centreline ``(x(s), y(s))``, tangent angle
``theta(s)`` measured from +x towards +y, bending moment ``m = EI theta'``.
The internal force ``n(s)`` (exerted by the part beyond s on the part before
s) balances a distributed weight ``q`` acting along -y::

    x' = cos(theta),   y' = sin(theta),   theta' = m / EI,
    m' = n_x sin(theta) - n_y cos(theta),
    n(s) = (n0_x, n0_y + q s),

with the two components of ``n0`` = n(0) as unknown parameters and the six
boundary conditions x, y, theta at both ends. scipy's ``solve_bvp`` solves
it from a circular-arc initial guess.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.integrate import solve_bvp

from drake_shapeservo.common.errors import ShapeServoError


class ElasticaError(ShapeServoError, RuntimeError):
    """The elastica boundary-value problem could not be solved."""


class ElasticaInputError(ShapeServoError, ValueError):
    """The elastica problem was specified with invalid numbers."""


@dataclasses.dataclass(frozen=True)
class PlanarElasticaSolution:
    """A solved clamped-clamped planar elastica.

    Attributes:
        length: Rod length L [m].
        bending_stiffness: EI [N m^2].
        weight_per_length: Distributed weight q along -y [N/m].
        s: Arc-length mesh of the solver [m], shape (M,).
        force_at_start: n(0) = (n_x, n_y) [N], the force the rod beyond s=0
            exerts on the start clamp side (the start clamp's reaction is
            minus this).
        max_residual: Largest relative collocation residual of solve_bvp.
    """

    length: float
    bending_stiffness: float
    weight_per_length: float
    s: np.ndarray
    force_at_start: np.ndarray
    max_residual: float
    _sol: object = dataclasses.field(repr=False, compare=False)

    def _Eval(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if np.any(s < -1e-12) or np.any(s > self.length + 1e-12):
            raise ElasticaInputError(
                f"Arc length must lie in [0, {self.length}] m; got values in "
                f"[{s.min()}, {s.max()}]."
            )
        return self._sol(np.clip(s, 0.0, self.length))

    def CalcPosition(self, s) -> np.ndarray:
        """Centreline points (x, y) [m] at arc lengths s [m].

        Args:
            s: Scalar or array of arc lengths in [0, L].

        Returns:
            Array of shape s.shape + (2,).
        """
        state = self._Eval(s)
        return np.stack([state[0], state[1]], axis=-1)

    def CalcTangentAngle(self, s) -> np.ndarray:
        """Tangent angle theta [rad] (from +x towards +y) at arc lengths s."""
        return self._Eval(s)[2]

    def CalcMoment(self, s) -> np.ndarray:
        """Bending moment m = EI theta' [N m] at arc lengths s."""
        return self._Eval(s)[3]

    def CalcCurvature(self, s) -> np.ndarray:
        """Signed curvature theta' [1/m] at arc lengths s."""
        return self._Eval(s)[3] / self.bending_stiffness


def _ArcGuess(length, start, end, s):
    """Constant-curvature arc from the start pose turning to the end angle,
    with the end-position mismatch spread linearly along s.

    Returns x, y, theta and the curvature theta' at the mesh s.
    """
    x0, y0, th0 = start
    x1, y1, th1 = end
    kappa = (th1 - th0) / length
    theta = th0 + kappa * s
    if abs(kappa) * length < 1e-9:
        x = x0 + s * np.cos(th0)
        y = y0 + s * np.sin(th0)
    else:
        x = x0 + (np.sin(theta) - np.sin(th0)) / kappa
        y = y0 - (np.cos(theta) - np.cos(th0)) / kappa
    u = s / length
    x = x + u * (x1 - x[-1])
    y = y + u * (y1 - y[-1])
    # Angles and moments consistent with the corrected curve (a guess with
    # theta and m constant makes the collocation Jacobian singular).
    theta = th0 + np.unwrap(
        np.arctan2(np.gradient(y, s), np.gradient(x, s)) - th0
    )
    theta[0], theta[-1] = th0, th1
    return x, y, theta, np.gradient(theta, s)


def SolvePlanarElastica(
    *,
    length: float,
    bending_stiffness: float,
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    weight_per_length: float = 0.0,
    num_points: int = 201,
    tol: float = 1e-9,
) -> PlanarElasticaSolution:
    """Solves the clamped-clamped planar elastica.

    Args:
        length: Rod length L [m], > 0.
        bending_stiffness: EI [N m^2], > 0.
        start: Clamped start pose (x [m], y [m], theta [rad]).
        end: Clamped end pose (x, y, theta). theta is not wrapped: end[2] -
            start[2] is the total turning angle of the tangent (e.g. pi for
            a U shape), so it selects the solution branch.
        weight_per_length: Distributed weight q [N/m] acting along -y.
        num_points: Initial mesh size (solve_bvp may refine it).
        tol: solve_bvp collocation tolerance.

    Returns:
        The solution, evaluable at any arc length.

    Raises:
        ElasticaInputError: Non-positive length or stiffness, or ends farther
            apart than the rod length.
        ElasticaError: solve_bvp did not converge.
    """
    start, end = _CheckedProblem(
        length, bending_stiffness, start, end, num_points
    )
    EI = float(bending_stiffness)
    q_final = float(weight_per_length)
    s = np.linspace(0.0, length, num_points)
    x, y, theta, kappa = _ArcGuess(length, start, end, s)
    result = _SolveBvp(
        EI,
        0.0,
        start,
        end,
        s,
        np.vstack([x, y, theta, EI * kappa]),
        np.zeros(2),
        tol,
    )
    result = _RampInWeight(result, EI, q_final, start, end, tol)
    if not result.success:
        raise ElasticaError(
            f"solve_bvp failed: {result.message} (start={start.tolist()}, "
            f"end={end.tolist()}, weight_per_length={q_final}). Check that "
            "end[2]-start[2] is the intended turning angle, or increase "
            "num_points."
        )
    return PlanarElasticaSolution(
        length=float(length),
        bending_stiffness=EI,
        weight_per_length=q_final,
        s=result.x,
        force_at_start=np.array(result.p),
        max_residual=float(np.max(result.rms_residuals)),
        _sol=result.sol,
    )


def _CheckedProblem(length, bending_stiffness, start, end, num_points):
    """(start, end) as arrays, once the problem's numbers are checked."""
    if not (length > 0.0 and np.isfinite(length)):
        raise ElasticaInputError(f"length must be > 0 m; got {length}.")
    if not (bending_stiffness > 0.0 and np.isfinite(bending_stiffness)):
        raise ElasticaInputError(
            f"bending_stiffness must be > 0 N m^2; got {bending_stiffness}."
        )
    if num_points < 10:
        raise ElasticaInputError(f"num_points must be >= 10; got {num_points}.")
    start = np.asarray(start, dtype=float)
    end = np.asarray(end, dtype=float)
    if start.shape != (3,) or end.shape != (3,):
        raise ElasticaInputError("start and end must be (x, y, theta) triples.")
    chord = np.hypot(*(end[:2] - start[:2]))
    if chord >= length:
        raise ElasticaInputError(
            f"The ends are {chord:.6g} m apart but the rod is only {length} m "
            "long; an inextensible rod cannot reach. Move the ends closer."
        )
    return start, end


def _SolveBvp(EI, q, start, end, s_mesh, y_guess, p_guess, tol):
    """One solve_bvp of the clamped-clamped elastica under weight q [N/m]:
    state (x, y, theta, m), parameters n0 = (n0_x, n0_y)."""

    def rhs(s, y, p):
        theta, m = y[2], y[3]
        n_y = p[1] + q * s
        return np.vstack(
            [
                np.cos(theta),
                np.sin(theta),
                m / EI,
                p[0] * np.sin(theta) - n_y * np.cos(theta),
            ]
        )

    def bc(ya, yb, p):
        return np.concatenate([ya[:3] - start, yb[:3] - end])

    return solve_bvp(
        rhs, bc, s_mesh, y_guess, p=p_guess, tol=tol, max_nodes=20000
    )


def _RampInWeight(result, EI, q_final, start, end, tol):
    """Continues a weightless solution to the weight q_final [N/m].

    Newton from the weightless arc guess can diverge under load, so the
    weight is ramped in, halving the step (down to q_final / 64) when a
    solve fails. Returns the solution under q_final, or the failed solve
    where the ramp got stuck (an unsuccessful input comes back as is).
    """
    q_done, step = 0.0, q_final
    while result.success and q_done != q_final:
        q_next = (
            q_final if abs(q_final - q_done) <= abs(step) else (q_done + step)
        )
        trial = _SolveBvp(
            EI, q_next, start, end, result.x, result.y, result.p, tol
        )
        if trial.success:
            result, q_done = trial, q_next
        elif abs(step) > abs(q_final) / 64:
            step = step / 2
        else:
            result = trial
    return result
