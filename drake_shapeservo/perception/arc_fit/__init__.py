"""Spatial arc (3-D circle) fitting of rod point clouds (docs/design.md 2.1).

The shape feature of the rod is the arc ``y = [r, p_C (3), n (3)]``: radius
r (m), centre p_C (m) and unit plane normal n, all in the frame the points
are expressed in (normally the world frame W). `FitArc` is the maximum-
likelihood fit under isotropic Gaussian noise.

The public API is this package: import ``FitArc``, ``ArcFit`` and
``ArcFitError`` from ``drake_shapeservo.perception.arc_fit``. Its modules
are the fit's pieces, in the order FitArc runs them:

- ``circle``: the internal circle model (a point P0 on the circle, a frame
  ``[t, m, n]`` there and the signed curvature k) and its orthogonal
  residuals with their analytic Jacobian, smooth through k = 0;
- ``start``: the closed-form start: the plane from the eigen-decomposition
  of the 3x3 scatter matrix, then Taubin's algebraic circle in that plane
  (Kasa is biased on short arcs), or a given circle (warm start);
- ``robust``: the robust losses (IRLS weights of Huber and Cauchy), the
  robust noise scale and the inlier cut-off;
- ``ransac``: least-median-of-squares 3-point circle hypotheses and the
  refinement on the inliers they select;
- ``refine``: Gauss-Newton with a Levenberg-Marquardt fallback on the
  geometric distance (or, for a tube, the distance minus the tube radius),
  and the tube fit's noise-bias correction;
- ``fit``: `FitArc`, which checks its input, runs the pieces above, and
  makes the straightness decision and the reported statistics;
- ``result``: `ArcFit` and `ArcFitError`.
"""

from drake_shapeservo.perception.arc_fit.fit import FitArc
from drake_shapeservo.perception.arc_fit.result import ArcFit, ArcFitError

__all__ = ["ArcFit", "ArcFitError", "FitArc"]
