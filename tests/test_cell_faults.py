"""Tests of a real cell's faults: scenario.faults and the systems in sim.faults.

Camera and clamp pose errors are simulated by the station (it renders from
the true camera pose and clamps the rod at the true clamp pose while the
controller keeps the calibration); image latency and dropped frames by
ImageLatency and FrameDrops, which WithImageFaults puts on the station's
image.
"""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.diagram import MakeShapeServoStation
from drake_shapeservo.scenario import (
    DepthCameraConfig,
    LoadScenario,
    LoadScenarioFromString,
    ScenarioError,
    ValidateScenario,
)
from drake_shapeservo.scenario.faults import CellFaultsConfig
from drake_shapeservo.sim.faults import (
    FaultConfigError,
    FrameDrops,
    ImageLatency,
    IsFrameDropped,
    TrueCameraPose,
    TrueClampPose,
    WithImageFaults,
)
from drake_shapeservo.sim.station import MakeSimulatedStation
from drake_shapeservo.targets.shapes import MakeRodCloudExtractor

# A tiny camera for the systems' own tests: frames at 0.02 + j / 30 s.
_CAMERA = DepthCameraConfig(width=4, height=3, fps=30.0, capture_offset=0.02)
_T = 1.0 / _CAMERA.fps


def _CaptureTime(j: int) -> float:
    return _CAMERA.capture_offset + j * _T


class _ClockImage(LeafSystem):
    """An image whose every pixel is 1 + the context time (0 = no data)."""

    def __init__(self):
        super().__init__()
        model = AbstractValue.Make(
            ImageDepth32F(_CAMERA.width, _CAMERA.height, 0.0)
        )
        self.DeclareAbstractOutputPort("image", model.Clone, self._Calc)

    def _Calc(self, context, output):
        output.get_mutable_value().mutable_data[:] = 1.0 + context.get_time()


def _Camera(*stages):
    """Clock -> ZeroOrderHold at the camera's frame times -> stages."""
    builder = DiagramBuilder()
    clock = builder.AddSystem(_ClockImage())
    hold = builder.AddSystem(
        ZeroOrderHold(
            period_sec=_T,
            abstract_model_value=AbstractValue.Make(
                ImageDepth32F(_CAMERA.width, _CAMERA.height, 0.0)
            ),
            offset_sec=_CAMERA.capture_offset,
        )
    )
    builder.Connect(clock.get_output_port(), hold.get_input_port())
    port = hold.get_output_port()
    for stage in stages:
        builder.AddSystem(stage)
        builder.Connect(port, stage.get_input_port())
        port = stage.get_output_port()
    builder.ExportOutput(port, "image")
    return builder.Build()


def _Captured(diagram, context) -> float | None:
    """Capture time of the image the diagram outputs (None: no data)."""
    data = np.asarray(diagram.GetOutputPort("image").Eval(context).data)
    assert np.all(data == data.flat[0]), "one image, not a mix"
    return None if data.flat[0] == 0.0 else float(data.flat[0]) - 1.0


def _Run(diagram, times):
    """The capture time of the output after advancing to each time."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    seen = []
    for t in times:
        simulator.AdvanceTo(t)
        seen.append(_Captured(diagram, context))
    return seen


def _NewestArrived(t: float, latency: float, held: float | None):
    """Capture time of the newest frame arrived at t (None: none yet).

    A frame arrives ``latency`` after its capture, and only once the
    camera's hold has it: at a frame time itself the hold still holds the
    frame before (the hold samples at the start of the step after).
    ``held`` is the capture time of the frame the hold holds at t.
    """
    if held is None:
        return None
    j = math.floor((t + 1e-9 - latency - _CAMERA.capture_offset) / _T)
    j = min(j, round((held - _CAMERA.capture_offset) / _T))
    return None if j < 0 else _CaptureTime(j)


@pytest.mark.parametrize("latency", [0.0, 0.013, 2 * _T, 0.1])
def test_an_image_arrives_exactly_latency_late(latency):
    dut = ImageLatency(latency, camera=_CAMERA)
    # Every millisecond, and exactly at the frame times (where the camera's
    # hold and the ring update in one event) and at the arrival times.
    times = sorted(
        {round(t, 6) for t in np.arange(0.0, 0.6, 1e-3)}
        | {_CaptureTime(j) for j in range(16)}
        | {_CaptureTime(j) + latency for j in range(16)}
    )
    held = _Run(_Camera(), times)
    seen = _Run(_Camera(dut), times)
    assert sum(c is not None for c in seen) > 0.8 * len(times)
    for t, h, captured in zip(times, held, seen, strict=True):
        expected = _NewestArrived(t, latency, h)
        if expected is None:
            # Before the first frame arrives there is no data.
            assert captured is None, t
            continue
        assert captured == pytest.approx(expected, abs=1e-5), t
        # Exactly latency late, to within the frame period.
        assert latency - 1e-5 <= t - captured <= latency + _T + 1e-5
    # The ring holds what the latency needs and no more.
    context = dut.CreateDefaultContext()
    assert len(dut.GetRing(context).frames) == math.ceil(latency * 30) + 1


def test_zero_latency_and_no_drops_pass_the_image_through():
    times = sorted(
        {round(t, 6) for t in np.arange(0.0, 0.4, 1e-3)}
        | {_CaptureTime(j) for j in range(12)}
    )
    expected = _Run(_Camera(), times)
    dut = _Camera(
        FrameDrops(0.0, seed=3, camera=_CAMERA),
        ImageLatency(0.0, camera=_CAMERA),
    )
    assert _Run(dut, times) == expected
    assert expected[-1] is not None


def test_dropped_frames_match_the_fraction_and_keep_the_previous_image():
    fraction, seed, frames = 0.1, 5, 3000
    dut = FrameDrops(fraction, seed=seed, camera=_CAMERA)
    # The loop reads each frame 1 ms after its capture.
    times = [_CaptureTime(j) + 1e-3 for j in range(frames)]
    seen = _Run(_Camera(dut), times)
    dropped = [dut.IsDropped(j) for j in range(frames)]
    assert dropped == [IsFrameDropped(seed, j, fraction) for j in range(frames)]
    # 300 expected; the binomial standard deviation is 16.
    assert abs(sum(dropped) - fraction * frames) < 4 * math.sqrt(
        frames * fraction * (1 - fraction)
    )
    last = None
    for j, captured in enumerate(seen):
        if dropped[j]:
            # Never reaches the loop: the image before it stays.
            assert captured == last, j
        else:
            assert captured == pytest.approx(_CaptureTime(j), abs=1e-4), j
            last = captured
    # Another seed drops other frames.
    other = [IsFrameDropped(seed + 1, j, fraction) for j in range(frames)]
    assert other != dropped


def test_drops_then_latency_delay_what_is_delivered():
    fraction, seed, latency = 0.3, 2, 0.05
    drops = FrameDrops(fraction, seed=seed, camera=_CAMERA)
    dut = _Camera(drops, ImageLatency(latency, camera=_CAMERA))
    times = [round(t, 6) for t in np.arange(0.0, 1.0, 2.5e-3)]
    held = _Run(_Camera(), times)
    seen = _Run(dut, times)
    for t, h, captured in zip(times, held, seen, strict=True):
        newest = _NewestArrived(t, latency, h)
        if newest is None:
            assert captured is None
            continue
        j = round((newest - _CAMERA.capture_offset) / _T)
        while j >= 0 and drops.IsDropped(j):
            j -= 1
        expected = _CaptureTime(j) if j >= 0 else None
        assert captured == pytest.approx(expected, abs=1e-5), t


def test_the_state_lives_in_the_context():
    dut = _Camera(
        FrameDrops(0.3, seed=1, camera=_CAMERA),
        ImageLatency(0.07, camera=_CAMERA),
    )
    simulator = Simulator(dut)
    simulator.AdvanceTo(0.4)
    clone = simulator.get_context().Clone()
    simulator.AdvanceTo(0.8)
    expected = _Captured(dut, simulator.get_context())
    # A clone taken mid-run goes on exactly as the original did.
    second = Simulator(dut, clone)
    second.AdvanceTo(0.8)
    assert _Captured(dut, second.get_context()) == expected
    # A fresh context starts over, with no data.
    fresh = dut.CreateDefaultContext()
    fresh.SetTime(0.8)
    assert _Captured(dut, fresh) is None


def _Pixels(value: float) -> bytes:
    return np.full((_CAMERA.height, _CAMERA.width), value, np.float32).tobytes()


def test_outputs_read_the_state_in_the_context():
    drops = FrameDrops(0.5, seed=4, camera=_CAMERA)
    j = next(j for j in range(100) if drops.IsDropped(j))
    context = drops.CreateDefaultContext()
    drops.get_input_port().FixValue(context, ImageDepth32F(4, 3, 9.0))
    image = drops.get_output_port()
    np.testing.assert_array_equal(image.Eval(context).data, 9.0)
    # The input now holds dropped frame j: the output is the held image.
    held = dc.replace(drops.GetDelivery(context), count=j + 1, held=_Pixels(2))
    context.SetAbstractState(0, held)
    np.testing.assert_array_equal(image.Eval(context).data, 2.0)

    latency = ImageLatency(0.05, camera=_CAMERA)
    context = latency.CreateDefaultContext()
    latency.get_input_port().FixValue(context, ImageDepth32F(4, 3, 9.0))
    ring = latency.GetRing(context)
    frames = (_Pixels(5), _Pixels(6), _Pixels(7))
    assert len(ring.frames) == len(frames)
    # Frames 0 to 2 stored, the input holds frame 3; at 0.11 s frame 1
    # (captured at 0.053 s, arrived at 0.103 s) is the newest arrived.
    context.SetAbstractState(0, dc.replace(ring, count=4, frames=frames))
    context.SetTime(0.11)
    np.testing.assert_array_equal(
        latency.get_output_port().Eval(context).data, 6.0
    )


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: ImageLatency(-0.01, camera=_CAMERA), "latency >= 0"),
        (lambda: ImageLatency(math.nan, camera=_CAMERA), "latency >= 0"),
        (lambda: FrameDrops(1.0, seed=0, camera=_CAMERA), r"\[0, 1\)"),
        (lambda: FrameDrops(0.1, seed=-1, camera=_CAMERA), "seed >= 0"),
    ],
)
def test_invalid_image_faults_are_refused(make, match):
    with pytest.raises(FaultConfigError, match=match):
        make()


# --- The scenario's faults section -------------------------------------


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


def test_faults_load_from_yaml_and_default_to_none(scenario):
    assert scenario.faults == CellFaultsConfig()
    assert not scenario.faults.HasCameraPoseError()
    assert not scenario.faults.HasImageFaults()
    loaded = LoadScenarioFromString(
        """
        cell:
          faults:
            camera_translation_error: [0.01, 0.0, -0.002]
            camera_rpy_error_deg: [0.0, 2.0, 0.0]
            clamp_position_error: [0.0, 0.005, 0.0]
            image_latency: 0.05
            dropped_frame_fraction: 0.02
        """,
        "cell",
    )
    faults = loaded.faults
    assert faults.image_latency == 0.05
    assert faults.dropped_frame_fraction == 0.02
    assert faults.HasCameraPoseError() and faults.HasImageFaults()
    X = faults.X_CCt()
    np.testing.assert_allclose(X.translation(), [0.01, 0.0, -0.002])
    np.testing.assert_allclose(
        X.rotation().ToRollPitchYaw().vector(), [0.0, math.radians(2), 0.0]
    )


@pytest.mark.parametrize(
    "fields, key",
    [
        (dict(camera_translation_error=[0.01, 0.0]), "camera_translation"),
        (dict(camera_rpy_error_deg=[0.0, math.nan, 0.0]), "camera_rpy"),
        (dict(clamp_position_error=[0.0, 0.0, math.inf]), "clamp_position"),
        (dict(image_latency=-0.01), "image_latency"),
        (dict(image_latency=0.2), "image_latency"),
        (dict(image_latency=math.nan), "image_latency"),
        (dict(dropped_frame_fraction=0.5), "dropped_frame_fraction"),
        (dict(dropped_frame_fraction=-0.1), "dropped_frame_fraction"),
    ],
)
def test_invalid_faults_are_refused_naming_the_field(scenario, fields, key):
    bad = dc.replace(scenario, faults=CellFaultsConfig(**fields))
    with pytest.raises(ScenarioError, match=rf"faults\.{key}"):
        ValidateScenario(bad)


def test_default_faults_move_nothing(scenario):
    np.testing.assert_array_equal(
        TrueCameraPose(scenario).GetAsMatrix4(),
        scenario.camera.CalcX_WC().GetAsMatrix4(),
    )
    np.testing.assert_array_equal(
        TrueClampPose(scenario).GetAsMatrix4(),
        scenario.X_WF.GetDeterministicValue().GetAsMatrix4(),
    )


def test_the_station_with_default_faults_is_not_wrapped(scenario):
    dut = MakeShapeServoStation(scenario)
    names = {s.get_name() for s in dut.GetSystems()}
    assert "camera0_sensor" in names
    assert not names & {
        "inner_station",
        "frame_drops",
        "image_latency",
        "camera0.X_WC_calibrated",
    }
    faulty = dc.replace(
        scenario, faults=CellFaultsConfig(dropped_frame_fraction=0.05)
    )
    wrapped = MakeShapeServoStation(faulty)
    assert {s.get_name() for s in wrapped.GetSystems()} >= {
        "inner_station",
        "frame_drops",
        "image_latency",
    }


# --- Pose faults in the station ------------------------------------------


def _NoiseFree(scenario, faults=None):
    camera = dc.replace(
        scenario.camera,
        config=dc.replace(scenario.camera.config, noise_enabled=False),
    )
    return dc.replace(
        scenario, camera=camera, faults=faults or CellFaultsConfig()
    )


def _RenderedRodPoints(scenario):
    """The rod's points as perception sees them (camera0.X_WC), and more.

    Returns:
      (points (N, 3) in W, the station's camera0.X_WC, centreline nodes).
    """
    station, parts = MakeSimulatedStation(scenario)
    context = station.CreateDefaultContext()
    # The camera's image before the hold (the hold is empty until t = 0).
    noise = station.GetSubsystemByName("camera0_noise")
    image = noise.get_output_port().Eval(noise.GetMyContextFromRoot(context))
    X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
    points = MakeRodCloudExtractor(scenario).Extract(
        np.asarray(image.data).squeeze(), X_WC, parts.X_WE0
    )
    nodes = station.GetOutputPort("rod.centerline").Eval(context)
    return points, X_WC, nodes.reshape(-1, 3)


def _DistanceToPolyline(points, nodes):
    a, b = nodes[:-1], nodes[1:]
    ab = b - a
    s = np.einsum("pkj,kj->pk", points[:, None, :] - a, ab) / np.sum(
        ab * ab, axis=1
    )
    closest = a + np.clip(s, 0.0, 1.0)[..., None] * ab
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


def test_camera_error_displaces_the_cloud_but_not_the_calibration(scenario):
    faults = CellFaultsConfig(
        camera_translation_error=[0.006, -0.005, 0.005],
        camera_rpy_error_deg=[1.0, -1.5, 0.8],
    )
    faulty = _NoiseFree(scenario, faults)
    points, X_WC, nodes = _RenderedRodPoints(faulty)
    # Perception keeps the calibrated pose.
    np.testing.assert_array_equal(
        X_WC.GetAsMatrix4(), scenario.camera.CalcX_WC().GetAsMatrix4()
    )
    radius = scenario.rod.radius

    def SurfaceError(p):
        return np.median(np.abs(_DistanceToPolyline(p, nodes) - radius))

    # Read with the calibration, the rod's surface is off by the error; moved
    # by exactly the error (X_WCt X_WC^-1), it is back on the true rod.
    X_WCt = TrueCameraPose(faulty)
    moved = X_WCt.multiply(X_WC.inverse()).multiply(points.T).T
    assert SurfaceError(moved) < 1e-3
    assert SurfaceError(points) > 4e-3
    # The no-fault camera sees the rod where it is.
    clean, X_WC0, nodes0 = _RenderedRodPoints(_NoiseFree(scenario))
    np.testing.assert_array_equal(X_WC0.GetAsMatrix4(), X_WC.GetAsMatrix4())
    np.testing.assert_allclose(nodes0, nodes, atol=1e-12)
    assert np.median(np.abs(_DistanceToPolyline(clean, nodes) - radius)) < 1e-3


def test_clamp_error_moves_the_true_clamp_only(scenario):
    error = np.array([0.006, -0.004, 0.008])
    faulty = dc.replace(
        scenario, faults=CellFaultsConfig(clamp_position_error=list(error))
    )
    station, parts = MakeSimulatedStation(faulty)
    context = station.CreateDefaultContext()
    nodes = station.GetOutputPort("rod.centerline").Eval(context).reshape(-1, 3)
    X_WF = scenario.X_WF.GetDeterministicValue()
    # The rod starts at the true F, at rest, and still ends in the grasp.
    np.testing.assert_allclose(nodes[0], X_WF.translation() + error, atol=1e-9)
    np.testing.assert_allclose(nodes[-1], parts.X_WE0.translation(), atol=1e-6)
    plant_context = parts.plant.GetMyContextFromRoot(context)
    clamp = parts.plant.GetModelInstanceByName("rod_clamp")
    X_WFt = parts.plant.GetFrameByName("F", clamp).CalcPoseInWorld(
        plant_context
    )
    np.testing.assert_allclose(
        X_WFt.GetAsMatrix4(), TrueClampPose(faulty).GetAsMatrix4(), atol=1e-12
    )
    np.testing.assert_allclose(
        X_WFt.rotation().matrix(), X_WF.rotation().matrix(), atol=1e-12
    )
    # What the controller reads of the clamp, the scenario, stays put.
    assert faulty.X_WF is scenario.X_WF


# --- Image faults on the real station ----------------------------------


def _Frames(station, scenario, *, q, duration):
    """Inner and wrapped images 1 ms after each frame (as the loop reads).

    Returns:
      (inner images by frame index, wrapped images by frame index).
    """
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("ur3.position").FixValue(context, q)
    inner = station.GetSubsystemByName("inner_station")
    inner_context = inner.GetMyContextFromRoot(context)
    fps = scenario.camera.config.fps
    inner_images, wrapped_images = {}, {}
    for j in range(int(duration * fps)):
        simulator.AdvanceTo(j / fps + 1e-3)
        port = inner.GetOutputPort("camera0.depth_image")
        inner_images[j] = np.array(port.Eval(inner_context).data).squeeze()
        port = station.GetOutputPort("camera0.depth_image")
        wrapped_images[j] = np.array(port.Eval(context).data).squeeze()
    return inner_images, wrapped_images


def _SmallCamera(scenario, faults):
    camera = dc.replace(
        scenario.camera,
        config=dc.replace(scenario.camera.config, width=212, height=120),
    )
    return dc.replace(scenario, camera=camera, faults=faults)


def test_the_station_delivers_images_late_and_drops_frames(scenario):
    faults = CellFaultsConfig(image_latency=0.05, dropped_frame_fraction=0.3)
    faulty = _SmallCamera(scenario, faults)
    station, _ = MakeSimulatedStation(faulty)
    dut = WithImageFaults(
        station, faults, camera=faulty.camera.config, seed=faulty.seed
    )
    drops = dut.GetSubsystemByName("frame_drops")
    # The arm moves (servo to another pose), so every frame differs.
    q = np.asarray(scenario.target.q_taught)
    inner, wrapped = _Frames(dut, faulty, q=q, duration=0.6)
    assert not np.array_equal(inner[5], inner[6])
    lag = math.ceil(0.05 * 30)  # frames captured 50 ms ago, read 1 ms late
    dropped = [j for j in inner if drops.IsDropped(j)]
    assert dropped, "the seed drops some of these frames"
    for j, image in wrapped.items():
        k = j - lag
        while k >= 0 and drops.IsDropped(k):
            k -= 1
        expected = inner[k] if k >= 0 else np.zeros_like(image)
        np.testing.assert_array_equal(image, expected, err_msg=f"frame {j}")


def test_default_image_faults_change_nothing(scenario):
    plain = _SmallCamera(scenario, CellFaultsConfig())
    station, _ = MakeSimulatedStation(plain)
    dut = WithImageFaults(
        station, CellFaultsConfig(), camera=plain.camera.config, seed=7
    )
    q = np.asarray(scenario.target.q_taught)
    inner, wrapped = _Frames(dut, plain, q=q, duration=0.3)
    for j in inner:
        np.testing.assert_array_equal(wrapped[j], inner[j])
    # The ports are the station's.
    names = [dut.get_output_port(i).get_name() for i in range(5)]
    assert names == [station.get_output_port(i).get_name() for i in range(5)]


def test_true_camera_pose_composes_the_error_in_the_camera_frame(scenario):
    faults = CellFaultsConfig(
        camera_translation_error=[0.0, 0.0, 0.01],
        camera_rpy_error_deg=[0.0, 0.0, 90.0],
    )
    faulty = dc.replace(scenario, faults=faults)
    X_WC = scenario.camera.CalcX_WC()
    X_WCt = TrueCameraPose(faulty)
    # 1 cm along the calibrated optical axis, turned about it.
    np.testing.assert_allclose(
        X_WCt.translation(),
        X_WC.translation() + 0.01 * X_WC.rotation().matrix()[:, 2],
        atol=1e-12,
    )
    expected = X_WC.multiply(
        RigidTransform(RollPitchYaw(0, 0, math.pi / 2), [0, 0, 0.01])
    )
    np.testing.assert_allclose(
        X_WCt.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-12
    )
