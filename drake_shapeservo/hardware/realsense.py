"""Intel RealSense D4xx depth publisher (the optional ``[realsense]`` extra).

Reads the depth stream of a RealSense D4xx camera with ``pyrealsense2`` and
publishes every frame on LCM as Drake's ``lcmt_image_array``, the message
the hardware station's ``camera0.depth_image`` decodes (image_decoding,
docs/design.md 4); Drake's own ``LcmImageArrayToImages`` decodes it too
when compressed.

Message layout (one image per array, as Drake's ``ImageToLcmImageArrayT``
writes it): ``PIXEL_FORMAT_DEPTH``, ``CHANNEL_TYPE_FLOAT32``, little-endian
z-depth in metres, ``row_stride = 4 * width``, zlib-compressed. The camera's
uint16 z16 units are converted to metres with the device's depth scale
(``metres = units * depth_scale``, rounded once to float32); 0 stays 0,
which is both RealSense's and this project's "no data". float32 rather than
``CHANNEL_TYPE_UINT16`` because Drake decodes uint16 depth as millimetres,
which would lose resolution on devices whose depth scale is finer than
1 mm (the D405's 0.1 mm) and mis-scale any device not set to 1 mm.

Compression. Drake 1.51.1's ``LcmImageArrayToImages`` copies only
``width * height`` bytes of an uncompressed depth image (a quarter of a
float32 image), so uncompressed messages arrive corrupted;
``compress=True`` (the default) is what works. zlib at its fastest level
takes about 17 ms for a noisy 848x480 frame on this machine.

Intrinsics. They do not travel in the message: the station takes them from
the scenario's ``camera.config`` (DepthCameraConfig). The publisher reads
them from the device and prints the snippet to paste there
(IntrinsicsToCameraConfig, CameraConfigYaml). DepthCameraConfig models
square pixels (one ``focal_px``) and a principal point at the image centre
``((width - 1) / 2, (height - 1) / 2)``, the same pixel-centre convention
as RealSense's ``ppx``, ``ppy``; a device whose ``fx`` and ``fy`` differ, or
whose principal point lies off centre, by more than a pixel gets a
RealsenseIntrinsicsWarning. Lens distortion is not modelled either (D4xx
depth streams report zero distortion coefficients; others warn).

Tested here: the frame-to-message conversion and the publishing loop, on
synthetic frames through real LCM and Drake's own decoder. Not tested here
(no camera on this machine): RunRealsensePublisher's device part, i.e. the
``pyrealsense2`` calls that open the pipeline and read frames, depth scale
and intrinsics.
"""

import dataclasses
import math
import time
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator

import numpy as np
from drake import lcmt_header, lcmt_image, lcmt_image_array

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.station import CAMERA_NAME
from drake_shapeservo.hardware.ur_messages import (
    INT64_RANGE,
    WallClockMicroseconds,
)
from drake_shapeservo.scenario.hardware import HardwareConfig, LcmConfig

#: Default LCM URL (the scenario's ``hardware.lcm`` default).
DEFAULT_LCM_URL = LcmConfig.lcm_url

#: Default image channel (the scenario's ``hardware.image_channel``).
DEFAULT_IMAGE_CHANNEL = HardwareConfig.image_channel

#: The camera instance name the station's ports use.
DEFAULT_FRAME_NAME = CAMERA_NAME

#: What to tell a user who lacks pyrealsense2.
INSTALL_HINT = 'pip install "drake_shapeservo[realsense]"'

# Z_BEST_SPEED: about 4x faster than zlib's default level on depth frames
# for a few per cent larger messages, which matters at 30 Hz.
_ZLIB_LEVEL = 1
_INT32_RANGE = (-(2**31), 2**31 - 1)


class RealsenseFrameError(ShapeServoError, ValueError):
    """Raised for a depth frame or intrinsics that cannot be converted."""


class RealsenseUnavailableError(ShapeServoError, RuntimeError):
    """Raised when pyrealsense2 (the ``[realsense]`` extra) is missing."""


class RealsenseDeviceError(ShapeServoError, RuntimeError):
    """Raised when the RealSense camera cannot be opened or stops sending."""


class RealsenseIntrinsicsWarning(UserWarning):
    """The device's intrinsics do not fit DepthCameraConfig's pinhole model."""


def DepthFrameToImageArray(
    depth_z16: np.ndarray,
    *,
    depth_scale: float,
    utime: int,
    frame_name: str = DEFAULT_FRAME_NAME,
    compress: bool = True,
    seq: int = 0,
) -> lcmt_image_array:
    """Converts a RealSense z16 depth frame to Drake's ``lcmt_image_array``.

    Args:
        depth_z16: (height, width) uint16 depth in device units; 0 = no
            data.
        depth_scale: metres per device unit (``get_depth_scale()``; 0.001
            on D415/D435 by default), finite and > 0.
        utime: timestamp of the frame [microseconds], int64; the publisher
            uses the host's wall clock.
        frame_name: the image's header frame name (the camera instance).
        compress: zlib-compress the pixels. Keep True: Drake 1.51.1 corrupts
            uncompressed depth images on decode (see the module docstring).
        seq: the headers' sequence number, int32.

    Returns:
        A one-image array: ``PIXEL_FORMAT_DEPTH``, ``CHANNEL_TYPE_FLOAT32``,
        little-endian z-depth in metres (``depth_z16 * depth_scale`` rounded
        to float32, 0 where ``depth_z16`` is 0), which
        ``LcmImageArrayToImages`` decodes into the same ImageDepth32F.

    Raises:
        RealsenseFrameError: for a frame that is not a non-empty 2-D uint16
            array, a bad depth scale or an out-of-range utime or seq.
    """
    depth_z16 = _CheckedFrame(depth_z16, depth_scale, utime=utime, seq=seq)
    height, width = depth_z16.shape
    # Scale in float64 and round once, so the metres are the float32
    # nearest to units * depth_scale.
    metres = (depth_z16.astype(np.float64) * float(depth_scale)).astype("<f4")
    data = metres.tobytes()
    if compress:
        data = zlib.compress(data, _ZLIB_LEVEL)

    image = lcmt_image()
    image.header = _Header(
        seq=int(seq), utime=int(utime), frame_name=frame_name
    )
    image.width = width
    image.height = height
    image.row_stride = 4 * width
    image.pixel_format = lcmt_image.PIXEL_FORMAT_DEPTH
    image.channel_type = lcmt_image.CHANNEL_TYPE_FLOAT32
    image.bigendian = False
    image.compression_method = (
        lcmt_image.COMPRESSION_METHOD_ZLIB
        if compress
        else lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    )
    image.size = len(data)
    image.data = data

    message = lcmt_image_array()
    # As ImageToLcmImageArrayT: the array's frame name is empty, the
    # image's names the camera.
    message.header = _Header(seq=int(seq), utime=int(utime), frame_name="")
    message.num_images = 1
    message.images = [image]
    return message


def _CheckedFrame(
    depth_z16: np.ndarray, depth_scale: float, *, utime: int, seq: int
) -> np.ndarray:
    """DepthFrameToImageArray's argument checks; returns the frame."""
    depth_z16 = np.asarray(depth_z16)
    if depth_z16.ndim != 2 or depth_z16.dtype != np.uint16:
        raise RealsenseFrameError(
            "depth_z16 must be a (height, width) uint16 array of z16 depth "
            f"units, got shape {depth_z16.shape} dtype {depth_z16.dtype}."
        )
    height, width = depth_z16.shape
    if height == 0 or width == 0:
        raise RealsenseFrameError(
            f"depth_z16 is empty ({width}x{height} pixels)."
        )
    if not (
        isinstance(depth_scale, (int, float, np.floating))
        and math.isfinite(depth_scale)
        and depth_scale > 0.0
    ):
        raise RealsenseFrameError(
            "depth_scale must be a finite number > 0 [m per unit], got "
            f"{depth_scale!r}."
        )
    for name, value, (low, high) in (
        ("utime", utime, INT64_RANGE),
        ("seq", seq, _INT32_RANGE),
    ):
        if not isinstance(value, (int, np.integer)) or not (
            low <= value <= high
        ):
            raise RealsenseFrameError(
                f"{name} must be an integer in [{low}, {high}], got {value!r}."
            )
    return depth_z16


def _Header(*, seq: int, utime: int, frame_name: str) -> lcmt_header:
    header = lcmt_header()
    header.seq = seq
    header.utime = utime
    header.frame_name = frame_name
    return header


def IntrinsicsToCameraConfig(
    width: int,
    height: int,
    fx: float,
    fy: float,
    ppx: float,
    ppy: float,
    *,
    fps: float | None = None,
    tolerance_px: float = 1.0,
) -> dict:
    """Returns the DepthCameraConfig fields that describe these intrinsics.

    Paste the result (see CameraConfigYaml) into the scenario's
    ``camera.config``. DepthCameraConfig has square pixels and a centred
    principal point, so ``focal_px`` is the mean of fx and fy and the
    principal point is dropped.

    Args:
        width, height: image size [pixels].
        fx, fy: focal lengths [pixels].
        ppx, ppy: principal point [pixels], RealSense's convention (0, 0) =
            the centre of the top-left pixel, which is also Drake's
            CameraInfo convention.
        fps: frame rate [Hz] to include, if given.
        tolerance_px: how far [pixels] fx from fy and the principal point
            from ``((width - 1) / 2, (height - 1) / 2)`` may differ before
            a RealsenseIntrinsicsWarning is issued.

    Returns:
        ``{"width", "height", "focal_px"}`` and ``"fps"`` if given, plain
        Python numbers.

    Raises:
        RealsenseFrameError: for a non-positive size or non-finite or
            non-positive focal lengths or fps.

    Warns:
        RealsenseIntrinsicsWarning: when fx and fy, or the principal point
            and the image centre, differ by more than ``tolerance_px``; the
            message gives the resulting lateral error per metre of depth.
    """
    if not (int(width) == width > 0 and int(height) == height > 0):
        raise RealsenseFrameError(
            f"image size must be positive integers, got {width}x{height}."
        )
    width, height = int(width), int(height)
    for name, value in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(value) and value > 0.0):
            raise RealsenseFrameError(
                f"{name} must be finite and > 0 [pixels], got {value!r}."
            )
    for name, value in (("ppx", ppx), ("ppy", ppy)):
        if not math.isfinite(value):
            raise RealsenseFrameError(
                f"{name} must be finite [pixels], got {value!r}."
            )
    focal_px = 0.5 * (float(fx) + float(fy))
    problems = _IntrinsicsProblems(
        width, height, fx, fy, ppx, ppy, focal_px, tolerance_px
    )
    if problems:
        warnings.warn(
            "RealSense intrinsics do not fit the camera model: "
            + "; ".join(problems)
            + ". Calibrate X_WC with the same model, or accept the error.",
            RealsenseIntrinsicsWarning,
            stacklevel=2,
        )
    config = {"width": width, "height": height, "focal_px": focal_px}
    if fps is not None:
        if not (math.isfinite(fps) and fps > 0.0):
            raise RealsenseFrameError(
                f"fps must be finite and > 0 [Hz], got {fps!r}."
            )
        config["fps"] = float(fps)
    return config


def _IntrinsicsProblems(
    width: int,
    height: int,
    fx: float,
    fy: float,
    ppx: float,
    ppy: float,
    focal_px: float,
    tolerance_px: float,
) -> list[str]:
    """How the intrinsics depart from DepthCameraConfig's pinhole model
    (square pixels, centred principal point) by more than tolerance_px."""
    problems = []
    if abs(fx - fy) > tolerance_px:
        problems.append(
            f"fx = {fx:.2f} and fy = {fy:.2f} px differ by "
            f"{abs(fx - fy):.2f} px but DepthCameraConfig has square pixels "
            f"(focal_px = {focal_px:.2f}: a scale error of "
            f"{100 * abs(fx - fy) / (2 * focal_px):.2f}% along x and y)"
        )
    dx = ppx - 0.5 * (width - 1)
    dy = ppy - 0.5 * (height - 1)
    if max(abs(dx), abs(dy)) > tolerance_px:
        problems.append(
            f"the principal point ({ppx:.2f}, {ppy:.2f}) is ({dx:+.2f}, "
            f"{dy:+.2f}) px from the image centre that DepthCameraConfig "
            f"assumes (deprojected points shift by up to "
            f"{1e3 * max(abs(dx), abs(dy)) / focal_px:.1f} mm per metre of "
            "depth)"
        )
    return problems


def CameraConfigYaml(config: dict) -> str:
    """Returns ``config`` as the YAML to paste into a scenario.

    The text is a ``camera: config:`` block in the form
    ``models/scenarios.yaml`` uses; only the given fields are set, the rest
    keep the scenario's values.

    Args:
        config: DepthCameraConfig fields, e.g. IntrinsicsToCameraConfig's.
    """
    lines = ["camera:", "  config:"]
    for key, value in config.items():
        lines.append(f"    {key}: {value!r}")
    return "\n".join(lines) + "\n"


def PublishDepthFrames(
    frames: Iterable[np.ndarray],
    *,
    lcm_instance,
    channel: str,
    depth_scale: float,
    frame_name: str = DEFAULT_FRAME_NAME,
    compress: bool = True,
    clock: Callable[[], int] = WallClockMicroseconds,
) -> int:
    """Publishes each z16 frame as an ``lcmt_image_array``.

    Every frame is converted as soon as it arrives (so a device may reuse
    its buffer) and stamped with ``clock()`` at that moment; the headers'
    ``seq`` counts frames from 0.

    Args:
        frames: (height, width) uint16 depth frames.
        lcm_instance: anything with ``publish(channel, data: bytes)``, e.g.
            ``lcm.LCM(url)``.
        channel: the LCM channel.
        depth_scale: metres per depth unit.
        frame_name: the images' frame name.
        compress: see DepthFrameToImageArray.
        clock: wall-clock time source [microseconds].

    Returns:
        The number of frames published.

    Raises:
        RealsenseFrameError: for a frame that cannot be converted.
    """
    count = 0
    for depth in frames:
        message = DepthFrameToImageArray(
            depth,
            depth_scale=depth_scale,
            utime=clock(),
            frame_name=frame_name,
            compress=compress,
            seq=count % (_INT32_RANGE[1] + 1),
        )
        lcm_instance.publish(channel, message.encode())
        count += 1
    return count


@dataclasses.dataclass(frozen=True)
class RealsensePublisherResult:
    """How a RunRealsensePublisher run went.

    Attributes:
        frames: depth frames published.
        depth_scale: the device's depth scale [m per unit].
        camera_config: IntrinsicsToCameraConfig of the device's intrinsics.
    """

    frames: int
    depth_scale: float
    camera_config: dict


def _ImportPyrealsense2():
    try:
        import pyrealsense2
    except ImportError as e:
        raise RealsenseUnavailableError(
            "pyrealsense2 is not installed; the RealSense publisher needs "
            f"the [realsense] extra: {INSTALL_HINT} (Intel ships wheels for "
            "x86_64 Linux, Windows and some macOS/Python versions; "
            "elsewhere build librealsense with its Python bindings)."
        ) from e
    return pyrealsense2


def RunRealsensePublisher(
    *,
    lcm_url: str = DEFAULT_LCM_URL,
    channel: str = DEFAULT_IMAGE_CHANNEL,
    width: int = 848,
    height: int = 480,
    fps: int = 30,
    duration: float | None = None,
    frame_name: str = DEFAULT_FRAME_NAME,
    frame_timeout: float = 5.0,
    on_start: Callable[[dict, float], None] | None = None,
) -> RealsensePublisherResult:
    """Streams a RealSense D4xx depth camera to LCM until ``duration``.

    Opens the first RealSense device's depth stream (z16, ``width`` x
    ``height`` at ``fps``), reads its depth scale and intrinsics, and
    publishes every frame with PublishDepthFrames on ``channel``, stamped
    with the host's wall clock when the frame arrives (so ``utime`` lags the
    exposure by the USB and driver latency, typically a frame or two).

    Untested on this project's CI: it needs a camera. What is tested is
    everything after a frame arrives (DepthFrameToImageArray,
    PublishDepthFrames, IntrinsicsToCameraConfig) and the missing-package
    error.

    Args:
        lcm_url: LCM URL to publish on.
        channel: the image channel (the scenario's
            ``hardware.image_channel``).
        width, height, fps: a depth mode the device supports (D415/D435:
            1280x720, 848x480, 640x480 at 6/15/30 Hz and more; see
            ``rs-enumerate-devices``).
        duration: stop after this many wall-clock seconds; None runs until
            KeyboardInterrupt.
        frame_name: the images' frame name (the station's camera0).
        frame_timeout: longest wait for a frame [s] before giving up.
        on_start: called as ``on_start(camera_config, depth_scale)`` once
            the stream is running, before the first frame is published.

    Returns:
        The number of frames published, the depth scale and the camera
        config of the device.

    Raises:
        RealsenseUnavailableError: if pyrealsense2 is not installed.
        RealsenseDeviceError: if no camera is found, the mode is not
            supported, or frames stop arriving.
    """
    rs = _ImportPyrealsense2()
    import lcm

    try:
        lcm_instance = lcm.LCM(lcm_url)
    except RuntimeError as e:
        raise RealsenseDeviceError(
            f"cannot open LCM URL {lcm_url!r}: {e}"
        ) from e
    pipeline, profile = _StartDepthStream(rs, width, height, fps)
    try:
        depth_scale = float(
            profile.get_device().first_depth_sensor().get_depth_scale()
        )
        camera_config = _DeviceCameraConfig(rs, profile, fps)
        if on_start is not None:
            on_start(camera_config, depth_scale)
        count = PublishDepthFrames(
            _DeviceFrames(
                pipeline,
                duration=duration,
                timeout_ms=int(1e3 * frame_timeout),
            ),
            lcm_instance=lcm_instance,
            channel=channel,
            depth_scale=depth_scale,
            frame_name=frame_name,
        )
    finally:
        pipeline.stop()
    return RealsensePublisherResult(
        frames=count, depth_scale=depth_scale, camera_config=camera_config
    )


def _DeviceFrames(
    pipeline, *, duration: float | None, timeout_ms: int
) -> Iterator[np.ndarray]:
    start = time.monotonic()
    while duration is None or time.monotonic() - start < duration:
        try:
            frames = pipeline.wait_for_frames(timeout_ms)
        except RuntimeError as e:
            raise RealsenseDeviceError(
                f"no RealSense frame within {timeout_ms} ms: {e}"
            ) from e
        depth = frames.get_depth_frame()
        if not depth:
            continue
        # A view of the device's buffer; PublishDepthFrames converts it
        # before asking for the next frame.
        yield np.asanyarray(depth.get_data())


def _StartDepthStream(rs, width: int, height: int, fps: int):
    """Starts the first device's z16 depth stream; returns (pipeline,
    profile)."""
    pipeline = rs.pipeline()
    rs_config = rs.config()
    rs_config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    try:
        profile = pipeline.start(rs_config)
    except RuntimeError as e:
        raise RealsenseDeviceError(
            f"cannot start a RealSense depth stream {width}x{height} z16 at "
            f"{fps} Hz: {e}. Check that the camera is connected (USB 3) and "
            "supports this mode (rs-enumerate-devices)."
        ) from e
    return pipeline, profile


def _DeviceCameraConfig(rs, profile, fps: int) -> dict:
    """IntrinsicsToCameraConfig of the stream's intrinsics, warning about
    lens distortion (which the project's deprojection ignores)."""
    intrinsics = (
        profile.get_stream(rs.stream.depth)
        .as_video_stream_profile()
        .get_intrinsics()
    )
    if any(abs(c) > 0.0 for c in intrinsics.coeffs):
        warnings.warn(
            "the RealSense depth stream reports lens distortion "
            f"{list(intrinsics.coeffs)} ({intrinsics.model}); the "
            "project's deprojection ignores it.",
            RealsenseIntrinsicsWarning,
            stacklevel=3,
        )
    return IntrinsicsToCameraConfig(
        intrinsics.width,
        intrinsics.height,
        intrinsics.fx,
        intrinsics.fy,
        intrinsics.ppx,
        intrinsics.ppy,
        fps=fps,
    )
