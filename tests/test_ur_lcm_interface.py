import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem

from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.ur_interface import (
    ClampJointStep,
    DecideUrCommand,
    HardwareTimeoutError,
    UrCommandSender,
    UrLinkStatus,
    UrStatusReceiver,
)
from drake_shapeservo.hardware.ur_messages import (
    MakeUrCommand,
    UrStatus,
    WallClockMicroseconds,
)

STATUS = "TEST_UR_STATUS"
COMMAND = "TEST_UR_COMMAND"
_ARRAYS = lcmt_ur_status.__slots__[1:13]


def _Status(q, v=None, *, mode=lcmt_ur_status.kRunning) -> UrStatus:
    arrays = {name: np.zeros(6) for name in _ARRAYS}
    arrays["joint_position"] = np.asarray(q, dtype=float)
    if v is not None:
        arrays["joint_velocity"] = np.asarray(v, dtype=float)
    return UrStatus(utime=1, robot_utime=2, robot_mode=mode, **arrays)


def _StatusBytes(q, v=None) -> bytes:
    message = lcmt_ur_status()
    message.utime = WallClockMicroseconds()
    message.robot_mode = lcmt_ur_status.kRunning
    message.joint_position = list(q)
    if v is not None:
        message.joint_velocity = list(v)
    return message.encode()


_six = st.lists(
    st.floats(-10.0, 10.0, allow_nan=False), min_size=6, max_size=6
).map(np.array)


@settings(max_examples=100, deadline=None)
@given(q_commanded=_six, q_measured=_six, step=st.floats(1e-3, 1.0))
def test_clamp_joint_step_properties(q_commanded, q_measured, step):
    dut = ClampJointStep(q_commanded, q_measured, step)
    # Never further than step from the measured position, per joint.
    assert np.all(np.abs(dut - q_measured) <= step * (1 + 1e-12) + 1e-12)
    # On the segment from measured to commanded, joint by joint.
    lo = np.minimum(q_commanded, q_measured) - 1e-12
    hi = np.maximum(q_commanded, q_measured) + 1e-12
    assert np.all((lo <= dut) & (dut <= hi))
    # Unchanged where the command is already within the step.
    inside = np.abs(q_commanded - q_measured) <= step * (1 - 1e-9)
    np.testing.assert_allclose(
        dut[inside], q_commanded[inside], rtol=0, atol=1e-12
    )


def test_decide_ur_command():
    q_measured = np.array([0.0, -1.0, 1.0, 0.5, -0.5, 2.0])
    now = 1_700_000_000_000_000
    fresh = UrLinkStatus(
        status=_Status(q_measured),
        receive_utime=now - 50_000,
        status_timeout=0.1,
    )
    offsets = np.array([0.2, -0.2, 0.01, -0.01, 0.05, 0.0])
    q, reason = DecideUrCommand(
        q_measured + offsets, fresh, now_utime=now, max_joint_step=0.05
    )
    assert reason == "ok"
    np.testing.assert_allclose(
        q, q_measured + [0.05, -0.05, 0.01, -0.01, 0.05, 0.0]
    )
    assert DecideUrCommand(
        q_measured, UrLinkStatus(), now_utime=now, max_joint_step=0.05
    ) == (None, "waiting")
    assert DecideUrCommand(
        q_measured, fresh, now_utime=now + 60_001, max_joint_step=0.05
    ) == (None, "stale")
    bad = q_measured.copy()
    bad[3] = np.nan
    assert DecideUrCommand(bad, fresh, now_utime=now, max_joint_step=0.05) == (
        None,
        "non_finite",
    )


def test_link_status_flags():
    dut = UrLinkStatus()
    assert not dut.has_status and dut.flag == "waiting"
    assert dut.AgeAt(10**15) == np.inf
    dut = UrLinkStatus(
        status=_Status(np.zeros(6)),
        receive_utime=1_000_000,
        checked_utime=1_050_000,
        status_timeout=0.1,
    )
    assert dut.AgeAt(1_250_000) == pytest.approx(0.25)
    assert dut.is_fresh and dut.flag == "ok"
    assert not dut.IsFreshAt(1_100_001)
    stale = UrLinkStatus(
        status=dut.status, receive_utime=0, checked_utime=200_000
    )
    assert stale.flag == "stale"


def _ReceiverDiagram(lcm, *, startup_timeout=0.3, status_timeout=10.0):
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    dut = builder.AddNamedSystem(
        "receiver",
        UrStatusReceiver(
            lcm,
            channel=STATUS,
            status_timeout=status_timeout,
            startup_timeout=startup_timeout,
        ),
    )
    return builder.Build(), dut


def test_receiver_ports_and_updates():
    lcm = DrakeLcm("memq://")
    diagram, dut = _ReceiverDiagram(lcm)
    assert dut.get_position_measured_output_port().size() == 6
    assert dut.get_velocity_estimated_output_port().size() == 6
    # Before any event: NaN, not a made-up number.
    context = dut.CreateDefaultContext()
    assert np.all(
        np.isnan(dut.get_position_measured_output_port().Eval(context))
    )
    assert dut.get_status_output_port().Eval(context).flag == "waiting"

    q0, v0 = np.linspace(-1, 1, 6), np.linspace(0.1, 0.6, 6)
    lcm.Publish(channel=STATUS, buffer=_StatusBytes(q0, v0))
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = dut.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_array_equal(
        dut.get_position_measured_output_port().Eval(context), q0
    )
    np.testing.assert_array_equal(
        dut.get_velocity_estimated_output_port().Eval(context), v0
    )
    link = dut.get_status_output_port().Eval(context)
    assert link.message_count == 1 and link.flag == "ok"
    assert link.status.robot_mode == lcmt_ur_status.kRunning

    q1 = q0 + 0.25
    lcm.Publish(channel=STATUS, buffer=_StatusBytes(q1))
    simulator.AdvanceTo(0.02)
    np.testing.assert_array_equal(
        dut.get_position_measured_output_port().Eval(context), q1
    )
    assert dut.get_status_output_port().Eval(context).message_count == 2


def test_receiver_ignores_wrong_type(caplog):
    lcm = DrakeLcm("memq://")
    diagram, dut = _ReceiverDiagram(lcm)
    q0 = np.full(6, 0.3)
    lcm.Publish(channel=STATUS, buffer=_StatusBytes(q0))
    simulator = Simulator(diagram)
    simulator.Initialize()
    command_bytes = MakeUrCommand(q=np.ones(6), utime=5).encode()
    with caplog.at_level(logging.WARNING):
        lcm.Publish(channel=STATUS, buffer=command_bytes)
        simulator.AdvanceTo(0.02)
        lcm.Publish(channel=STATUS, buffer=b"\x00garbage")
        simulator.AdvanceTo(0.04)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    link = dut.get_status_output_port().Eval(context)
    assert link.rejected_count == 2 and link.message_count == 1
    np.testing.assert_array_equal(link.status.joint_position, q0)
    np.testing.assert_array_equal(
        dut.get_position_measured_output_port().Eval(context), q0
    )
    assert any(
        "not an lcmt_ur_status" in r.getMessage() for r in caplog.records
    )


def test_receiver_startup_timeout():
    lcm = DrakeLcm("memq://")
    diagram, _ = _ReceiverDiagram(lcm, startup_timeout=0.2)
    # Wrong-type bytes don't count as a first status.
    lcm.Publish(
        channel=STATUS, buffer=MakeUrCommand(q=np.ones(6), utime=5).encode()
    )
    simulator = Simulator(diagram)
    with pytest.raises(HardwareTimeoutError, match=STATUS) as info:
        simulator.Initialize()
    assert "1 messages of another type" in str(info.value)
    assert "memq://" in str(info.value)
    assert issubclass(HardwareTimeoutError, RuntimeError)


def test_receiver_rejects_bad_arguments():
    lcm = DrakeLcm("memq://")
    with pytest.raises(ValueError, match="status_timeout"):
        UrStatusReceiver(
            lcm, channel=STATUS, status_timeout=0.0, startup_timeout=1.0
        )
    with pytest.raises(ValueError, match="max_joint_step"):
        UrCommandSender(lcm, channel=COMMAND, max_joint_step=-1.0)


def _SenderAndCommands():
    lcm = DrakeLcm("memq://")
    dut = UrCommandSender(lcm, channel=COMMAND, max_joint_step=0.05)
    commands = []
    lcm.Subscribe(
        channel=COMMAND,
        handler=lambda data: commands.append(lcmt_ur_command.decode(data)),
    )
    return lcm, dut, commands


def test_sender_publishes_clamped_position_command():
    lcm, dut, commands = _SenderAndCommands()
    context = dut.CreateDefaultContext()
    q_measured = np.array([0.1, -1.2, 1.3, -0.4, 0.5, 0.6])
    offsets = np.array([1.0, -1.0, 0.02, -0.03, 0.0, 0.05])
    dut.get_position_input_port().FixValue(context, q_measured + offsets)
    before = WallClockMicroseconds()
    link = UrLinkStatus(
        status=_Status(q_measured), receive_utime=before, status_timeout=10.0
    )
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(link))
    dut.ForcedPublish(context)
    after = WallClockMicroseconds()
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1
    (command,) = commands
    assert command.control_mode_expected == lcmt_ur_command.kPosition
    # Stamped with the wall clock at publish time, not simulation time.
    assert before <= command.utime <= after
    np.testing.assert_allclose(
        command.joint_position,
        q_measured + [0.05, -0.05, 0.02, -0.03, 0.0, 0.05],
        rtol=0,
        atol=1e-15,
    )
    np.testing.assert_array_equal(command.joint_velocity, np.zeros(6))


def test_sender_holds(caplog):
    lcm, dut, commands = _SenderAndCommands()
    context = dut.CreateDefaultContext()
    # No status yet: the command input isn't even looked at (NaN is fine).
    dut.get_position_input_port().FixValue(context, np.full(6, np.nan))
    dut.get_status_input_port().FixValue(
        context, AbstractValue.Make(UrLinkStatus())
    )
    dut.ForcedPublish(context)
    # Stale: received a second ago, timeout 0.1 s.
    stale = UrLinkStatus(
        status=_Status(np.zeros(6)),
        receive_utime=WallClockMicroseconds() - 1_000_000,
        status_timeout=0.1,
    )
    dut.get_position_input_port().FixValue(context, np.zeros(6))
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(stale))
    dut.ForcedPublish(context)
    # Fresh but a non-finite command.
    fresh = UrLinkStatus(
        status=_Status(np.zeros(6)),
        receive_utime=WallClockMicroseconds(),
        status_timeout=10.0,
    )
    dut.get_position_input_port().FixValue(context, [0, 0, np.inf, 0, 0, 0])
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(fresh))
    with caplog.at_level(logging.WARNING):
        dut.ForcedPublish(context)
    assert "non_finite" in caplog.text
    assert lcm.HandleSubscriptions(timeout_millis=0) == 0
    assert commands == []
    # The same fresh status with a finite command does publish.
    dut.get_position_input_port().FixValue(context, np.zeros(6))
    dut.ForcedPublish(context)
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1
