"""The rod's centreline from one depth frame (docs/design.md 2.5).

`EstimateCentreline` turns a frame's rod surface points into M points on
the rod's axis, equally spaced in arc length from the clamp F to the grasp
G (``s = k L / M``, k = 1..M: F is known, G is the last), with a fit
quality, or refuses the frame with a `CentrelineError` whose ``code``
(`CentrelineRefusal`) says why: too few points, a gap, points that cannot
be ordered (the rod touches, crosses or hides behind itself), or a fit that
does not explain them. A pure function: no Drake framework types but the
poses (RigidTransform).

Its modules, in the order the estimator runs them:

- ``params``: `CentrelineParams`, every default once;
- ``ordering``: voxel graph, geodesic order from F, the clutter (pieces
  off the rod's path from F to G), the level-set test that refuses what
  cannot be ordered, the coarse centreline;
- ``spline``: the cubic B-spline anchored at F and G with their tangents;
- ``fit``: `EstimateCentreline`: the start, the robust tube fit, the checks
  and the resampling at equal arc length;
- ``result``: `CentrelineEstimate`; ``errors``: the refusals;
- ``synthetic``: points on the visible side of a tube about a known curve
  (tests and benchmarks).
"""

from drake_shapeservo.perception.centreline.errors import (
    CentrelineError,
    CentrelineFitError,
    CentrelineGapError,
    CentrelineInputError,
    CentrelineOrderingError,
    CentrelineRefusal,
    TooFewCentrelinePointsError,
)
from drake_shapeservo.perception.centreline.fit import EstimateCentreline
from drake_shapeservo.perception.centreline.params import CentrelineParams
from drake_shapeservo.perception.centreline.result import CentrelineEstimate

__all__ = [
    "CentrelineError",
    "CentrelineEstimate",
    "CentrelineFitError",
    "CentrelineGapError",
    "CentrelineInputError",
    "CentrelineOrderingError",
    "CentrelineParams",
    "CentrelineRefusal",
    "EstimateCentreline",
    "TooFewCentrelinePointsError",
]
