"""Tests for drake_shapeservo.sim.camera (real headless VTK rendering)."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import (
    Box,
    GeometryInstance,
    PerceptionProperties,
    RenderLabel,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import DepthImageToPointCloud
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.scenario.camera import (
    CameraPoseLookingAt,
    DepthCameraConfig,
    DepthCameraConfigError,
    ValidateDepthCameraConfig,
)
from drake_shapeservo.sim.camera import (
    AddDepthCamera,
    CameraIntrinsicsFromConfig,
    DeprojectDepthImage,
    DepthNoise,
    FrameIndex,
    MakeDepthRenderCamera,
)
from drake_shapeservo.sim.depth_noise import DepthNoiseError


def _BuildScene(*, config, X_WC, X_WB, box_size, seed=7):
    """A SceneGraph with one anchored box B and the full camera stack."""
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    source_id = scene_graph.RegisterSource("test")
    if box_size is not None:
        geometry_id = scene_graph.RegisterAnchoredGeometry(
            source_id, GeometryInstance(X_WB, Box(*box_size), "box")
        )
        properties = PerceptionProperties()
        properties.AddProperty("label", "id", RenderLabel(1))
        scene_graph.AssignRole(source_id, geometry_id, properties)
    ports = AddDepthCamera(
        builder, scene_graph, config=config, X_PC=X_WC, seed=seed
    )
    builder.ExportOutput(ports.depth_image, "camera0.depth_image")
    builder.ExportOutput(ports.X_WC, "camera0.X_WC")
    builder.ExportOutput(
        ports.sensor.depth_image_32F_output_port(), "raw_depth_image"
    )
    diagram = builder.Build()
    return diagram, ports


def _HeldDepthAtStart(diagram):
    """Runs the first capture (t = 0) and returns the held depth, context."""
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.0)
    context = simulator.get_context()
    image = diagram.GetOutputPort("camera0.depth_image").Eval(context)
    return np.array(image.data[:, :, 0]), simulator


_NOISELESS = DepthCameraConfig(width=320, height=240, noise_enabled=False)


def test_config_yaml_round_trip():
    dut = yaml_load_typed(
        schema=DepthCameraConfig,
        data="{width: 640, height: 480, focal_px: 600.0, subpixel: 0.1}",
    )
    assert (dut.width, dut.height, dut.focal_px, dut.subpixel) == (
        640,
        480,
        600.0,
        0.1,
    )
    assert dut.fps == 30.0 and dut.baseline == 0.055


@pytest.mark.parametrize("size", [(1280, 720), (848, 480), (640, 480)])
def test_intrinsics_vs_fov(size):
    config = DepthCameraConfig(width=size[0], height=size[1])
    dut = CameraIntrinsicsFromConfig(config)
    f = dut.focal_x()
    assert dut.focal_y() == f
    # The vertical FOV is reproduced exactly by the pixel-edge rays.
    np.testing.assert_allclose(
        np.degrees(2 * np.arctan(0.5 * size[1] / f)), 40.0, rtol=1e-12
    )
    assert dut.center_x() == (size[0] - 1) / 2
    assert dut.center_y() == (size[1] - 1) / 2
    fov_x = np.degrees(2 * np.arctan(0.5 * size[0] / f))
    # Square pixels: 65.5-65.8 deg at 16:9-ish, near the D415 65; the 4:3
    # mode is narrower.
    expected_fov_x = {1280: 65.81, 848: 65.48, 640: 51.77}[size[0]]
    assert abs(fov_x - expected_fov_x) < 0.01
    # Drake's own fov_y constructor agrees.
    np.testing.assert_allclose(dut.fov_y(), np.radians(40.0), rtol=1e-12)


def test_focal_override_and_invalid_config():
    dut = CameraIntrinsicsFromConfig(DepthCameraConfig(focal_px=610.0))
    assert dut.focal_x() == dut.focal_y() == 610.0
    for bad in [
        dict(width=0),
        dict(fov_y_degrees=180.0),
        dict(focal_px=-1.0),
        dict(fps=0.0),
        dict(z_near=2.0, z_far=1.0),
        dict(capture_offset=-0.1),
    ]:
        with pytest.raises(DepthCameraConfigError):
            CameraIntrinsicsFromConfig(DepthCameraConfig(**bad))
    camera = MakeDepthRenderCamera(DepthCameraConfig(), "other")
    assert camera.core().renderer_name() == "other"
    assert camera.depth_range().min_depth() == 0.16
    assert camera.depth_range().max_depth() == 4.0


_NAN, _INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "field, value",
    [
        *[
            (field, value)
            for field in ("width", "height")
            for value in (0, -1, 2.5, _NAN, _INF)
        ],
        *[
            ("fov_y_degrees", value)
            for value in (_NAN, _INF, -_INF, 0.0, -1.0, 180.0)
        ],
        *[("focal_px", value) for value in (_NAN, _INF, 0.0, -1.0)],
        *[("fps", value) for value in (_NAN, _INF, 0.0, -1.0)],
        *[("capture_offset", value) for value in (_NAN, _INF, -1e-3)],
        *[
            (field, value)
            for field in ("z_near", "z_far")
            for value in (_NAN, _INF, 0.0, -1.0)
        ],
    ],
)
def test_every_checked_field_refuses_nan_inf_zero_and_negatives(field, value):
    dut = DepthCameraConfig(**{field: value})
    with pytest.raises(
        DepthCameraConfigError, match=rf"^DepthCameraConfig\.{field} must "
    ):
        ValidateDepthCameraConfig(dut)


def test_checked_fields_accept_their_boundaries():
    ValidateDepthCameraConfig(DepthCameraConfig(capture_offset=0.0))
    ValidateDepthCameraConfig(
        DepthCameraConfig(fov_y_degrees=_NAN, focal_px=600.0)
    )  # the focal length overrides the field of view
    with pytest.raises(
        DepthCameraConfigError,
        match=r"^DepthCameraConfig\.z_near must be below",
    ):
        ValidateDepthCameraConfig(DepthCameraConfig(z_near=1.0, z_far=1.0))


@pytest.mark.parametrize(
    "field, value",
    [
        *[("subpixel", value) for value in (_NAN, _INF, -0.1)],
        *[("baseline", value) for value in (_NAN, _INF, 0.0, -0.05)],
        *[("dropout_probability", value) for value in (_NAN, -0.1, 1.1)],
    ],
)
def test_noise_stage_refuses_bad_noise_fields(field, value):
    # The noise fields are checked where they are used, by the noise stage.
    config = DepthCameraConfig(width=8, height=6, **{field: value})
    ValidateDepthCameraConfig(config)
    with pytest.raises(DepthNoiseError, match=rf"^{field} must"):
        DepthNoise(config, seed=0)


def test_camera_module_leaves_the_process_environment_alone():
    # Import the module, build a camera and render a frame in a fresh
    # process without LP_NUM_THREADS (which the library once set itself;
    # that setting belongs to entry points, see the module docstring).
    script = textwrap.dedent(
        """
        import json, os
        before = dict(os.environ)
        import numpy as np
        from pydrake.geometry import SceneGraph
        from pydrake.math import RigidTransform
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder
        from drake_shapeservo.scenario.camera import DepthCameraConfig
        from drake_shapeservo.sim.camera import AddDepthCamera
        builder = DiagramBuilder()
        scene_graph = builder.AddSystem(SceneGraph())
        ports = AddDepthCamera(
            builder,
            scene_graph,
            config=DepthCameraConfig(width=32, height=24),
            X_PC=RigidTransform(),
            seed=0,
        )
        builder.ExportOutput(ports.depth_image, "depth_image")
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.AdvanceTo(0.0)
        image = diagram.GetOutputPort("depth_image").Eval(
            simulator.get_context()
        )
        assert image.width() == 32
        after = dict(os.environ)
        changed = sorted(
            k for k in before.keys() | after.keys()
            if before.get(k) != after.get(k)
        )
        print(json.dumps(changed))
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    result = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []


def test_camera_pose_looking_at_convention():
    dut = CameraPoseLookingAt([0, 0, 0], [2, 0, 0], [0, 0, 1])
    R = dut.rotation().matrix()
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-15)  # forward
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-15)  # right
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-15)  # down
    with pytest.raises(DepthCameraConfigError):
        CameraPoseLookingAt([0, 0, 0], [0, 0, 1], [0, 0, 1])
    with pytest.raises(DepthCameraConfigError):
        CameraPoseLookingAt([1, 1, 1], [1, 1, 1])


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
)
def test_camera_pose_looking_at_property(eye, target):
    eye, target = np.array(eye), np.array(target)
    sight = target - eye
    up = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(sight) < 1e-3 or np.linalg.norm(
        np.cross(sight, up)
    ) < 1e-3 * np.linalg.norm(sight):
        return
    dut = CameraPoseLookingAt(eye, target, up)
    R = dut.rotation().matrix()
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    # The target projects onto the optical axis, in front of the camera.
    p_CT = dut.inverse().multiply(target)
    np.testing.assert_allclose(p_CT[:2], 0, atol=1e-9)
    np.testing.assert_allclose(p_CT[2], np.linalg.norm(sight), rtol=1e-12)
    # Image-up (-y_C) has a non-negative component along up_W.
    assert -R[:, 1] @ up >= -1e-12


def test_render_frontal_plane_depth():
    d = 0.7
    X_WC = CameraPoseLookingAt([0, 0, 0.3], [1, 0, 0.3])
    X_WB = RigidTransform([d + 0.5, 0, 0.3])
    diagram, ports = _BuildScene(
        config=_NOISELESS, X_WC=X_WC, X_WB=X_WB, box_size=(1.0, 3.0, 3.0)
    )
    dut, simulator = _HeldDepthAtStart(diagram)
    h, w = dut.shape
    centre = dut[h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1]
    np.testing.assert_allclose(centre, d, atol=1e-3)
    # The plane fills the view; z-depth is the same over the whole image.
    np.testing.assert_allclose(dut, d, atol=1e-3)
    X_WC_port = diagram.GetOutputPort("camera0.X_WC").Eval(
        simulator.get_context()
    )
    np.testing.assert_allclose(
        X_WC_port.GetAsMatrix4(), X_WC.GetAsMatrix4(), atol=1e-15
    )


def test_render_oblique_box_points_on_surface():
    half = 0.15
    X_WB = RigidTransform(RotationMatrix.MakeZRotation(0.3), [1.0, 0.2, 0.1])
    X_WC = CameraPoseLookingAt([0.2, -0.4, 0.8], X_WB.translation())
    diagram, ports = _BuildScene(
        config=_NOISELESS, X_WC=X_WC, X_WB=X_WB, box_size=(2 * half,) * 3
    )
    depth, _ = _HeldDepthAtStart(diagram)
    p_W = DeprojectDepthImage(depth, ports.camera_info, X_WC)
    assert len(p_W) > 1000  # The box covers a good part of the image.
    p_B = (X_WB.inverse().rotation().matrix() @ p_W.T).T + (
        X_WB.inverse().translation()
    )
    # On the surface: the largest |coordinate| is the half-size. (Without the
    # half-pixel render-intrinsics correction the error here is 2.3 mm.)
    np.testing.assert_allclose(np.abs(p_B).max(axis=1), half, atol=1e-4)
    # Three faces are visible from this corner-on view.
    faces = np.unique(np.argmax(np.abs(p_B), axis=1))
    assert faces.size == 3


def test_drake_depth_conventions_map_to_zero():
    # Box front face at 0.1 m: inside the clipping range, closer than
    # z_near = 0.16 m. Drake reports 0 there and +inf where nothing is hit.
    X_WC = CameraPoseLookingAt([0, 0, 0], [1, 0, 0])
    X_WB = RigidTransform([0.1 + 0.05, 0, 0])
    diagram, _ = _BuildScene(
        config=_NOISELESS, X_WC=X_WC, X_WB=X_WB, box_size=(0.1, 0.02, 0.02)
    )
    dut, simulator = _HeldDepthAtStart(diagram)
    raw = diagram.GetOutputPort("raw_depth_image").Eval(simulator.get_context())
    raw = raw.data[:, :, 0]
    h, w = raw.shape
    assert raw[h // 2, w // 2] == 0.0  # too close
    assert raw[0, 0] == np.inf  # nothing there
    assert dut[h // 2, w // 2] == 0.0
    assert dut[0, 0] == 0.0
    assert np.all(dut == 0.0)


def test_noisy_stack_reproducible_and_changing():
    config = dataclasses.replace(
        _NOISELESS, noise_enabled=True, dropout_probability=0.05
    )
    X_WC = CameraPoseLookingAt([0, 0, 0], [1, 0, 0])
    X_WB = RigidTransform([1.5 + 0.5, 0, 0])
    box = (1.0, 4.0, 4.0)
    diagram, ports = _BuildScene(
        config=config, X_WC=X_WC, X_WB=X_WB, box_size=box, seed=3
    )
    simulator = Simulator(diagram)
    port = diagram.GetOutputPort("camera0.depth_image")
    context = simulator.get_context()

    def Run():
        frames = []
        simulator.get_mutable_context().SetTime(0.0)
        simulator.Initialize()
        assert np.all(port.Eval(context).data == 0)  # before any capture
        for k in range(3):
            simulator.AdvanceTo(k / config.fps + 1e-4)
            frames.append(np.array(port.Eval(context).data[:, :, 0]))
        return frames

    first = Run()
    diagram.SetDefaultContext(simulator.get_mutable_context())
    second = Run()
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], first[1])
    assert not np.array_equal(first[1], first[2])
    valid = first[0] > 0
    assert 0.9 < valid.mean() < 0.99  # ~5 % dropout
    np.testing.assert_allclose(first[0][valid].mean(), 1.5, atol=1e-3)

    other, _ = _BuildScene(
        config=config, X_WC=X_WC, X_WB=X_WB, box_size=box, seed=4
    )
    other_depth, _ = _HeldDepthAtStart(other)
    assert not np.array_equal(other_depth, first[0])


def _FixedNoiseContext(dut, depth):
    context = dut.CreateDefaultContext()
    image = ImageDepth32F(depth.shape[1], depth.shape[0])
    image.mutable_data[:, :, 0] = depth
    dut.get_depth_image_input_port().FixValue(context, image)
    return context


def test_depth_noise_system_ports_and_determinism():
    config = DepthCameraConfig(width=64, height=48, dropout_probability=0.1)
    dut = DepthNoise(config, seed=11)
    assert dut.num_input_ports() == 1 and dut.num_output_ports() == 1
    assert dut.get_input_port().get_name() == "depth_image"
    assert dut.get_output_port().get_name() == "depth_image"
    depth = np.full((48, 64), 1.2, np.float32)
    depth[0, :] = np.inf
    context = _FixedNoiseContext(dut, depth)

    def At(ctx, t):
        ctx.SetTime(t)
        return np.array(dut.get_output_port().Eval(ctx).data[:, :, 0])

    a0 = At(context, 0.0)
    assert np.all(a0[0, :] == 0.0)
    clone = context.Clone()
    np.testing.assert_array_equal(At(clone, 0.0), a0)
    # Within a frame period the frame index (and so the noise) is the same.
    np.testing.assert_array_equal(At(context, 0.2 / config.fps), a0)
    assert not np.array_equal(At(context, 1.0 / config.fps), a0)
    other = DepthNoise(config, seed=12)
    other_context = _FixedNoiseContext(other, depth)
    assert not np.array_equal(
        np.array(other.get_output_port().Eval(other_context).data), a0
    )
    assert FrameIndex(0.1, fps=30.0, capture_offset=0.0) == 3


def _NoisyDepth(system, context):
    return np.array(system.get_output_port().Eval(context).data[:, :, 0])


def test_depth_noise_seed_lives_in_the_context():
    config = DepthCameraConfig(width=64, height=48, dropout_probability=0.1)
    depth = np.full((48, 64), 1.2, np.float32)
    dut = DepthNoise(config, seed=11)
    first = _FixedNoiseContext(dut, depth)
    second = _FixedNoiseContext(dut, depth)
    assert dut.GetSeed(first) == dut.GetSeed(second) == 11
    reference = _NoisyDepth(dut, first)
    dut.SetSeed(second, 12)
    # Two contexts of one system draw independently ...
    assert dut.GetSeed(first) == 11
    np.testing.assert_array_equal(_NoisyDepth(dut, first), reference)
    reseeded = _NoisyDepth(dut, second)
    assert not np.array_equal(reseeded, reference)
    # ... as a system built with the other seed does;
    twelve = DepthNoise(config, seed=12)
    np.testing.assert_array_equal(
        _NoisyDepth(twelve, _FixedNoiseContext(twelve, depth)), reseeded
    )
    # a clone carries its context's seed, the default context the
    # constructor's.
    clone = second.Clone()
    assert dut.GetSeed(clone) == 12
    np.testing.assert_array_equal(_NoisyDepth(dut, clone), reseeded)
    dut.SetDefaultContext(second)
    assert dut.GetSeed(second) == 11
    np.testing.assert_array_equal(_NoisyDepth(dut, second), reference)
    with pytest.raises(DepthNoiseError):
        dut.SetSeed(first, -3)
    assert dut.GetSeed(first) == 11


def test_depth_noise_system_rejects_bad_input():
    with pytest.raises(DepthNoiseError):
        DepthNoise(DepthCameraConfig(), seed=-1)
    with pytest.raises(DepthNoiseError):
        DepthNoise(DepthCameraConfig(dropout_probability=2.0), seed=0)
    dut = DepthNoise(DepthCameraConfig(width=8, height=6), seed=0)
    context = dut.CreateDefaultContext()
    dut.get_input_port().FixValue(context, ImageDepth32F(9, 6))
    with pytest.raises(DepthCameraConfigError, match="9x6"):
        dut.get_output_port().Eval(context)


def test_deproject_agrees_with_drake_point_cloud():
    config = DepthCameraConfig(width=40, height=30, focal_px=35.0)
    info = CameraIntrinsicsFromConfig(config)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 2.0, (30, 40)).astype(np.float32)
    depth[rng.random((30, 40)) < 0.2] = 0.0
    depth[rng.random((30, 40)) < 0.1] = np.inf
    X_WC = CameraPoseLookingAt([0.3, -0.5, 0.9], [0.5, 0.1, 0.0])

    converter = DepthImageToPointCloud(info)
    context = converter.CreateDefaultContext()
    image = ImageDepth32F(40, 30)
    image.mutable_data[:, :, 0] = depth
    converter.depth_image_input_port().FixValue(context, image)
    converter.camera_pose_input_port().FixValue(
        context, AbstractValue.Make(X_WC)
    )
    xyz = converter.point_cloud_output_port().Eval(context).xyzs()
    expected = xyz[:, np.all(np.isfinite(xyz), axis=0)].T

    dut = DeprojectDepthImage(depth, info, X_WC)
    assert dut.shape == expected.shape
    np.testing.assert_allclose(dut, expected, atol=1e-6)
    # And in the camera frame, z is the depth itself.
    p_C = DeprojectDepthImage(depth, info)
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_allclose(p_C[:, 2], depth[valid], rtol=1e-7)
    with pytest.raises(DepthCameraConfigError):
        DeprojectDepthImage(depth.T, info)
