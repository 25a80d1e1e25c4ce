"""The centreline servo law as a pure function (docs/design.md 2.5).

With the M measured centreline points stacked into s (3 M,), the desired
ones into s_d and a (3 M x 6) Jacobian J of the points with respect to the
gripper twist V_WE = [w_WE; v_WE] (W, angular first, v at G's origin):

    e    = s - s_d                                    (3 M,)  point error
    a    = argmin |J N a + K e|^2 + lambda^2 |a|^2    (5,)
    V_WE = c N a                                      (6,)

N (6 x 5) is an orthonormal basis of the twists without a turn about the
grasp tangent t_G (G's +z in W): neither the arc nor the centreline sees
that turn (it twists the rod about its own axis), so it is held, not left
to drift, and the rod is not wound up on the way. K is a scalar gain
(1/s), lambda the damping; the singular values of J N are the loop's
observability measure (how strongly each commanded direction moves the
points). c scales the twist into the tool speed caps as the arc law does
(``control.law.SpeedLimitScale``); the holds are the arc law's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.control.law import (
    REASON_INVALID_ESTIMATE,
    REASON_NON_FINITE_INPUT,
    REASON_NON_FINITE_OUTPUT,
    REASON_OK,
    ReadOnlyArray,
    ServoInputError,
    ServoLimits,
    SpeedLimitScale,
)

#: The twist directions the law commands: all but the turn about t_G.
NUM_COMMANDED_TWIST = NUM_TWIST - 1


@dataclasses.dataclass(frozen=True)
class CentrelineCommand:
    """Output of ComputeCentrelineVelocity.

    Attributes:
        V_WE: (6,) commanded ``[w_WE (rad/s); v_WE (m/s)]`` in W after the
            speed caps; exactly zero when ``held``. Its angular part has no
            component along the grasp tangent.
        held: True if the law refused to command motion (see ``reason``).
        reason: ``"ok"``, ``"invalid_estimate"``, ``"non_finite_input"``
            or ``"non_finite_output"`` (``control.law``'s reasons).
        saturated: True if a speed cap scaled the twist down.
        scale: the factor in (0, 1] of the caps (0 when held).
        singular_values: (5,) of J N, largest first, in the Jacobian's
            units (m/rad, m/m); NaN when the inputs were not finite.
        max_point_error: max_k |p_k - p_dk| [m] (NaN if not finite).
        rms_point_error: RMS over the points of |p_k - p_dk| [m].
    """

    V_WE: np.ndarray
    held: bool
    reason: str
    saturated: bool
    scale: float
    singular_values: np.ndarray
    max_point_error: float
    rms_point_error: float

    def __post_init__(self):
        object.__setattr__(self, "V_WE", ReadOnlyArray(self.V_WE))
        object.__setattr__(
            self, "singular_values", ReadOnlyArray(self.singular_values)
        )


def PointErrors(points, points_desired) -> tuple[float, float]:
    """(max, rms) of the per-point distances between two stacked (3 M,)
    point vectors [m]; NaN if either holds a non-finite number."""
    with np.errstate(over="ignore", invalid="ignore"):
        d = np.asarray(points, float).reshape(-1, 3) - np.asarray(
            points_desired, float
        ).reshape(-1, 3)
        distances = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(distances)):
        return math.nan, math.nan
    return float(distances.max()), float(np.sqrt(np.mean(distances**2)))


def TwistHoldBasis(tangent_W) -> np.ndarray:
    """N (6 x 5): an orthonormal basis of the twists ``[w; v]`` whose
    angular velocity has no component along the unit tangent t (in W).

    Args:
        tangent_W: (3,) the grasp tangent t_G in W (normalised here).

    Raises:
        ServoInputError: t is not a finite non-zero 3-vector.
    """
    t = np.asarray(tangent_W, dtype=float).reshape(-1)
    norm = float(np.linalg.norm(t)) if t.shape == (3,) else math.nan
    if not (math.isfinite(norm) and norm > 0):
        raise ServoInputError(
            f"tangent_W must be a finite non-zero 3-vector, got {tangent_W}."
        )
    t = t / norm
    # The two unit vectors completing t to an orthonormal frame.
    _, _, Vt = np.linalg.svd(t[None, :])
    N = np.zeros((NUM_TWIST, NUM_COMMANDED_TWIST))
    N[:3, :2] = Vt[1:].T
    N[3:, 2:] = np.eye(3)
    return N


def DampedLeastSquares(
    A: np.ndarray, b: np.ndarray, damping: float
) -> tuple[np.ndarray, np.ndarray]:
    """x minimising ``|A x - b|^2 + damping^2 |x|^2``, and A's singular
    values (largest first): each sigma maps to sigma / (sigma^2 +
    damping^2), a zero one (with damping 0) to 0."""
    U, sigma, Vt = np.linalg.svd(A, full_matrices=False)
    denominator = sigma**2 + damping**2
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(denominator > 0, sigma / denominator, 0.0)
    return Vt.T @ (gain * (U.T @ b)), sigma


def _Hold(reason: str, errors, num: int) -> CentrelineCommand:
    return CentrelineCommand(
        V_WE=np.zeros(NUM_TWIST),
        held=True,
        reason=reason,
        saturated=False,
        scale=0.0,
        singular_values=np.full(num, math.nan),
        max_point_error=errors[0],
        rms_point_error=errors[1],
    )


def _Checked(points, points_desired, J, tangent_W, gain, damping, limits):
    points = np.asarray(points, dtype=float).reshape(-1)
    points_desired = np.asarray(points_desired, dtype=float).reshape(-1)
    J = np.asarray(J, dtype=float)
    n = len(points)
    if n == 0 or n % 3 or points_desired.shape != (n,):
        raise ServoInputError(
            f"points and points_desired must be the same (3 M,) stacked "
            f"vectors; got {points.shape} and {points_desired.shape}."
        )
    if J.shape != (n, NUM_TWIST):
        raise ServoInputError(
            f"J must have shape ({n}, {NUM_TWIST}), got {J.shape}."
        )
    if not isinstance(limits, ServoLimits):
        raise ServoInputError(
            f"limits must be a ServoLimits, got {type(limits).__name__}."
        )
    for name, value, low in (("gain", gain, 0.0), ("damping", damping, -1)):
        if not (math.isfinite(float(value)) and float(value) > low):
            raise ServoInputError(
                f"{name} must be finite and {'> 0' if low == 0 else '>= 0'}"
                f", got {value!r}."
            )
    tangent = np.asarray(tangent_W, dtype=float).reshape(-1)
    if tangent.shape != (3,):
        raise ServoInputError(f"tangent_W must be (3,), got {tangent.shape}.")
    return points, points_desired, J, tangent


def ComputeCentrelineVelocity(
    *,
    points: np.ndarray,
    points_desired: np.ndarray,
    J: np.ndarray,
    tangent_W: np.ndarray,
    gain: float,
    damping: float,
    limits: ServoLimits,
    valid: bool = True,
) -> CentrelineCommand:
    """The centreline law of the module docstring, with holds and caps.

    Args:
        points: (3 M,) measured centreline points, point-major, in W [m].
        points_desired: (3 M,) the target's, same layout.
        J: (3 M, 6) the points' Jacobian w.r.t. ``[w_WE; v_WE]``.
        tangent_W: (3,) the grasp tangent t_G in W (G's +z): no turn about
            it is commanded.
        gain: K [1/s].
        damping: lambda, in J's units.
        limits: the tool speed caps.
        valid: False when the estimate is invalid or stale: the law holds.

    Returns:
        The command; held (exact zero) when ``valid`` is False, when an
        input is not finite or when the result overflows.

    Raises:
        ServoInputError: wrong shapes, or gain, damping or limits invalid
            (checked even when holding, so wiring errors surface at once).
    """
    points, points_desired, J, tangent = _Checked(
        points, points_desired, J, tangent_W, gain, damping, limits
    )
    errors = PointErrors(points, points_desired)
    if not bool(valid):
        return _Hold(REASON_INVALID_ESTIMATE, errors, NUM_COMMANDED_TWIST)
    finite = all(
        np.all(np.isfinite(a)) for a in (points, points_desired, J, tangent)
    )
    if not finite or not np.linalg.norm(tangent) > 0:
        return _Hold(REASON_NON_FINITE_INPUT, errors, NUM_COMMANDED_TWIST)
    N = TwistHoldBasis(tangent)
    with np.errstate(over="ignore", invalid="ignore"):
        JN = J @ N
        b = -float(gain) * (points - points_desired)
        overflow = not (np.all(np.isfinite(JN)) and np.all(np.isfinite(b)))
        if not overflow:
            a, sigma = DampedLeastSquares(JN, b, float(damping))
            V_WE = N @ a
    if overflow or not np.all(np.isfinite(V_WE)):
        return _Hold(REASON_NON_FINITE_OUTPUT, errors, NUM_COMMANDED_TWIST)
    scale = SpeedLimitScale(V_WE, limits)
    return CentrelineCommand(
        V_WE=scale * V_WE if scale < 1.0 else V_WE,
        held=False,
        reason=REASON_OK,
        saturated=scale < 1.0,
        scale=scale,
        singular_values=sigma,
        max_point_error=errors[0],
        rms_point_error=errors[1],
    )
