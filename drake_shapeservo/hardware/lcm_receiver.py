"""Receiving one LCM channel: the pattern every hardware receiver shares.

docs/design.md 4. The robot status (UrStatusReceiver), the depth images
(LcmDepthImageReceiver) and the shape measurement over LCM
(targets.hardware.MeasureShapeOverLcm) all receive the same way:

- ``LatestLcmBytes``: the LCM callback keeps only the newest raw bytes,
  their wall-clock receive time and a count. It is the one piece of
  Python-side state: a DrakeLcm callback has to put bytes somewhere.
- ``LcmChannelReader``: subscribes such a buffer and decodes what is new
  (``Absorb``); bytes the decoder rejects are counted and logged (the
  first, each new reason, then every LOG_EVERY-th) and otherwise ignored.
  ``WaitForMessage`` pumps the LCM until a usable message arrives, or
  raises HardwareTimeoutError naming the channel.
- ``LcmLinkStatus``: what is known about the stream, as a frozen record:
  counts, the receive time of the latest usable message and its freshness
  by the wall clock (``FlagAt``).
- ``LcmReceiver``: the LeafSystem base. Its abstract state is the record;
  an initialization event and a periodic unrestricted update copy the
  buffer into it (as Drake's own LcmSubscriberSystem does), logging flag
  changes. A subclass says only how to decode (its reader) and what to
  output (``_Accept`` stores the decoded value; its own output ports).
"""

import dataclasses
import logging
import time
from collections.abc import Callable
from typing import Generic, Literal, TypeVar

from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import (
    Context,
    EventStatus,
    LeafSystem,
    OutputPort,
    State,
)

from drake_shapeservo.common.checks import CheckPositiveFinite
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.ur_messages import (
    UR_STATUS_PERIOD,
    WallClockMicroseconds,
)

_logger = logging.getLogger(__name__)

LOG_EVERY = round(1.0 / UR_STATUS_PERIOD)
"""A repeated problem is logged the first time, then every LOG_EVERY-th
time (about once a second at the station's 125 Hz cycle)."""

# How long one blocking HandleSubscriptions may take while waiting, ms: how
# quickly a deadline is noticed.
_WAIT_SLICE_MILLIS = 50

LinkFlag = Literal["waiting", "missing", "ok", "stale"]
"""The states of a stream (LcmLinkStatus.FlagAt)."""

T = TypeVar("T")
Link = TypeVar("Link", bound="LcmLinkStatus")


class HardwareTimeoutError(ShapeServoError, RuntimeError):
    """No usable message arrived on a hardware channel in the allowed time."""


class HardwareConfigError(ShapeServoError, ValueError):
    """A hardware system was given an unusable timeout, period, step or
    image size."""


def CheckHardwareArguments(owner: str, **values: float) -> None:
    """Checks that each named value is a finite number > 0.

    Raises:
        HardwareConfigError: naming ``owner`` and the first bad argument.
    """
    for name, value in values.items():
        CheckPositiveFinite(f"{owner}: {name}", value, HardwareConfigError)


def ShouldLog(count: int, *, new_reason: bool = False) -> bool:
    """Whether the ``count``-th occurrence (from 1) of a problem is logged:
    the first, every LOG_EVERY-th after it, and any with a new reason."""
    return new_reason or count % LOG_EVERY == 1


def Microseconds(seconds: float) -> int:
    """A duration in seconds as whole microseconds (rounded)."""
    return round(seconds * 1_000_000)


class LatestLcmBytes:
    """An LCM subscription handler that keeps only the newest message.

    Systems copy it into their Context in a periodic update and read only
    the Context afterwards.

    Attributes:
      data: the latest message's raw bytes (b"" before any).
      receive_utime: wall-clock microseconds when it arrived (0 before).
      sequence: how many messages arrived.
    """

    __slots__ = ("data", "receive_utime", "sequence")

    def __init__(self) -> None:
        self.data = b""
        self.receive_utime = 0
        self.sequence = 0

    def __call__(self, data: bytes) -> None:
        self.data = bytes(data)
        self.receive_utime = WallClockMicroseconds()
        self.sequence += 1


@dataclasses.dataclass(frozen=True)
class LcmLinkStatus:
    """What a receiver knows about the stream on its channel.

    Attributes:
        timeout: Allowed age of the latest usable message, s; also how
            long after start the first may take before the stream is
            "missing".
        flag: As of the receiver's last update (see FlagAt):
            ``"waiting"``, ``"missing"``, ``"ok"`` or ``"stale"``.
        receive_utime: Wall-clock time [µs since the Unix epoch] at which
            the latest usable message was received here (0 before the
            first). Age is measured from this, not from a time stamp in
            the message, so that a clock offset between the sender's
            machine and this one does not read as staleness.
        start_utime: Wall-clock time [µs] of the receiver's initialization
            (0 if the context was not initialized).
        message_count: Usable messages received so far.
        rejected_count: Messages on the channel ignored so far (another
            type, truncated, or otherwise unusable).
        last_rejection: Why the latest ignored message was ignored (""
            if none was).
        sequence: Callback count at the last look at the receive buffer.
    """

    timeout: float = 0.0
    flag: LinkFlag = "waiting"
    receive_utime: int = 0
    start_utime: int = 0
    message_count: int = 0
    rejected_count: int = 0
    last_rejection: str = ""
    sequence: int = 0

    @property
    def has_message(self) -> bool:
        """Whether a usable message has ever arrived."""
        return self.message_count > 0

    def AgeAt(self, now_utime: int) -> float:
        """Age of the latest usable message at wall time ``now_utime`` [µs],
        s; infinite before the first."""
        if not self.has_message:
            return float("inf")
        return (now_utime - self.receive_utime) * 1e-6

    def IsFreshAt(self, now_utime: int) -> bool:
        """Whether a usable message no older than ``timeout`` exists at
        ``now_utime`` [µs] (exactly ``timeout`` old is still fresh)."""
        return (
            self.has_message
            and now_utime - self.receive_utime <= Microseconds(self.timeout)
        )

    def FlagAt(self, now_utime: int) -> LinkFlag:
        """The stream's state at wall time ``now_utime`` [µs].

        Returns:
            ``"waiting"`` (no usable message yet, started at most
            ``timeout`` ago), ``"missing"`` (none yet, for longer),
            ``"ok"`` (IsFreshAt) or ``"stale"`` (the latest is older).
        """
        if self.has_message:
            return "ok" if self.IsFreshAt(now_utime) else "stale"
        waited = now_utime - self.start_utime
        return "waiting" if waited <= Microseconds(self.timeout) else "missing"


class LcmChannelReader(Generic[T]):
    """Subscribes to one channel and decodes its newest message on demand.

    Not a System: the receivers hold one and keep its results (the
    LcmLinkStatus) in their Context; MeasureShapeOverLcm, which runs no
    diagram, keeps them in local variables.
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        decode: Callable[[bytes], T],
        error: type[Exception],
        noun: str,
    ) -> None:
        """
        Args:
            lcm: The LCM to subscribe on.
            channel: The channel.
            decode: Turns a message's bytes into the value it carries;
                raises ``error`` for bytes it cannot use.
            error: The exception type that means "ignore these bytes"
                (anything else is a bug and propagates).
            noun: What the channel carries, for messages ("status",
                "depth image").
        """
        self._lcm = lcm
        self._channel = channel
        self._decode = decode
        self._error = error
        self._noun = noun
        self._latest = LatestLcmBytes()
        lcm.Subscribe(channel=channel, handler=self._latest)

    @property
    def channel(self) -> str:
        return self._channel

    @property
    def noun(self) -> str:
        return self._noun

    def Pump(self) -> None:
        """Delivers what has arrived on the LCM (every subscription on it),
        without blocking."""
        self._lcm.HandleSubscriptions(timeout_millis=0)

    def Absorb(self, link: Link) -> tuple[Link, T | None]:
        """Decodes the buffered message if it is newer than ``link`` says.

        Args:
            link: The record so far.

        Returns:
            (``link`` updated, the decoded value) for a new usable message;
            (``link`` with the rejection counted, None) for new bytes the
            decoder rejects (logged); (``link`` itself, None) if nothing is
            new. The flag is left as it was (see LcmLinkStatus.FlagAt).
        """
        latest = self._latest
        if latest.sequence == link.sequence:
            return link, None
        try:
            value = self._decode(latest.data)
        except self._error as e:
            reason = str(e)
            rejected = link.rejected_count + 1
            if ShouldLog(rejected, new_reason=reason != link.last_rejection):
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
            return link, None
        link = dataclasses.replace(
            link,
            receive_utime=latest.receive_utime,
            message_count=link.message_count + 1,
            sequence=latest.sequence,
        )
        return link, value

    def WaitForMessage(
        self, link: Link, *, timeout: float, hint: str
    ) -> tuple[Link, T]:
        """Pumps the LCM until a new usable message arrives.

        Rejected bytes do not extend the wait: it has one deadline.

        Args:
            link: The record so far; a message counts if it is newer.
            timeout: Longest wait, s (wall clock).
            hint: What to tell the user to do, ending the error message.

        Returns:
            The updated record and the decoded value.

        Raises:
            HardwareTimeoutError: none within ``timeout``; the message names
                the channel, the LCM URL and the messages ignored.
        """
        deadline = time.monotonic() + timeout
        while True:
            link, value = self.Absorb(link)
            if value is not None:
                return link, value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HardwareTimeoutError(
                    self._TimeoutMessage(link, timeout, hint)
                )
            # Pumps every subscription on this LCM, not just this one.
            self._lcm.HandleSubscriptions(
                timeout_millis=max(
                    1, min(_WAIT_SLICE_MILLIS, int(remaining * 1000))
                )
            )

    def _TimeoutMessage(
        self, link: LcmLinkStatus, timeout: float, hint: str
    ) -> str:
        last = (
            f"; the last: {link.last_rejection}" if link.last_rejection else ""
        )
        return (
            f"no {self._noun} message on channel '{self._channel}' (LCM URL "
            f"'{self._lcm.get_lcm_url()}') within {timeout} s "
            f"({link.rejected_count} messages on it ignored{last}); {hint}"
        )


class LcmReceiver(LeafSystem):
    """Base of the systems that receive one LCM channel into their Context.

    .. pydrake_system::
        name: LcmReceiver
        output_ports:
        - status

    ``status`` is the abstract state: an LcmLinkStatus (a subclass's
    record). Every ``update_period`` a periodic unrestricted update (pumping
    the LCM first if ``pump``) absorbs the reader's newest message, stores
    a usable one through ``_Accept`` and sets the flag as of the wall clock;
    it reports DidNothing when nothing changed. At initialization the
    record's start time is set and, with a ``startup_timeout``, the
    receiver waits for the first usable message (raising
    HardwareTimeoutError). Flag changes are logged: to "stale" and
    "missing" as warnings ending in the subclass's ``_STALE_CONSEQUENCE`` /
    ``_MISSING_CONSEQUENCE``, back to "ok" as info.

    Subclasses declare their value outputs with
    ``prerequisites_of_calc={self.link_ticket()}`` (plus any state of their
    own), read the record with ``_Link``, and end their ``__init__`` with
    ``_DeclareStatusOutputPort()``.
    """

    _STALE_CONSEQUENCE = "no data until it resumes"
    _MISSING_CONSEQUENCE = "no data"

    def __init__(
        self,
        reader: LcmChannelReader,
        *,
        link: LcmLinkStatus,
        update_period: float,
        pump: bool,
        startup_timeout: float | None = None,
        startup_hint: str = "",
    ) -> None:
        """
        Args:
            reader: Subscribes and decodes.
            link: The initial record (its ``timeout`` is the freshness
                limit).
            update_period: Period of the buffer-to-state copy, s.
            pump: Whether the update pumps the LCM itself (non-blocking)
                before looking, so that a message is copied in the cycle it
                arrives (LcmInterfaceSystem pumps only after each step's
                events).
            startup_timeout: If given, initialization waits this long (s)
                for the first usable message.
            startup_hint: What the timeout error tells the user to do.
        """
        super().__init__()
        self._reader = reader
        self._pump = pump
        self._startup_timeout = startup_timeout
        self._startup_hint = startup_hint
        self._link_index = self.DeclareAbstractState(AbstractValue.Make(link))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            update_period, 0.0, self._Update
        )

    def _DeclareStatusOutputPort(self) -> None:
        """Declares ``status``; subclasses call it after their own outputs,
        so that it is the last port."""
        self._status_port = self.DeclareStateOutputPort(
            "status", self._link_index
        )

    def get_status_output_port(self) -> OutputPort:
        return self._status_port

    def link_ticket(self):
        """The dependency ticket of the record's state."""
        return self.abstract_state_ticket(self._link_index)

    def _Link(self, context: Context) -> LcmLinkStatus:
        return context.get_abstract_state(self._link_index).get_value()

    def _Accept(
        self, state: State, link: LcmLinkStatus, value
    ) -> LcmLinkStatus:
        """Stores a new decoded value; returns the record to keep."""
        raise NotImplementedError(
            f"{type(self).__name__} must say what it keeps of a message."
        )

    def _Initialize(self, context: Context, state: State) -> EventStatus:
        old = self._Link(context)
        link = dataclasses.replace(old, start_utime=WallClockMicroseconds())
        if self._startup_timeout is None or link.has_message:
            link, value = self._reader.Absorb(link)
        else:
            link, value = self._reader.WaitForMessage(
                link, timeout=self._startup_timeout, hint=self._startup_hint
            )
        self._Commit(state, old, link, value)
        return EventStatus.Succeeded()

    def _Update(self, context: Context, state: State) -> EventStatus:
        if self._pump:
            self._reader.Pump()
        old = self._Link(context)
        new, value = self._reader.Absorb(old)
        if self._Commit(state, old, new, value) is old:
            return EventStatus.DidNothing()
        return EventStatus.Succeeded()

    def _Commit(
        self, state: State, old: LcmLinkStatus, new: LcmLinkStatus, value
    ) -> LcmLinkStatus:
        """Stores ``value`` (if any) and the record with its flag as of
        now; returns the record, ``old`` itself if nothing changed."""
        if value is not None:
            new = self._Accept(state, new, value)
        now = WallClockMicroseconds()
        flag = new.FlagAt(now)
        if flag != new.flag:
            new = dataclasses.replace(new, flag=flag)
        if new is not old:
            self._LogFlagChange(old, new, now)
            state.get_mutable_abstract_state(self._link_index).set_value(new)
        return new

    def _LogFlagChange(
        self, old: LcmLinkStatus, new: LcmLinkStatus, now: int
    ) -> None:
        if new.flag == old.flag:
            return
        noun, channel = self._reader.noun, self._reader.channel
        if new.flag == "stale":
            _logger.warning(
                "no %s on %s for %.3f s (> %.3f s): %s",
                noun,
                channel,
                new.AgeAt(now),
                new.timeout,
                self._STALE_CONSEQUENCE,
            )
        elif new.flag == "missing":
            last = new.last_rejection
            _logger.warning(
                "no %s on %s within %.3f s of start (%d messages on it "
                "ignored%s): %s",
                noun,
                channel,
                new.timeout,
                new.rejected_count,
                f"; the last: {last}" if last else "",
                self._MISSING_CONSEQUENCE,
            )
        elif new.flag == "ok" and old.flag in ("stale", "missing"):
            _logger.info("%s on %s is fresh again", noun, channel)
