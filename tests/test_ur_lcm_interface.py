import logging
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.lcm_receiver import HardwareConfigError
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
    UR_STATUS_PERIOD,
    MakeUrCommand,
    UrStatus,
    WallClockMicroseconds,
)
from drake_shapeservo.scenario import HardwareConfig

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


def _Link(q_measured, *, receive_utime, timeout):
    """A receiver record with one valid status received at receive_utime."""
    return UrLinkStatus(
        status=_Status(q_measured),
        receive_utime=receive_utime,
        message_count=1,
        timeout=timeout,
    )


NOW = 1_700_000_000_000_000
Q_MEASURED = np.array([0.0, -1.0, 1.0, 0.5, -0.5, 2.0])


def test_decide_ur_command():
    fresh = _Link(Q_MEASURED, receive_utime=NOW - 50_000, timeout=0.1)
    offsets = np.array([0.2, -0.2, 0.01, -0.01, 0.05, 0.0])
    q, reason = DecideUrCommand(
        Q_MEASURED + offsets, fresh, now_utime=NOW, max_joint_step=0.05
    )
    assert reason == "ok"
    np.testing.assert_allclose(
        q, Q_MEASURED + [0.05, -0.05, 0.01, -0.01, 0.05, 0.0]
    )
    assert DecideUrCommand(
        Q_MEASURED, UrLinkStatus(), now_utime=NOW, max_joint_step=0.05
    ) == (None, "waiting")
    assert DecideUrCommand(
        Q_MEASURED, fresh, now_utime=NOW + 60_001, max_joint_step=0.05
    ) == (None, "stale")
    bad = Q_MEASURED.copy()
    bad[3] = np.nan
    assert DecideUrCommand(bad, fresh, now_utime=NOW, max_joint_step=0.05) == (
        None,
        "non_finite",
    )


@pytest.mark.parametrize("timeout", [0.1, 0.25, 2.0])
def test_decide_ur_command_freshness_boundary(timeout):
    # Exactly timeout old is still fresh; one microsecond more holds.
    link = _Link(Q_MEASURED, receive_utime=NOW, timeout=timeout)
    age = round(timeout * 1e6)
    q, reason = DecideUrCommand(
        Q_MEASURED, link, now_utime=NOW + age, max_joint_step=0.05
    )
    assert reason == "ok"
    np.testing.assert_array_equal(q, Q_MEASURED)
    assert DecideUrCommand(
        Q_MEASURED, link, now_utime=NOW + age + 1, max_joint_step=0.05
    ) == (None, "stale")


def test_decide_ur_command_needs_a_status_not_just_a_record():
    # A record that says a message arrived but carries no status (an
    # initial record) never commands, however fresh it looks.
    link = UrLinkStatus(receive_utime=NOW, message_count=1, timeout=10.0)
    assert DecideUrCommand(
        Q_MEASURED, link, now_utime=NOW, max_joint_step=0.05
    ) == (None, "waiting")


@pytest.mark.parametrize("joint", range(6))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_clamp_acts_on_each_joint_alone(joint, sign):
    link = _Link(Q_MEASURED, receive_utime=NOW, timeout=0.1)
    q_commanded = Q_MEASURED.copy()
    q_commanded[joint] += sign * 1.0
    q, reason = DecideUrCommand(
        q_commanded, link, now_utime=NOW, max_joint_step=0.05
    )
    assert reason == "ok"
    expected = Q_MEASURED.copy()
    expected[joint] += sign * 0.05
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-15)


def test_clamp_joint_step_boundary():
    q_measured = np.zeros(6)
    step = 0.05
    # Exactly the step passes unchanged, either way; beyond it is cut back.
    inside = np.array([step, -step, 0.0, step / 2, -step / 2, 0.0])
    np.testing.assert_array_equal(
        ClampJointStep(inside, q_measured, step), inside
    )
    beyond = np.array([step + 1e-9, -step - 1e-9, 0.3, -0.3, 2.0, -2.0])
    np.testing.assert_allclose(
        ClampJointStep(beyond, q_measured, step),
        [step, -step, step, -step, step, -step],
        rtol=0,
        atol=1e-15,
    )
    # Relative to the measured position, not to zero.
    np.testing.assert_allclose(
        ClampJointStep(np.full(6, 1.0), np.full(6, 0.9), step),
        np.full(6, 0.95),
        rtol=0,
        atol=1e-15,
    )


@pytest.mark.parametrize(
    "q_commanded",
    [np.zeros(5), np.zeros(7), np.zeros(1), np.zeros((6, 1)), np.zeros(0)],
    ids=["5", "7", "1", "6x1", "empty"],
)
def test_decide_ur_command_wrong_size_is_never_sent(q_commanded):
    link = _Link(np.zeros(6), receive_utime=NOW, timeout=0.1)
    assert DecideUrCommand(
        q_commanded, link, now_utime=NOW, max_joint_step=0.05
    ) == (None, "wrong_size")


def test_decide_ur_command_missing_value_is_never_sent():
    link = _Link(Q_MEASURED, receive_utime=NOW, timeout=0.1)
    q_commanded = [0.0, None, 0.0, 0.0, 0.0, 0.0]
    assert DecideUrCommand(
        q_commanded, link, now_utime=NOW, max_joint_step=0.05
    ) == (None, "non_finite")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("joint", [0, 5])
def test_decide_ur_command_non_finite_is_never_sent(value, joint):
    link = _Link(Q_MEASURED, receive_utime=NOW, timeout=0.1)
    # In the command: inf would clamp to a finite step, yet is refused.
    q_commanded = Q_MEASURED.copy()
    q_commanded[joint] = value
    assert DecideUrCommand(
        q_commanded, link, now_utime=NOW, max_joint_step=0.05
    ) == (None, "non_finite")
    # In the measured position the command would be clamped against.
    q_measured = Q_MEASURED.copy()
    q_measured[joint] = value
    link = _Link(q_measured, receive_utime=NOW, timeout=0.1)
    assert DecideUrCommand(
        Q_MEASURED, link, now_utime=NOW, max_joint_step=0.05
    ) == (None, "non_finite")


def test_link_status_flags():
    dut = UrLinkStatus()
    assert not dut.has_status and dut.flag == "waiting"
    assert dut.AgeAt(10**15) == np.inf
    assert not dut.IsFreshAt(0)
    # The default allowed age is the scenario's.
    assert dut.timeout == HardwareConfig.status_timeout
    dut = _Link(np.zeros(6), receive_utime=1_000_000, timeout=0.1)
    assert dut.has_status and dut.has_message
    assert dut.AgeAt(1_250_000) == pytest.approx(0.25)
    assert dut.IsFreshAt(1_100_000) and dut.FlagAt(1_050_000) == "ok"
    assert not dut.IsFreshAt(1_100_001)
    assert dut.FlagAt(1_100_001) == "stale"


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
    assert [
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    ] == ["position_measured", "velocity_estimated", "status"]
    assert dut.num_input_ports() == 0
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
    simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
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
        simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
        lcm.Publish(channel=STATUS, buffer=b"\x00garbage")
        simulator.AdvanceTo(5 * UR_STATUS_PERIOD)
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
    assert f"no status message on channel '{STATUS}'" in str(info.value)
    assert "1 messages on it ignored" in str(info.value)
    assert "not an lcmt_ur_status" in str(info.value)
    assert "start drake-ur-driver" in str(info.value)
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


def test_sender_ports():
    _, dut, _ = _SenderAndCommands()
    assert dut.num_output_ports() == 0
    assert [
        (dut.get_input_port(i).get_name(), dut.get_input_port(i).size())
        for i in range(dut.num_input_ports())
    ] == [("position", 6), ("status", 0)]
    assert dut.get_position_input_port().get_name() == "position"
    assert dut.get_status_input_port().get_name() == "status"


def test_sender_publishes_clamped_position_command():
    lcm, dut, commands = _SenderAndCommands()
    context = dut.CreateDefaultContext()
    q_measured = np.array([0.1, -1.2, 1.3, -0.4, 0.5, 0.6])
    offsets = np.array([1.0, -1.0, 0.02, -0.03, 0.0, 0.05])
    dut.get_position_input_port().FixValue(context, q_measured + offsets)
    before = WallClockMicroseconds()
    link = _Link(q_measured, receive_utime=before, timeout=10.0)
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
    stale = _Link(
        np.zeros(6),
        receive_utime=WallClockMicroseconds() - 1_000_000,
        timeout=0.1,
    )
    dut.get_position_input_port().FixValue(context, np.zeros(6))
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(stale))
    dut.ForcedPublish(context)
    # Fresh but a non-finite command.
    fresh = _Link(
        np.zeros(6), receive_utime=WallClockMicroseconds(), timeout=10.0
    )
    dut.get_position_input_port().FixValue(context, [0, 0, np.inf, 0, 0, 0])
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(fresh))
    with caplog.at_level(logging.WARNING):
        dut.ForcedPublish(context)
    assert [r.getMessage() for r in caplog.records] == [
        f"not commanding on {COMMAND}: non_finite"
    ]
    assert lcm.HandleSubscriptions(timeout_millis=0) == 0
    assert commands == []
    # The same fresh status with a finite command does publish.
    dut.get_position_input_port().FixValue(context, np.zeros(6))
    dut.ForcedPublish(context)
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1


def test_sender_does_not_evaluate_the_command_while_holding():
    # The position input is left unset (evaluating it would raise): while
    # there is no status, or only a stale one, it is not looked at.
    lcm, dut, commands = _SenderAndCommands()
    context = dut.CreateDefaultContext()
    now = WallClockMicroseconds()
    for link in (
        UrLinkStatus(),
        _Link(np.zeros(6), receive_utime=now - 1_000_000, timeout=0.1),
    ):
        dut.get_status_input_port().FixValue(context, AbstractValue.Make(link))
        dut.ForcedPublish(context)
    assert lcm.HandleSubscriptions(timeout_millis=0) == 0
    # A fresh status does need the command.
    fresh = _Link(np.zeros(6), receive_utime=now, timeout=10.0)
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(fresh))
    with pytest.raises(RuntimeError, match="position"):
        dut.ForcedPublish(context)
    assert commands == []


def test_sender_publishes_once_per_period_stamped_in_microseconds():
    lcm, dut, commands = _SenderAndCommands()
    builder = DiagramBuilder()
    builder.AddSystem(dut)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_mutable_context())
    q = np.linspace(0.1, 0.6, 6)
    dut.get_position_input_port().FixValue(context, q)
    link = _Link(q, receive_utime=WallClockMicroseconds(), timeout=60.0)
    dut.get_status_input_port().FixValue(context, AbstractValue.Make(link))
    before = WallClockMicroseconds()
    # Events at 0, 1, ..., 9 periods (not at the end time: mid-cycle).
    simulator.AdvanceTo(9.5 * UR_STATUS_PERIOD)
    after = WallClockMicroseconds()
    lcm.HandleSubscriptions(timeout_millis=0)
    assert len(commands) == 10
    for command in commands:
        # Wall-clock microseconds, not seconds, milliseconds or sim time.
        assert before <= command.utime <= after
        assert command.control_mode_expected == lcmt_ur_command.kPosition
        np.testing.assert_array_equal(command.joint_position, q)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(max_joint_step=0.0), "max_joint_step"),
        (dict(max_joint_step=np.nan), "max_joint_step"),
        # An infinite step would switch the clamp off.
        (dict(max_joint_step=np.inf), "max_joint_step"),
        (dict(max_joint_step=0.05, publish_period=0.0), "publish_period"),
    ],
)
def test_sender_rejects_unsafe_arguments(kwargs, name):
    with pytest.raises(HardwareConfigError, match=f"UrCommandSender: {name}"):
        UrCommandSender(DrakeLcm("memq://"), channel=COMMAND, **kwargs)
    assert issubclass(HardwareConfigError, ShapeServoError)
    assert issubclass(HardwareConfigError, ValueError)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(status_timeout=0.0), "status_timeout"),
        (dict(status_timeout=np.inf), "status_timeout"),
        (dict(startup_timeout=-1.0), "startup_timeout"),
        (dict(update_period=0.0), "update_period"),
    ],
)
def test_receiver_rejects_unusable_arguments(kwargs, name):
    arguments = dict(status_timeout=0.1, startup_timeout=1.0) | kwargs
    with pytest.raises(HardwareConfigError, match=f"UrStatusReceiver: {name}"):
        UrStatusReceiver(DrakeLcm("memq://"), channel=STATUS, **arguments)


def test_receiver_holds_no_status_from_a_stopped_stream():
    # The flag goes stale on the wall clock alone, with no new message.
    lcm = DrakeLcm("memq://")
    diagram, dut = _ReceiverDiagram(lcm, status_timeout=0.05)
    lcm.Publish(channel=STATUS, buffer=_StatusBytes(np.zeros(6)))
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = dut.GetMyContextFromRoot(simulator.get_context())
    assert dut.get_status_output_port().Eval(context).flag == "ok"
    time.sleep(0.1)
    simulator.AdvanceTo(2.5 * UR_STATUS_PERIOD)
    link = dut.get_status_output_port().Eval(context)
    assert link.flag == "stale" and link.message_count == 1
    assert not link.IsFreshAt(WallClockMicroseconds())
