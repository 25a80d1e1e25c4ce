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
- a non-finite command is never published (hold);
- bytes on the status channel that are not an ``lcmt_ur_status`` are
  logged and ignored.

Received bytes arrive through a DrakeLcm callback, so they necessarily land
in a Python-side buffer first; that buffer keeps only the latest raw bytes,
their receive wall time and a sequence number, and a periodic unrestricted
update copies (decodes) them into the Context, as Drake's own
LcmSubscriberSystem does. The DrakeLcm is pumped by an LcmInterfaceSystem in
the same diagram (MakeHardwareStation adds one) and, so that a status is
copied in the cycle it arrives, by the receiver's own update (a non-blocking
HandleSubscriptions, which also delivers other subscribers' messages).
"""

import dataclasses
import logging
import time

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

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import lcmt_ur_command
from drake_shapeservo.hardware.ur_messages import (
    UR_NUM_JOINTS,
    DecodeUrStatus,
    LatestLcmBytes,
    MakeUrCommand,
    UrMessageError,
    UrStatus,
    WallClockMicroseconds,
)

_logger = logging.getLogger(__name__)

UR_STATUS_PERIOD = 1.0 / 125.0
"""Period of the driver's status messages on CB-series arms, s (125 Hz); the
command sender publishes at the same rate."""

# Log a repeated problem once, then about once a second at 125 Hz.
_LOG_EVERY = 125


class HardwareTimeoutError(ShapeServoError, RuntimeError):
    """The robot did not send a status within the allowed time."""


@dataclasses.dataclass(frozen=True)
class UrLinkStatus:
    """What the receiver knows about the link to the driver.

    Attributes:
        status: The latest valid status, or None before the first one.
        receive_utime: Wall-clock time [µs since the Unix epoch] at which
            ``status`` was received here (0 before the first one). Age is
            measured from this, not from ``status.utime``, so that a clock
            offset between the driver's machine and this one does not read
            as staleness.
        checked_utime: Wall-clock time [µs] of the update that produced
            this record.
        status_timeout: Allowed age of a status, s.
        message_count: Valid status messages received so far.
        rejected_count: Messages on the status channel that were not an
            ``lcmt_ur_status`` (ignored).
        sequence: Sequence number of the last buffered message looked at
            (valid or not).
    """

    status: UrStatus | None = None
    receive_utime: int = 0
    checked_utime: int = 0
    status_timeout: float = 0.1
    message_count: int = 0
    rejected_count: int = 0
    sequence: int = 0

    @property
    def has_status(self) -> bool:
        """Whether a valid status has ever arrived."""
        return self.status is not None

    def AgeAt(self, now_utime: int) -> float:
        """Age of the latest status at wall time ``now_utime`` [µs], s.

        Infinite before the first status.
        """
        if self.status is None:
            return np.inf
        return (now_utime - self.receive_utime) * 1e-6

    def IsFreshAt(self, now_utime: int) -> bool:
        """Whether a status no older than status_timeout exists at
        ``now_utime`` [µs]."""
        return self.AgeAt(now_utime) <= self.status_timeout

    @property
    def is_fresh(self) -> bool:
        """Freshness as of ``checked_utime`` (the last receiver update)."""
        return self.IsFreshAt(self.checked_utime)

    @property
    def flag(self) -> str:
        """``"waiting"`` (no status yet), ``"ok"`` or ``"stale"``."""
        if self.status is None:
            return "waiting"
        return "ok" if self.is_fresh else "stale"


class UrStatusReceiver(LeafSystem):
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
    periodic unrestricted update that decodes the latest buffered message,
    and once at initialization, where the receiver waits (pumping the LCM
    itself) for the first valid status.
    """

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
            ValueError: for a non-positive timeout or period.
        """
        super().__init__()
        for name, value in (
            ("status_timeout", status_timeout),
            ("startup_timeout", startup_timeout),
            ("update_period", update_period),
        ):
            if not value > 0:
                raise ValueError(
                    f"UrStatusReceiver: {name} must be > 0 s, got {value}."
                )
        self._lcm = lcm
        self._channel = channel
        self._status_timeout = float(status_timeout)
        self._startup_timeout = float(startup_timeout)
        self._latest = LatestLcmBytes()
        lcm.Subscribe(channel=channel, handler=self._latest)

        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(
                UrLinkStatus(status_timeout=self._status_timeout)
            )
        )
        ticket = {self.abstract_state_ticket(self._state_index)}
        self._position_measured_port = self.DeclareVectorOutputPort(
            "position_measured",
            UR_NUM_JOINTS,
            lambda context, output: output.SetFromVector(
                self._Field(context, "joint_position")
            ),
            prerequisites_of_calc=ticket,
        )
        self._velocity_estimated_port = self.DeclareVectorOutputPort(
            "velocity_estimated",
            UR_NUM_JOINTS,
            lambda context, output: output.SetFromVector(
                self._Field(context, "joint_velocity")
            ),
            prerequisites_of_calc=ticket,
        )
        self._status_port = self.DeclareStateOutputPort(
            "status", self._state_index
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            update_period, 0.0, self._Update
        )

    def get_position_measured_output_port(self) -> OutputPort:
        return self._position_measured_port

    def get_velocity_estimated_output_port(self) -> OutputPort:
        return self._velocity_estimated_port

    def get_status_output_port(self) -> OutputPort:
        return self._status_port

    def _Field(self, context: Context, name: str) -> np.ndarray:
        link = context.get_abstract_state(self._state_index).get_value()
        if link.status is None:
            return np.full(UR_NUM_JOINTS, np.nan)
        return getattr(link.status, name)

    def _Absorb(self, link: UrLinkStatus) -> UrLinkStatus:
        """Returns ``link`` updated with the buffered message, if new."""
        now = WallClockMicroseconds()
        latest = self._latest
        if latest.sequence == link.sequence:
            new = dataclasses.replace(link, checked_utime=now)
        else:
            try:
                status = DecodeUrStatus(latest.data)
            except UrMessageError as e:
                rejected = link.rejected_count + 1
                if rejected % _LOG_EVERY == 1:
                    _logger.warning(
                        "ignoring a message on %s (%d so far): %s",
                        self._channel,
                        rejected,
                        e,
                    )
                new = dataclasses.replace(
                    link,
                    checked_utime=now,
                    rejected_count=rejected,
                    sequence=latest.sequence,
                )
            else:
                new = dataclasses.replace(
                    link,
                    status=status,
                    receive_utime=latest.receive_utime,
                    checked_utime=now,
                    message_count=link.message_count + 1,
                    sequence=latest.sequence,
                )
        if link.has_status and link.is_fresh != new.is_fresh:
            if new.is_fresh:
                _logger.info("status on %s is fresh again", self._channel)
            else:
                _logger.warning(
                    "no status on %s for %.3f s (> %.3f s): holding, "
                    "nothing is commanded until it resumes",
                    self._channel,
                    new.AgeAt(now),
                    self._status_timeout,
                )
        return new

    def _Initialize(self, context: Context, state: State) -> EventStatus:
        link = context.get_abstract_state(self._state_index).get_value()
        deadline = time.monotonic() + self._startup_timeout
        link = self._Absorb(link)
        while not link.has_status:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HardwareTimeoutError(
                    f"no lcmt_ur_status on channel '{self._channel}' "
                    f"(LCM URL '{self._lcm.get_lcm_url()}') within "
                    f"{self._startup_timeout} s ({link.rejected_count} "
                    "messages of another type ignored); start "
                    "drake-ur-driver (or the simulated driver), check "
                    "that its --lcm_url and --lcm_status_channel match "
                    "the scenario's hardware section, or raise "
                    "hardware.startup_timeout."
                )
            # Pumps every subscription on this LCM, the camera's included.
            self._lcm.HandleSubscriptions(
                timeout_millis=max(1, min(50, int(remaining * 1000)))
            )
            link = self._Absorb(link)
        state.get_mutable_abstract_state(self._state_index).set_value(link)
        return EventStatus.Succeeded()

    def _Update(self, context: Context, state: State) -> EventStatus:
        # LcmInterfaceSystem pumps the LCM only after each step's events;
        # pumping here too (non-blocking) saves a cycle of latency.
        self._lcm.HandleSubscriptions(timeout_millis=0)
        link = context.get_abstract_state(self._state_index).get_value()
        new = self._Absorb(link)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()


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
        link.status_timeout) or "non_finite" (the command has a NaN or
        inf). The robot mode is not checked: the driver reports it, and a
        non-RUNNING arm does not execute servoj targets anyway.
    """
    if link.status is None:
        return None, "waiting"
    if not link.IsFreshAt(now_utime):
        return None, "stale"
    q_commanded = np.asarray(q_commanded, dtype=float)
    if not np.all(np.isfinite(q_commanded)):
        return None, "non_finite"
    q = ClampJointStep(q_commanded, link.status.joint_position, max_joint_step)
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
    status, when the status is older than its status_timeout at publish
    time, or for a non-finite command; see
    DecideUrCommand. The system has no state. (A Simulator runs a time's
    publish events before its update events, so the status a command is
    clamped against is the one copied a cycle earlier, at most 8 ms older.)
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
            ValueError: for a non-positive step or period.
        """
        super().__init__()
        if not max_joint_step > 0:
            raise ValueError(
                f"UrCommandSender: max_joint_step must be > 0 rad, got "
                f"{max_joint_step}."
            )
        if not publish_period > 0:
            raise ValueError(
                f"UrCommandSender: publish_period must be > 0 s, got "
                f"{publish_period}."
            )
        self._lcm = lcm
        self._channel = channel
        self._max_joint_step = float(max_joint_step)
        self._position_port = self.DeclareVectorInputPort(
            "position", UR_NUM_JOINTS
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
        if link.status is None or not link.IsFreshAt(now):
            # Don't even evaluate the command: its inputs may be NaN.
            q, reason = None, link.flag if link.status is None else "stale"
        else:
            q, reason = DecideUrCommand(
                self._position_port.Eval(context),
                link,
                now_utime=now,
                max_joint_step=self._max_joint_step,
            )
        if q is None:
            if reason == "non_finite":
                _logger.warning(
                    "not commanding on %s: %s", self._channel, reason
                )
            return EventStatus.DidNothing()
        message = MakeUrCommand(q=q, utime=now, mode=lcmt_ur_command.kPosition)
        self._lcm.Publish(channel=self._channel, buffer=message.encode())
        return EventStatus.Succeeded()
