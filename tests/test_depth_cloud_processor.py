"""Tests of the DepthCloudProcessor system (perception)."""

import copy

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import BaseField, DepthImageToPointCloud
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.perception.arc_estimator import (
    ArcEstimator,
    FitStatusCode,
)
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.perception.cloud_processing import (
    PinholeIntrinsics,
    SplatPointsToDepth,
)
from drake_shapeservo.perception.depth_cloud_processor import (
    DepthCloudProcessor,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.camera import CameraPoseLookingAt
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
    PerceptionConfig,
)

# A rod arc in the plane y = 0 (normal +y), seen by a camera 0.6 m away
# along -y; a table plane z = 0.05 behind/below it.
R_ARC = 0.15
P_WC_ARC = np.array([0.4, 0.0, 0.3])
N_ARC = np.array([0.0, 1.0, 0.0])
RHO = 0.005
PHI = (np.radians(200.0), np.radians(340.0))
INFO = CameraInfo(424, 240, np.radians(40.0))
K = PinholeIntrinsics.FromCameraInfo(INFO)
X_WC = CameraPoseLookingAt([0.4, -0.6, 0.25], [0.4, 0.0, 0.2])
BOX = (np.array([0.2, -0.05, 0.1]), np.array([0.6, 0.05, 0.35]))


def _ArcPoint(phi):
    e1, e2 = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    d = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    return P_WC_ARC + R_ARC * d, d


def _TubeSurface(n_phi=1500, n_psi=48):
    phi = np.repeat(np.linspace(*PHI, n_phi), n_psi)
    psi = np.tile(np.linspace(0, 2 * np.pi, n_psi, endpoint=False), n_phi)
    c, d = _ArcPoint(phi)
    return c + RHO * (np.cos(psi)[:, None] * d + np.sin(psi)[:, None] * N_ARC)


def _Frame():
    """(H, W) float32 depth of the rod over a table (0 = no data)."""
    # Table z = 0.05 by exact ray casting.
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    ray_C = np.stack(
        [(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1
    )
    R = X_WC.rotation().matrix()
    ray_Wz = ray_C @ R[2]
    with np.errstate(divide="ignore"):
        z = (0.05 - X_WC.translation()[2]) / ray_Wz
    table = np.where(z > 0, z, 0.0)
    return SplatPointsToDepth(_TubeSurface(), K, X_WC, background=table)


def _Image(depth):
    image = ImageDepth32F(K.width, K.height)
    image.mutable_data[:, :, 0] = depth
    return image


def _Config(box=BOX, **params):
    """A PerceptionConfig with this crop box and filter parameters."""
    return PerceptionConfig(
        box_min=list(box[0]),
        box_max=list(box[1]),
        filters=CloudFilterParams(**params),
    )


def _MakeDut(**params):
    defaults = dict(outlier_method="none", max_points=0, pixel_stride=1)
    defaults.update(params)
    return DepthCloudProcessor(
        INFO, _Config(**defaults), p_WF=_ArcPoint(np.array([PHI[0]]))[0][0]
    )


_FAR_AWAY = RigidTransform([9.0, 9.0, 9.0])


def _Eval(dut, depth, X_WG=_FAR_AWAY):
    context = dut.CreateDefaultContext()
    dut.get_depth_image_input_port().FixValue(context, _Image(depth))
    dut.get_X_WC_input_port().FixValue(context, X_WC)
    dut.get_X_WE_input_port().FixValue(context, X_WG)
    points = dut.get_rod_points_output_port().Eval(context)
    n = dut.get_num_points_output_port().Eval(context)
    assert n[0] == len(points)
    return points


def test_ports():
    dut = _MakeDut()
    assert dut.num_input_ports() == 4
    assert dut.num_output_ports() == 2
    assert dut.get_depth_image_input_port().get_name() == "depth_image"
    assert dut.get_X_WC_input_port().get_name() == "X_WC"
    assert dut.get_X_WE_input_port().get_name() == "X_WE"
    q_port = dut.get_position_measured_input_port()
    assert q_port.get_name() == "ur3.position_measured"
    assert q_port.size() == 6
    assert dut.get_rod_points_output_port().get_name() == "rod_points"
    assert dut.get_num_points_output_port().size() == 1
    assert dut.GetOutputPort("rod_points") is not None


def _DrakeCloud(depth, X_PC):
    drake = DepthImageToPointCloud(INFO, fields=BaseField.kXYZs)
    context = drake.CreateDefaultContext()
    drake.depth_image_input_port().FixValue(context, _Image(depth))
    drake.camera_pose_input_port().FixValue(context, X_PC)
    xyz = drake.point_cloud_output_port().Eval(context).xyzs().T
    return xyz[np.all(np.isfinite(xyz), axis=1)].astype(float)


@pytest.mark.parametrize(
    "box",
    [BOX, (np.array([0.0, -0.3, 0.0]), np.array([0.8, 0.6, 0.4]))],
    ids=["rod_only", "rod_and_table"],
)
def test_agrees_with_drake_depth_image_to_point_cloud(box):
    depth = _Frame()
    depth[100:104, 200:260] = np.nan
    depth[120:124, 150:260] = np.inf
    expected = _DrakeCloud(depth, X_WC)
    inside = np.all((expected >= box[0]) & (expected <= box[1]), axis=1)
    expected = expected[inside]
    assert len(expected) > 1000
    dut = DepthCloudProcessor(
        INFO,
        _Config(
            box,
            outlier_method="none",
            max_points=0,
            gripper_radius=0.0,
            pixel_stride=1,
        ),
        p_WF=[9.0, 9.0, 9.0],
    )
    points = _Eval(dut, depth)
    # Same row-major order; float32 (Drake) vs float64 arithmetic.
    assert points.shape == expected.shape
    np.testing.assert_allclose(points, expected, atol=2e-6)


def test_non_square_pixels_match_pinhole_and_drake():
    # fx != fy and an off-centre principal point, as the public API
    # allows: the processor must deproject each pixel with its own axis's
    # focal length and centre.
    info = CameraInfo(
        width=200,
        height=150,
        focal_x=140.0,
        focal_y=190.0,
        center_x=95.5,
        center_y=80.2,
    )
    rng = np.random.default_rng(12)
    depth = (0.5 + rng.random((150, 200))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = 0.0
    X_WC_tilted = RigidTransform(
        RotationMatrix.MakeXRotation(0.3) @ RotationMatrix.MakeZRotation(-0.4),
        [0.1, -0.2, 0.3],
    )
    everything = (np.full(3, -10.0), np.full(3, 10.0))
    dut = DepthCloudProcessor(
        info,
        _Config(
            everything,
            outlier_method="none",
            max_points=0,
            pixel_stride=1,
            fixture_radius=0.0,
            gripper_radius=0.0,
        ),
        p_WF=[9.0, 9.0, 9.0],
    )
    context = dut.CreateDefaultContext()
    image = ImageDepth32F(200, 150)
    image.mutable_data[:, :, 0] = depth
    dut.get_depth_image_input_port().FixValue(context, image)
    dut.get_X_WC_input_port().FixValue(context, X_WC_tilted)
    dut.get_X_WE_input_port().FixValue(context, _FAR_AWAY)
    points = dut.get_rod_points_output_port().Eval(context)
    # Independent pinhole deprojection, pixel by pixel, row-major.
    vv, uu = np.nonzero(depth > 0)
    z = depth[vv, uu].astype(float)
    p_C = np.stack(
        [(uu - 95.5) * z / 140.0, (vv - 80.2) * z / 190.0, z], axis=0
    )
    expected = X_WC_tilted.multiply(p_C).T
    assert points.shape == expected.shape
    np.testing.assert_allclose(points, expected, rtol=0, atol=1e-12)
    # And Drake's own DepthImageToPointCloud agrees (float32).
    drake = DepthImageToPointCloud(info, fields=BaseField.kXYZs)
    drake_context = drake.CreateDefaultContext()
    drake.depth_image_input_port().FixValue(drake_context, image)
    drake.camera_pose_input_port().FixValue(drake_context, X_WC_tilted)
    xyz = drake.point_cloud_output_port().Eval(drake_context).xyzs().T
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    np.testing.assert_allclose(points, xyz, atol=5e-6)


def test_rod_points_fit_the_true_arc():
    dut = _MakeDut(outlier_method="statistical", max_points=3000)
    points = _Eval(dut, _Frame())
    assert 500 < len(points) <= 3000
    fit = FitArc(points, tube_radius=RHO, normal_hint=N_ARC)
    assert fit.radius == pytest.approx(R_ARC, abs=1e-3)
    np.testing.assert_allclose(fit.center, P_WC_ARC, atol=1e-3)
    np.testing.assert_allclose(fit.normal, N_ARC, atol=5e-3)


def test_invalid_pixels_dropped():
    depth = _Frame()
    clean = _Eval(_MakeDut(), depth)
    rng = np.random.default_rng(0)
    bad = rng.random(depth.shape) < 0.2
    depth[bad & (rng.random(depth.shape) < 0.5)] = np.nan
    depth[bad & ~np.isnan(depth)] = 0.0
    depth[:5] = np.inf
    dut = _Eval(_MakeDut(), depth)
    assert np.all(np.isfinite(dut))
    assert 0.7 * len(clean) < len(dut) < 0.9 * len(clean)
    # Every surviving point is one of the clean frame's points.
    clean_set = {tuple(p) for p in np.round(clean, 9)}
    assert all(tuple(p) in clean_set for p in np.round(dut, 9))


def test_crop_box():
    points = _Eval(_MakeDut(fixture_radius=0.0), _Frame())
    assert np.all((points >= BOX[0]) & (points <= BOX[1]))
    # No table points (z = 0.05 is below the box), only rod points.
    assert points[:, 2].min() > 0.1
    dist = np.hypot(points[:, 0] - P_WC_ARC[0], points[:, 2] - P_WC_ARC[2])
    rad = np.hypot(dist - R_ARC, points[:, 1])
    # Splatting puts a point on its nearest pixel ray: <= 1.1 mm off.
    assert rad.max() < RHO + 1.5e-3
    # A box holding only x < 0.4 keeps only that half.
    half = DepthCloudProcessor(
        INFO,
        _Config(
            (BOX[0], [0.4, 0.05, 0.35]),
            outlier_method="none",
            max_points=0,
            pixel_stride=1,
        ),
        p_WF=[9, 9, 9],
    )
    left = _Eval(half, _Frame())
    assert np.all(left[:, 0] <= 0.4)
    assert len(left) == np.count_nonzero(points[:, 0] <= 0.4)


def test_box_out_of_view_gives_empty_cloud():
    behind_the_camera = ([0.2, -2.0, 0.1], [0.6, -1.0, 0.3])
    dut = DepthCloudProcessor(INFO, _Config(behind_the_camera), p_WF=[9, 9, 9])
    points = _Eval(dut, _Frame())
    assert points.shape == (0, 3)


def test_gripper_and_fixture_exclusion():
    all_points = _Eval(
        _MakeDut(fixture_radius=0.0, gripper_radius=0.0), _Frame()
    )
    # G at the phi = PHI[1] end, z_G along the tangent continued out of the
    # rod, so the gripper body (+z_G, palm side) lies beyond the rod's end.
    p_G, d = _ArcPoint(np.array([PHI[1]]))
    p_G, d = p_G[0], d[0]
    tangent_into_rod = -np.cross(N_ARC, d)
    z = -tangent_into_rod
    x = d
    R_WG = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
    X_WG = RigidTransform(R_WG, p_G)
    p_F = _ArcPoint(np.array([PHI[0]]))[0][0]
    dut = _Eval(
        _MakeDut(fixture_radius=0.03, gripper_radius=0.03), _Frame(), X_WG
    )
    assert np.linalg.norm(dut - p_F, axis=1).min() > 0.03
    p_in_G = (dut - p_G) @ R_WG.matrix()
    in_gripper = (
        (p_in_G[:, 2] >= -0.01)
        & (p_in_G[:, 2] <= 0.12)
        & (np.hypot(p_in_G[:, 0], p_in_G[:, 1]) <= 0.03)
    )
    assert not in_gripper.any()
    # What was removed is exactly what lies in the two volumes.
    q = (all_points - p_G) @ R_WG.matrix()
    removed = (np.linalg.norm(all_points - p_F, axis=1) <= 0.03) | (
        (q[:, 2] >= -0.01)
        & (q[:, 2] <= 0.12)
        & (np.hypot(q[:, 0], q[:, 1]) <= 0.03)
    )
    assert removed.sum() > 100
    assert len(dut) == len(all_points) - removed.sum()


def test_outliers_removed_and_budget_kept():
    depth = _Frame()
    # Flying pixels between rod and table (stereo edge artefacts).
    rng = np.random.default_rng(1)
    vs, us = rng.integers(0, K.height, 200), rng.integers(0, K.width, 200)
    depth[vs, us] = 0.62
    raw = _Eval(_MakeDut(), depth)
    dut = _Eval(
        _MakeDut(
            outlier_method="radius",
            outlier_radius=0.004,
            outlier_neighbors=4,
            max_points=1500,
        ),
        depth,
    )
    assert len(dut) <= 1500
    dist = np.hypot(
        np.hypot(dut[:, 0] - P_WC_ARC[0], dut[:, 2] - P_WC_ARC[2]) - R_ARC,
        dut[:, 1],
    )
    raw_dist = np.hypot(
        np.hypot(raw[:, 0] - P_WC_ARC[0], raw[:, 2] - P_WC_ARC[2]) - R_ARC,
        raw[:, 1],
    )
    assert np.count_nonzero(raw_dist > 0.01) > 5  # the frame has outliers
    assert np.count_nonzero(dist > 0.01) == 0
    again = _Eval(
        _MakeDut(
            outlier_method="radius",
            outlier_radius=0.004,
            outlier_neighbors=4,
            max_points=1500,
        ),
        depth,
    )
    np.testing.assert_array_equal(dut, again)


def test_wrong_image_size_raises():
    dut = _MakeDut()
    context = dut.CreateDefaultContext()
    dut.get_depth_image_input_port().FixValue(
        context, AbstractValue.Make(ImageDepth32F(10, 10, 1.0))
    )
    dut.get_X_WC_input_port().FixValue(context, X_WC)
    dut.get_X_WE_input_port().FixValue(context, RigidTransform())
    with pytest.raises(CloudProcessingError, match="CameraInfo"):
        dut.get_rod_points_output_port().Eval(context)


def test_empty_image_is_no_data():
    # Drake's LcmImageArrayToImages outputs a 0x0 image before its first
    # message; downstream it must read as "no data", not raise.
    builder = DiagramBuilder()
    processor = builder.AddSystem(_MakeDut())
    estimator = builder.AddSystem(
        ArcEstimator(PerceptionConfig(), tube_radius=RHO, period=0.1, seed=0)
    )
    builder.Connect(
        processor.get_rod_points_output_port(),
        estimator.get_rod_points_input_port(),
    )
    builder.ExportInput(processor.get_depth_image_input_port(), "depth_image")
    builder.ExportInput(processor.get_X_WC_input_port(), "X_WC")
    builder.ExportInput(processor.get_X_WE_input_port(), "X_WE")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("X_WC").FixValue(context, X_WC)
    diagram.GetInputPort("X_WE").FixValue(context, _FAR_AWAY)
    image_port = diagram.GetInputPort("depth_image")
    dut_context = processor.GetMyContextFromRoot(context)

    image_port.FixValue(context, AbstractValue.Make(ImageDepth32F()))
    assert processor.get_rod_points_output_port().Eval(dut_context).shape == (
        0,
        3,
    )
    assert processor.get_num_points_output_port().Eval(dut_context)[0] == 0
    simulator.AdvanceTo(0.05)
    status = estimator.get_fit_status_output_port().Eval(
        estimator.GetMyContextFromRoot(context)
    )
    assert not status.valid
    assert status.code == FitStatusCode.TOO_FEW_POINTS
    assert status.num_points == 0

    # The same chain fits once a frame comes (so the check above could
    # fail): the estimator turns valid.
    image_port.FixValue(context, _Image(_Frame()))
    assert processor.get_num_points_output_port().Eval(dut_context)[0] > 100
    simulator.AdvanceTo(0.15)
    status = estimator.get_fit_status_output_port().Eval(
        estimator.GetMyContextFromRoot(context)
    )
    assert status.valid and status.code == FitStatusCode.OK


@pytest.mark.parametrize("hardware", [False, True])
def test_both_stations_feed_the_self_filter_the_measured_joints(hardware):
    # The loop's processor reads ur3.position_measured from the station:
    # the simulated plant's, or the hardware station's UR status.
    scenario = copy.deepcopy(LoadScenario("paper_bend"))
    scenario.perception = PerceptionConfig()
    scenario.hardware.lcm.lcm_url = "memq://"
    diagram, systems = BuildShapeServoDiagram(
        scenario,
        np.array([0.16, -0.2, 0.3, -0.15, 0.0, 1.0, 0.0]),
        hardware=hardware,
    )
    processor = systems.processor
    assert processor.extractor.robot is not None
    source = diagram.connection_map()[
        (processor, processor.get_position_measured_input_port().get_index())
    ]
    station = systems.station
    assert source[0] is station
    assert (
        station.get_output_port(source[1]).get_name() == "ur3.position_measured"
    )
