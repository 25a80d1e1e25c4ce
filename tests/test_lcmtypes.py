"""Tests for the drake_ur_driver LCM types and hardware.ur_messages.

Fingerprints are checked against an independent implementation of the LCM
type-hash algorithm (LCM type specification, "Fingerprint computation") run
on the .lcm sources, and messages travel through real in-process LCM
(``memq://``) and Drake's LCM systems.
"""

import re
import struct

import drake
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import (
    LcmInterfaceSystem,
    LcmPublisherSystem,
    LcmSubscriberSystem,
)
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import (
    ImageDepth32F,
    ImageToLcmImageArrayT,
    LcmImageArrayToImages,
    PixelType,
)

from drake_shapeservo.hardware import ur_messages as lcm_messages
from drake_shapeservo.hardware.lcmtypes import regenerate
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.ur_messages import (
    DecodeUrCommand,
    DecodeUrStatus,
    MakeUrCommand,
    MakeUrStatus,
    UrMessageError,
    UrStatus,
    WallClockMicroseconds,
)
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS
from drake_shapeservo.scenario import HardwareConfig

# Captured from lcm-gen 1.5.3; a change means the wire format changed and
# the real driver will no longer accept or decode our messages.
UR_COMMAND_FINGERPRINT = 0x5D056DD6DB55B384
UR_STATUS_FINGERPRINT = 0x72BB68AA593DB257

_PRIMITIVES = {
    "int8_t",
    "int16_t",
    "int32_t",
    "int64_t",
    "byte",
    "float",
    "double",
    "string",
    "boolean",
}
_MASK = (1 << 64) - 1


def _HashUpdate(v: int, c: int) -> int:
    # The spec's int64 arithmetic: signed (arithmetic) right shift, signed
    # char addend, wrap modulo 2^64.
    signed_v = v - (1 << 64) if v >> 63 else v
    signed_c = c - 256 if c > 127 else c
    return (
        (((v << 8) & _MASK) ^ ((signed_v >> 55) & _MASK)) + signed_c
    ) & _MASK


def _HashString(v: int, s: str) -> int:
    v = _HashUpdate(v, len(s))
    for c in s.encode():
        v = _HashUpdate(v, c)
    return v


def _Fingerprint(members: list[tuple[str, str, list[tuple[int, str]]]]) -> int:
    """The packed fingerprint of a struct whose members are all primitive.

    members: (name, type, [(dim mode: 0 const / 1 variable, size text)]).
    """
    v = 0x12345678
    for name, type_name, dims in members:
        assert type_name in _PRIMITIVES, type_name
        v = _HashString(v, name)
        v = _HashString(v, type_name)
        v = _HashUpdate(v, len(dims))
        for mode, size in dims:
            v = _HashUpdate(v, mode)
            v = _HashString(v, size)
    return (((v << 1) & _MASK) + (v >> 63)) & _MASK


def _ParseLcm(text: str) -> list[tuple[str, str, list[tuple[int, str]]]]:
    """Members of the single struct in an .lcm source (our subset of LCM)."""
    text = re.sub(r"//[^\n]*", "", text)
    consts = dict(re.findall(r"const\s+\w+\s+(\w+)\s*=\s*(-?\w+)\s*;", text))
    body = re.sub(r"const[^;]*;", "", text.split("{", 1)[1].rsplit("}", 1)[0])
    members = []
    for statement in filter(None, (s.strip() for s in body.split(";"))):
        match = re.fullmatch(
            r"(\w+)\s+(\w+)\s*((?:\[\s*\w+\s*\]\s*)*)", statement
        )
        assert match, statement
        type_name, name, dims_text = match.groups()
        dims = []
        for size in re.findall(r"\[\s*(\w+)\s*\]", dims_text):
            # A dimension naming a constant is a fixed size; the hash uses the
            # constant's value. One naming a member is variable-length.
            if size.isdigit() or size in consts:
                dims.append((0, consts.get(size, size)))
            else:
                dims.append((1, size))
        members.append((name, type_name, dims))
    return members


@pytest.mark.parametrize(
    "lcm_type, source, expected",
    [
        (lcmt_ur_command, "lcmt_ur_command.lcm", UR_COMMAND_FINGERPRINT),
        (lcmt_ur_status, "lcmt_ur_status.lcm", UR_STATUS_FINGERPRINT),
    ],
)
def test_fingerprint_matches_lcm_source(lcm_type, source, expected):
    text = (regenerate.LCMTYPES_DIR / source).read_text()
    from_source = _Fingerprint(_ParseLcm(text))
    (dut,) = struct.unpack(">Q", lcm_type._get_packed_fingerprint())
    assert from_source == expected
    assert dut == expected


@pytest.mark.parametrize(
    "lcm_type",
    [drake.lcmt_iiwa_command, drake.lcmt_iiwa_status, drake.lcmt_quaternion],
)
def test_fingerprint_algorithm_on_drake_types(lcm_type):
    # Validates _Fingerprint itself on types with variable-length arrays,
    # reading the members from the generated class's metadata.
    members = []
    for name, type_name, dims in zip(
        lcm_type.__slots__,
        lcm_type.__typenames__,
        lcm_type.__dimensions__,
        strict=True,
    ):
        dims = [
            (1, d) if isinstance(d, str) else (0, str(d)) for d in dims or []
        ]
        members.append((name, type_name, dims))
    (expected,) = struct.unpack(">Q", lcm_type._get_packed_fingerprint())
    assert _Fingerprint(members) == expected


def test_sources_match_driver_layout():
    # Member order, names and types of the public drake-ur-driver messages.
    command = _ParseLcm(
        (regenerate.LCMTYPES_DIR / "lcmt_ur_command.lcm").read_text()
    )
    six = [(0, "6")]
    assert command == [
        ("utime", "int64_t", []),
        ("joint_position", "double", six),
        ("joint_velocity", "double", six),
        ("tcp_pose", "double", six),
        ("tcp_velocity", "double", six),
        ("control_mode_expected", "int8_t", []),
    ]
    status = _ParseLcm(
        (regenerate.LCMTYPES_DIR / "lcmt_ur_status.lcm").read_text()
    )
    assert [m[0] for m in status] == list(lcmt_ur_status.__slots__)
    assert status[-2:] == [
        ("robot_mode", "int32_t", []),
        ("robot_utime", "int64_t", []),
    ]
    assert (lcmt_ur_command.kStatusOnly, lcmt_ur_command.kPosition) == (0, 2)
    assert (lcmt_ur_status.kDisconnected, lcmt_ur_status.kRunning) == (0, 7)
    assert lcmt_ur_status.kUpdatingFirmware == 8


def test_regenerated_bindings_are_identical():
    try:
        lcm_gen = regenerate.FindLcmGen()
    except regenerate.LcmGenNotFoundError as e:
        pytest.skip(str(e))
    dut = regenerate.DiffGeneratedLcmTypes(lcm_gen=lcm_gen)
    assert dut == [], (
        "committed bindings differ from lcm-gen's output; run "
        "python -m drake_shapeservo.hardware.lcmtypes.regenerate"
    )


_doubles = st.floats(allow_nan=False, width=64)
_six = st.lists(_doubles, min_size=6, max_size=6)
_int64 = st.integers(-(2**63), 2**63 - 1)


@settings(max_examples=50, deadline=None)
@given(
    utime=_int64,
    arrays=st.lists(_six, min_size=4, max_size=4),
    mode=st.integers(-128, 127),
)
def test_command_round_trip(utime, arrays, mode):
    message = lcmt_ur_command()
    message.utime = utime
    message.joint_position, message.joint_velocity = arrays[0], arrays[1]
    message.tcp_pose, message.tcp_velocity = arrays[2], arrays[3]
    message.control_mode_expected = mode
    data = message.encode()
    # 8 fingerprint + 8 utime + 4 * 6 * 8 doubles + 1 mode.
    assert len(data) == 8 + 8 + 4 * 48 + 1
    dut = lcmt_ur_command.decode(data)
    assert dut.utime == utime
    assert list(dut.joint_position) == arrays[0]
    assert list(dut.joint_velocity) == arrays[1]
    assert list(dut.tcp_pose) == arrays[2]
    assert list(dut.tcp_velocity) == arrays[3]
    assert dut.control_mode_expected == mode


@settings(max_examples=50, deadline=None)
@given(
    utime=_int64,
    robot_utime=_int64,
    robot_mode=st.integers(-(2**31), 2**31 - 1),
    arrays=st.lists(_six, min_size=12, max_size=12),
)
def test_status_round_trip(utime, robot_utime, robot_mode, arrays):
    message = lcmt_ur_status()
    message.utime, message.robot_utime = utime, robot_utime
    message.robot_mode = robot_mode
    names = lcmt_ur_status.__slots__[1:13]
    for name, values in zip(names, arrays, strict=True):
        setattr(message, name, values)
    data = message.encode()
    assert len(data) == 8 + 8 + 12 * 48 + 4 + 8
    dut = DecodeUrStatus(data)
    assert (dut.utime, dut.robot_utime) == (utime, robot_utime)
    assert dut.robot_mode == robot_mode
    for name, values in zip(names, arrays, strict=True):
        np.testing.assert_array_equal(getattr(dut, name), values)
    # And back through MakeUrStatus to the same bytes.
    assert MakeUrStatus(dut).encode() == data


def test_decode_wrong_type_raises():
    command_bytes = MakeUrCommand(q=np.zeros(6), utime=1).encode()
    with pytest.raises(ValueError, match="Decode error"):
        lcmt_ur_status.decode(command_bytes)
    with pytest.raises(ValueError, match="Decode error"):
        lcmt_ur_command.decode(lcmt_ur_status().encode())
    with pytest.raises(
        UrMessageError,
        match=r"not an lcmt_ur_status .*; check that the channel carries "
        r"drake_ur_driver\.lcmt_ur_status built from the same \.lcm "
        r"definition\.$",
    ):
        DecodeUrStatus(command_bytes)
    truncated = lcmt_ur_status().encode()[:-3]
    with pytest.raises(UrMessageError, match="not an lcmt_ur_status"):
        DecodeUrStatus(truncated)
    assert issubclass(UrMessageError, ValueError)
    with pytest.raises(UrMessageError, match="not an lcmt_ur_command"):
        DecodeUrCommand(lcmt_ur_status().encode())
    with pytest.raises(UrMessageError, match="not an lcmt_ur_command"):
        DecodeUrCommand(command_bytes[:-1])
    dut = DecodeUrCommand(command_bytes)
    assert dut.control_mode_expected == lcmt_ur_command.kPosition


def test_message_sizes_are_the_ur3_joint_count():
    # The wire format's DOF (fixed by the driver's .lcm) and the arm model
    # agree, so UR3_NUM_JOINTS is the one joint count the hardware uses.
    assert lcmt_ur_command.DOF == lcmt_ur_status.DOF == UR3_NUM_JOINTS
    assert round(1.0 / lcm_messages.UR_STATUS_PERIOD) == 125


def test_default_channels_are_the_drivers():
    # drake-ur-driver's own defaults, so that a scenario without a hardware
    # section talks to a driver started without channel flags.
    hardware = HardwareConfig()
    assert hardware.command_channel == "UR_ROBOT_COMMAND"
    assert hardware.status_channel == "UR_ROBOT_STATUS"


def test_make_ur_command_utime_range():
    # The whole int64 range, both ends included.
    for utime in (-(2**63), 2**63 - 1, 0):
        assert MakeUrCommand(q=np.zeros(6), utime=utime).utime == utime


def test_decoded_status_is_read_only():
    dut = DecodeUrStatus(lcmt_ur_status().encode())
    for name in lcmt_ur_status.__slots__[1:13]:
        array = getattr(dut, name)
        assert array.dtype == np.float64 and array.shape == (6,)
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0


def test_make_ur_status_rejects_wrong_shapes():
    zeros = {name: np.zeros(6) for name in lcmt_ur_status.__slots__[1:13]}
    zeros["tcp_force"] = np.zeros(3)
    status = UrStatus(utime=0, robot_utime=0, robot_mode=7, **zeros)
    with pytest.raises(
        UrMessageError,
        match=r"^UrStatus\.tcp_force must have shape \(6,\), got \(3,\)\.$",
    ):
        MakeUrStatus(status)


def test_make_ur_command():
    q = np.linspace(-1.0, 1.0, 6)
    dut = MakeUrCommand(q=q, utime=123456789)
    assert dut.utime == 123456789
    assert dut.control_mode_expected == lcmt_ur_command.kPosition == 2
    np.testing.assert_array_equal(dut.joint_position, q)
    np.testing.assert_array_equal(dut.joint_velocity, np.zeros(6))
    np.testing.assert_array_equal(dut.tcp_pose, np.zeros(6))
    v = np.arange(6.0)
    dut = MakeUrCommand(q=q, v=v, utime=5, mode=lcmt_ur_command.kVelocity)
    np.testing.assert_array_equal(dut.joint_velocity, v)
    assert dut.control_mode_expected == 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(q=np.zeros(5), utime=0), r"^q must have shape \(6,\)"),
        (
            dict(q=[0, 0, 0, np.nan, 0, 0], utime=0),
            r"^q must be finite, .* forward a NaN or inf straight to the "
            r"arm\.$",
        ),
        (dict(q=[0, None, 0, 0, 0, 0], utime=0), "^q must be finite"),
        (dict(q=np.zeros(6), utime=0.5), "integer number of microseconds"),
        (dict(q=np.zeros(6), utime=2**63), "int64"),
        (dict(q=np.zeros(6), utime=-(2**63) - 1), "int64"),
        (
            dict(q=np.zeros(6), utime=0, mode=3),
            r"not a joint-space .* fill an lcmt_ur_command directly\.$",
        ),
        (
            dict(q=np.zeros(6), utime=0, mode=1),
            r"^mode kVelocity sends joint_velocity to the arm; pass v\.$",
        ),
        (
            dict(q=np.zeros(6), v=[np.inf] * 6, utime=0, mode=1),
            "^v must be finite",
        ),
        (dict(q=np.zeros(6), v=np.zeros(2), utime=0), r"^v must have shape"),
    ],
)
def test_make_ur_command_rejects(kwargs, match):
    with pytest.raises(UrMessageError, match=match):
        MakeUrCommand(**kwargs)


def test_status_mode_names():
    zeros = {name: np.zeros(6) for name in lcmt_ur_status.__slots__[1:13]}
    running = UrStatus(utime=0, robot_utime=0, robot_mode=7, **zeros)
    assert running.is_running and running.robot_mode_name == "RUNNING"
    none = UrStatus(utime=0, robot_utime=0, robot_mode=-1, **zeros)
    assert not none.is_running and none.robot_mode_name == "NO_CONTROLLER"
    odd = UrStatus(utime=0, robot_utime=0, robot_mode=42, **zeros)
    assert odd.robot_mode_name == "UNKNOWN(42)"
    constants = {
        value: name
        for name, value in vars(lcmt_ur_status).items()
        if name.startswith("k")
    }
    assert len(constants) == 9
    for value in constants:
        assert value in lcm_messages.UR_ROBOT_MODE_NAMES


def test_wall_clock_microseconds(monkeypatch):
    # Against time.time() itself, faked, so nothing here depends on timing.
    monkeypatch.setattr(
        lcm_messages.time, "time_ns", lambda: 1_700_000_000_123_456_789
    )
    assert WallClockMicroseconds() == 1_700_000_000_123_456
    monkeypatch.undo()
    dut = WallClockMicroseconds()
    assert isinstance(dut, int)
    # Microseconds, not seconds or nanoseconds: after 2020 and before 2100.
    assert 1.58e15 < dut < 4.1e15


def test_memq_publish_subscribe():
    lcm = DrakeLcm("memq://")
    received = []
    lcm.Subscribe(
        channel=HardwareConfig.command_channel,
        handler=lambda data: received.append(lcmt_ur_command.decode(data)),
    )
    q = np.array([0.1, -1.2, 1.3, -0.4, 0.5, 0.6])
    utime = WallClockMicroseconds()
    lcm.Publish(
        channel=HardwareConfig.command_channel,
        buffer=MakeUrCommand(q=q, utime=utime).encode(),
    )
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1
    (dut,) = received
    assert dut.utime == utime
    np.testing.assert_array_equal(dut.joint_position, q)


def test_lcm_systems_carry_python_types():
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    sub = builder.AddNamedSystem(
        "status_subscriber",
        LcmSubscriberSystem.Make(
            channel=HardwareConfig.status_channel,
            lcm_type=lcmt_ur_status,
            lcm=lcm,
        ),
    )
    zeros = {name: np.zeros(6) for name in lcmt_ur_status.__slots__[1:13]}
    zeros["joint_position"] = np.arange(6.0) * 0.25
    status = UrStatus(utime=11, robot_utime=22, robot_mode=7, **zeros)
    source = builder.AddSystem(
        ConstantValueSource(
            AbstractValue.Make(MakeUrCommand(q=np.ones(6), utime=33))
        )
    )
    pub = builder.AddNamedSystem(
        "command_publisher",
        LcmPublisherSystem.Make(
            channel=HardwareConfig.command_channel,
            lcm_type=lcmt_ur_command,
            lcm=lcm,
            publish_period=lcm_messages.UR_STATUS_PERIOD,
        ),
    )
    builder.Connect(source.get_output_port(), pub.get_input_port())
    diagram = builder.Build()
    commands = []
    lcm.Subscribe(
        channel=HardwareConfig.command_channel,
        handler=lambda data: commands.append(lcmt_ur_command.decode(data)),
    )
    lcm.Publish(
        channel=HardwareConfig.status_channel,
        buffer=MakeUrStatus(status).encode(),
    )
    simulator = Simulator(diagram)
    # LcmInterfaceSystem handles subscriptions in its update event.
    simulator.AdvanceTo(0.02)
    context = sub.GetMyContextFromRoot(simulator.get_context())
    dut = DecodeUrStatus(sub.get_output_port().Eval(context))
    assert (dut.utime, dut.robot_utime, dut.robot_mode) == (11, 22, 7)
    np.testing.assert_array_equal(dut.joint_position, np.arange(6.0) * 0.25)
    assert len(commands) >= 2
    assert commands[0].utime == 33
    np.testing.assert_array_equal(commands[0].joint_position, np.ones(6))


def _DepthRoundTrip(depth: np.ndarray, *, do_compress: bool):
    """Sends depth: ImageToLcmImageArrayT -> LCM -> LcmImageArrayToImages.

    Returns (the received ImageDepth32F's pixels (h, w, 1), the raw message).
    """
    height, width = depth.shape
    image = ImageDepth32F(width, height)
    image.mutable_data[:, :, 0] = depth
    lcm = DrakeLcm("memq://")
    raw = []
    lcm.Subscribe(channel="DEPTH_IMAGE", handler=raw.append)

    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(image)))
    to_lcm = builder.AddSystem(ImageToLcmImageArrayT(do_compress=do_compress))
    port = to_lcm.DeclareImageInputPort[PixelType.kDepth32F]("camera0")
    builder.Connect(source.get_output_port(), port)
    # The encoder's output is a C++ lcmt_image_array; the C++ serializer
    # publishes it without crossing into Python.
    pub = builder.AddSystem(
        LcmPublisherSystem.Make(
            channel="DEPTH_IMAGE",
            lcm_type=drake.lcmt_image_array,
            lcm=lcm,
            use_cpp_serializer=True,
        )
    )
    builder.Connect(
        to_lcm.image_array_t_msg_output_port(), pub.get_input_port()
    )
    sender = builder.Build()
    sender.ForcedPublish(sender.CreateDefaultContext())
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1

    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    sub = builder.AddSystem(
        LcmSubscriberSystem.Make(
            channel="DEPTH_IMAGE",
            lcm_type=drake.lcmt_image_array,
            lcm=lcm,
            use_cpp_serializer=True,
        )
    )
    from_lcm = builder.AddSystem(LcmImageArrayToImages())
    builder.Connect(sub.get_output_port(), from_lcm.image_array_t_input_port())
    receiver = builder.Build()
    simulator = Simulator(receiver)
    lcm.Publish(channel="DEPTH_IMAGE", buffer=raw[0])
    simulator.AdvanceTo(0.01)
    context = from_lcm.GetMyContextFromRoot(simulator.get_context())
    received = from_lcm.depth_image_output_port().Eval(context)
    assert (received.width(), received.height()) == (width, height)
    return np.array(received.data), drake.lcmt_image_array.decode(raw[0])


def _RandomDepth(*, width=64, height=48):
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.1, 2.0, size=(height, width)).astype(np.float32)
    # Drake's depth conventions: +inf too far, 0 too close.
    depth[0, :5] = np.inf
    depth[1, :5] = 0.0
    return depth


def test_depth_image_array_round_trip_compressed():
    depth = _RandomDepth()
    dut, message = _DepthRoundTrip(depth, do_compress=True)
    (image,) = message.images
    assert message.num_images == 1
    assert image.header.frame_name == "camera0"
    assert image.pixel_format == drake.lcmt_image.PIXEL_FORMAT_DEPTH
    assert image.channel_type == drake.lcmt_image.CHANNEL_TYPE_FLOAT32
    assert image.compression_method == drake.lcmt_image.COMPRESSION_METHOD_ZLIB
    # zlib is lossless: every float32 bit pattern survives, inf included.
    np.testing.assert_array_equal(dut[:, :, 0], depth)


@pytest.mark.xfail(
    strict=True,
    reason=(
        "Drake 1.51.1 LcmImageArrayToImages copies only width*height bytes of "
        "an uncompressed 4-byte depth image; publish with do_compress=True"
    ),
)
def test_depth_image_array_round_trip_uncompressed():
    depth = _RandomDepth()
    dut, message = _DepthRoundTrip(depth, do_compress=False)
    (image,) = message.images
    assert image.compression_method == 0
    # The message itself is right; the decoder is not.
    np.testing.assert_array_equal(
        np.frombuffer(bytes(image.data), dtype="<f4").reshape(depth.shape),
        depth,
    )
    np.testing.assert_array_equal(dut[:, :, 0], depth)
