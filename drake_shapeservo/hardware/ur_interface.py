"""LCM systems that talk to a UR arm through drake-ur-driver (docs/design.md 4).

UrStatusReceiver turns ``lcmt_ur_status`` messages into the station's
measured-state ports and a status record; UrCommandSender turns commanded
joint positions into ``lcmt_ur_command`` messages, with the safety logic:

- nothing is commanded before the first valid status arrives; the
  receiver's initialization event waits for it and raises
  HardwareTimeoutError after ``startup_timeout``;
- a status older than ``status_timeout`` (wall clock) holds: nothing is
  published. The driver then repeats its last command for 4 cycles (32 ms
  at 125 Hz) and stops commanding the arm on the 5th. Publishing
  ``kStatusOnly`` instead would not help: a driver started in position mode
  skips (and warns about) every command whose mode is not position, so it
  amounts to the same silence plus a warning per message;
- each command is clamped, joint by joint, to within ``max_joint_step`` of
  the latest measured position;
- a non-finite command (or one clamped against a non-finite measured
  position) is never published (hold);
- bytes on the status channel that are not an ``lcmt_ur_status`` are
  logged and ignored.

The receiving (buffer, decode, rejections, freshness, start-up wait) is
lcm_receiver's, shared with the image receiver and MeasureShapeOverLcm.
The receiver pumps the DrakeLcm in its own update (a non-blocking
HandleSubscriptions, which also delivers other subscribers' messages), so
that a status is copied in the cycle it arrives; an LcmInterfaceSystem in
the same diagram (MakeHardwareStation adds one) pumps it too.
"""

import dataclasses
import logging

import numpy as np
from numpy.typing import ArrayLike
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import (
    Context,
    EventStatus,
    InputPort,
    LeafSystem,
    OutputPort,
    State,
)

from drake_shapeservo.hardware.lcm_receiver import (
    CheckHardwareArguments,
    HardwareTimeoutError,  # noqa: F401 (re-exported: raised at start-up)
    LcmChannelReader,
    LcmLinkStatus,
    LcmReceiver,
)
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import lcmt_ur_command
from drake_shapeservo.hardware.ur_messages import (
    UR_STATUS_PERIOD,
    DecodeUrStatus,
    MakeUrCommand,
    UrMessageError,
    UrStatus,
    WallClockMicroseconds,
)
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS
from drake_shapeservo.scenario.hardware import HardwareConfig

_logger = logging.getLogger(__name__)

UR_STARTUP_HINT = (
    "start drake-ur-driver (or the simulated driver), check that its "
    "--lcm_url and --lcm_status_channel match the scenario's hardware "
    "section, or raise hardware.startup_timeout."
)
"""What a start-up timeout on the status channel tells the user to do."""


@dataclasses.dataclass(frozen=True)
class UrLinkStatus(LcmLinkStatus):
    """What the receiver knows about the link to the driver.

    The LcmLinkStatus fields (``timeout`` is the allowed age of a status,
    default ``hardware.status_timeout``; ``flag`` is "waiting" before the
    first status, then "ok" or "stale") and:

    Attributes:
        status: The latest valid status, or None before the first one.
    """

    timeout: float = HardwareConfig.status_timeout
    status: UrStatus | None = None

    @property
    def has_status(self) -> bool:
        """Whether a valid status has ever arrived."""
        return self.status is not None


def MakeUrStatusReader(
    lcm: DrakeLcmInterface, *, channel: str
) -> LcmChannelReader[UrStatus]:
    """The reader of ``lcmt_ur_status`` messages on ``channel``: bytes of
    another type are logged and ignored (DecodeUrStatus, UrMessageError)."""
    return LcmChannelReader(
        lcm,
        channel=channel,
        decode=DecodeUrStatus,
        error=UrMessageError,
        noun="status",
    )


class UrStatusReceiver(LcmReceiver):
    """Receives ``lcmt_ur_status`` messages from drake-ur-driver.

    .. pydrake_system::
        name: UrStatusReceiver
        output_ports:
        - position_measured
        - velocity_estimated
        - status

    ``position_measured`` (6,) [rad] and ``velocity_estimated`` (6,)
    [rad/s] are the latest status's ``joint_position`` and
    ``joint_velocity``, base to wrist 3; both are NaN before the first
    status (never a made-up number). ``status`` is a UrLinkStatus.

    State: one abstract UrLinkStatus, updated every UR_STATUS_PERIOD by a
    periodic unrestricted update that pumps the LCM and decodes the latest
    buffered message, and once at initialization, where the receiver waits
    (pumping the LCM itself) for the first valid status (LcmReceiver).
    """

    _STALE_CONSEQUENCE = "holding, nothing is commanded until it resumes"
    _MISSING_CONSEQUENCE = "nothing is commanded"

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        status_timeout: float,
        startup_timeout: float,
        update_period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM to subscribe on. The receiver pumps it in its own
                events; other subscribers on it need an LcmInterfaceSystem.
            channel: Status channel, e.g. ``UR_ROBOT_STATUS``.
            status_timeout: A status older than this is stale, s (> 0).
            startup_timeout: How long initialization waits for the first
                status, s (> 0).
            update_period: Period of the buffer-to-state copy, s (> 0).

        Raises:
            HardwareConfigError: for a timeout or period that is not a
                finite number > 0.
        """
        CheckHardwareArguments(
            "UrStatusReceiver",
            status_timeout=status_timeout,
            startup_timeout=startup_timeout,
            update_period=update_period,
        )
        super().__init__(
            MakeUrStatusReader(lcm, channel=channel),
            link=UrLinkStatus(timeout=float(status_timeout)),
            update_period=update_period,
            pump=True,
            startup_timeout=float(startup_timeout),
            startup_hint=UR_STARTUP_HINT,
        )
        ticket = {self.link_ticket()}
        self._position_measured_port = self.DeclareVectorOutputPort(
            "position_measured",
            UR3_NUM_JOINTS,
            lambda context, output: output.SetFromVector(
                self._Field(context, "joint_position")
            ),
            prerequisites_of_calc=ticket,
        )
        self._velocity_estimated_port = self.DeclareVectorOutputPort(
            "velocity_estimated",
            UR3_NUM_JOINTS,
            lambda context, output: output.SetFromVector(
                self._Field(context, "joint_velocity")
            ),
            prerequisites_of_calc=ticket,
        )
        self._DeclareStatusOutputPort()

    def get_position_measured_output_port(self) -> OutputPort:
        return self._position_measured_port

    def get_velocity_estimated_output_port(self) -> OutputPort:
        return self._velocity_estimated_port

    def _Field(self, context: Context, name: str) -> np.ndarray:
        link = self._Link(context)
        if link.status is None:
            return np.full(UR3_NUM_JOINTS, np.nan)
        return getattr(link.status, name)

    def _Accept(
        self, state: State, link: UrLinkStatus, value: UrStatus
    ) -> UrLinkStatus:
        return dataclasses.replace(link, status=value)


def ClampJointStep(
    q_commanded: ArrayLike, q_measured: ArrayLike, max_joint_step: float
) -> np.ndarray:
    """Moves each commanded joint to within max_joint_step of the measured.

    Args:
        q_commanded: Commanded joint positions (6,) [rad].
        q_measured: Measured joint positions (6,) [rad].
        max_joint_step: Largest allowed |q_sent - q_measured| per joint [rad].

    Returns:
        q_measured + clip(q_commanded - q_measured, ±max_joint_step).
    """
    q_commanded = np.asarray(q_commanded, dtype=float)
    q_measured = np.asarray(q_measured, dtype=float)
    step = np.clip(q_commanded - q_measured, -max_joint_step, max_joint_step)
    return q_measured + step


def _StatusHoldReason(link: UrLinkStatus, now_utime: int) -> str | None:
    """ "waiting" (no status yet), "stale" (older than link.timeout at
    ``now_utime``) or None (commanding is allowed)."""
    if link.status is None:
        return "waiting"
    if not link.IsFreshAt(now_utime):
        return "stale"
    return None


def DecideUrCommand(
    q_commanded: ArrayLike,
    link: UrLinkStatus,
    *,
    now_utime: int,
    max_joint_step: float,
) -> tuple[np.ndarray | None, str]:
    """The sender's safety logic as a pure function.

    Args:
        q_commanded: Commanded joint positions (6,) [rad].
        link: The receiver's latest record.
        now_utime: Current wall-clock time [µs since the Unix epoch].
        max_joint_step: See ClampJointStep [rad].

    Returns:
        (joint positions to send, "ok") or (None, reason) to hold, reason
        one of "waiting" (no status yet), "stale" (status older than
        link.timeout; exactly that old is still fresh), "wrong_size" (the
        command is not one value per joint) or "non_finite" (the command,
        or the measured position it is clamped against, has a NaN or inf).
        The robot mode is not checked: the driver reports it, and a
        non-RUNNING arm does not execute servoj targets anyway.
    """
    reason = _StatusHoldReason(link, now_utime)
    if reason is not None:
        return None, reason
    q_commanded = np.asarray(q_commanded, dtype=float)
    if q_commanded.shape != (UR3_NUM_JOINTS,):
        return None, "wrong_size"
    # Before clamping: an inf command would clamp to a finite one.
    if not np.all(np.isfinite(q_commanded)):
        return None, "non_finite"
    q = ClampJointStep(q_commanded, link.status.joint_position, max_joint_step)
    if not np.all(np.isfinite(q)):
        return None, "non_finite"
    return q, "ok"


class UrCommandSender(LeafSystem):
    """Publishes ``lcmt_ur_command`` position commands to drake-ur-driver.

    .. pydrake_system::
        name: UrCommandSender
        input_ports:
        - position
        - status

    Every ``publish_period`` (and on a forced publish) it publishes the
    ``position`` input (6,) [rad] in position mode, stamped with wall-clock
    microseconds, clamped to within ``max_joint_step`` of the measured
    position in ``status`` (a UrLinkStatus from UrStatusReceiver). It
    publishes nothing (hold, the event reports DidNothing) before the first
    status, when the status is older than its timeout at publish time
    (without evaluating ``position`` then), or for a non-finite command;
    see DecideUrCommand. The system has no state. (A Simulator runs a
    time's publish events before its update events, so the status a
    command is clamped against is the one copied a cycle earlier, at most
    one UR_STATUS_PERIOD older.)
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        max_joint_step: float,
        publish_period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM to publish on.
            channel: Command channel, e.g. ``UR_ROBOT_COMMAND``.
            max_joint_step: See ClampJointStep, rad (> 0).
            publish_period: s (> 0); 125 Hz matches the driver's cycle.

        Raises:
            HardwareConfigError: for a step or period that is not a finite
                number > 0.
        """
        super().__init__()
        CheckHardwareArguments(
            "UrCommandSender",
            max_joint_step=max_joint_step,
            publish_period=publish_period,
        )
        self._lcm = lcm
        self._channel = channel
        self._max_joint_step = float(max_joint_step)
        self._position_port = self.DeclareVectorInputPort(
            "position", UR3_NUM_JOINTS
        )
        self._status_port = self.DeclareAbstractInputPort(
            "status", AbstractValue.Make(UrLinkStatus())
        )
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    def get_position_input_port(self) -> InputPort:
        return self._position_port

    def get_status_input_port(self) -> InputPort:
        return self._status_port

    def _Publish(self, context: Context) -> EventStatus:
        link = self._status_port.Eval(context)
        now = WallClockMicroseconds()
        reason = _StatusHoldReason(link, now)
        if reason is None:
            # Only now: while holding, the command's inputs may be NaN.
            q, reason = DecideUrCommand(
                self._position_port.Eval(context),
                link,
                now_utime=now,
                max_joint_step=self._max_joint_step,
            )
        if reason != "ok":
            if reason == "non_finite":
                _logger.warning(
                    "not commanding on %s: %s", self._channel, reason
                )
            return EventStatus.DidNothing()
        message = MakeUrCommand(q=q, utime=now, mode=lcmt_ur_command.kPosition)
        self._lcm.Publish(channel=self._channel, buffer=message.encode())
        return EventStatus.Succeeded()
