"""The perception section of a scenario: cloud processing and arc fitting."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses
import dataclasses as dc

import numpy as np

from drake_shapeservo.common.choices import ARC_FIT_LOSSES
from drake_shapeservo.common.errors import ShapeServoError

OUTLIER_METHODS = ("none", "statistical", "radius")
"""Values of CloudFilterParams.outlier_method."""

SELF_FILTER_MODES = ("auto", "on", "off")
"""Values of CloudFilterParams.self_filter: "auto" is on exactly when the
crop box is automatic (PerceptionConfig.box_min/box_max not given)."""


MIN_ROD_POINTS = 6
"""The smallest usable PerceptionConfig.min_points: a tube fit has 6
parameters and one scalar residual a point."""


class CloudProcessingError(ShapeServoError, ValueError):
    """Invalid cloud-processing parameters or inputs of the wrong shape."""


class PerceptionConfigError(ShapeServoError, ValueError):
    """An invalid PerceptionConfig field (the message names it)."""


def _FieldCheck(config, prefix: str, error: type[Exception]):
    """``need(cond, field, msg)``: raises ``error`` naming the field of
    ``config`` (after ``prefix``), its value and ``msg`` unless cond."""

    def need(cond: bool, field: str, msg: str) -> None:
        if not cond:
            raise error(f"{prefix}{field}={getattr(config, field)!r}: {msg}")

    return need


@dataclasses.dataclass
class CloudFilterParams:
    """Parameters of the rod-cloud pipeline; loadable with yaml_load_typed.

    Attributes:
        z_near: smallest depth used [m]; closer pixels are dropped.
        z_far: largest depth used [m]; farther pixels are dropped.
        fixture_radius: points within this distance of p_WF are dropped
            (the fixture that clamps F) [m]; 0 disables.
        gripper_radius: radius of the gripper's exclusion cylinder about the
            grasp frame's z axis [m]; 0 disables the gripper exclusion.
        gripper_length: the cylinder reaches this far behind G, along +z of
            the grasp frame (to the tool flange) [m].
        gripper_front: and this far ahead of G, along -z (finger tips) [m].
        outlier_method: "statistical", "radius" or "none".
        outlier_neighbors: statistical: k nearest neighbours averaged;
            radius: minimum number of other points within outlier_radius.
        outlier_std_ratio: statistical: a point whose mean neighbour
            distance exceeds mean + ratio * std (over the cloud) is dropped.
        outlier_radius: radius method's search radius [m].
        pixel_stride: deproject only every pixel_stride-th row and column
            (a fixed image grid: 2 keeps a quarter of the pixels). Unlike a
            random subsample it keeps the same pixels every frame, so it
            adds no frame-to-frame jitter to the fit.
        voxel_size: voxel edge for centroid downsampling [m]; 0 = off.
        max_points: at most this many points are kept (seeded uniform
            subsample without replacement); 0 = no limit.
        seed: seed of the subsampling.
        cluster_radius: link distance of the cluster pruning [m]; 0 = off.
            A few pixel spacings at the rod's depth (e.g. 0.01).
        min_cluster_fraction: clusters with fewer than this share of the
            points are dropped.
        crop_margin: the automatic crop's slack beyond the rod's radius
            [m] (used only when PerceptionConfig gives no box): a point is
            kept if its distances to the clamp F and the grasp G sum to at
            most ``L + 2 (radius + crop_margin)`` (docs/design.md 6).
        self_filter: drop points inside the robot's own shapes at the
            measured joint positions: "on", "off", or "auto" (on exactly
            when the crop box is automatic, so that a given box keeps its
            numbers).
        self_filter_margin: the robot's shapes are grown by this much on
            every side for the self filter [m].
    """

    z_near: float = 0.16
    z_far: float = 4.0
    fixture_radius: float = 0.03
    gripper_radius: float = 0.05
    gripper_length: float = 0.12
    gripper_front: float = 0.01
    outlier_method: str = "statistical"
    outlier_neighbors: int = 6
    outlier_std_ratio: float = 2.5
    outlier_radius: float = 0.01
    pixel_stride: int = 2
    voxel_size: float = 0.0
    max_points: int = 3000
    seed: int = 0
    cluster_radius: float = 0.0
    min_cluster_fraction: float = 0.1
    crop_margin: float = 0.02
    self_filter: str = "auto"
    self_filter_margin: float = 0.015

    def Validate(self) -> None:
        """Raises CloudProcessingError naming the first invalid field."""
        need = _FieldCheck(self, "CloudFilterParams.", CloudProcessingError)

        need(
            0.0 <= self.z_near < self.z_far,
            "z_near",
            "need 0 <= z_near < z_far [m].",
        )
        for name in (
            "fixture_radius",
            "gripper_radius",
            "gripper_length",
            "gripper_front",
            "voxel_size",
            "crop_margin",
            "self_filter_margin",
        ):
            value = getattr(self, name)
            need(
                np.isfinite(value) and value >= 0.0,
                name,
                "must be finite and >= 0 [m].",
            )
        need(
            self.outlier_method in OUTLIER_METHODS,
            "outlier_method",
            f"choose one of {', '.join(OUTLIER_METHODS)}.",
        )
        need(
            self.self_filter in SELF_FILTER_MODES,
            "self_filter",
            f"choose one of {', '.join(SELF_FILTER_MODES)}.",
        )
        need(self.outlier_neighbors >= 1, "outlier_neighbors", "must be >= 1.")
        need(self.outlier_std_ratio > 0, "outlier_std_ratio", "must be > 0.")
        need(self.outlier_radius > 0, "outlier_radius", "must be > 0 [m].")
        need(self.max_points >= 0, "max_points", "must be >= 0 (0 = all).")
        need(
            np.isfinite(self.cluster_radius) and self.cluster_radius >= 0,
            "cluster_radius",
            "must be >= 0 [m] (0 = no cluster pruning).",
        )
        need(
            0.0 <= self.min_cluster_fraction < 1.0,
            "min_cluster_fraction",
            "must lie in [0, 1).",
        )
        need(
            isinstance(self.pixel_stride, int) and self.pixel_stride >= 1,
            "pixel_stride",
            "must be an integer >= 1 (1 = every pixel).",
        )
        need(self.seed >= 0, "seed", "must be >= 0.")


@dc.dataclass
class PerceptionConfig:
    """Depth-cloud processing and arc estimation.

    Attributes:
      box_min: lower corner of the workspace crop box in W (3,), m; the rod
        must stay inside the box. Empty (the default, or ``[]``): not
        given, and the crop is automatic: every frame, the points whose
        distances to the clamp F and to the measured grasp G sum to at
        most the rod's length plus ``2 (radius + filters.crop_margin)``
        (where a rod clamped at F and held at G can be), and the robot's
        own shapes at the measured joints are removed
        (``filters.self_filter``; docs/design.md 6). Give both corners or
        neither.
      box_max: upper corner of the crop box in W (3,), m; empty: automatic,
        as box_min.
      filters: the cloud pipeline's exclusions, outlier removal and
        downsampling.
      loss: the arc fit's loss, one of ARC_FIT_LOSSES ("linear", "huber",
        "cauchy"). Typed str, not ArcFitLoss: yaml_load_typed cannot read
        a Literal; Validate checks the choice.
      ransac: start every fit from RANSAC (cluttered scenes); the fit's
        sampling is seeded by the scenario's seed.
      normal_hint: reference normal (3,) in W that fixes the sign of n
        before the first fit (later fits follow the previous normal).
      max_jump: largest change of any feature per frame before a fit is
        rejected as a jump (m or unit-normal components); ``.inf`` in YAML
        (math.inf) disables the guard.
      min_points: fewer rod points than this make the estimate invalid
        (>= MIN_ROD_POINTS).

    The loop's systems and targets.shapes.FitRodFrame (taught targets,
    ``measure`` over LCM, the frames of ``identify``) take this dataclass
    and fit through drake_shapeservo.perception.rod_fit.FitRodPoints:
    nothing else holds a default for these options.
    """

    box_min: list[float] = dc.field(default_factory=list)
    box_max: list[float] = dc.field(default_factory=list)
    filters: CloudFilterParams = dc.field(default_factory=CloudFilterParams)
    loss: str = "huber"
    ransac: bool = False
    normal_hint: list[float] = dc.field(default_factory=lambda: [0.0, 1.0, 0.0])
    max_jump: float = 0.05
    min_points: int = 30

    def HasBox(self) -> bool:
        """Whether the crop box is given (False: the automatic crop)."""
        return len(self.box_min) > 0 or len(self.box_max) > 0

    def SelfFilterOn(self) -> bool:
        """Whether the robot's own points are removed (filters.self_filter
        resolved against HasBox)."""
        mode = self.filters.self_filter
        return mode == "on" or (mode == "auto" and not self.HasBox())

    def Validate(self) -> None:
        """Raises PerceptionConfigError naming the first invalid field.

        The message starts with the field's path in a scenario and its
        value (``perception.loss='l1': ...``).
        """
        need = _FieldCheck(self, "perception.", PerceptionConfigError)
        for name in ("box_min", "box_max", "normal_hint"):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            need(
                (name != "normal_hint" and value.size == 0)
                or (value.shape == (3,) and bool(np.all(np.isfinite(value)))),
                name,
                "needs 3 finite numbers"
                + ("." if name == "normal_hint" else " (or none: automatic)."),
            )
        for name, other in (("box_min", "box_max"), ("box_max", "box_min")):
            need(
                len(getattr(self, name)) == 0 or len(getattr(self, other)) > 0,
                name,
                f"{other} is not given: give both corners of the crop box, "
                "or neither for the automatic crop.",
            )
        need(
            all(
                lo < hi
                for lo, hi in zip(self.box_min, self.box_max, strict=True)
            ),
            "box_min",
            "every coordinate must be below box_max's.",
        )
        need(
            any(v != 0 for v in self.normal_hint),
            "normal_hint",
            "needs 3 numbers, not all zero.",
        )
        need(
            self.loss in ARC_FIT_LOSSES,
            "loss",
            f"choose one of {', '.join(ARC_FIT_LOSSES)}.",
        )
        need(
            self.max_jump > 0,
            "max_jump",
            "must be > 0 (m per frame; .inf disables the jump guard).",
        )
        need(
            self.min_points >= MIN_ROD_POINTS,
            "min_points",
            f"must be >= {MIN_ROD_POINTS} (a tube fit needs "
            f"{MIN_ROD_POINTS} points).",
        )
        try:
            self.filters.Validate()
        except CloudProcessingError as e:
            raise PerceptionConfigError(f"perception.filters: {e}") from e
