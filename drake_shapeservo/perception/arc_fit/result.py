"""What FitArc returns (`ArcFit`) and raises (`ArcFitError`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError


class ArcFitError(ShapeServoError, ValueError):
    """The points do not determine an arc (see the message for why)."""


@dataclasses.dataclass(frozen=True)
class ArcFit:
    """Result of `FitArc`. All lengths in metres, in the points' frame.

    Attributes:
        radius: Arc (centreline) radius r, m.
        center: Arc centre p_C, shape (3,), m.
        normal: Unit normal n of the arc plane, shape (3,). Its sign follows
            ``normal_hint`` (``n . normal_hint >= 0``), else the ``initial``
            fit's normal, else the convention that n's largest-magnitude
            component is positive.
        residual_mean: Mean over the inlier points s_j of the paper's Eq. 1
            per-point residual ``e_j = f1_j^2 + f2_j^2`` with
            ``f1 = n . (s_j - p_C)`` (m) and ``f2 = |s_j - p_C|^2 - r^2``
            (m^2), evaluated at the fitted y on the points as given (surface
            points when ``tube_radius > 0``). The sum mixes m^2 and m^4, as
            the paper's Table 1 does; it is reported for comparison with
            that table, not as a quality measure (use ``rms_distance``).
        residual_variance: Population variance (ddof=0) of the same e_j.
        rms_distance: RMS over the inliers of the orthogonal distance to the
            fitted circle (to the tube surface when ``tube_radius > 0``), m.
        inliers: Boolean mask, shape (N,), of the points used in the final
            fit (all True for the plain least-squares fit).
        iterations: Total Levenberg-Marquardt iterations (all stages).
        num_points: Number of input points N.
        swept_angle: Angle (rad) about the centre covered by the inlier
            points: 2 pi minus the largest angular gap between them.
        curvature_std: Gauss-Newton standard deviation of the curvature
            1/r, 1/m (NaN with no redundancy, e.g. three points).
        tube_radius: The tube radius the fit was made with, m.
    """

    radius: float
    center: np.ndarray
    normal: np.ndarray
    residual_mean: float
    residual_variance: float
    rms_distance: float
    inliers: np.ndarray
    iterations: int
    num_points: int
    swept_angle: float
    curvature_std: float
    tube_radius: float = 0.0

    @property
    def y(self) -> np.ndarray:
        """The shape feature ``[r, p_C (3), n (3)]``, shape (7,)."""
        return np.concatenate(([self.radius], self.center, self.normal))

    @property
    def curvature(self) -> float:
        """Curvature 1/r, 1/m."""
        return 1.0 / self.radius

    @property
    def radius_std(self) -> float:
        """Gauss-Newton standard deviation of the radius, m."""
        return self.curvature_std * self.radius**2

    @property
    def num_inliers(self) -> int:
        """Number of points in ``inliers``."""
        return int(np.count_nonzero(self.inliers))
