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
import logging
import zlib

import numpy as np
from drake import lcmt_image, lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import (
    Context,
    EventStatus,
    LeafSystem,
    OutputPort,
    State,
)
from pydrake.systems.sensors import (
    ConvertDepth16UTo32F,
    ImageDepth16U,
    ImageDepth32F,
)

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.ur_interface import UR_STATUS_PERIOD
from drake_shapeservo.hardware.ur_messages import (
    LatestLcmBytes,
    WallClockMicroseconds,
)

_logger = logging.getLogger(__name__)

# Every LCM message starts with its type's 8-byte fingerprint.
_IMAGE_ARRAY_FINGERPRINT = lcmt_image_array._get_packed_fingerprint()

# Log a repeated problem once, then every this many times (about every 4 s
# at 30 fps); a new kind of problem is logged at once.
_LOG_EVERY = 125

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
    if data[:8] != _IMAGE_ARRAY_FINGERPRINT:
        raise LcmImageError(
            f"{len(data)} bytes are not an lcmt_image_array (fingerprint "
            f"{data[:8].hex() or 'missing'}, expected "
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
    full = row_stride * height
    if image.compression_method == lcmt_image.COMPRESSION_METHOD_ZLIB:
        raw = _Inflate(bytes(image.data), full)
    elif (
        image.compression_method == lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    ):
        raw = bytes(image.data)
    else:
        raise LcmImageError(
            "unsupported depth compression "
            f"{_EnumName('COMPRESSION_METHOD_', image.compression_method)}; "
            "publish NOT_COMPRESSED or ZLIB."
        )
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
class ImageLinkStatus:
    """What the image receiver knows about the image stream.

    Attributes:
        flag: ``"waiting"`` (no image yet, started at most image_timeout
            ago), ``"missing"`` (no image yet, for longer), ``"ok"``
            (the latest image is at most image_timeout old) or ``"stale"``
            (older). Only ``"ok"`` passes the image through.
        receive_utime: Wall-clock time [µs since the Unix epoch] at which
            the latest image message was received here (0 before the
            first).
        start_utime: Wall-clock time [µs] of initialization (0 if the
            context was not initialized).
        message_count: Usable depth images received so far.
        rejected_count: Messages on the image channel ignored so far (wrong
            type, truncated, no or unsupported depth image, wrong size).
        last_rejection: Why the latest ignored message was ignored (""
            if none was).
        image_utime: ``header.utime`` of the latest usable image (the
            publisher's clock, µs).
        sequence: Callback count at the last look at the receive buffer.
    """

    flag: str = "waiting"
    receive_utime: int = 0
    start_utime: int = 0
    message_count: int = 0
    rejected_count: int = 0
    last_rejection: str = ""
    image_utime: int = 0
    sequence: int = 0


def _WithFlag(
    link: ImageLinkStatus,
    now: int,
    *,
    channel: str,
    image_timeout: float,
) -> ImageLinkStatus:
    """Returns ``link`` with its flag as of wall time ``now`` [µs], logging
    a change."""
    if link.message_count == 0:
        waited = (now - link.start_utime) * 1e-6
        flag = "waiting" if waited <= image_timeout else "missing"
    else:
        age = (now - link.receive_utime) * 1e-6
        flag = "ok" if age <= image_timeout else "stale"
    if flag == link.flag:
        return link
    if flag == "stale":
        _logger.warning(
            "no depth image on %s for %.3f s (> %.3f s): no data, the "
            "controller holds until images resume",
            channel,
            (now - link.receive_utime) * 1e-6,
            image_timeout,
        )
    elif flag == "missing":
        _logger.warning(
            "no depth image on %s within %.3f s of start (%d messages on "
            "it ignored%s): no data, the controller holds; is the camera "
            "publisher running on this channel?",
            channel,
            image_timeout,
            link.rejected_count,
            f"; the last: {link.last_rejection}" if link.last_rejection else "",
        )
    elif flag == "ok" and link.flag in ("stale", "missing"):
        _logger.info("depth images on %s are fresh again", channel)
    return dataclasses.replace(link, flag=flag)


def _CheckPositive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{owner}: {name} must be > 0 s, got {value}.")


def _CheckSize(owner: str, width: int, height: int) -> None:
    if not (width > 0 and height > 0):
        raise ValueError(
            f"{owner}: the image size must be positive, got {width}x{height}."
        )


class LcmDepthImageReceiver(LeafSystem):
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
    (the first, each new reason, then every 125th); they neither replace
    the image nor refresh it. Transitions to "stale" / "missing" are
    logged as warnings, back to "ok" as info.

    State: an abstract ImageLinkStatus and the abstract latest image,
    updated every ``update_period`` by a periodic unrestricted update that
    decodes the latest buffered message (only the latest since the last
    update), and at initialization. The LCM callback keeps only the latest
    raw bytes, their receive time and a count. The receiver does not pump
    the LCM: an LcmInterfaceSystem (or another system's
    HandleSubscriptions) does.
    """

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
            ValueError: for a non-positive timeout, period or size.
        """
        super().__init__()
        owner = "LcmDepthImageReceiver"
        _CheckPositive(
            owner, image_timeout=image_timeout, update_period=update_period
        )
        _CheckSize(owner, width, height)
        self._channel = channel
        self._width, self._height = int(width), int(height)
        self._image_timeout = float(image_timeout)
        self._no_data = ImageDepth32F(self._width, self._height, 0.0)
        self._latest = LatestLcmBytes()
        lcm.Subscribe(channel=channel, handler=self._latest)

        self._link_index = self.DeclareAbstractState(
            AbstractValue.Make(ImageLinkStatus())
        )
        self._image_index = self.DeclareAbstractState(
            AbstractValue.Make(self._no_data)
        )
        self._image_output_port = self.DeclareAbstractOutputPort(
            "depth_image",
            alloc=lambda: AbstractValue.Make(ImageDepth32F()),
            calc=self._CalcImage,
            prerequisites_of_calc={
                self.abstract_state_ticket(self._link_index),
                self.abstract_state_ticket(self._image_index),
            },
        )
        self._status_port = self.DeclareStateOutputPort(
            "status", self._link_index
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            update_period, 0.0, self._Update
        )

    def get_depth_image_output_port(self) -> OutputPort:
        return self._image_output_port

    def get_status_output_port(self) -> OutputPort:
        return self._status_port

    def _CalcImage(self, context: Context, output: AbstractValue) -> None:
        link = context.get_abstract_state(self._link_index).get_value()
        if link.flag == "ok":
            output.set_value(
                context.get_abstract_state(self._image_index).get_value()
            )
        else:
            output.set_value(self._no_data)

    def _Absorb(
        self, link: ImageLinkStatus, now: int
    ) -> tuple[ImageLinkStatus, ImageDepth32F | None]:
        """Returns (``link`` updated with the buffered message and the
        time ``now`` [µs], the new image or None)."""
        latest = self._latest
        image = None
        if latest.sequence != link.sequence:
            try:
                message = DecodeLcmImageArray(latest.data)
                image = DepthImageFromLcmImageArray(
                    message, width=self._width, height=self._height
                )
            except LcmImageError as e:
                reason = str(e)
                rejected = link.rejected_count + 1
                if rejected % _LOG_EVERY == 1 or reason != link.last_rejection:
                    _logger.warning(
                        "ignoring a message on %s (%d so far): %s",
                        self._channel,
                        rejected,
                        reason,
                    )
                link = dataclasses.replace(
                    link,
                    rejected_count=rejected,
                    last_rejection=reason,
                    sequence=latest.sequence,
                )
            else:
                link = dataclasses.replace(
                    link,
                    receive_utime=latest.receive_utime,
                    message_count=link.message_count + 1,
                    image_utime=int(message.header.utime),
                    sequence=latest.sequence,
                )
        link = _WithFlag(
            link,
            now,
            channel=self._channel,
            image_timeout=self._image_timeout,
        )
        return link, image

    def _Store(
        self, state: State, link: ImageLinkStatus, image: ImageDepth32F | None
    ) -> None:
        state.get_mutable_abstract_state(self._link_index).set_value(link)
        if image is not None:
            state.get_mutable_abstract_state(self._image_index).set_value(image)

    def _Initialize(self, context: Context, state: State) -> EventStatus:
        now = WallClockMicroseconds()
        link = context.get_abstract_state(self._link_index).get_value()
        link = dataclasses.replace(link, start_utime=now)
        self._Store(state, *self._Absorb(link, now))
        return EventStatus.Succeeded()

    def _Update(self, context: Context, state: State) -> EventStatus:
        link = context.get_abstract_state(self._link_index).get_value()
        new, image = self._Absorb(link, WallClockMicroseconds())
        if new == link:
            return EventStatus.DidNothing()
        self._Store(state, new, image)
        return EventStatus.Succeeded()
