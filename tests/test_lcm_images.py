"""Tests for drake_shapeservo.hardware.image_decoding over real LCM (memq://).

Messages come from three independent encoders: the Python
``lcmt_image_array`` built by hand here (numpy bytes, Python zlib), Drake's
own ImageToLcmImageArrayT (C++), and the RealSense publisher's
DepthFrameToImageArray. The reference decoder is Drake's
LcmImageArrayToImages where it is right (compressed float32, uint16), and
the source pixels otherwise.
"""

import logging
import time
import zlib

import numpy as np
import pytest
from drake import lcmt_image, lcmt_image_array
from drake_image_encoding import DrakeEncodedDepth
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import (
    LcmInterfaceSystem,
    LcmSubscriberSystem,
)
from pydrake.systems.sensors import (
    ImageDepth16U,
    ImageDepth32F,
    LcmImageArrayToImages,
    PixelType,
)

from drake_shapeservo.hardware.image_decoding import (
    DecodeLcmImageArray,
    DepthImageFromLcmImage,
    DepthImageFromLcmImageArray,
    LcmDepthImageReceiver,
    LcmImageError,
)
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import lcmt_ur_status
from drake_shapeservo.hardware.realsense import DepthFrameToImageArray
from drake_shapeservo.hardware.ur_messages import UR_STATUS_PERIOD

_CHANNEL = "TEST_DEPTH"
_W, _H = 32, 24


def _Depth32(seed=0, *, width=_W, height=_H):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.1, 2.0, size=(height, width)).astype(np.float32)
    # Drake's depth conventions: +inf too far, 0 too close / no data.
    depth.flat[0:3] = np.inf
    depth.flat[3:6] = 0.0
    return depth


def _Depth16(seed=0, *, width=_W, height=_H):
    rng = np.random.default_rng(seed)
    depth = rng.integers(1, 65535, size=(height, width), dtype=np.uint16)
    depth.flat[0:3] = 0
    depth.flat[3:6] = 65535
    return depth


def _Image(
    pixels,
    *,
    compress,
    bigendian=False,
    padding=0,
    pixel_format=lcmt_image.PIXEL_FORMAT_DEPTH,
    channel_type=None,
):
    """An lcmt_image of pixels (h, w), built independently of the dut."""
    height, width = pixels.shape
    order = ">" if bigendian else "<"
    pixels = pixels.astype(pixels.dtype.newbyteorder(order))
    row_bytes = width * pixels.dtype.itemsize
    rows = np.zeros((height, row_bytes + padding), dtype=np.uint8)
    rows[:, :row_bytes] = pixels.view(np.uint8).reshape(height, row_bytes)
    rows[:, row_bytes:] = 0xA5  # Padding the decoder must skip.
    raw = rows.tobytes()
    image = lcmt_image()
    image.header.frame_name = "camera0"
    image.width, image.height = width, height
    image.row_stride = row_bytes + padding
    image.bigendian = bigendian
    image.pixel_format = pixel_format
    if channel_type is None:
        channel_type = {
            "f": lcmt_image.CHANNEL_TYPE_FLOAT32,
            "u": lcmt_image.CHANNEL_TYPE_UINT16,
        }[pixels.dtype.kind]
    image.channel_type = channel_type
    if compress:
        image.compression_method = lcmt_image.COMPRESSION_METHOD_ZLIB
        image.data = zlib.compress(raw)
    else:
        image.compression_method = lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
        image.data = raw
    image.size = len(image.data)
    return image


def _Array(*images, utime=1234):
    message = lcmt_image_array()
    message.header.utime = utime
    message.images = list(images)
    message.num_images = len(images)
    return message


def _Bits(array):
    """float32 pixels as their bit patterns (so that NaN == NaN)."""
    return np.ascontiguousarray(array, dtype=np.float32).view(np.uint32)


def _Metres(depth_mm):
    """Drake's uint16 depth convention, computed independently."""
    expected = depth_mm.astype(np.float32) / np.float32(1000.0)
    expected[depth_mm == 65535] = np.inf
    return expected


def _DrakeEncode(image, *, do_compress):
    """The bytes Drake's own ImageToLcmImageArrayT sends for image."""
    return DrakeEncodedDepth(image, do_compress=do_compress)


def _DrakeDecode(data):
    """Drake's LcmSubscriberSystem + LcmImageArrayToImages (only ever fed
    valid lcmt_image_array bytes: anything else aborts the process)."""
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    subscriber = builder.AddSystem(
        LcmSubscriberSystem.Make(
            channel=_CHANNEL,
            lcm_type=lcmt_image_array,
            lcm=lcm,
            use_cpp_serializer=True,
        )
    )
    to_images = builder.AddSystem(LcmImageArrayToImages())
    builder.Connect(
        subscriber.get_output_port(), to_images.image_array_t_input_port()
    )
    simulator = Simulator(builder.Build())
    lcm.Publish(channel=_CHANNEL, buffer=data)
    simulator.AdvanceTo(0.01)
    context = to_images.GetMyContextFromRoot(simulator.get_context())
    return np.array(to_images.depth_image_output_port().Eval(context).data)


def _Decode(data, **kwargs):
    return DepthImageFromLcmImageArray(DecodeLcmImageArray(data), **kwargs)


# The pure decoder.


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("bigendian", [False, True])
def test_float32_round_trip(compress, bigendian):
    depth = _Depth32(1)
    depth[2, 0] = np.nan
    message = _Array(_Image(depth, compress=compress, bigendian=bigendian))
    dut = _Decode(message.encode(), width=_W, height=_H)
    assert (dut.width(), dut.height()) == (_W, _H)
    np.testing.assert_array_equal(_Bits(dut.data[:, :, 0]), _Bits(depth))


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("bigendian", [False, True])
def test_uint16_millimetres(compress, bigendian):
    depth = _Depth16(2)
    message = _Array(_Image(depth, compress=compress, bigendian=bigendian))
    dut = _Decode(message.encode())
    np.testing.assert_array_equal(dut.data[:, :, 0], _Metres(depth))
    assert np.all(dut.data.flat[0:3] == 0.0)
    assert np.all(np.isposinf(dut.data.flat[3:6]))


@settings(max_examples=40, deadline=None)
@given(
    width=st.integers(1, 9),
    height=st.integers(1, 7),
    padding=st.integers(0, 7),
    compress=st.booleans(),
    bigendian=st.booleans(),
    uint16=st.booleans(),
    unpadded_last_row=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_layouts(
    width, height, padding, compress, bigendian, uint16, unpadded_last_row, seed
):
    if uint16:
        depth = _Depth16(seed, width=width, height=height)
        expected = _Metres(depth)
    else:
        depth = _Depth32(seed, width=width, height=height)
        expected = depth
    image = _Image(
        depth, compress=compress, bigendian=bigendian, padding=padding
    )
    if unpadded_last_row and padding and not compress:
        image.data = image.data[:-padding]
        image.size = len(image.data)
    dut = DepthImageFromLcmImage(image)
    assert (dut.width(), dut.height()) == (width, height)
    np.testing.assert_array_equal(_Bits(dut.data[:, :, 0]), _Bits(expected))


def test_first_depth_image_of_several():
    colour = _Image(
        np.zeros((_H, 4 * _W), dtype=np.uint8).view(np.uint16),
        compress=False,
        pixel_format=lcmt_image.PIXEL_FORMAT_RGBA,
        channel_type=lcmt_image.CHANNEL_TYPE_UINT8,
    )
    first, second = _Depth32(3), _Depth32(4)
    message = _Array(
        colour,
        _Image(first, compress=True),
        _Image(second, compress=False),
    )
    dut = _Decode(message.encode(), width=_W, height=_H)
    np.testing.assert_array_equal(dut.data[:, :, 0], first)


@pytest.mark.parametrize(
    "image, kind",
    [
        (_Depth32(5), PixelType.kDepth32F),
        (_Depth16(6), PixelType.kDepth16U),
    ],
)
@pytest.mark.parametrize("do_compress", [True, False])
def test_drake_encoder(image, kind, do_compress):
    if kind == PixelType.kDepth32F:
        source = ImageDepth32F(_W, _H)
        expected = image
    else:
        source = ImageDepth16U(_W, _H)
        expected = _Metres(image)
    source.mutable_data[:, :, 0] = image
    data = _DrakeEncode(source, do_compress=do_compress)
    dut = _Decode(data, width=_W, height=_H)
    np.testing.assert_array_equal(dut.data[:, :, 0], expected)
    drake_decoded = _DrakeDecode(data)
    if not do_compress:
        # Drake 1.51.1 copies only width*height bytes of an uncompressed
        # depth image (half a uint16 one, a quarter of a float32 one): the
        # reason for lcm_images. When it is fixed, this (and the xfail
        # tests in test_lcmtypes and test_realsense) will say so.
        assert not np.array_equal(drake_decoded[:, :, 0], expected)
        np.testing.assert_array_equal(
            _Bits(dut.data[: _H // 4]), _Bits(drake_decoded[: _H // 4])
        )
    else:
        np.testing.assert_array_equal(_Bits(dut.data), _Bits(drake_decoded))


@pytest.mark.parametrize("compress", [True, False])
def test_realsense_frames(compress):
    depth_z16 = _Depth16(7)
    depth_z16[depth_z16 == 65535] = 0
    message = DepthFrameToImageArray(
        depth_z16, depth_scale=0.0001, utime=5, compress=compress
    )
    dut = _Decode(message.encode(), width=_W, height=_H)
    expected = (depth_z16.astype(np.float64) * 0.0001).astype(np.float32)
    np.testing.assert_array_equal(dut.data[:, :, 0], expected)


def _Rgba():
    return _Image(
        np.zeros((_H, 2 * _W), dtype=np.uint16),
        compress=False,
        pixel_format=lcmt_image.PIXEL_FORMAT_RGBA,
        channel_type=lcmt_image.CHANNEL_TYPE_UINT8,
    )


def _Modified(**fields):
    image = _Image(_Depth32(8), compress=False)
    for name, value in fields.items():
        setattr(image, name, value)
    image.size = len(image.data)
    return _Array(image).encode()


@pytest.mark.parametrize(
    "data, match",
    [
        (lcmt_ur_status().encode(), "not an lcmt_image_array"),
        (b"", "not an lcmt_image_array"),
        (_Array(_Rgba()).encode(), "no depth image .*RGBA"),
        (_Array().encode(), "no depth image .*empty"),
        (
            _Modified(channel_type=lcmt_image.CHANNEL_TYPE_FLOAT64),
            "channel type FLOAT64",
        ),
        (
            _Modified(compression_method=lcmt_image.COMPRESSION_METHOD_PNG),
            "compression PNG",
        ),
        (_Modified(width=_W + 1), f"{_W + 1}x{_H} .* configured as"),
        (_Modified(row_stride=4 * _W - 1), "row_stride"),
        (
            _Modified(data=_Image(_Depth32(8), compress=False).data[:-4]),
            "bytes of pixels",
        ),
        (
            _Modified(
                compression_method=lcmt_image.COMPRESSION_METHOD_ZLIB,
                data=b"not zlib",
            ),
            "do not decompress",
        ),
        (
            _Modified(
                compression_method=lcmt_image.COMPRESSION_METHOD_ZLIB,
                data=zlib.compress(bytes(4 * _W * _H + 1)),
            ),
            "more than",
        ),
    ],
)
def test_unusable_messages_raise(data, match):
    with pytest.raises(LcmImageError, match=match):
        _Decode(data, width=_W, height=_H)


@settings(max_examples=60, deadline=None)
@given(
    cut=st.floats(0.0, 1.0, exclude_max=True),
    compress=st.booleans(),
)
def test_truncated_bytes_raise(cut, compress):
    data = _Array(_Image(_Depth32(9), compress=compress)).encode()
    with pytest.raises(LcmImageError, match="lcmt_image_array"):
        DecodeLcmImageArray(data[: int(cut * len(data))])


# The receiver system, over memq://.


class _Rig:
    """An LcmDepthImageReceiver pumped by an LcmInterfaceSystem."""

    def __init__(self, *, image_timeout=0.5):
        self.lcm = DrakeLcm("memq://")
        builder = DiagramBuilder()
        builder.AddSystem(LcmInterfaceSystem(self.lcm))
        self.dut = builder.AddSystem(
            LcmDepthImageReceiver(
                self.lcm,
                channel=_CHANNEL,
                width=_W,
                height=_H,
                image_timeout=image_timeout,
            )
        )
        self.simulator = Simulator(builder.Build())
        self.root = self.simulator.get_mutable_context()
        self.context = self.dut.GetMyContextFromRoot(self.root)

    def Publish(self, data):
        self.lcm.Publish(channel=_CHANNEL, buffer=data)
        # Deliver, then let the receiver's update copy it into the state.
        self.lcm.HandleSubscriptions(timeout_millis=0)
        self.Advance()

    def Advance(self, cycles=2):
        self.simulator.AdvanceTo(
            self.root.get_time() + cycles * UR_STATUS_PERIOD
        )

    def Image(self):
        return self.dut.get_depth_image_output_port().Eval(self.context)

    def Link(self):
        return self.dut.get_status_output_port().Eval(self.context)


def _AssertNoData(image):
    assert (image.width(), image.height()) == (_W, _H)
    np.testing.assert_array_equal(image.data, np.zeros((_H, _W, 1)))


def test_receiver_ports_and_no_data_before_the_first_image():
    rig = _Rig()
    dut = rig.dut
    assert dut.num_input_ports() == 0
    assert [
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    ] == ["depth_image", "status"]
    _AssertNoData(rig.Image())
    rig.simulator.Initialize()
    rig.Advance()
    _AssertNoData(rig.Image())
    assert rig.Link().flag == "waiting"


@pytest.mark.parametrize(
    "make, expected",
    [
        (lambda: _Image(_Depth32(10), compress=True), _Depth32(10)),
        (lambda: _Image(_Depth32(11), compress=False), _Depth32(11)),
        (lambda: _Image(_Depth16(12), compress=False), _Metres(_Depth16(12))),
    ],
    ids=["float32_zlib", "float32_raw", "uint16_mm"],
)
def test_receiver_round_trips(make, expected):
    rig = _Rig()
    rig.simulator.Initialize()
    rig.Publish(_Array(make(), utime=777).encode())
    np.testing.assert_array_equal(rig.Image().data[:, :, 0], expected)
    link = rig.Link()
    assert link.flag == "ok" and link.message_count == 1
    assert link.rejected_count == 0 and link.image_utime == 777


def test_receiver_drake_encoded_uncompressed():
    rig = _Rig()
    rig.simulator.Initialize()
    depth = _Depth32(13)
    source = ImageDepth32F(_W, _H)
    source.mutable_data[:, :, 0] = depth
    rig.Publish(_DrakeEncode(source, do_compress=False))
    np.testing.assert_array_equal(rig.Image().data[:, :, 0], depth)


def test_receiver_ignores_and_logs_what_it_cannot_use(caplog):
    rig = _Rig()
    rig.simulator.Initialize()
    good = _Depth32(14)
    rig.Publish(_Array(_Image(good, compress=True)).encode())
    valid = _Array(_Image(_Depth32(15), compress=False)).encode()
    bad = [
        (lcmt_ur_status().encode(), "not an lcmt_image_array"),
        (valid[: len(valid) // 2], "truncated or malformed"),
        (valid[:-1], "truncated or malformed"),
        (_Array(_Rgba()).encode(), "no depth image"),
        (
            _Array(
                _Image(_Depth32(16, width=8, height=6), compress=True)
            ).encode(),
            "configured as",
        ),
    ]
    for count, (data, reason) in enumerate(bad, start=1):
        with caplog.at_level(logging.WARNING):
            caplog.clear()
            rig.Publish(data)
        link = rig.Link()
        assert link.rejected_count == count
        assert reason in link.last_rejection
        assert f"ignoring a message on {_CHANNEL} ({count} so far)" in (
            caplog.text
        )
        assert reason in caplog.text
        # The last usable image stays, still fresh.
        assert link.flag == "ok" and link.message_count == 1
        np.testing.assert_array_equal(rig.Image().data[:, :, 0], good)
    # A repeat of the same problem is not logged again at once.
    with caplog.at_level(logging.WARNING):
        caplog.clear()
        rig.Publish(bad[-1][0])
    assert rig.Link().rejected_count == len(bad) + 1
    assert "ignoring" not in caplog.text
    # And good images keep coming through.
    again = _Depth32(17)
    rig.Publish(_Array(_Image(again, compress=False)).encode())
    np.testing.assert_array_equal(rig.Image().data[:, :, 0], again)
    assert rig.Link().message_count == 2


@pytest.mark.parametrize("width, height", [(_W + 1, _H), (_W, _H - 1), (1, 1)])
def test_receiver_wrong_sized_images_are_no_data(width, height):
    # A camera streaming at another size than configured: never passed on
    # (the intrinsics would not match), the port stays no data.
    rig = _Rig()
    rig.simulator.Initialize()
    depth = _Depth32(20, width=width, height=height)
    rig.Publish(_Array(_Image(depth, compress=True)).encode())
    link = rig.Link()
    assert link.flag == "waiting" and link.message_count == 0
    assert link.rejected_count == 1 and "configured as" in link.last_rejection
    _AssertNoData(rig.Image())


def test_receiver_colour_only_stream_is_missing(caplog):
    rig = _Rig(image_timeout=0.05)
    rig.simulator.Initialize()
    rig.Publish(_Array(_Rgba()).encode())
    time.sleep(0.1)
    with caplog.at_level(logging.WARNING):
        rig.Advance()
    assert rig.Link().flag == "missing"
    _AssertNoData(rig.Image())
    assert "1 messages on it ignored; the last: the lcmt_image_array" in (
        caplog.text
    )


def test_receiver_stale_then_fresh(caplog):
    rig = _Rig(image_timeout=0.05)
    rig.simulator.Initialize()
    first = _Depth32(18)
    rig.Publish(_Array(_Image(first, compress=True)).encode())
    np.testing.assert_array_equal(rig.Image().data[:, :, 0], first)
    time.sleep(0.1)
    with caplog.at_level(logging.INFO):
        rig.Advance()
        assert rig.Link().flag == "stale"
        _AssertNoData(rig.Image())
        # Unusable bytes do not refresh the stream.
        rig.Publish(lcmt_ur_status().encode())
        assert rig.Link().flag == "stale"
        _AssertNoData(rig.Image())
        second = _Depth32(19)
        rig.Publish(_Array(_Image(second, compress=False)).encode())
    assert rig.Link().flag == "ok"
    np.testing.assert_array_equal(rig.Image().data[:, :, 0], second)
    assert "no depth image on TEST_DEPTH for" in caplog.text
    assert "fresh again" in caplog.text


def test_receiver_arguments_checked():
    lcm = DrakeLcm("memq://")
    with pytest.raises(ValueError, match="image_timeout"):
        LcmDepthImageReceiver(
            lcm, channel="X", width=32, height=24, image_timeout=0.0
        )
    with pytest.raises(ValueError, match="update_period"):
        LcmDepthImageReceiver(
            lcm,
            channel="X",
            width=32,
            height=24,
            image_timeout=0.1,
            update_period=-1.0,
        )
    with pytest.raises(ValueError, match="32x0"):
        LcmDepthImageReceiver(
            lcm, channel="X", width=32, height=0, image_timeout=0.1
        )
