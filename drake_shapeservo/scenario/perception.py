"""The perception section of a scenario: cloud processing and arc fitting."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses
import dataclasses as dc

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError

OUTLIER_METHODS = ("none", "statistical", "radius")
"""Values of CloudFilterParams.outlier_method."""


class CloudProcessingError(ShapeServoError, ValueError):
    """Invalid cloud-processing parameters or inputs of the wrong shape."""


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

    def Validate(self) -> None:
        """Raises CloudProcessingError naming the first invalid field."""

        def need(cond: bool, field: str, msg: str) -> None:
            if not cond:
                raise CloudProcessingError(
                    f"CloudFilterParams.{field}={getattr(self, field)!r}: {msg}"
                )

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
        must stay inside the box.
      box_max: upper corner of the crop box in W (3,), m.
      filters: the cloud pipeline's exclusions, outlier removal and
        downsampling.
      loss: the arc fit's loss, "linear", "huber" or "cauchy".
      ransac: start every fit from RANSAC (cluttered scenes).
      normal_hint: reference normal (3,) in W that fixes the sign of n.
      max_jump: largest change of any feature per frame before a fit is
        rejected as a jump (m or unit-normal components).
      min_points: fewer rod points than this make the estimate invalid.
    """

    box_min: list[float] = dc.field(default_factory=lambda: [-1.0, -1.0, -1.0])
    box_max: list[float] = dc.field(default_factory=lambda: [1.0, 1.0, 1.0])
    filters: CloudFilterParams = dc.field(default_factory=CloudFilterParams)
    loss: str = "huber"
    ransac: bool = False
    normal_hint: list[float] = dc.field(default_factory=lambda: [0.0, 1.0, 0.0])
    max_jump: float = 0.05
    min_points: int = 30
