"""Why a frame has no centreline estimate (docs/design.md 2.5).

Every refusal is a :class:`CentrelineError` (a ``ShapeServoError`` and a
``ValueError``) carrying a :class:`CentrelineRefusal` code, so a system
can publish the code as a status the way ``common.fit_status`` does for
the arc, and a caller can catch one error type.
"""

import enum

from drake_shapeservo.common.errors import ShapeServoError


class CentrelineRefusal(enum.IntEnum):
    """The reason a frame was refused."""

    BAD_INPUT = 1
    """Malformed arguments (shapes, non-finite values, a bad parameter)."""
    TOO_FEW_POINTS = 2
    """Fewer rod points than ``CentrelineParams.min_points``."""
    GAP = 3
    """A stretch of the rod longer than ``max_gap`` has no points (an
    occlusion), at either end or between two pieces of the cloud."""
    UNORDERED = 4
    """The points cannot be ordered along one curve: the rod touches or
    crosses itself (or hides behind itself), or clutter branches off it."""
    FIT_FAILED = 5
    """The fitted curve does not explain the points: too few inliers, a
    length far from the rod's, or a curve that meets itself."""


class CentrelineError(ShapeServoError, ValueError):
    """A frame whose centreline cannot be estimated; ``code`` says why.

    Attributes:
        code: the CentrelineRefusal.
    """

    code = CentrelineRefusal.BAD_INPUT


class CentrelineInputError(CentrelineError):
    """Malformed arguments: what was wrong is in the message."""

    code = CentrelineRefusal.BAD_INPUT


class TooFewCentrelinePointsError(CentrelineError):
    """Fewer rod points than the estimator needs (occlusion, empty crop)."""

    code = CentrelineRefusal.TOO_FEW_POINTS


class CentrelineGapError(CentrelineError):
    """A stretch of the rod longer than ``max_gap`` is unobserved."""

    code = CentrelineRefusal.GAP


class CentrelineOrderingError(CentrelineError):
    """The points cannot be ordered along the rod (contact or crossing)."""

    code = CentrelineRefusal.UNORDERED


class CentrelineFitError(CentrelineError):
    """The fitted curve does not explain the points."""

    code = CentrelineRefusal.FIT_FAILED
