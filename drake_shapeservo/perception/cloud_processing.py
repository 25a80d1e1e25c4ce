"""Depth image -> rod points: the pure math of docs/design.md 1, step 1.

No Drake framework types here (only pydrake.math's RigidTransform for
poses; the self filter parses the UR3 model once, at construction); the
LeafSystem that wires it into a Diagram is
drake_shapeservo.perception.depth_cloud_processor.DepthCloudProcessor.

The crop region is PerceptionConfig's box when one is given; otherwise it
is computed every frame from the measured grasp G (known_geometry: the
spheroid ``|p - F| + |p - G| <= L + 2 (radius + crop_margin)`` where a rod
clamped at F and held at G can be, and its bounding box).

The pipeline (RodCloudExtractor.Extract), cheapest cuts first:

1. **Image-space crop.** The workspace box (axis-aligned in W) is clipped
   by the camera's near plane and projected into the image: only pixels in
   the bounding rectangle of its projection can see a point of the box, and
   only depths within the box's camera-z range can lie in it (z is linear
   and the box is convex). Everything else is never deprojected.
2. **Deprojection** of the remaining pixels with per-column and per-row ray
   tables ``(u - cx) / fx`` and ``(v - cy) / fy`` (Drake's pinhole
   convention, the same as DepthImageToPointCloud). Invalid pixels are
   dropped: 0 (RealSense "no data", Drake "too close"), +inf (Drake "too
   far"), NaN, and anything outside ``[z_near, z_far]``.
3. **3-D crop** to the box in W (and, for the automatic crop, the
   spheroid).
4. **Exclusions**: a sphere around the clamped end F (the fixture body) and
   a cylinder along the grasp frame's z axis, from ``gripper_length``
   behind G (the palm and flange side, +z: the grasp frame's z continues
   the rod's tangent into the gripper) to ``gripper_front`` ahead of it
   (the finger tips, -z); then, with ``self_filter`` on, the robot's own
   shapes at the measured joints (known_geometry.Ur3BodyModel).
5. Optional **voxel downsampling** (centroid per voxel).
6. **Deterministic subsampling** to at most ``max_points`` (seeded; the
   same input gives the same output).
7. **Outlier removal** (statistical: mean distance to the k nearest
   neighbours; or radius: minimum neighbour count), with
   scipy.spatial.cKDTree. It runs late so that its cost is bounded by
   ``max_points``.
8. Optional **cluster pruning**: points are linked when closer than
   ``cluster_radius``; connected clusters holding less than
   ``min_cluster_fraction`` of the points are dropped. The rod is one long
   connected cluster; stray clutter (a piece of the arm dipping into the
   crop box) is a separate small one, which the statistical filter keeps
   because it is dense.

Frames: C is Drake's camera frame (+z optical axis, +x right, +y down), W
the world, G the grasp frame (origin at the grasped rod end). All lengths
in metres.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from drake_shapeservo.perception.known_geometry import (
    EllipsoidBoundingBox,
    InEllipsoid,
    RodReachEllipsoid,
    Ur3BodyModel,
)
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
    PerceptionConfig,
)


@dataclasses.dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole intrinsics, Drake's convention (CameraInfo's numbers).

    Pixel (u, v) = (column, row) with depth z maps to
    ``p_C = [(u - cx) z / fx, (v - cy) z / fy, z]``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def FromCameraInfo(camera_info) -> "PinholeIntrinsics":
        """From a pydrake.systems.sensors.CameraInfo."""
        return PinholeIntrinsics(
            width=camera_info.width(),
            height=camera_info.height(),
            fx=camera_info.focal_x(),
            fy=camera_info.focal_y(),
            cx=camera_info.center_x(),
            cy=camera_info.center_y(),
        )


def _BoxCorners(p_W_min: np.ndarray, p_W_max: np.ndarray) -> np.ndarray:
    lo, hi = p_W_min, p_W_max
    return np.array(
        [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
         for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )  # fmt: skip


# The 12 edges of the box whose corners _BoxCorners lists (bit i of the
# corner index selects hi for axis 2 - i).
_BOX_EDGES = [
    (a, a | bit) for a in range(8) for bit in (1, 2, 4) if not a & bit
]


def PixelRoiOfBox(
    p_W_min: np.ndarray,
    p_W_max: np.ndarray,
    intrinsics: PinholeIntrinsics,
    X_WC: RigidTransform,
    *,
    z_near: float,
) -> tuple[int, int, int, int, float, float] | None:
    """The pixels and depths through which a camera can see a box.

    The box (axis-aligned in W) is clipped by the plane ``z_C = z_near``
    (nothing closer is measurable, and projecting points behind the camera
    is meaningless); the vertices of the clipped box are projected and
    their bounding rectangle, widened by one pixel, is returned.

    Args:
        p_W_min: lower box corner in W [m], (3,).
        p_W_max: upper box corner in W [m], (3,).
        intrinsics: the camera's pinhole model.
        X_WC: camera pose in W.
        z_near: the near plane [m], > 0.

    Returns:
        ``(v0, v1, u0, u1, z_min, z_max)``: rows ``v0:v1`` and columns
        ``u0:u1`` (half-open, clipped to the image) and the range of camera
        z over the clipped box [m]; or None if no part of the box lies in
        front of the near plane and inside the image.
    """
    z_near = max(float(z_near), 1e-9)
    X_CW = X_WC.inverse()
    corners_C = (
        X_CW.rotation().matrix() @ _BoxCorners(p_W_min, p_W_max).T
    ).T + X_CW.translation()
    vertices = [corners_C[corners_C[:, 2] >= z_near]]
    for a, b in _BOX_EDGES:
        za, zb = corners_C[a, 2], corners_C[b, 2]
        if (za - z_near) * (zb - z_near) < 0:
            s = (z_near - za) / (zb - za)
            vertices.append(
                (corners_C[a] + s * (corners_C[b] - corners_C[a]))[None]
            )
    vertices = np.concatenate(vertices)
    if len(vertices) == 0:
        return None
    z = vertices[:, 2]
    u = intrinsics.fx * vertices[:, 0] / z + intrinsics.cx
    v = intrinsics.fy * vertices[:, 1] / z + intrinsics.cy
    u0 = max(int(np.floor(u.min())) - 1, 0)
    u1 = min(int(np.ceil(u.max())) + 2, intrinsics.width)
    v0 = max(int(np.floor(v.min())) - 1, 0)
    v1 = min(int(np.ceil(v.max())) + 2, intrinsics.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1, float(z.min()), float(z.max())


def DeprojectPixels(
    depth: np.ndarray,
    intrinsics: PinholeIntrinsics,
    X_WC: RigidTransform,
    *,
    roi: tuple[int, int, int, int] | None = None,
    z_range: tuple[float, float] = (0.0, np.inf),
    stride: int = 1,
) -> np.ndarray:
    """Deprojects the valid pixels of (a window of) a depth image.

    Args:
        depth: (H, W) or (H, W, 1) z-depth image [m].
        intrinsics: the camera's pinhole model (sizes must match).
        X_WC: camera pose in W.
        roi: ``(v0, v1, u0, u1)`` half-open rows and columns; all if None.
        z_range: ``(lo, hi)`` [m]; pixels with ``lo <= z <= hi`` and
            ``z > 0`` are used; NaN never is, +inf only if hi is +inf (pass
            a finite hi to drop Drake's "too far").
        stride: use only pixels whose row and column are multiples of
            stride (a fixed grid in image coordinates, so the same pixels
            are kept frame after frame whatever the window or dropouts).

    Returns:
        (N, 3) points in W [m], row-major pixel order.

    Raises:
        CloudProcessingError: if the image size does not match.
    """
    if depth.ndim == 3:
        depth = depth[:, :, 0]
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise CloudProcessingError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} (WxH) but the "
            f"camera intrinsics are {intrinsics.width}x{intrinsics.height}; "
            "build the processor from this camera's CameraInfo."
        )
    v0, v1, u0, u1 = roi or (0, intrinsics.height, 0, intrinsics.width)
    # Snap the window's start onto the stride grid.
    v0 = -(-v0 // stride) * stride
    u0 = -(-u0 // stride) * stride
    window = depth[v0:v1:stride, u0:u1:stride]
    lo, hi = max(float(z_range[0]), 0.0), float(z_range[1])
    mask = window >= lo
    mask &= window <= hi
    if lo == 0.0:
        mask &= window > 0.0
    vv, uu = np.nonzero(mask)
    z = window[vv, uu].astype(np.float64)
    if stride != 1:
        vv, uu = vv * stride, uu * stride
    x = (uu + (u0 - intrinsics.cx)) * (z / intrinsics.fx)
    y = (vv + (v0 - intrinsics.cy)) * (z / intrinsics.fy)
    R = X_WC.rotation().matrix()
    p = X_WC.translation()
    out = np.empty((len(z), 3))
    for i in range(3):
        out[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + p[i]
    return out


def InBox(points: np.ndarray, p_min: np.ndarray, p_max: np.ndarray):
    """Mask (N,) of points inside the closed axis-aligned box [m]."""
    return np.all((points >= p_min) & (points <= p_max), axis=1)


def OutsideSphere(points: np.ndarray, p_center: np.ndarray, radius: float):
    """Mask (N,) of points farther than ``radius`` from ``p_center`` [m]."""
    d = points - p_center
    return np.einsum("ij,ij->i", d, d) > radius * radius


def OutsideGripper(
    points_W: np.ndarray,
    X_WG: RigidTransform,
    *,
    radius: float,
    length: float,
    front: float,
) -> np.ndarray:
    """Mask (N,) of points outside the gripper's exclusion cylinder.

    The cylinder's axis is the grasp frame G's z axis, which points from
    the finger tips into the palm (the rod's tangent continued into the
    gripper); it spans ``-front <= z_G <= length`` with the given radius
    [m].
    """
    X_GW = X_WG.inverse()
    p_G = points_W @ X_GW.rotation().matrix().T + X_GW.translation()
    inside = (
        (p_G[:, 2] >= -front)
        & (p_G[:, 2] <= length)
        & (p_G[:, 0] ** 2 + p_G[:, 1] ** 2 <= radius * radius)
    )
    return ~inside


def VoxelDownsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Centroids of the points in each occupied voxel (sorted by voxel).

    Args:
        points: (N, 3) [m].
        voxel_size: voxel edge [m]; <= 0 returns the points unchanged.
    """
    if voxel_size <= 0 or len(points) == 0:
        return points
    keys = np.floor((points - points.min(axis=0)) / voxel_size).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(
        flat, return_inverse=True, return_counts=True
    )
    out = np.empty((len(counts), 3))
    for i in range(3):
        out[:, i] = np.bincount(inverse, weights=points[:, i]) / counts
    return out


def SubsampleDeterministic(
    points: np.ndarray, max_points: int, *, seed: int
) -> np.ndarray:
    """At most ``max_points`` of the points, chosen uniformly (seeded).

    The kept points stay in their input order; the same (points, seed)
    always give the same result. ``max_points`` = 0 keeps all.
    """
    n = len(points)
    if max_points <= 0 or n <= max_points:
        return points
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(n, size=max_points, replace=False))
    return points[keep]


def NearestNeighbours(
    points: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(distances, indices), each (N, min(k, N - 1) + 1): every point's
    nearest points, itself first. One query serves both the statistical
    filter and the cluster pruning."""
    n = len(points)
    return cKDTree(points).query(points, k=min(k, max(n - 1, 0)) + 1)


def StatisticalInliers(
    points: np.ndarray,
    *,
    k: int,
    std_ratio: float,
    neighbours: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Mask (N,) of the statistical-outlier filter's inliers.

    For each point, the mean distance to its k nearest other points; a
    point is an outlier if that exceeds mean + std_ratio * std over the
    cloud (PCL's StatisticalOutlierRemoval).

    Args:
        neighbours: a NearestNeighbours(points, >= k) table to reuse.
    """
    n = len(points)
    if n <= k:
        return np.ones(n, dtype=bool)
    d, _ = (
        neighbours if neighbours is not None else NearestNeighbours(points, k)
    )
    mean_d = d[:, 1 : k + 1].mean(axis=1)
    return mean_d <= mean_d.mean() + std_ratio * mean_d.std()


def RadiusInliers(
    points: np.ndarray, *, radius: float, min_neighbors: int
) -> np.ndarray:
    """Mask (N,) of points with >= min_neighbors others within radius [m]."""
    if len(points) == 0:
        return np.ones(0, dtype=bool)
    counts = cKDTree(points).query_ball_point(
        points, radius, return_length=True
    )
    return counts - 1 >= min_neighbors


def LargeClusters(
    points: np.ndarray,
    *,
    radius: float,
    min_fraction: float,
    neighbours: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Mask (N,) of points in clusters holding >= min_fraction of them.

    Each point is linked to its nearest neighbours (up to 6) that are
    closer than radius [m]; clusters are the connected components of that
    graph. (Nearest neighbours rather than all pairs within the radius: on
    a dense cloud the latter is ~50 links a point and 4x the cost.)

    Args:
        neighbours: a NearestNeighbours(points, k) table to reuse; its k
            (default 6) sets how many links a point gets.
    """
    n = len(points)
    if n <= 1:
        return np.ones(n, dtype=bool)
    distances, indices = (
        neighbours if neighbours is not None else NearestNeighbours(points, 6)
    )
    linked = distances[:, 1:] < radius
    # The graph in CSR form straight from the table (row i: the linked
    # neighbours of point i, in table order), float64 as csgraph wants it:
    # no COO -> CSR sort and no dtype conversion.
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.count_nonzero(linked, axis=1), out=indptr[1:])
    cols = indices[:, 1:][linked].astype(np.int32)
    graph = csr_matrix((np.ones(cols.size), cols, indptr), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    return sizes[labels] >= min_fraction * len(points)


class RodCloudExtractor:
    """Depth image -> points on the rod, in W (the module's pipeline).

    Immutable after construction (the ray tables are precomputed), so one
    instance can serve any number of contexts.
    """

    def __init__(
        self,
        intrinsics: PinholeIntrinsics,
        config: PerceptionConfig,
        *,
        p_WF: np.ndarray,
        rod_length: float | None = None,
        rod_radius: float = 0.0,
        X_WBase: RigidTransform | None = None,
    ) -> None:
        """Constructs the extractor.

        Args:
            intrinsics: the depth camera's pinhole model.
            config: the scenario's perception section: its crop box
                (``box_min``, ``box_max``, in W [m]; none given: the
                automatic crop) and ``filters`` apply.
            p_WF: the clamped rod end F in W [m] (the fixture is excluded
                around it; one focus of the automatic crop).
            rod_length: the rod's length L [m]; needed by the automatic
                crop (no box given).
            rod_radius: the rod's radius [m] (the automatic crop's slack
                is this plus ``filters.crop_margin``).
            X_WBase: the UR3 base's pose in W, for the self filter
                (``config.SelfFilterOn()``); None means the identity.

        Raises:
            CloudProcessingError: if the box is empty or not finite, a
                filter parameter is invalid, or the automatic crop has no
                rod length.
        """
        self._params = dataclasses.replace(config.filters)
        self._params.Validate()
        self._intrinsics = intrinsics
        self._p_WF = _Vec3(p_WF, "p_WF")
        self._auto_box = not config.HasBox()
        if self._auto_box:
            if rod_length is None or not (
                np.isfinite(rod_length) and rod_length > 0
            ):
                raise CloudProcessingError(
                    "perception.box_min/box_max are not given, so the crop "
                    "is automatic and needs the rod's length: pass "
                    f"rod_length= (> 0 m; got {rod_length!r}), or give the "
                    "box."
                )
            self._rod_length = float(rod_length)
            self._slack = float(rod_radius) + self._params.crop_margin
            self._box_min = self._box_max = None
        else:
            self._box_min = _Vec3(config.box_min, "box_min")
            self._box_max = _Vec3(config.box_max, "box_max")
            if not np.all(self._box_min < self._box_max):
                raise CloudProcessingError(
                    f"crop box is empty: box_min {self._box_min.tolist()} "
                    f"must be < box_max {self._box_max.tolist()} on every "
                    "axis."
                )
        self._robot = (
            Ur3BodyModel(
                X_WBase=RigidTransform() if X_WBase is None else X_WBase,
                margin=self._params.self_filter_margin,
                rod_radius=rod_radius,
            )
            if config.SelfFilterOn()
            else None
        )

    @property
    def auto_box(self) -> bool:
        """Whether the crop is automatic (no box given)."""
        return self._auto_box

    @property
    def robot(self) -> Ur3BodyModel | None:
        """The self filter's robot model, or None if it is off."""
        return self._robot

    @property
    def needs_grasp_pose(self) -> bool:
        """Whether Extract needs X_WG (gripper exclusion or automatic
        crop)."""
        return self._auto_box or self._params.gripper_radius > 0

    def CropRegion(self, X_WG: RigidTransform | None):
        """The crop for a frame: ``(box_min, box_max, spheroid)``.

        The given box and None; or, for the automatic crop, the bounding
        box of the rod's reach spheroid at the grasp pose X_WG and the
        spheroid ``(p_WF, p_WG, major)`` (known_geometry.RodReachEllipsoid).

        Raises:
            CloudProcessingError: automatic crop without X_WG, or a grasp
                the rod cannot span.
        """
        if not self._auto_box:
            return self._box_min, self._box_max, None
        if X_WG is None:
            raise CloudProcessingError(
                "the automatic crop (no perception.box_min/box_max) needs "
                "the grasp pose X_WG every frame: connect the processor's "
                "X_WE input."
            )
        spheroid = RodReachEllipsoid(
            self._p_WF,
            X_WG.translation(),
            length=self._rod_length,
            slack=self._slack,
        )
        return (*EllipsoidBoundingBox(*spheroid), spheroid)

    @property
    def params(self) -> CloudFilterParams:
        """A copy of the filter parameters."""
        return dataclasses.replace(self._params)

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        return self._intrinsics

    def Roi(self, X_WC: RigidTransform, X_WG: RigidTransform | None = None):
        """PixelRoiOfBox for this frame's crop box and camera, or None."""
        box_min, box_max, _ = self.CropRegion(X_WG)
        return self._Roi(box_min, box_max, X_WC)

    def _Roi(self, box_min, box_max, X_WC: RigidTransform):
        return PixelRoiOfBox(
            box_min,
            box_max,
            self._intrinsics,
            X_WC,
            z_near=max(self._params.z_near, 1e-6),
        )

    def CroppedPoints(
        self,
        depth: np.ndarray,
        X_WC: RigidTransform,
        X_WG: RigidTransform | None = None,
    ) -> np.ndarray:
        """Steps 1-3: valid pixels in the crop, deprojected to W, (N, 3).

        X_WG is needed (only) by the automatic crop.
        """
        box_min, box_max, spheroid = self.CropRegion(X_WG)
        roi = self._Roi(box_min, box_max, X_WC)
        if roi is None:
            return np.zeros((0, 3))
        v0, v1, u0, u1, z_lo, z_hi = roi
        points = DeprojectPixels(
            depth,
            self._intrinsics,
            X_WC,
            roi=(v0, v1, u0, u1),
            stride=self._params.pixel_stride,
            z_range=(
                max(self._params.z_near, z_lo),
                min(self._params.z_far, z_hi),
            ),
        )
        points = points[InBox(points, box_min, box_max)]
        if spheroid is not None:
            points = points[InEllipsoid(points, *spheroid)]
        return points

    def Extract(
        self,
        depth: np.ndarray,
        X_WC: RigidTransform,
        X_WG: RigidTransform | None,
        q: np.ndarray | None = None,
    ) -> np.ndarray:
        """The whole pipeline.

        Args:
            depth: (H, W) or (H, W, 1) z-depth [m] (0/inf/NaN = no data).
            X_WC: camera pose in W.
            X_WG: grasp frame pose in W; None skips the gripper exclusion
                (the automatic crop needs it).
            q: the UR3's measured joint positions [rad] (6,), for the self
                filter (needed when it is on).

        Returns:
            (N, 3) rod points in W [m], N <= max_points (if set).

        Raises:
            CloudProcessingError: the automatic crop without X_WG, the
                self filter without q, or a wrong image size.
        """
        prm = self._params
        if self._robot is not None and q is None:
            raise CloudProcessingError(
                "the self filter is on (perception.filters.self_filter) and "
                "needs the measured joint positions q: connect the "
                "processor's ur3.position_measured input, or set "
                "self_filter: off."
            )
        points = self.CroppedPoints(depth, X_WC, X_WG)
        if prm.fixture_radius > 0:
            points = points[
                OutsideSphere(points, self._p_WF, prm.fixture_radius)
            ]
        if X_WG is not None and prm.gripper_radius > 0:
            points = points[
                OutsideGripper(
                    points,
                    X_WG,
                    radius=prm.gripper_radius,
                    length=prm.gripper_length,
                    front=prm.gripper_front,
                )
            ]
        if self._robot is not None:
            points = points[~self._robot.InsideRobot(points, q)]
        points = VoxelDownsample(points, prm.voxel_size)
        points = SubsampleDeterministic(points, prm.max_points, seed=prm.seed)
        keep = np.ones(len(points), dtype=bool)
        neighbours = None
        if prm.outlier_method == "statistical" or prm.cluster_radius > 0:
            neighbours = NearestNeighbours(
                points, max(prm.outlier_neighbors, 6)
            )
        if prm.outlier_method == "statistical":
            keep &= StatisticalInliers(
                points,
                k=prm.outlier_neighbors,
                std_ratio=prm.outlier_std_ratio,
                neighbours=neighbours,
            )
        elif prm.outlier_method == "radius":
            keep &= RadiusInliers(
                points,
                radius=prm.outlier_radius,
                min_neighbors=prm.outlier_neighbors,
            )
        if prm.cluster_radius > 0:
            keep &= LargeClusters(
                points,
                radius=prm.cluster_radius,
                min_fraction=prm.min_cluster_fraction,
                neighbours=neighbours,
            )
        return points[keep]


def SplatPointsToDepth(
    points_W: np.ndarray,
    intrinsics: PinholeIntrinsics,
    X_WC: RigidTransform,
    *,
    background: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Renders points into a z-depth image by z-buffering (nearest wins).

    A cheap analytic renderer for synthetic frames (tests, benchmarks):
    each point marks the pixel it projects to. Sample surfaces densely
    enough (spacing below one pixel's footprint) to leave no holes.

    Args:
        points_W: (N, 3) points in W [m].
        intrinsics: the camera's pinhole model.
        X_WC: camera pose in W.
        background: (H, W) depth image or a constant [m] for pixels no
            point hits (0 = no data).

    Returns:
        (H, W) float32 z-depth image [m].
    """
    H, W = intrinsics.height, intrinsics.width
    image = np.empty((H, W), np.float64)
    image[...] = background
    image[image == 0] = np.inf
    X_CW = X_WC.inverse()
    p_C = points_W @ X_CW.rotation().matrix().T + X_CW.translation()
    z = p_C[:, 2]
    front = z > 0
    p_C, z = p_C[front], z[front]
    u = np.rint(intrinsics.fx * p_C[:, 0] / z + intrinsics.cx).astype(int)
    v = np.rint(intrinsics.fy * p_C[:, 1] / z + intrinsics.cy).astype(int)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    flat = image.reshape(-1)
    np.minimum.at(flat, v[ok] * W + u[ok], z[ok])
    image[np.isinf(image)] = 0.0
    return image.astype(np.float32)


def _Vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise CloudProcessingError(
            f"{name} must be 3 finite numbers [m], got {np.asarray(value)!r}."
        )
    return v
