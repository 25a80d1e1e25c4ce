"""The centreline estimator's parameters: every default, once."""

import dataclasses

import numpy as np

from drake_shapeservo.common.choices import ARC_FIT_LOSSES
from drake_shapeservo.perception.centreline.errors import CentrelineInputError


@dataclasses.dataclass(frozen=True)
class CentrelineParams:
    """Parameters of `EstimateCentreline` (docs/design.md 2.5).

    Attributes:
        num_points: M, the centreline points reported, at arc lengths
            ``s_k = k L / M``, k = 1..M (F, at s = 0, is known and left
            out; the M-th point is G).
        num_intervals: intervals of the cubic B-spline in its parameter
            (control points = num_intervals + 3, of which 4 are fixed by
            the end anchors): 10 resolves an S-shaped elastica to well
            under a millimetre.
        voxel_size: edge of the voxels the ordering graph is built on [m];
            0 takes the rod radius.
        link_factor: graph nodes closer than ``link_factor * voxel`` are
            linked.
        max_gap: longest unobserved stretch of rod accepted, as a fraction
            of the rod length L: between two pieces of the cloud, and from
            F or G to the nearest point (the fixture and gripper
            exclusions make gaps of a few centimetres there).
        smoothing: weight of the spline's bending penalty (the squared
            second differences of the control points) relative to the
            data, dimensionless; it bridges gaps and damps noise.
        loss: robust loss of the surface residuals, one of
            ``common.choices.ARC_FIT_LOSSES`` (IRLS weights, scale from the
            median residual), as the arc fit's (docs/design.md 2.1).
        max_iterations: Gauss-Newton iterations of the tube fit.
        tolerance: the fit stops when no control point moves more than
            this [m].
        min_points: fewer rod points are refused.
        max_fit_points: at most this many points enter the tube fit (an
            even stride through them; the ordering uses all): the cost is
            linear in it and the accuracy saturates well below 2000.
        min_inlier_fraction: a fit that explains (within 3 robust sigma)
            less than this share of the points is refused.
        max_length_error: a fitted curve whose length differs from L by
            more than this fraction is refused (the rod is inextensible).
        contact_clearance: with ``c = (2 + contact_clearance) r``, a
            fitted curve whose parts more than ``pi c / 2`` apart along it
            (a half turn of diameter c) come closer than c is refused: the
            rod touches or crosses itself and its points cannot be told
            apart. In rod radii r.
        max_jump: the jump guard of the loop's CentrelineEstimator (not
            of EstimateCentreline, which sees one frame): an estimate
            whose points moved farther from the last accepted one than
            ``k max_jump + jump_motion_gain (|dp_G| + L |dtheta_G|)`` is
            refused as an outlier (FitStatusCode.JUMP), k >= 1 the camera
            periods since the last accepted estimate and dp_G, dtheta_G
            the grasp's move and turn since then [m]. The first term is
            the estimate's noise (a few tenths of a millimetre a point)
            with a wide margin, growing while the estimate is stale so an
            occlusion during which the rod moved does not lock the
            estimator out; inf disables the guard.
        jump_motion_gain: how far a point of the rod may move per metre
            of the grasp's motion (its turn counted as L |dtheta|),
            dimensionless: the clamped elastica's points move less than
            the grasp but can swing further near a buckling, hence 3.
    """

    num_points: int = 10
    num_intervals: int = 10
    voxel_size: float = 0.0
    link_factor: float = 2.5
    max_gap: float = 0.15
    smoothing: float = 1e-4
    loss: str = "cauchy"
    max_iterations: int = 12
    tolerance: float = 1e-6
    min_points: int = 30
    max_fit_points: int = 800
    min_inlier_fraction: float = 0.6
    max_length_error: float = 0.1
    contact_clearance: float = 1.0
    max_jump: float = 0.01
    jump_motion_gain: float = 3.0

    def Validate(self) -> None:
        """Raises CentrelineInputError naming the first invalid field."""

        def need(cond: bool, field: str, msg: str) -> None:
            if not cond:
                raise CentrelineInputError(
                    f"CentrelineParams.{field}={getattr(self, field)!r}: {msg}"
                )

        for name in ("num_points", "num_intervals", "max_iterations"):
            value = getattr(self, name)
            need(isinstance(value, int) and value >= 1, name, "must be >= 1.")
        need(self.min_points >= 4, "min_points", "must be >= 4.")
        need(self.max_fit_points >= 4, "max_fit_points", "must be >= 4.")
        for name in ("link_factor", "max_gap", "tolerance"):
            value = getattr(self, name)
            need(np.isfinite(value) and value > 0, name, "must be > 0.")
        need(self.max_jump > 0, "max_jump", "must be > 0 (inf: no guard).")
        for name in (
            "voxel_size",
            "smoothing",
            "contact_clearance",
            "jump_motion_gain",
        ):
            value = getattr(self, name)
            need(np.isfinite(value) and value >= 0, name, "must be >= 0.")
        need(self.link_factor >= 1.5, "link_factor", "must be >= 1.5.")
        need(
            0 < self.min_inlier_fraction <= 1,
            "min_inlier_fraction",
            "must lie in (0, 1].",
        )
        need(self.max_length_error > 0, "max_length_error", "must be > 0.")
        need(
            self.loss in ARC_FIT_LOSSES,
            "loss",
            f"choose one of {', '.join(ARC_FIT_LOSSES)}.",
        )
