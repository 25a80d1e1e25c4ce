"""The centreline estimate of one frame."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class CentrelineEstimate:
    """`EstimateCentreline`'s answer (docs/design.md 2.5).

    Attributes:
        points: (M, 3) centreline points in W [m] at ``arc_lengths``; the
            last is G. F (s = 0) is known and not included.
        arc_lengths: (M,) their nominal arc lengths from F, ``k L / M`` for
            k = 1..M [m]. The points are at the fractions k / M of the
            fitted curve's own length (``length``), i.e. normalised to L:
            the rod is inextensible.
        length: the fitted curve's length [m] (a quality check: it should
            be L).
        rms_distance: RMS of the inliers' surface residuals
            ``|x - p(u)| - r``, their distances to the tube of radius r
            about the curve [m].
        inlier_fraction: the share of the fitted points within 3 robust
            sigma of the tube.
        num_points: the rod points given.
        num_fit_points: of which the tube fit used (an even stride).
        iterations: Gauss-Newton iterations of the tube fit.
        max_gap: the longest unobserved stretch of rod the ordering found
            (from F or G to the nearest point, or between pieces) [m].
        control_points: (num_intervals + 3, 3) the fitted B-spline's
            control points in W [m] (``spline``), F and G first and last.
        num_clutter_points: of the points given, those the ordering
            dropped as clutter: pieces of the cloud off the rod's path
            from F to G (the robot's links inside the crop box), left out
            of the fit.
    """

    points: np.ndarray
    arc_lengths: np.ndarray
    length: float
    rms_distance: float
    inlier_fraction: float
    num_points: int
    num_fit_points: int
    iterations: int
    max_gap: float
    control_points: np.ndarray
    num_clutter_points: int = 0

    @property
    def num_curve_points(self) -> int:
        """M."""
        return len(self.points)

    def Flattened(self) -> np.ndarray:
        """The points stacked as one (3 M,) vector [x1 y1 z1 x2 ...] [m]."""
        return np.asarray(self.points, dtype=float).reshape(-1)
