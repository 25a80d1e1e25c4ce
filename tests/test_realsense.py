"""Tests for drake_shapeservo.hardware.realsense on synthetic frames.

The device part (pyrealsense2's pipeline) needs a camera and is not tested
here; the messages go through real LCM and Drake's own decoder.
"""

import sys
import warnings
import zlib

import drake
import lcm
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
from pydrake.systems.sensors import LcmImageArrayToImages

from drake_shapeservo.cli import main
from drake_shapeservo.hardware import realsense
from drake_shapeservo.hardware.realsense import (
    CameraConfigYaml,
    DepthFrameToImageArray,
    IntrinsicsToCameraConfig,
    PublishDepthFrames,
    RealsenseFrameError,
    RealsenseIntrinsicsWarning,
    RealsenseUnavailableError,
    RunRealsensePublisher,
)
from drake_shapeservo.hardware.ur_messages import WallClockMicroseconds
from drake_shapeservo.scenario import CameraSection, HardwareConfig
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig

_CHANNEL = "DEPTH_TEST"


def _SyntheticZ16(*, width=64, height=48, seed=3):
    """A tilted plane 0.4-1.6 m in 1 mm units with 10% zero dropouts."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    depth = 400 + 1200 * (u / width) * 0.7 + 1200 * (v / height) * 0.3
    depth = depth + rng.integers(-5, 6, size=depth.shape)
    depth = depth.astype(np.uint16)
    depth[rng.random(depth.shape) < 0.1] = 0
    depth[0, 0] = 65535  # the largest unit value survives too
    return depth


def _ExpectedMetres(depth_z16, depth_scale):
    # Independent of the implementation's arithmetic: exact products in
    # Python floats of the integers, rounded once to float32.
    flat = [int(z) * depth_scale for z in depth_z16.ravel()]
    return np.array(flat, dtype=np.float32).reshape(depth_z16.shape)


def _DecodeWithDrake(data: bytes):
    """Publishes data over memq:// into LcmSubscriberSystem ->
    LcmImageArrayToImages and returns the depth_image pixels (h, w)."""
    drake_lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(drake_lcm))
    sub = builder.AddSystem(
        LcmSubscriberSystem.Make(
            channel=_CHANNEL,
            lcm_type=drake.lcmt_image_array,
            lcm=drake_lcm,
            use_cpp_serializer=True,
        )
    )
    to_images = builder.AddSystem(LcmImageArrayToImages())
    builder.Connect(sub.get_output_port(), to_images.image_array_t_input_port())
    simulator = Simulator(builder.Build())
    drake_lcm.Publish(channel=_CHANNEL, buffer=data)
    simulator.AdvanceTo(0.01)
    context = to_images.GetMyContextFromRoot(simulator.get_context())
    image = to_images.depth_image_output_port().Eval(context)
    return np.array(image.data)[:, :, 0], (image.width(), image.height())


@pytest.mark.parametrize("depth_scale", [0.001, 0.0001, 0.000125])
def test_drake_decodes_compressed_frame(depth_scale):
    depth = _SyntheticZ16()
    dut = DepthFrameToImageArray(depth, depth_scale=depth_scale, utime=42)
    decoded, size = _DecodeWithDrake(dut.encode())
    assert size == (64, 48)
    assert decoded.dtype == np.float32
    expected = _ExpectedMetres(depth, depth_scale)
    np.testing.assert_array_equal(decoded, expected)
    # Dropouts stay 0 (no data) and nothing else becomes 0.
    np.testing.assert_array_equal(decoded == 0.0, depth == 0)
    np.testing.assert_allclose(
        decoded, depth * depth_scale, rtol=2**-24, atol=0.0
    )


@pytest.mark.xfail(
    strict=True,
    reason=(
        "Drake 1.51.1 LcmImageArrayToImages copies only width*height bytes "
        "of an uncompressed 4-byte depth image; publish with compress=True"
    ),
)
def test_drake_decodes_uncompressed_frame():
    depth = _SyntheticZ16()
    dut = DepthFrameToImageArray(
        depth, depth_scale=0.001, utime=42, compress=False
    )
    (image,) = dut.images
    assert image.compression_method == 0
    assert image.size == 4 * depth.size
    # The message itself is right ...
    np.testing.assert_array_equal(
        np.frombuffer(bytes(image.data), dtype="<f4").reshape(depth.shape),
        _ExpectedMetres(depth, 0.001),
    )
    # ... the decoder is not.
    decoded, _ = _DecodeWithDrake(dut.encode())
    np.testing.assert_array_equal(decoded, _ExpectedMetres(depth, 0.001))


def test_message_layout():
    depth = _SyntheticZ16(width=5, height=3)
    utime = 1_700_000_000_123_456
    dut = DepthFrameToImageArray(
        depth, depth_scale=0.001, utime=utime, frame_name="cam_left", seq=7
    )
    assert dut.num_images == 1
    assert (dut.header.utime, dut.header.seq) == (utime, 7)
    assert dut.header.frame_name == ""
    (image,) = dut.images
    assert image.header.frame_name == "cam_left"
    assert (image.header.utime, image.header.seq) == (utime, 7)
    assert (image.width, image.height, image.row_stride) == (5, 3, 20)
    assert image.pixel_format == drake.lcmt_image.PIXEL_FORMAT_DEPTH
    assert image.channel_type == drake.lcmt_image.CHANNEL_TYPE_FLOAT32
    assert image.compression_method == drake.lcmt_image.COMPRESSION_METHOD_ZLIB
    assert not image.bigendian
    assert image.size == len(image.data)
    pixels = np.frombuffer(zlib.decompress(bytes(image.data)), dtype="<f4")
    np.testing.assert_array_equal(
        pixels.reshape(3, 5), _ExpectedMetres(depth, 0.001)
    )
    # Survives its own wire format.
    again = drake.lcmt_image_array.decode(dut.encode())
    assert again.images[0].header.frame_name == "cam_left"
    assert bytes(again.images[0].data) == bytes(image.data)
    # Defaults: camera0, seq 0.
    default = DepthFrameToImageArray(depth, depth_scale=0.001, utime=1)
    assert default.images[0].header.frame_name == "camera0"
    assert default.header.seq == 0


@settings(max_examples=30, deadline=None)
@given(
    depth=arrays(
        np.uint16,
        st.tuples(st.integers(1, 9), st.integers(1, 9)),
        elements=st.integers(0, 65535),
    ),
    depth_scale=st.floats(1e-5, 1e-2),
)
def test_conversion_is_lossless_and_rounded_once(depth, depth_scale):
    dut = DepthFrameToImageArray(depth, depth_scale=depth_scale, utime=0)
    (image,) = dut.images
    pixels = np.frombuffer(zlib.decompress(bytes(image.data)), dtype="<f4")
    np.testing.assert_array_equal(
        pixels.reshape(depth.shape), _ExpectedMetres(depth, depth_scale)
    )


@pytest.mark.parametrize(
    "depth, kwargs, match",
    [
        (np.zeros((4, 4), np.float32), {}, "uint16"),
        (np.zeros((4, 4, 1), np.uint16), {}, r"\(height, width\)"),
        (np.zeros((0, 4), np.uint16), {}, "empty"),
        (np.zeros((4, 4), np.uint16), dict(depth_scale=0.0), "depth_scale"),
        (np.zeros((4, 4), np.uint16), dict(depth_scale=np.nan), "finite"),
        (np.zeros((4, 4), np.uint16), dict(utime=0.5), "utime"),
        (np.zeros((4, 4), np.uint16), dict(utime=2**63), "utime"),
        (np.zeros((4, 4), np.uint16), dict(seq=2**31), "seq"),
    ],
)
def test_frame_rejects(depth, kwargs, match):
    args = dict(depth_scale=0.001, utime=0) | kwargs
    with pytest.raises(RealsenseFrameError, match=match):
        DepthFrameToImageArray(depth, **args)
    assert issubclass(RealsenseFrameError, ValueError)


def test_publish_loop_over_lcm_into_drake():
    frames = [_SyntheticZ16(seed=s) for s in range(3)]
    lc = lcm.LCM("memq://")
    raw = []
    lc.subscribe(_CHANNEL, lambda channel, data: raw.append(data))
    times = iter([100, 200, 300])
    dut = PublishDepthFrames(
        iter(frames),
        lcm_instance=lc,
        channel=_CHANNEL,
        depth_scale=0.001,
        clock=lambda: next(times),
    )
    assert dut == 3
    while lc.handle_timeout(0) > 0:
        pass
    assert len(raw) == 3
    messages = [drake.lcmt_image_array.decode(d) for d in raw]
    assert [m.header.seq for m in messages] == [0, 1, 2]
    assert [m.images[0].header.utime for m in messages] == [100, 200, 300]
    decoded, _ = _DecodeWithDrake(raw[2])
    np.testing.assert_array_equal(decoded, _ExpectedMetres(frames[2], 0.001))


def test_publish_loop_uses_wall_clock():
    class _Recorder:
        def __init__(self):
            self.sent = []

        def publish(self, channel, data):
            self.sent.append((channel, data))

    recorder = _Recorder()
    before = WallClockMicroseconds()
    PublishDepthFrames(
        [_SyntheticZ16()],
        lcm_instance=recorder,
        channel="C",
        depth_scale=0.001,
    )
    after = WallClockMicroseconds()
    ((channel, data),) = recorder.sent
    assert channel == "C"
    dut = drake.lcmt_image_array.decode(data).header.utime
    assert before <= dut <= after


def test_intrinsics_to_camera_config_round_trip():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dut = IntrinsicsToCameraConfig(848, 480, 421.3, 421.9, 423.8, 239.1)
    assert dut == {"width": 848, "height": 480, "focal_px": 421.6}
    assert all(type(v) in (int, float) for v in dut.values())
    with_fps = IntrinsicsToCameraConfig(
        640, 480, 600.0, 600.0, 319.5, 239.5, fps=15
    )
    assert with_fps["fps"] == 15.0
    # The snippet loads into the scenario's camera section and gives back
    # the same pinhole model.
    text = CameraConfigYaml(dut)
    assert text.startswith("camera:\n  config:\n")
    section = yaml_load_typed(
        schema=CameraSection, data=text, child_name="camera"
    )
    info = CameraIntrinsicsFromConfig(section.config)
    assert (info.width(), info.height()) == (848, 480)
    assert info.focal_x() == info.focal_y() == 421.6
    np.testing.assert_allclose(
        [info.center_x(), info.center_y()], [423.5, 239.5]
    )
    # Untouched fields keep their defaults.
    assert section.config.fps == 30.0


@pytest.mark.parametrize(
    "intrinsics, match",
    [
        ((848, 480, 420.0, 423.0, 423.5, 239.5), "square pixels"),
        ((848, 480, 421.0, 421.0, 426.0, 239.5), r"\(\+2.50, \+0.00\) px"),
        ((848, 480, 421.0, 421.0, 423.5, 236.0), "per metre of depth"),
    ],
)
def test_intrinsics_warn_when_model_does_not_fit(intrinsics, match):
    with pytest.warns(RealsenseIntrinsicsWarning, match=match):
        IntrinsicsToCameraConfig(*intrinsics)


def test_intrinsics_offset_warning_numbers():
    # 4 px off centre at f = 400 px: 10 mm per metre of depth.
    with pytest.warns(RealsenseIntrinsicsWarning, match="10.0 mm per metre"):
        IntrinsicsToCameraConfig(848, 480, 400.0, 400.0, 427.5, 239.5)
    # Within the tolerance: silent.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        IntrinsicsToCameraConfig(848, 480, 400.0, 400.9, 424.4, 238.6)


@pytest.mark.parametrize(
    "intrinsics, kwargs, match",
    [
        ((0, 480, 400.0, 400.0, 0.0, 239.5), {}, "positive integers"),
        ((848.5, 480, 400.0, 400.0, 423.5, 239.5), {}, "positive integers"),
        ((848, 480, -1.0, 400.0, 423.5, 239.5), {}, "fx"),
        ((848, 480, 400.0, np.inf, 423.5, 239.5), {}, "fy"),
        ((848, 480, 400.0, 400.0, np.nan, 239.5), {}, "ppx"),
        ((848, 480, 400.0, 400.0, 423.5, 239.5), dict(fps=0.0), "fps"),
    ],
)
def test_intrinsics_rejects(intrinsics, kwargs, match):
    with pytest.raises(RealsenseFrameError, match=match):
        IntrinsicsToCameraConfig(*intrinsics, **kwargs)


def test_defaults_match_scenario():
    hardware = HardwareConfig()
    assert realsense.DEFAULT_LCM_URL == hardware.lcm.lcm_url
    assert realsense.DEFAULT_IMAGE_CHANNEL == hardware.image_channel


def test_missing_pyrealsense2(monkeypatch):
    # None in sys.modules makes `import pyrealsense2` raise ImportError,
    # whether or not the package is installed.
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(RealsenseUnavailableError) as info:
        RunRealsensePublisher(lcm_url="memq://", duration=0.1)
    message = str(info.value)
    assert 'pip install "drake_shapeservo[realsense]"' in message
    assert "pyrealsense2 is not installed" in message
    assert isinstance(info.value.__cause__, ImportError)


def test_cli_help(capsys):
    rc = main(["realsense-publisher", "--help"])
    out, _ = capsys.readouterr()
    assert rc == 0
    for flag in ("--lcm-url", "--channel", "--width", "--fps", "--duration"):
        assert flag in out
    assert "untested" in out.lower()


def test_cli_without_pyrealsense2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    rc = main(["realsense-publisher", "--duration", "1"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.startswith("drake-shapeservo realsense-publisher: error: ")
    assert 'pip install "drake_shapeservo[realsense]"' in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv",
    [["--width", "0"], ["--fps", "-3"], ["--duration", "0"]],
)
def test_cli_rejects_bad_arguments(argv, capsys):
    rc = main(["realsense-publisher", *argv])
    _, err = capsys.readouterr()
    assert rc == 2
    assert "realsense-publisher" in err
