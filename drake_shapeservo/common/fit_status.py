"""The status of a shape estimate: the message from perception to control.

An estimator (``perception``) publishes a :class:`FitStatus` next to its
shape feature; the controller (``control``) holds when it is invalid or
stale. Living here, below both, it lets neither import the other.
"""

import dataclasses
import enum
import math


class FitStatusCode(enum.IntEnum):
    """Why the latest update did or did not give a valid estimate."""

    OK = 0
    """The fit was accepted."""
    NO_FIT_YET = 1
    """No update has run and no initial fit was set."""
    TOO_FEW_POINTS = 2
    """Fewer than ``min_points`` rod points (occlusion, empty crop)."""
    FIT_FAILED = 3
    """FitArc raised ArcFitError (degenerate or too straight; see message)."""
    JUMP = 4
    """The fit moved farther from the last valid one than ``max_jump``
    allows."""


@dataclasses.dataclass(frozen=True)
class FitStatus:
    """The ``fit_status`` output of ArcEstimator.

    Attributes:
        valid: whether the latest update's fit was accepted (then
            ``shape_feature`` is that fit).
        code: FitStatusCode of the latest update.
        message: human-readable detail ("" when OK).
        time: context time of the latest update [s] (-inf before any).
        last_valid_time: time of the last accepted fit [s]; -inf before any,
            so ``t - last_valid_time > timeout`` flags staleness with no
            special case.
        num_points: number of rod points the latest update saw.
        residual_mean: ArcFit.residual_mean of the latest fit attempt (NaN
            if none; mixed units, see ArcFit).
        residual_variance: ArcFit.residual_variance of it (NaN if none).
        rms_distance: ArcFit.rms_distance of it [m] (NaN if none).
        iterations: ArcFit.iterations of it (0 if none).
    """

    valid: bool = False
    code: FitStatusCode = FitStatusCode.NO_FIT_YET
    message: str = "no fit yet"
    time: float = -math.inf
    last_valid_time: float = -math.inf
    num_points: int = 0
    residual_mean: float = math.nan
    residual_variance: float = math.nan
    rms_distance: float = math.nan
    iterations: int = 0
