"""The shape-servo control law as a pure function (docs/design.md 2.4).

The law maps the shape error to a commanded gripper spatial velocity,

    u    = P (ydot_d - K (y - y_d))          (7,)  shape-velocity command
    V_WE = J_S u                             (6,)  [w_WE; v_WE], frame W

where ``y = [r, p_C (3), n (3)]`` is the measured shape feature, ``y_d`` and
``ydot_d`` the desired feature and its rate, ``K`` a positive diagonal gain,
``P`` an optional (7, 7) projector onto the admissible shape directions
(computed by the jacobian module) and ``J_S`` the (6, 7) pose-shape Jacobian
whose rows are the world-frame angular velocity ``w_WE`` then the linear
velocity ``v_WE`` of the gripper frame E.

Safety around the law, all here and nowhere else:

- **Hold.** If the estimate is flagged invalid (or stale: the caller decides
  and passes ``valid=False``) or any input is non-finite, the command is an
  exact zero velocity. Motion is never commanded from invalid data.
- **Speed limits.** The whole 6-vector is scaled by one factor in (0, 1] so
  that both the tool linear speed ``|v_WE|`` and the angular speed ``|w_WE|``
  respect their caps. A uniform scale keeps the direction of the commanded
  twist, so the shape still moves towards its target, only slower.

Joint speed and joint position limits belong to the differential IK that
turns ``V_WE`` into joint commands, not to this module.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES, NUM_TWIST
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario.controller import ControllerConfig

#: ServoCommand.reason when a motion command was computed.
REASON_OK = "ok"
#: ServoCommand.reason when the caller flagged the estimate invalid or stale.
REASON_INVALID_ESTIMATE = "invalid_estimate"
#: ServoCommand.reason when an input held a NaN or an infinity.
REASON_NON_FINITE_INPUT = "non_finite_input"
#: ServoCommand.reason when the finite inputs overflowed to a non-finite
#: command (absurdly large gains or Jacobian entries).
REASON_NON_FINITE_OUTPUT = "non_finite_output"


class ServoInputError(ShapeServoError, ValueError):
    """Raised when the control law receives inputs of the wrong shape or
    gains/limits that are not positive and finite.

    Non-finite *values* in correctly shaped inputs are not an error: they make
    the law hold (zero velocity) instead, because a dropped camera frame must
    not stop the controller.
    """


def _CheckPositiveFinite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError) as e:
        raise ServoInputError(
            f"{name} must be a real number, got {value!r}."
        ) from e
    if not math.isfinite(value) or value <= 0.0:
        raise ServoInputError(
            f"{name} must be positive and finite, got {value!r}."
        )
    return value


@dataclasses.dataclass(frozen=True)
class ServoGains:
    """Diagonal feedback gain K of the shape-servo law.

    No default: the loop's gains are ``ControllerConfig.gains``
    (:meth:`FromConfig`).

    Attributes:
        K: the 7 diagonal entries of K, one per feature of
            ``y = [r, p_C (3), n (3)]``, units 1/s. All must be positive and
            finite (K positive definite). Stored as a tuple of floats.
    """

    K: tuple[float, ...]

    def __post_init__(self):
        try:
            values = np.asarray(self.K, dtype=float)
        except (TypeError, ValueError) as e:
            raise ServoInputError(
                f"ServoGains.K must be {NUM_ARC_FEATURES} real numbers, got "
                f"{self.K!r}."
            ) from e
        if values.shape != (NUM_ARC_FEATURES,):
            raise ServoInputError(
                f"ServoGains.K must hold exactly {NUM_ARC_FEATURES} diagonal "
                f"gains (one per feature [r, p_C, n]), got shape "
                f"{values.shape}."
            )
        for i, k in enumerate(values):
            _CheckPositiveFinite(f"ServoGains.K[{i}]", k)
        object.__setattr__(self, "K", tuple(float(k) for k in values))

    @classmethod
    def Uniform(cls, k: float) -> ServoGains:
        """Returns gains with the same value ``k`` (1/s) on every feature."""
        return cls(K=(_CheckPositiveFinite("k", k),) * NUM_ARC_FEATURES)

    @classmethod
    def FromConfig(cls, config: ControllerConfig) -> ServoGains:
        """Returns ``config.gains`` as ServoGains."""
        return cls(K=tuple(config.gains))

    def diagonal(self) -> np.ndarray:
        """Returns the diagonal of K as a new (7,) float array, 1/s."""
        return np.array(self.K)


@dataclasses.dataclass(frozen=True)
class ServoLimits:
    """Tool speed caps applied to the commanded gripper twist V_WE.

    No defaults: the loop's caps are ``ControllerConfig.max_linear_speed``
    and ``max_angular_speed`` (:meth:`FromConfig`).

    Attributes:
        max_linear_speed: cap on ``|v_WE|``, m/s.
        max_angular_speed: cap on ``|w_WE|``, rad/s.
    """

    max_linear_speed: float
    max_angular_speed: float

    def __post_init__(self):
        for field in ("max_linear_speed", "max_angular_speed"):
            value = _CheckPositiveFinite(
                f"ServoLimits.{field}", getattr(self, field)
            )
            object.__setattr__(self, field, value)

    @classmethod
    def FromConfig(cls, config: ControllerConfig) -> ServoLimits:
        """Returns the speed caps of ``config``."""
        return cls(
            max_linear_speed=config.max_linear_speed,
            max_angular_speed=config.max_angular_speed,
        )


def ReadOnlyArray(array) -> np.ndarray:
    """A read-only float copy of ``array``, for the fields of a frozen
    command (ServoCommand, centreline.law.CentrelineCommand)."""
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclasses.dataclass(frozen=True)
class ServoCommand:
    """Output of ComputeServoVelocity.

    Attributes:
        V_WE: (6,) commanded spatial velocity of the gripper frame E in W,
            ``[w_WE (rad/s); v_WE (m/s)]``, after the speed limits. Exactly
            zero when ``held``.
        held: True if the law refused to command motion (see ``reason``).
        reason: one of ``"ok"``, ``"invalid_estimate"``,
            ``"non_finite_input"``, ``"non_finite_output"``.
        saturated: True if a speed limit scaled the twist down.
        shape_velocity_command: (7,) the commanded shape velocity
            ``u = P (ydot_d - K (y - y_d))`` (units of y per second) before
            any speed scaling. Zero when ``held``.
        scale: the factor in (0, 1] applied to ``J_S u`` to respect the
            speed limits (1 when not saturated, 0 when held).
    """

    V_WE: np.ndarray
    held: bool
    reason: str
    saturated: bool
    shape_velocity_command: np.ndarray
    scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "V_WE", ReadOnlyArray(self.V_WE))
        object.__setattr__(
            self,
            "shape_velocity_command",
            ReadOnlyArray(self.shape_velocity_command),
        )


def _AsArray(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ServoInputError(
            f"{name} must be a numeric array of shape {shape}: {e}"
        ) from e
    if array.shape != shape:
        raise ServoInputError(
            f"{name} must have shape {shape}, got {array.shape}."
        )
    return array


def _Hold(reason: str) -> ServoCommand:
    return ServoCommand(
        V_WE=np.zeros(NUM_TWIST),
        held=True,
        reason=reason,
        saturated=False,
        shape_velocity_command=np.zeros(NUM_ARC_FEATURES),
        scale=0.0,
    )


def _CheckedInputs(
    y, y_desired, ydot_desired, J_S, projector, gains, limits
) -> list[np.ndarray | None]:
    """The inputs as float arrays of the law's shapes, or ServoInputError."""
    if not isinstance(gains, ServoGains):
        raise ServoInputError(
            f"gains must be a ServoGains, got {type(gains).__name__}."
        )
    if not isinstance(limits, ServoLimits):
        raise ServoInputError(
            f"limits must be a ServoLimits, got {type(limits).__name__}."
        )
    n = NUM_ARC_FEATURES
    return [
        _AsArray("y", y, (n,)),
        _AsArray("y_desired", y_desired, (n,)),
        _AsArray("ydot_desired", ydot_desired, (n,)),
        _AsArray("J_S", J_S, (NUM_TWIST, n)),
        None if projector is None else _AsArray("projector", projector, (n, n)),
    ]


def SpeedLimitScale(V_WE: np.ndarray, limits: ServoLimits) -> float:
    """The largest factor in (0, 1] that brings V_WE within both caps.

    Args:
        V_WE: (6,) finite ``[w_WE (rad/s); v_WE (m/s)]``.
        limits: the caps on ``|w_WE|`` and ``|v_WE|``.

    Returns:
        ``min(1, w_max / |w_WE|, v_max / |v_WE|)`` (a zero part imposes no
        cap).
    """
    V_WE = np.asarray(V_WE, dtype=float)
    return _ScaleFromNorms(_Norm(V_WE[:3]), _Norm(V_WE[3:]), limits)


def _Norm(v: np.ndarray) -> float:
    """np.linalg.norm of a 1-D float array, to the bit (it computes
    sqrt(v.dot(v)) too), without its argument handling."""
    return math.sqrt(v.dot(v))


def _ScaleFromNorms(w_norm: float, v_norm: float, limits: ServoLimits) -> float:
    """SpeedLimitScale from |w_WE| (rad/s) and |v_WE| (m/s)."""
    scale = 1.0
    for norm, cap in (
        (w_norm, limits.max_angular_speed),
        (v_norm, limits.max_linear_speed),
    ):
        if norm > 0.0:
            scale = min(scale, cap / norm)
    return scale


def ComputeServoVelocity(
    *,
    y: np.ndarray,
    y_desired: np.ndarray,
    ydot_desired: np.ndarray,
    J_S: np.ndarray,
    projector: np.ndarray | None = None,
    gains: ServoGains,
    limits: ServoLimits,
    valid: bool = True,
) -> ServoCommand:
    """Evaluates the shape-servo law ``V_WE = J_S P (ydot_d - K (y - y_d))``
    with hold and tool-speed limits.

    Args:
        y: (7,) measured shape feature ``[r, p_C, n]``, metres, frame W.
        y_desired: (7,) desired shape feature, same layout.
        ydot_desired: (7,) desired feature rate, per second.
        J_S: (6, 7) pose-shape Jacobian; rows ``[w_WE; v_WE]`` in W.
        projector: optional (7, 7) matrix P projecting the shape-velocity
            command onto the admissible directions; applied before J_S.
            None means the identity.
        gains: the diagonal gain K.
        limits: tool linear and angular speed caps.
        valid: False when the estimate is invalid or stale; the law then
            holds.

    Returns:
        The ServoCommand. Holds (exact zero velocity) when ``valid`` is False
        (reason ``"invalid_estimate"``), when any input value is NaN or
        infinite (``"non_finite_input"``) or when the product overflows
        (``"non_finite_output"``). Otherwise the twist ``J_S u`` is scaled by
        :func:`SpeedLimitScale`.

    Raises:
        ServoInputError: if an input has the wrong shape or is not numeric,
            or if gains/limits are not ServoGains/ServoLimits. Shapes are
            checked even when holding, so wiring errors surface at once.
    """
    y, y_desired, ydot_desired, J_S, projector = _CheckedInputs(
        y, y_desired, ydot_desired, J_S, projector, gains, limits
    )
    if not bool(valid):
        return _Hold(REASON_INVALID_ESTIMATE)
    inputs = [y, y_desired, ydot_desired, J_S]
    if projector is not None:
        inputs.append(projector)
    if not all(np.isfinite(a).all() for a in inputs):
        return _Hold(REASON_NON_FINITE_INPUT)

    with np.errstate(over="ignore", invalid="ignore"):
        u = ydot_desired - gains.diagonal() * (y - y_desired)
        if projector is not None:
            u = projector @ u
        V_WE = J_S @ u
        # A non-finite u makes V_WE non-finite too (inf * 0 is NaN), and a
        # non-finite entry a non-finite norm; the norms can also overflow
        # on their own, from entries near 1e154 up.
        w_norm = _Norm(V_WE[:3])
        v_norm = _Norm(V_WE[3:])
    if not (math.isfinite(w_norm) and math.isfinite(v_norm)):
        return _Hold(REASON_NON_FINITE_OUTPUT)

    # The norms once: SpeedLimitScale(V_WE, limits) would repeat them.
    scale = _ScaleFromNorms(w_norm, v_norm, limits)
    saturated = scale < 1.0
    if saturated:
        V_WE = scale * V_WE
    return ServoCommand(
        V_WE=V_WE,
        held=False,
        reason=REASON_OK,
        saturated=saturated,
        shape_velocity_command=u,
        scale=scale,
    )
