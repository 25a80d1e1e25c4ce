"""Tests of drake_shapeservo.perception.cloud_processing (the pure math)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw

from drake_shapeservo.perception.cloud_processing import (
    DeprojectPixels,
    OutsideGripper,
    PinholeIntrinsics,
    PixelRoiOfBox,
    RadiusInliers,
    RodCloudExtractor,
    SplatPointsToDepth,
    StatisticalInliers,
    SubsampleDeterministic,
    VoxelDownsample,
)
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
    PerceptionConfig,
)

INTRINSICS = PinholeIntrinsics(
    width=160, height=120, fx=130.0, fy=130.0, cx=79.5, cy=59.5
)
# Non-square pixels and an off-centre principal point: fx != fy and
# cx != cy catch a swapped focal length or centre.
NON_SQUARE = PinholeIntrinsics(
    width=160, height=120, fx=110.0, fy=150.0, cx=70.3, cy=64.8
)


def _PinholePoints(depth, K, X_WC, rows, cols):
    """Independent deprojection: pixel (u, v) = (column, row) at depth z is
    p_C = [(u - cx) z / fx, (v - cy) z / fy, z], then p_W = X_WC p_C, one
    pixel at a time."""
    out = []
    for v in rows:
        for u in cols:
            z = float(depth[v, u])
            if np.isfinite(z) and z > 0:
                p_C = [(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z]
                out.append(X_WC.multiply(np.array(p_C)))
    return np.array(out)


def _Project(p_W, X_WC, K=INTRINSICS):
    X_CW = X_WC.inverse()
    p_C = p_W @ X_CW.rotation().matrix().T + X_CW.translation()
    u = K.fx * p_C[:, 0] / p_C[:, 2] + K.cx
    v = K.fy * p_C[:, 1] / p_C[:, 2] + K.cy
    return u, v, p_C[:, 2]


@pytest.mark.parametrize("K", [INTRINSICS, NON_SQUARE], ids=["sq", "nonsq"])
@settings(max_examples=60, deadline=None)
@given(
    rpy=st.tuples(*[st.floats(-np.pi, np.pi)] * 3),
    center=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    half=st.tuples(*[st.floats(0.01, 0.5)] * 3),
    seed=st.integers(0, 1000),
)
def test_roi_contains_every_visible_box_point(K, rpy, center, half, seed):
    # Independent check: sample points in the box; each one in front of the
    # near plane that projects into the image must fall in the ROI and the
    # ROI's depth range. Boxes may straddle or lie behind the camera.
    X_WC = RigidTransform(RollPitchYaw(rpy), [0.0, 0.0, 0.0])
    lo = np.array(center) - half
    hi = np.array(center) + half
    z_near = 0.05
    roi = PixelRoiOfBox(lo, hi, K, X_WC, z_near=z_near)
    rng = np.random.default_rng(seed)
    p = lo + (hi - lo) * rng.random((4000, 3))
    u, v, z = _Project(p, X_WC, K)
    seen = (
        (z >= z_near)
        & (np.rint(u) >= 0)
        & (np.rint(u) < K.width)
        & (np.rint(v) >= 0)
        & (np.rint(v) < K.height)
    )
    if roi is None:
        assert not seen.any()
        return
    v0, v1, u0, u1, z_lo, z_hi = roi
    assert 0 <= u0 < u1 <= K.width
    assert 0 <= v0 < v1 <= K.height
    ui, vi = np.rint(u[seen]), np.rint(v[seen])
    assert np.all((ui >= u0) & (ui < u1) & (vi >= v0) & (vi < v1))
    assert np.all((z[seen] >= z_lo - 1e-12) & (z[seen] <= z_hi + 1e-12))


def test_roi_none_for_box_behind_camera():
    assert (
        PixelRoiOfBox(
            [-1, -1, -2], [1, 1, -1], INTRINSICS, RigidTransform(), z_near=0.1
        )
        is None
    )


def test_deproject_inverts_projection_and_drops_invalid():
    rng = np.random.default_rng(3)
    depth = (0.5 + rng.random((120, 160))).astype(np.float32)
    depth[5, 7] = 0.0
    depth[6, 8] = np.inf
    depth[7, 9] = np.nan
    depth[8, 10] = 0.1  # below z_range[0]
    X_WC = RigidTransform(RollPitchYaw(0.3, -0.2, 1.0), [0.1, 0.2, 0.3])
    dut = DeprojectPixels(depth, INTRINSICS, X_WC, z_range=(0.2, 10.0))
    assert dut.shape == (120 * 160 - 4, 3)
    u, v, z = _Project(dut, X_WC)
    vv, uu = np.nonzero(np.isfinite(depth) & (depth >= 0.2))
    np.testing.assert_allclose(u, uu, atol=1e-9)
    np.testing.assert_allclose(v, vv, atol=1e-9)
    np.testing.assert_allclose(z, depth[vv, uu], rtol=1e-12)


@pytest.mark.parametrize(
    "roi, stride",
    [(None, 1), ((11, 53, 7, 101), 1), ((11, 53, 7, 101), 3)],
    ids=["full", "roi", "roi-stride"],
)
def test_deproject_non_square_pixels_matches_pinhole(roi, stride):
    rng = np.random.default_rng(8)
    depth = (0.4 + rng.random((120, 160))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    X_WC = RigidTransform(RollPitchYaw(0.4, 0.1, -0.7), [0.2, -0.1, 0.5])
    dut = DeprojectPixels(depth, NON_SQUARE, X_WC, roi=roi, stride=stride)
    v0, v1, u0, u1 = roi or (0, 120, 0, 160)
    rows = [v for v in range(v0, v1) if v % stride == 0]
    cols = [u for u in range(u0, u1) if u % stride == 0]
    expected = _PinholePoints(depth, NON_SQUARE, X_WC, rows, cols)
    assert len(expected) > 100
    np.testing.assert_allclose(dut, expected, rtol=0, atol=1e-12)


def test_splat_non_square_pixels_matches_pinhole():
    X_WC = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.0, 0.1, -0.2])
    rng = np.random.default_rng(9)
    # Points on the rays of chosen pixels, at chosen depths.
    u = rng.integers(0, NON_SQUARE.width, 30)
    v = rng.integers(0, NON_SQUARE.height, 30)
    z = 0.5 + rng.random(30)
    depth = np.zeros((NON_SQUARE.height, NON_SQUARE.width))
    depth[v, u] = z
    points = _PinholePoints(
        depth,
        NON_SQUARE,
        X_WC,
        range(NON_SQUARE.height),
        range(NON_SQUARE.width),
    )
    dut = SplatPointsToDepth(points, NON_SQUARE, X_WC)
    np.testing.assert_allclose(dut, depth, rtol=1e-6)


def test_deproject_roi_matches_full_frame_subset():
    rng = np.random.default_rng(4)
    depth = (0.5 + rng.random((120, 160, 1))).astype(np.float32)
    X_WC = RigidTransform([0.0, 0.0, 1.0])
    full = DeprojectPixels(depth, INTRINSICS, X_WC).reshape(120, 160, 3)
    dut = DeprojectPixels(depth, INTRINSICS, X_WC, roi=(10, 30, 40, 100))
    np.testing.assert_allclose(dut, full[10:30, 40:100].reshape(-1, 3))


@pytest.mark.parametrize("stride", [2, 3])
def test_deproject_stride_keeps_a_fixed_pixel_grid(stride):
    rng = np.random.default_rng(5)
    depth = (0.5 + rng.random((120, 160))).astype(np.float32)
    X_WC = RigidTransform([0.0, 0.0, 1.0])
    full = DeprojectPixels(depth, INTRINSICS, X_WC).reshape(120, 160, 3)
    on_grid = full[::stride, ::stride]
    # Whatever the window, the kept pixels are those on the global grid.
    for roi in [(0, 120, 0, 160), (11, 53, 7, 101), (1, 2, 1, 2)]:
        v0, v1, u0, u1 = roi
        dut = DeprojectPixels(depth, INTRINSICS, X_WC, roi=roi, stride=stride)
        rows = [v for v in range(v0, v1) if v % stride == 0]
        cols = [u for u in range(u0, u1) if u % stride == 0]
        expected = full[np.ix_(rows, cols)].reshape(-1, 3)
        np.testing.assert_allclose(dut, expected)
    # Dropped pixels do not shift the grid.
    depth[::7, ::5] = 0.0
    dropped = DeprojectPixels(depth, INTRINSICS, X_WC, stride=stride)
    keep = depth[::stride, ::stride] > 0
    np.testing.assert_allclose(dropped, on_grid[keep])


def test_deproject_wrong_size_raises():
    with pytest.raises(CloudProcessingError, match="intrinsics"):
        DeprojectPixels(np.ones((10, 10)), INTRINSICS, RigidTransform())


def _VoxelReference(points, voxel):
    lo = points.min(axis=0)
    groups = {}
    for p in points:
        key = tuple(np.floor((p - lo) / voxel).astype(int))
        groups.setdefault(key, []).append(p)
    return np.array([np.mean(groups[k], axis=0) for k in sorted(groups)])


def test_voxel_downsample_matches_reference():
    rng = np.random.default_rng(5)
    points = rng.random((500, 3)) * [0.3, 0.2, 0.1]
    dut = VoxelDownsample(points, 0.03)
    np.testing.assert_allclose(dut, _VoxelReference(points, 0.03))
    assert VoxelDownsample(points, 0.0) is points


def test_subsample_deterministic():
    points = np.arange(3000.0).reshape(1000, 3)
    a = SubsampleDeterministic(points, 100, seed=1)
    b = SubsampleDeterministic(points, 100, seed=1)
    c = SubsampleDeterministic(points, 100, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(a) == 100 and len(np.unique(a[:, 0])) == 100
    assert np.all(np.diff(a[:, 0]) > 0)  # input order kept
    assert SubsampleDeterministic(points, 0, seed=1) is points


def test_outlier_filters_remove_isolated_points():
    rng = np.random.default_rng(6)
    line = np.column_stack([np.linspace(0, 0.3, 600), np.zeros(600)] * 1)
    line = np.column_stack([line, np.zeros(600)])
    line += 1e-4 * rng.standard_normal(line.shape)
    flying = np.array([[0.1, 0.05, 0.0], [0.2, 0.0, 0.04]])
    points = np.vstack([line, flying])
    stat = StatisticalInliers(points, k=8, std_ratio=2.5)
    rad = RadiusInliers(points, radius=0.005, min_neighbors=3)
    for mask in (stat, rad):
        assert not mask[-2:].any()
        assert mask[:-2].mean() > 0.97


def test_outside_gripper_cylinder():
    X_WG = RigidTransform(RollPitchYaw(0.0, -np.pi / 2, 0.0), [1.0, 0.0, 0.0])
    # G's z axis (into the palm) is W's -x here, so the gripper occupies
    # x in [0.88, 1.01].
    p = np.array(
        [
            [0.90, 0.0, 0.0],  # inside
            [1.005, 0.02, 0.0],  # inside, in front of G
            [0.87, 0.0, 0.0],  # behind the flange
            [1.02, 0.0, 0.0],  # ahead of the fingers
            [0.95, 0.06, 0.0],  # outside the radius
        ]
    )
    dut = OutsideGripper(p, X_WG, radius=0.05, length=0.12, front=0.01)
    np.testing.assert_array_equal(dut, [False, False, True, True, True])


def test_params_validation_names_field():
    with pytest.raises(CloudProcessingError, match="outlier_method"):
        CloudFilterParams(outlier_method="median").Validate()
    with pytest.raises(CloudProcessingError, match="pixel_stride"):
        CloudFilterParams(pixel_stride=0).Validate()
    with pytest.raises(CloudProcessingError, match="gripper_radius"):
        CloudFilterParams(gripper_radius=-1).Validate()
    with pytest.raises(CloudProcessingError, match="empty"):
        RodCloudExtractor(
            INTRINSICS,
            PerceptionConfig(box_min=[0, 0, 1], box_max=[1, 1, 1]),
            p_WF=[0] * 3,
        )
    with pytest.raises(CloudProcessingError, match="outlier_method"):
        RodCloudExtractor(
            INTRINSICS,
            PerceptionConfig(filters=CloudFilterParams(outlier_method="x")),
            p_WF=[0] * 3,
        )


def test_splat_nearest_wins():
    X_WC = RigidTransform()
    near = np.array([[0.0, 0.0, 1.0]])
    far = np.array([[0.0, 0.0, 2.0]])
    dut = SplatPointsToDepth(np.vstack([far, near]), INTRINSICS, X_WC)
    assert dut[60, 80] == pytest.approx(1.0)  # rint(79.5) = 80 (even)
    assert np.count_nonzero(dut) == 1


def test_large_clusters_drop_small_detached_clutter():
    from drake_shapeservo.perception.cloud_processing import LargeClusters

    rng = np.random.default_rng(7)
    s = np.linspace(0.0, np.pi, 600)
    rod = np.column_stack([0.2 * np.cos(s), np.zeros_like(s), -0.2 * np.sin(s)])
    rod += 0.001 * rng.standard_normal(rod.shape)
    clutter = np.array([0.3, 0.0, 0.1]) + 0.005 * rng.standard_normal((40, 3))
    points = np.vstack([rod, clutter])
    dut = LargeClusters(points, radius=0.01, min_fraction=0.1)
    assert dut[:600].all()
    assert not dut[600:].any()
    # A rod cut in two by an occluder keeps both halves.
    halves = np.vstack([rod[:250], rod[350:]])
    assert LargeClusters(halves, radius=0.01, min_fraction=0.1).all()
    assert (
        LargeClusters(np.zeros((0, 3)), radius=0.01, min_fraction=0.1).size == 0
    )


def _ClusterMaskReference(points, radius, min_fraction, k):
    """LargeClusters as first written: the kNN links as a COO graph."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from drake_shapeservo.perception.cloud_processing import (
        NearestNeighbours,
    )

    n = len(points)
    distances, indices = NearestNeighbours(points, k)
    linked = distances[:, 1:] < radius
    rows = np.repeat(np.arange(n), distances.shape[1] - 1)[linked.ravel()]
    cols = indices[:, 1:][linked]
    graph = coo_matrix(
        (np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n)
    )
    _, labels = connected_components(graph, directed=False)
    return np.bincount(labels)[labels] >= min_fraction * n


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 300),
    blobs=st.integers(1, 6),
    k=st.sampled_from([1, 3, 6, 8]),
)
def test_large_clusters_matches_the_coo_graph_reference(seed, n, blobs, k):
    # The CSR graph built straight from the neighbour table links the same
    # pairs as the COO graph did, including a table of fewer than k
    # neighbours (n <= k: missing entries are index n at distance inf).
    from drake_shapeservo.perception.cloud_processing import (
        LargeClusters,
        NearestNeighbours,
    )

    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.1, 0.1, (blobs, 3))
    points = centres[rng.integers(0, blobs, n)] + rng.normal(
        0.0, rng.uniform(0.002, 0.02), (n, 3)
    )
    fraction = rng.uniform(0.05, 0.6)
    expected = _ClusterMaskReference(points, 0.012, fraction, k)
    dut = LargeClusters(
        points,
        radius=0.012,
        min_fraction=fraction,
        neighbours=NearestNeighbours(points, k),
    )
    np.testing.assert_array_equal(dut, expected)
