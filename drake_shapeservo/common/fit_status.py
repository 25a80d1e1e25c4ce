"""The status of a shape estimate: the message from perception to control.

An estimator (``perception``) publishes a :class:`FitStatus` next to its
shape feature (the ArcEstimator's arc, the CentrelineEstimator's points);
the controller (``control``) holds when it is invalid or stale. Living
here, below both, it lets neither import the other.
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
    GAP = 5
    """Centreline only: a stretch of the rod longer than the estimator's
    ``max_gap`` has no points (an occlusion; CentrelineRefusal.GAP)."""
    UNORDERED = 6
    """Centreline only: the points cannot be ordered along one curve (the
    rod touches, crosses or hides behind itself; CentrelineRefusal.
    UNORDERED)."""
    BAD_INPUT = 7
    """The estimator's inputs were malformed (non-finite points or poses,
    F and G farther apart than the rod is long)."""


@dataclasses.dataclass(frozen=True)
class FitStatus:
    """The ``fit_status`` output of ArcEstimator (and CentrelineEstimator's
    ``centreline_status``).

    Attributes:
        valid: whether the latest update's fit was accepted (then
            ``shape_feature`` is that fit).
        code: FitStatusCode of the latest update (FIT_FAILED for the
            centreline also covers its fit's refusals: too few inliers, a
            length far from L, a curve that meets itself).
        message: human-readable detail ("" when OK).
        time: context time of the latest update [s] (-inf before any).
        last_valid_time: time of the last accepted fit [s]; -inf before any,
            so ``t - last_valid_time > timeout`` flags staleness with no
            special case.
        num_points: number of rod points the latest update saw.
        residual_mean: ArcFit.residual_mean of the latest fit attempt (NaN
            if none; mixed units, see ArcFit).
        residual_variance: ArcFit.residual_variance of it (NaN if none).
        rms_distance: ArcFit.rms_distance of it [m] (NaN if none); for
            the centreline, CentrelineEstimate.rms_distance.
        iterations: ArcFit.iterations of it (0 if none); for the
            centreline, the tube fit's Gauss-Newton iterations.
        inlier_fraction: centreline only: CentrelineEstimate.
            inlier_fraction of the latest accepted estimate (NaN for the
            arc and before any).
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
    inlier_fraction: float = math.nan
