"""Tests for hardware.lcm_receiver, the receiving every hardware channel
shares: the buffer, decoding with rejections logged and ignored, freshness
by the wall clock, the start-up wait and the LeafSystem base, over real
in-process LCM (memq://) with a toy decoder."""

import logging
import re
import struct
import threading
import time

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.lcm_receiver import (
    LOG_EVERY,
    HardwareTimeoutError,
    LatestLcmBytes,
    LcmChannelReader,
    LcmLinkStatus,
    LcmReceiver,
    Microseconds,
    ShouldLog,
)
from drake_shapeservo.hardware.ur_messages import (
    UR_STATUS_PERIOD,
    WallClockMicroseconds,
)

CHANNEL = "TEST_NUMBERS"


class _NotANumberError(ShapeServoError, ValueError):
    pass


def _DecodeNumber(data: bytes) -> float:
    """The toy message: 8 bytes, one big-endian double."""
    if len(data) != 8:
        raise _NotANumberError(f"{len(data)} bytes are not a number")
    return struct.unpack(">d", data)[0]


def _Number(value: float) -> bytes:
    return struct.pack(">d", value)


def _Reader(lcm):
    return LcmChannelReader(
        lcm,
        channel=CHANNEL,
        decode=_DecodeNumber,
        error=_NotANumberError,
        noun="number",
    )


def _Send(lcm, data):
    lcm.Publish(channel=CHANNEL, buffer=data)
    lcm.HandleSubscriptions(timeout_millis=0)


def test_latest_bytes_keep_only_the_newest():
    dut = LatestLcmBytes()
    assert (dut.data, dut.receive_utime, dut.sequence) == (b"", 0, 0)
    before = WallClockMicroseconds()
    dut(bytearray(b"one"))
    dut(b"two")
    after = WallClockMicroseconds()
    assert dut.data == b"two" and isinstance(dut.data, bytes)
    assert dut.sequence == 2
    assert before <= dut.receive_utime <= after


def test_log_policy():
    assert LOG_EVERY == round(1.0 / UR_STATUS_PERIOD) == 125
    logged = [n for n in range(1, 400) if ShouldLog(n)]
    assert logged == [1, 1 + LOG_EVERY, 1 + 2 * LOG_EVERY, 1 + 3 * LOG_EVERY]
    assert ShouldLog(2, new_reason=True)


def test_microseconds():
    assert Microseconds(0.1) == 100_000
    assert Microseconds(2.0) == 2_000_000
    assert Microseconds(1e-6) == 1


def test_link_freshness_boundaries():
    start, received = 1_000_000_000, 1_000_500_000
    waiting = LcmLinkStatus(timeout=0.25, start_utime=start)
    assert not waiting.has_message and not waiting.IsFreshAt(start)
    assert waiting.AgeAt(start) == np.inf
    # No message yet: waiting for exactly timeout, then missing.
    assert waiting.FlagAt(start + 250_000) == "waiting"
    assert waiting.FlagAt(start + 250_001) == "missing"
    link = LcmLinkStatus(
        timeout=0.25, start_utime=start, receive_utime=received, message_count=1
    )
    assert link.AgeAt(received + 100_000) == pytest.approx(0.1)
    # Fresh up to exactly timeout old, stale one microsecond later.
    assert link.IsFreshAt(received + 250_000)
    assert link.FlagAt(received + 250_000) == "ok"
    assert not link.IsFreshAt(received + 250_001)
    assert link.FlagAt(received + 250_001) == "stale"
    # The stored flag is the receiver's last verdict, not recomputed.
    assert link.flag == "waiting"


def test_absorb_decodes_only_what_is_new(caplog):
    lcm = DrakeLcm("memq://")
    dut = _Reader(lcm)
    link = LcmLinkStatus(timeout=1.0)
    same, value = dut.Absorb(link)
    assert same is link and value is None
    before = WallClockMicroseconds()
    _Send(lcm, _Number(2.5))
    after = WallClockMicroseconds()
    link, value = dut.Absorb(link)
    assert value == 2.5
    assert link.message_count == 1 and link.sequence == 1
    assert before <= link.receive_utime <= after
    # Looked at once: the same bytes are not decoded again.
    same, value = dut.Absorb(link)
    assert same is link and value is None
    # Only the newest of several is decoded.
    _Send(lcm, _Number(3.0))
    _Send(lcm, _Number(4.0))
    link, value = dut.Absorb(link)
    assert value == 4.0 and link.message_count == 2 and link.sequence == 3
    assert link.rejected_count == 0 and link.last_rejection == ""
    assert caplog.records == []


def test_absorb_counts_logs_and_ignores_rejections(caplog):
    lcm = DrakeLcm("memq://")
    dut = _Reader(lcm)
    link = LcmLinkStatus(timeout=1.0)
    _Send(lcm, _Number(1.0))
    link, _ = dut.Absorb(link)
    good = link
    with caplog.at_level(logging.WARNING):
        for n in range(1, LOG_EVERY + 2):
            _Send(lcm, b"junk")
            link, value = dut.Absorb(link)
            assert value is None
            assert link.rejected_count == n
        # A new reason is logged at once.
        _Send(lcm, b"other junk")
        link, _ = dut.Absorb(link)
    messages = [r.getMessage() for r in caplog.records]
    assert messages == [
        f"ignoring a message on {CHANNEL} (1 so far): 4 bytes are not a number",
        f"ignoring a message on {CHANNEL} ({1 + LOG_EVERY} so far): 4 bytes "
        "are not a number",
        f"ignoring a message on {CHANNEL} ({2 + LOG_EVERY} so far): 10 bytes "
        "are not a number",
    ]
    assert link.last_rejection == "10 bytes are not a number"
    # Rejections neither count as messages nor refresh the stream.
    assert link.message_count == good.message_count == 1
    assert link.receive_utime == good.receive_utime


def test_absorb_lets_other_errors_through():
    # Only the decoder's own error means "ignore"; a bug propagates.
    lcm = DrakeLcm("memq://")

    def Broken(data):
        raise KeyError("a bug")

    dut = LcmChannelReader(
        lcm, channel=CHANNEL, decode=Broken, error=_NotANumberError, noun="x"
    )
    _Send(lcm, _Number(1.0))
    with pytest.raises(KeyError):
        dut.Absorb(LcmLinkStatus())


def test_wait_for_message_returns_the_first_usable_one():
    lcm = DrakeLcm("memq://")
    dut = _Reader(lcm)

    def Publish():
        lcm.Publish(channel=CHANNEL, buffer=b"junk")
        time.sleep(0.2)
        lcm.Publish(channel=CHANNEL, buffer=_Number(7.0))

    sender = threading.Thread(target=Publish)
    sender.start()
    try:
        # Junk does not end the wait; the number does.
        link, value = dut.WaitForMessage(
            LcmLinkStatus(timeout=1.0), timeout=30.0, hint="unused"
        )
    finally:
        sender.join()
    assert value == 7.0
    assert link.message_count == 1 and link.sequence == 2
    # Already received: a second wait needs a newer message.
    with pytest.raises(HardwareTimeoutError):
        dut.WaitForMessage(link, timeout=0.05, hint="unused")


def test_wait_for_message_times_out_naming_the_channel():
    lcm = DrakeLcm("memq://")
    dut = _Reader(lcm)
    lcm.Publish(channel=CHANNEL, buffer=b"junk")
    with pytest.raises(HardwareTimeoutError) as info:
        dut.WaitForMessage(
            LcmLinkStatus(timeout=1.0), timeout=0.1, hint="start the sender."
        )
    assert str(info.value) == (
        f"no number message on channel '{CHANNEL}' (LCM URL 'memq://') "
        "within 0.1 s (1 messages on it ignored; the last: 4 bytes are not "
        "a number); start the sender."
    )
    # Nothing at all on the channel.
    with pytest.raises(HardwareTimeoutError) as info:
        _Reader(DrakeLcm("memq://")).WaitForMessage(
            LcmLinkStatus(), timeout=0.01, hint="start it."
        )
    assert str(info.value) == (
        f"no number message on channel '{CHANNEL}' (LCM URL 'memq://') "
        "within 0.01 s (0 messages on it ignored); start it."
    )
    assert issubclass(HardwareTimeoutError, ShapeServoError)
    assert issubclass(HardwareTimeoutError, RuntimeError)


class _NumberReceiver(LcmReceiver):
    """The smallest receiver: keeps the latest number in its record."""

    _STALE_CONSEQUENCE = "stale consequence"
    _MISSING_CONSEQUENCE = "missing consequence"

    def __init__(self, lcm, *, timeout, startup_timeout=None):
        super().__init__(
            _Reader(lcm),
            link=LcmLinkStatus(timeout=timeout),
            update_period=UR_STATUS_PERIOD,
            pump=False,
            startup_timeout=startup_timeout,
            startup_hint="start the sender.",
        )
        self.accepted = []
        self._DeclareStatusOutputPort()

    def _Accept(self, state, link, value):
        self.accepted.append(value)
        return link


def _Rig(lcm, **kwargs):
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    dut = builder.AddSystem(_NumberReceiver(lcm, **kwargs))
    simulator = Simulator(builder.Build())
    return dut, simulator


def _Status(dut, simulator):
    return dut.get_status_output_port().Eval(
        dut.GetMyContextFromRoot(simulator.get_context())
    )


def test_receiver_records_start_messages_and_flags(caplog):
    lcm = DrakeLcm("memq://")
    dut, simulator = _Rig(lcm, timeout=0.05)
    assert dut.num_output_ports() == 1
    assert dut.get_output_port(0).get_name() == "status"
    caplog.set_level(logging.INFO)
    before = WallClockMicroseconds()
    simulator.Initialize()
    link = _Status(dut, simulator)
    assert before <= link.start_utime <= WallClockMicroseconds()
    assert link.flag == "waiting" and link.timeout == 0.05
    lcm.Publish(channel=CHANNEL, buffer=_Number(1.5))
    simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
    link = _Status(dut, simulator)
    assert link.flag == "ok" and link.message_count == 1
    assert dut.accepted == [1.5]
    # The first message (waiting -> ok) is not news to log.
    assert caplog.records == []
    # The wall clock alone makes it stale.
    time.sleep(0.1)
    simulator.AdvanceTo(5.5 * UR_STATUS_PERIOD)
    assert _Status(dut, simulator).flag == "stale"
    lcm.Publish(channel=CHANNEL, buffer=_Number(2.5))
    simulator.AdvanceTo(8.5 * UR_STATUS_PERIOD)
    assert _Status(dut, simulator).flag == "ok"
    assert dut.accepted == [1.5, 2.5]
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2
    assert re.fullmatch(
        f"no number on {CHANNEL} for [0-9.]+ s \\(> 0.050 s\\): stale "
        "consequence",
        messages[0],
    )
    assert messages[1] == f"number on {CHANNEL} is fresh again"


@pytest.mark.parametrize("junk", [True, False])
def test_receiver_missing_stream_is_logged(caplog, junk):
    lcm = DrakeLcm("memq://")
    dut, simulator = _Rig(lcm, timeout=0.02)
    simulator.Initialize()
    if junk:
        _Send(lcm, b"junk")
    time.sleep(0.05)
    caplog.set_level(logging.INFO)
    simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
    assert _Status(dut, simulator).flag == "missing"
    ignored = (
        "1 messages on it ignored; the last: 4 bytes are not a number"
        if junk
        else "0 messages on it ignored"
    )
    assert [r.getMessage() for r in caplog.records][-1] == (
        f"no number on {CHANNEL} within 0.020 s of start ({ignored}): "
        "missing consequence"
    )
    # The first message after all: the stream is fresh again.
    caplog.clear()
    lcm.Publish(channel=CHANNEL, buffer=_Number(1.0))
    simulator.AdvanceTo(5.5 * UR_STATUS_PERIOD)
    assert _Status(dut, simulator).flag == "ok"
    assert [r.getMessage() for r in caplog.records] == [
        f"number on {CHANNEL} is fresh again"
    ]


def test_receiver_waits_for_the_first_message_at_start():
    lcm = DrakeLcm("memq://")
    dut, simulator = _Rig(lcm, timeout=1.0, startup_timeout=0.1)
    lcm.Publish(channel=CHANNEL, buffer=b"junk")
    with pytest.raises(HardwareTimeoutError, match="start the sender"):
        simulator.Initialize()
    assert dut.accepted == []
    lcm.Publish(channel=CHANNEL, buffer=_Number(4.0))
    simulator.Initialize()
    assert dut.accepted == [4.0]
    link = _Status(dut, simulator)
    assert link.flag == "ok" and link.rejected_count == 1


def test_receiver_base_needs_a_subclass_to_keep_values():
    lcm = DrakeLcm("memq://")

    class Bare(LcmReceiver):
        def __init__(self):
            super().__init__(
                _Reader(lcm),
                link=LcmLinkStatus(timeout=1.0),
                update_period=UR_STATUS_PERIOD,
                pump=True,
            )
            self._DeclareStatusOutputPort()

    simulator = Simulator(Bare())
    lcm.Publish(channel=CHANNEL, buffer=_Number(1.0))
    with pytest.raises(NotImplementedError, match="Bare must say"):
        simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
