"""Depth images received over LCM as ``lcmt_image_array`` (docs/design.md 4).

The hardware station's ``camera0.depth_image`` comes from here rather than
from Drake's LcmSubscriberSystem (C++ serializer) + LcmImageArrayToImages,
because Drake 1.51.1's path has two faults on untrusted input:

- a message of another type (or truncated bytes) on the image channel
  fails an assertion inside the C++ subscriber and aborts the process;
- an uncompressed float32 depth image is decoded wrong (only
  ``width * height`` bytes are copied, a quarter of the image).

LcmDepthImageReceiver subscribes to the raw bytes, decodes them with the
Python ``lcmt_image_array.decode`` and converts the first depth image with
DepthImageFromLcmImage; anything it cannot use is ignored, counted and
logged, and never reaches the port. Accepted: ``PIXEL_FORMAT_DEPTH`` with
``CHANNEL_TYPE_FLOAT32`` (metres) or ``CHANNEL_TYPE_UINT16`` (millimetres,
converted as Drake's ConvertDepth16UTo32F does: 0 stays 0, 65535 is +inf),
``COMPRESSION_METHOD_NOT_COMPRESSED`` or ``COMPRESSION_METHOD_ZLIB``, any
``row_stride`` of at least a row's bytes, either byte order
(``bigendian``).

Freshness: a depth image older than ``image_timeout`` (wall clock) reads
as an all-zero no-data image, so a DepthCloudProcessor gives no points, the
ArcEstimator reports TOO_FEW_POINTS and the controller holds.
"""

import dataclasses
import zlib

import numpy as np
from drake import lcmt_image, lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import Context, OutputPort, State
from pydrake.systems.sensors import (
    ConvertDepth16UTo32F,
    ImageDepth16U,
    ImageDepth32F,
)

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.lcm_receiver import (
    CheckHardwareArguments,
    HardwareConfigError,
    LcmChannelReader,
    LcmLinkStatus,
    LcmReceiver,
)
from drake_shapeservo.hardware.ur_messages import UR_STATUS_PERIOD
from drake_shapeservo.scenario.hardware import HardwareConfig

# Every LCM message starts with its type's (8-byte) fingerprint.
_IMAGE_ARRAY_FINGERPRINT = lcmt_image_array._get_packed_fingerprint()

_CHANNEL_DTYPES = {
    lcmt_image.CHANNEL_TYPE_FLOAT32: np.dtype("f4"),
    lcmt_image.CHANNEL_TYPE_UINT16: np.dtype("u2"),
}


def _EnumName(prefix: str, value: int) -> str:
    for name in dir(lcmt_image):
        if name.startswith(prefix) and getattr(lcmt_image, name) == value:
            return name[len(prefix) :]
    return str(value)


class LcmImageError(ShapeServoError, ValueError):
    """Bytes on an image channel that are not a usable depth image."""


def DecodeLcmImageArray(data: bytes) -> lcmt_image_array:
    """Decodes ``lcmt_image_array`` bytes as an LCM callback receives them.

    Args:
        data: The message bytes.

    Returns:
        The message (Python ``drake.lcmt_image_array``).

    Raises:
        LcmImageError: if the bytes are of another type (fingerprint) or
            are truncated or malformed.
    """
    data = bytes(data)
    fingerprint = data[: len(_IMAGE_ARRAY_FINGERPRINT)]
    if fingerprint != _IMAGE_ARRAY_FINGERPRINT:
        raise LcmImageError(
            f"{len(data)} bytes are not an lcmt_image_array (fingerprint "
            f"{fingerprint.hex() or 'missing'}, expected "
            f"{_IMAGE_ARRAY_FINGERPRINT.hex()}); check that only the depth "
            "camera publishes on this channel."
        )
    try:
        message = lcmt_image_array.decode(data)
    # The generated decoder reads untrusted bytes: a short read surfaces as
    # struct.error, a bad string as UnicodeDecodeError, a negative length
    # elsewhere; none of them may end the process.
    except Exception as e:
        raise LcmImageError(
            f"{len(data)} bytes on the image channel are a truncated or "
            f"malformed lcmt_image_array ({type(e).__name__}: {e})."
        ) from e
    for image in message.images:
        if len(image.data) != image.size:
            raise LcmImageError(
                f"an image in the lcmt_image_array declares {image.size} "
                f"bytes but carries {len(image.data)}."
            )
    return message


def _Inflate(data: bytes, expected: int) -> bytes:
    """zlib-decompresses at most ``expected`` bytes (no zip bomb)."""
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(data, expected)
    except zlib.error as e:
        raise LcmImageError(
            f"the depth image's zlib data do not decompress ({e})."
        ) from e
    if not inflater.eof:
        raise LcmImageError(
            "the depth image's zlib data are truncated or inflate to more "
            f"than the {expected} bytes that height x row_stride allow."
        )
    return raw


def DepthImageFromLcmImage(image: lcmt_image) -> ImageDepth32F:
    """Converts one depth ``lcmt_image`` to an ImageDepth32F [m].

    Args:
        image: ``PIXEL_FORMAT_DEPTH``; ``CHANNEL_TYPE_FLOAT32`` (metres,
            copied bit for bit, inf and NaN included) or
            ``CHANNEL_TYPE_UINT16`` (millimetres: value / 1000 in float32,
            0 stays 0 (no data), 65535 becomes +inf (too far), as Drake's
            ConvertDepth16UTo32F); ``COMPRESSION_METHOD_NOT_COMPRESSED``
            or ``COMPRESSION_METHOD_ZLIB``; rows ``row_stride`` bytes apart
            (padding after a row's pixels is skipped; the last row's
            padding may be absent); byte order from ``bigendian``.

    Returns:
        The image, ``image.width`` x ``image.height``.

    Raises:
        LcmImageError: naming what is unsupported or inconsistent.
    """
    dtype = _DepthDtype(image)
    width, height, row_stride = image.width, image.height, image.row_stride
    row_bytes = width * dtype.itemsize
    full = row_stride * height
    raw = _PixelBytes(image, full)
    if not full - (row_stride - row_bytes) <= len(raw) <= full:
        raise LcmImageError(
            f"the depth image has {len(raw)} bytes of pixels; {width}x"
            f"{height} at row_stride {row_stride} needs {full}."
        )
    rows = np.frombuffer(raw + bytes(full - len(raw)), dtype=np.uint8)
    pixels = np.ascontiguousarray(
        rows.reshape(height, row_stride)[:, :row_bytes]
    ).view(dtype.newbyteorder(">" if image.bigendian else "<"))
    if dtype.kind == "u":
        depth_16u = ImageDepth16U(width, height)
        depth_16u.mutable_data[:, :, 0] = pixels
        result = ImageDepth32F(width, height)
        ConvertDepth16UTo32F(depth_16u, result)
        return result
    result = ImageDepth32F(width, height)
    result.mutable_data[:, :, 0] = pixels
    return result


def _DepthDtype(image: lcmt_image) -> np.dtype:
    """The pixel type of a depth image whose layout is usable."""
    if image.pixel_format != lcmt_image.PIXEL_FORMAT_DEPTH:
        raise LcmImageError(
            "the image is not a depth image (pixel format "
            f"{_EnumName('PIXEL_FORMAT_', image.pixel_format)})."
        )
    dtype = _CHANNEL_DTYPES.get(image.channel_type)
    if dtype is None:
        raise LcmImageError(
            "unsupported depth channel type "
            f"{_EnumName('CHANNEL_TYPE_', image.channel_type)}; publish "
            "FLOAT32 metres or UINT16 millimetres."
        )
    width, height, row_stride = image.width, image.height, image.row_stride
    if not (width > 0 and height > 0):
        raise LcmImageError(
            f"the depth image is {width}x{height} pixels; it must not be empty."
        )
    row_bytes = width * dtype.itemsize
    if row_stride < row_bytes:
        raise LcmImageError(
            f"row_stride {row_stride} bytes is less than a row of {width} "
            f"{dtype.itemsize}-byte pixels ({row_bytes} bytes)."
        )
    return dtype


def _PixelBytes(image: lcmt_image, full: int) -> bytes:
    """The image's rows, decompressed (at most ``full`` bytes)."""
    if image.compression_method == lcmt_image.COMPRESSION_METHOD_ZLIB:
        return _Inflate(bytes(image.data), full)
    if image.compression_method == lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED:
        return bytes(image.data)
    raise LcmImageError(
        "unsupported depth compression "
        f"{_EnumName('COMPRESSION_METHOD_', image.compression_method)}; "
        "publish NOT_COMPRESSED or ZLIB."
    )


def DepthImageFromLcmImageArray(
    message: lcmt_image_array,
    *,
    width: int | None = None,
    height: int | None = None,
) -> ImageDepth32F:
    """Converts the first depth image of an array, as Drake's
    LcmImageArrayToImages picks it, with DepthImageFromLcmImage.

    Args:
        message: The decoded array.
        width, height: The expected size [pixels] (the camera's
            configured size), or None not to check.

    Returns:
        The depth image [m].

    Raises:
        LcmImageError: if the array has no depth image, the first one is
            unusable, or its size differs from ``width`` x ``height``.
    """
    depth = [
        image
        for image in message.images
        if image.pixel_format == lcmt_image.PIXEL_FORMAT_DEPTH
    ]
    if not depth:
        formats = ", ".join(
            _EnumName("PIXEL_FORMAT_", image.pixel_format)
            for image in message.images
        )
        raise LcmImageError(
            f"the lcmt_image_array has no depth image (pixel formats: "
            f"{formats or 'none, it is empty'}); publish the camera's "
            "depth stream on this channel."
        )
    image = depth[0]
    # Before decompressing: a huge claimed size must cost nothing.
    if (width is not None and image.width != width) or (
        height is not None and image.height != height
    ):
        raise LcmImageError(
            f"the depth image is {image.width}x{image.height} but the "
            f"camera is configured as {width}x{height}; set "
            "camera.config width and height to the stream's size (the "
            "intrinsics depend on it)."
        )
    return DepthImageFromLcmImage(image)


@dataclasses.dataclass(frozen=True)
class DecodedDepthImage:
    """A usable depth image from the image channel.

    Attributes:
        utime: The array's ``header.utime`` (the publisher's clock, µs).
        image: The first depth image [m] (DepthImageFromLcmImageArray).
    """

    utime: int
    image: ImageDepth32F


def DecodeDepthImage(
    data: bytes, *, width: int | None = None, height: int | None = None
) -> DecodedDepthImage:
    """Decodes image-channel bytes into their first depth image.

    DecodeLcmImageArray, then DepthImageFromLcmImageArray with the expected
    ``width`` x ``height`` [pixels] (None: not checked).

    Raises:
        LcmImageError: for anything that is not such an image.
    """
    message = DecodeLcmImageArray(data)
    image = DepthImageFromLcmImageArray(message, width=width, height=height)
    return DecodedDepthImage(utime=int(message.header.utime), image=image)


def MakeDepthImageReader(
    lcm: DrakeLcmInterface, *, channel: str, width: int, height: int
) -> LcmChannelReader[DecodedDepthImage]:
    """The reader of depth images on ``channel``: anything that is not a
    ``width`` x ``height`` depth image is logged and ignored
    (DecodeDepthImage, LcmImageError)."""
    return LcmChannelReader(
        lcm,
        channel=channel,
        decode=lambda data: DecodeDepthImage(data, width=width, height=height),
        error=LcmImageError,
        noun="depth image",
    )


@dataclasses.dataclass(frozen=True)
class ImageLinkStatus(LcmLinkStatus):
    """What the image receiver knows about the image stream.

    The LcmLinkStatus fields (``timeout`` is the allowed age of an image,
    default ``hardware.image_timeout``; only ``flag == "ok"`` passes the
    image through) and:

    Attributes:
        image_utime: ``header.utime`` of the latest usable image (the
            publisher's clock, µs).
    """

    timeout: float = HardwareConfig.image_timeout
    image_utime: int = 0


class LcmDepthImageReceiver(LcmReceiver):
    """Receives depth images as ``lcmt_image_array`` bytes on LCM.

    .. pydrake_system::
        name: LcmDepthImageReceiver
        output_ports:
        - depth_image
        - status

    ``depth_image`` is the latest usable depth image (ImageDepth32F [m],
    ``width`` x ``height``; see DepthImageFromLcmImageArray) while it is
    at most ``image_timeout`` old (wall clock, as the robot status's
    staleness is judged); before the first one, and once they stop, an
    all-zero (no data) image of that size. ``status`` is an
    ImageLinkStatus.

    Messages that are not a usable depth image (another type, truncated,
    colour only, unsupported channel type or compression, another size)
    are ignored: counted in ``rejected_count`` and logged as a warning
    (the first, each new reason, then every LOG_EVERY-th); they neither
    replace the image nor refresh it. Transitions to "stale" / "missing"
    are logged as warnings, back to "ok" as info.

    State: an abstract ImageLinkStatus and the abstract latest image,
    updated every ``update_period`` by a periodic unrestricted update that
    decodes the latest buffered message (only the latest since the last
    update), and at initialization (LcmReceiver). The receiver does not
    pump the LCM: an LcmInterfaceSystem (or another system's
    HandleSubscriptions) does.
    """

    _STALE_CONSEQUENCE = "no data, the controller holds until images resume"
    _MISSING_CONSEQUENCE = (
        "no data, the controller holds; is the camera publisher running on "
        "this channel?"
    )

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        width: int,
        height: int,
        image_timeout: float,
        update_period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM the images arrive on.
            channel: The image channel.
            width, height: The camera's configured size [pixels]: images
                of another size are ignored; the no-data image has it.
            image_timeout: An image older than this is stale, s (> 0).
            update_period: Period of the buffer-to-state copy and the
                freshness check, s (> 0).

        Raises:
            HardwareConfigError: for a timeout or period that is not a
                finite number > 0, or a size that is not positive.
        """
        owner = "LcmDepthImageReceiver"
        CheckHardwareArguments(
            owner, image_timeout=image_timeout, update_period=update_period
        )
        if not (width > 0 and height > 0):
            raise HardwareConfigError(
                f"{owner}: the image size must be positive, got "
                f"{width}x{height}."
            )
        width, height = int(width), int(height)
        super().__init__(
            MakeDepthImageReader(
                lcm, channel=channel, width=width, height=height
            ),
            link=ImageLinkStatus(timeout=float(image_timeout)),
            update_period=update_period,
            pump=False,
        )
        self._no_data = ImageDepth32F(width, height, 0.0)
        self._image_index = self.DeclareAbstractState(
            AbstractValue.Make(self._no_data)
        )
        self._image_output_port = self.DeclareAbstractOutputPort(
            "depth_image",
            alloc=lambda: AbstractValue.Make(ImageDepth32F()),
            calc=self._CalcImage,
            prerequisites_of_calc={
                self.link_ticket(),
                self.abstract_state_ticket(self._image_index),
            },
        )
        self._DeclareStatusOutputPort()

    def get_depth_image_output_port(self) -> OutputPort:
        return self._image_output_port

    def _CalcImage(self, context: Context, output: AbstractValue) -> None:
        if self._Link(context).flag == "ok":
            output.set_value(
                context.get_abstract_state(self._image_index).get_value()
            )
        else:
            output.set_value(self._no_data)

    def _Accept(
        self, state: State, link: ImageLinkStatus, value: DecodedDepthImage
    ) -> ImageLinkStatus:
        state.get_mutable_abstract_state(self._image_index).set_value(
            value.image
        )
        return dataclasses.replace(link, image_utime=value.utime)
