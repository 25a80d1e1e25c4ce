"""A simulated drake-ur-driver: the simulated station served over LCM.

``RunSimDriver(scenario)`` runs the simulated station (MakeSimulatedStation)
in real time and talks LCM the way the real drake-ur-driver does
(docs/design.md 4), so that the controller's hardware path
(``drake-shapeservo simulate --hardware``) can be run end to end without
an arm, as Drake's hardware_sim example does:

- ``lcmt_ur_status`` at 125 Hz on ``hardware.status_channel``:
  ``joint_position``, ``joint_velocity``, ``joint_position_desired`` (what
  the driver is servoing to), ``tcp_pose`` / ``tcp_speed`` /
  ``tcp_pose_desired`` of tool0 in the robot base frame (DH kinematics),
  ``robot_mode = kRunning``, ``utime`` = wall clock [µs],
  ``robot_utime`` = simulated time [µs]; currents and forces are not
  simulated and read 0.
- ``lcmt_ur_command`` on ``hardware.command_channel``, honoured in position
  mode only. A command is rejected (and logged) when its bytes are not an
  ``lcmt_ur_command``, its ``control_mode_expected`` is not ``kPosition``,
  its ``utime`` is more than 0.1 s from the driver's wall clock, or its
  joint positions are not finite. After 5 cycles without an accepted
  command the driver stops commanding and holds the arm where it is
  measured at that moment, as the real driver stops the arm.
- the depth image at the camera rate on ``hardware.image_channel`` as a
  compressed Drake ``lcmt_image_array`` (Drake 1.51.1 corrupts
  uncompressed depth on decode).

Everything the driver remembers (the servo target, missed cycles, message
counts) lives in the Context (SimUrDriverCommand's abstract state); the
only Python-side state is the latest raw command bytes the LCM callback
buffers (lcm_receiver's LatestLcmBytes, as in every receiver). The command
side is not an LcmReceiver: its state is the driver's cycle (missed cycles,
a hold position taken from an input, a count per kind of rejection), which
changes every cycle whether or not a message came, not a link record.
"""

import dataclasses
import logging
import math
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from drake import lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    EventStatus,
    InputPort,
    LeafSystem,
    OutputPort,
    State,
)
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem
from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.hardware.lcm_receiver import (
    CheckHardwareArguments,
    HardwareConfigError,
    LatestLcmBytes,
    Microseconds,
    ShouldLog,
)
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.station import CAMERA_NAME
from drake_shapeservo.hardware.ur_messages import (
    UR_COMMAND_EXPIRY_MICROSECONDS,
    UR_STATUS_PERIOD,
    DecodeUrCommand,
    UrMessageError,
    WallClockMicroseconds,
)
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS, Ur3DhForwardKinematics
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.station import MakeSimulatedStation

_logger = logging.getLogger(__name__)

UR_DRIVER_MAX_MISSED_CYCLES = 5
"""The real driver stops commanding the arm after this many cycles without
a valid command."""

# Wall-clock slice of the run loop: how quickly a signal or --duration is
# noticed, s.
_RUN_SLICE = 0.02


@dataclasses.dataclass(frozen=True)
class SimUrDriverState:
    """What the simulated driver knows; the abstract state of
    SimUrDriverCommand.

    Attributes:
        q_desired: Joint positions the arm servos to (6,) [rad]: the last
            accepted command while commanding, else the hold position.
        commanding: Whether an accepted command arrived within the last
            UR_DRIVER_MAX_MISSED_CYCLES cycles.
        missed_cycles: Cycles since the last accepted command.
        sequence: Sequence number of the last buffered message looked at.
        accepted: Commands accepted so far.
        rejected_type: Messages on the command channel that were not an
            ``lcmt_ur_command``.
        rejected_mode: Commands whose mode was not kPosition.
        rejected_expired: Commands whose utime was more than 0.1 s from the
            driver's wall clock.
        rejected_non_finite: Commands with a NaN or inf joint position.
    """

    q_desired: np.ndarray
    commanding: bool = False
    missed_cycles: int = 0
    sequence: int = 0
    accepted: int = 0
    rejected_type: int = 0
    rejected_mode: int = 0
    rejected_expired: int = 0
    rejected_non_finite: int = 0

    def Counts(self) -> dict[str, int]:
        """The message counts, by name."""
        return {
            "accepted": self.accepted,
            "rejected_type": self.rejected_type,
            "rejected_mode": self.rejected_mode,
            "rejected_expired": self.rejected_expired,
            "rejected_non_finite": self.rejected_non_finite,
        }


def UpdateSimUrDriverState(
    state: SimUrDriverState,
    data: bytes | None,
    *,
    now_utime: int,
    q_measured: np.ndarray,
    expiry_utime: int = UR_COMMAND_EXPIRY_MICROSECONDS,
    max_missed_cycles: int = UR_DRIVER_MAX_MISSED_CYCLES,
) -> tuple[SimUrDriverState, str | None]:
    """One driver cycle, as a pure function.

    Args:
        state: The state before the cycle (its sequence is left as is).
        data: The newest command bytes received this cycle, or None if none
            arrived.
        now_utime: The driver's wall clock [µs since the Unix epoch].
        q_measured: Measured joint positions (6,) [rad]; the hold position
            when commanding stops.
        expiry_utime: Largest accepted |utime - now_utime| [µs].
        max_missed_cycles: Cycles without an accepted command after which
            commanding stops.

    Returns:
        The new state and the kind of event, for logging: None (nothing
        new), "accepted", "started", "stopped", "rejected_type",
        "rejected_mode", "rejected_expired" or "rejected_non_finite".
    """
    replace = dataclasses.replace
    if data is not None:
        reason = None
        try:
            command = DecodeUrCommand(data)
        except UrMessageError:
            reason = "rejected_type"
        else:
            q = np.asarray(command.joint_position, dtype=float)
            if command.control_mode_expected != lcmt_ur_command.kPosition:
                reason = "rejected_mode"
            elif abs(int(command.utime) - int(now_utime)) > expiry_utime:
                reason = "rejected_expired"
            elif not np.all(np.isfinite(q)):
                reason = "rejected_non_finite"
        if reason is None:
            event = "accepted" if state.commanding else "started"
            new = replace(
                state,
                q_desired=q.copy(),
                commanding=True,
                missed_cycles=0,
                accepted=state.accepted + 1,
            )
            return new, event
        state = replace(state, **{reason: getattr(state, reason) + 1})
    else:
        reason = None
    missed = state.missed_cycles + 1
    if state.commanding and missed >= max_missed_cycles:
        new = replace(
            state,
            q_desired=np.array(q_measured, dtype=float),
            commanding=False,
            missed_cycles=missed,
        )
        return new, "stopped"
    return replace(state, missed_cycles=missed), reason


class SimUrDriverCommand(LeafSystem):
    """The simulated driver's command side: latest command -> servo target.

    .. pydrake_system::
        name: SimUrDriverCommand
        input_ports:
        - position_measured
        output_ports:
        - position_desired
        - driver_state

    Every ``period`` a periodic unrestricted update pumps the LCM
    (non-blocking), takes the newest buffered ``lcmt_ur_command`` and applies
    the driver's rules (UpdateSimUrDriverState). ``position_desired`` (6,)
    [rad] is the state's ``q_desired``: connect it to the station's
    ``ur3.position``. ``driver_state`` is the SimUrDriverState. At
    initialization the driver holds ``position_measured`` (the station's
    q0). The outputs depend on the state only (no direct feedthrough).
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM to subscribe on (pumped by this system's update).
            channel: Command channel, e.g. ``UR_ROBOT_COMMAND``.
            period: Driver cycle, s (> 0); 125 Hz as on CB-series arms.

        Raises:
            HardwareConfigError: for a period that is not a finite number
                > 0.
        """
        super().__init__()
        CheckHardwareArguments("SimUrDriverCommand", period=period)
        self._lcm = lcm
        self._channel = channel
        self._latest = LatestLcmBytes()
        lcm.Subscribe(channel=channel, handler=self._latest)
        self._position_measured_port = self.DeclareVectorInputPort(
            "position_measured", UR3_NUM_JOINTS
        )
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(
                SimUrDriverState(q_desired=np.zeros(UR3_NUM_JOINTS))
            )
        )
        ticket = {self.abstract_state_ticket(self._state_index)}
        self._position_desired_port = self.DeclareVectorOutputPort(
            "position_desired",
            UR3_NUM_JOINTS,
            lambda context, output: output.SetFromVector(
                self._State(context).q_desired
            ),
            prerequisites_of_calc=ticket,
        )
        self._driver_state_port = self.DeclareStateOutputPort(
            "driver_state", self._state_index
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._Update)

    def get_position_measured_input_port(self) -> InputPort:
        return self._position_measured_port

    def get_position_desired_output_port(self) -> OutputPort:
        return self._position_desired_port

    def get_driver_state_output_port(self) -> OutputPort:
        return self._driver_state_port

    def _State(self, context: Context) -> SimUrDriverState:
        return context.get_abstract_state(self._state_index).get_value()

    def _Initialize(self, context: Context, state: State) -> EventStatus:
        q = np.array(self._position_measured_port.Eval(context), dtype=float)
        new = dataclasses.replace(
            self._State(context), q_desired=q, sequence=self._latest.sequence
        )
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _Update(self, context: Context, state: State) -> EventStatus:
        self._lcm.HandleSubscriptions(timeout_millis=0)
        old = self._State(context)
        latest = self._latest
        data = latest.data if latest.sequence != old.sequence else None
        q_measured = np.array(self._position_measured_port.Eval(context))
        new, event = UpdateSimUrDriverState(
            dataclasses.replace(old, sequence=latest.sequence),
            data,
            now_utime=WallClockMicroseconds(),
            q_measured=q_measured,
        )
        self._Log(new, event)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _Log(self, new: SimUrDriverState, event: str | None) -> None:
        if event is None or event == "accepted":
            return
        if event == "started":
            _logger.info("commanding: position commands on %s", self._channel)
        elif event == "stopped":
            _logger.warning(
                "no valid command on %s for %d cycles: stopped commanding, "
                "holding q = %s rad",
                self._channel,
                new.missed_cycles,
                np.round(new.q_desired, 4).tolist(),
            )
        else:
            count = getattr(new, event)
            if ShouldLog(count):
                what = {
                    "rejected_type": "bytes that are not an lcmt_ur_command",
                    "rejected_mode": "a command not in position mode "
                    "(control_mode_expected != kPosition = "
                    f"{lcmt_ur_command.kPosition}); this driver runs in "
                    "position mode",
                    "rejected_expired": "a command whose utime is more than "
                    f"{UR_COMMAND_EXPIRY_MICROSECONDS / 1e6:g} s from the "
                    "driver's wall clock",
                    "rejected_non_finite": "a command with a NaN or inf "
                    "joint position",
                }[event]
                _logger.warning(
                    "ignoring %s on %s (%d so far)", what, self._channel, count
                )


def _RotationVector(X: RigidTransform) -> np.ndarray:
    angle_axis = X.rotation().ToAngleAxis()
    return angle_axis.angle() * angle_axis.axis()


def _TcpPose(q: np.ndarray) -> np.ndarray:
    X = Ur3DhForwardKinematics(q)
    return np.concatenate([X.translation(), _RotationVector(X)])


def _TcpSpeed(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Tool0's [linear; angular] velocity in the base frame, by central
    differences of the DH kinematics along v."""
    h = 1e-6
    X_plus = Ur3DhForwardKinematics(q + h * v)
    X_minus = Ur3DhForwardKinematics(q - h * v)
    linear = (X_plus.translation() - X_minus.translation()) / (2 * h)
    R_delta = X_plus.rotation().multiply(X_minus.rotation().inverse())
    angular = _RotationVector(RigidTransform(R_delta, np.zeros(3))) / (2 * h)
    return np.concatenate([linear, angular])


class SimUrStatusPublisher(LeafSystem):
    """Publishes the simulated arm's ``lcmt_ur_status`` at 125 Hz.

    .. pydrake_system::
        name: SimUrStatusPublisher
        input_ports:
        - position_measured
        - velocity_estimated
        - position_desired

    Inputs (6,) [rad], [rad/s], [rad]. Each message is stamped with the
    wall clock (``utime``) and the simulated time (``robot_utime``), with
    ``robot_mode = kRunning``; see the module docstring for the other
    fields. Stateless.
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM to publish on.
            channel: Status channel, e.g. ``UR_ROBOT_STATUS``.
            period: Publish period, s (> 0).

        Raises:
            HardwareConfigError: for a period that is not a finite number
                > 0.
        """
        super().__init__()
        CheckHardwareArguments("SimUrStatusPublisher", period=period)
        self._lcm = lcm
        self._channel = channel
        self._q_port = self.DeclareVectorInputPort(
            "position_measured", UR3_NUM_JOINTS
        )
        self._v_port = self.DeclareVectorInputPort(
            "velocity_estimated", UR3_NUM_JOINTS
        )
        self._q_desired_port = self.DeclareVectorInputPort(
            "position_desired", UR3_NUM_JOINTS
        )
        self.DeclarePeriodicPublishEvent(period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    def MakeStatus(self, context: Context) -> lcmt_ur_status:
        """The message this system would publish now (for tests)."""
        q = np.array(self._q_port.Eval(context), dtype=float)
        v = np.array(self._v_port.Eval(context), dtype=float)
        q_desired = np.array(self._q_desired_port.Eval(context), dtype=float)
        message = lcmt_ur_status()
        message.utime = WallClockMicroseconds()
        message.robot_utime = Microseconds(context.get_time())
        message.robot_mode = lcmt_ur_status.kRunning
        message.joint_position = q.tolist()
        message.joint_velocity = v.tolist()
        message.joint_position_desired = q_desired.tolist()
        message.joint_velocity_desired = [0.0] * UR3_NUM_JOINTS
        message.tcp_pose = _TcpPose(q).tolist()
        message.tcp_speed = _TcpSpeed(q, v).tolist()
        message.tcp_pose_desired = _TcpPose(q_desired).tolist()
        return message

    def _Publish(self, context: Context) -> EventStatus:
        message = self.MakeStatus(context)
        self._lcm.Publish(channel=self._channel, buffer=message.encode())
        return EventStatus.Succeeded()


def MakeSimUrDriver(scenario: Scenario, *, lcm: DrakeLcmInterface) -> Diagram:
    """Builds the simulated driver: the simulated station plus its LCM side.

    Args:
        scenario: The set-up; ``hardware`` gives the channels, ``camera``
            the image rate.
        lcm: The LCM to serve on (pumped by an LcmInterfaceSystem and the
            command system).

    Returns:
        The Diagram, named "sim_ur_driver", with subsystems "station"
        (MakeSimulatedStation), "ur3.driver_command"
        (SimUrDriverCommand), "ur3.status_publisher"
        (SimUrStatusPublisher) and the image publisher.

    Raises:
        StationBuildError: the scenario's station cannot be built.
    """
    hardware = scenario.hardware
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    station, _ = MakeSimulatedStation(scenario)
    builder.AddNamedSystem("station", station)

    command = builder.AddNamedSystem(
        "ur3.driver_command",
        SimUrDriverCommand(lcm, channel=hardware.command_channel),
    )
    q_port = station.GetOutputPort("ur3.position_measured")
    builder.Connect(q_port, command.get_position_measured_input_port())
    builder.Connect(
        command.get_position_desired_output_port(),
        station.GetInputPort("ur3.position"),
    )
    status = builder.AddNamedSystem(
        "ur3.status_publisher",
        SimUrStatusPublisher(lcm, channel=hardware.status_channel),
    )
    builder.Connect(q_port, status.GetInputPort("position_measured"))
    builder.Connect(
        station.GetOutputPort("ur3.velocity_estimated"),
        status.GetInputPort("velocity_estimated"),
    )
    builder.Connect(
        command.get_position_desired_output_port(),
        status.GetInputPort("position_desired"),
    )

    _AddImagePublisher(builder, lcm, scenario, station)
    diagram = builder.Build()
    diagram.set_name("sim_ur_driver")
    return diagram


def _AddImagePublisher(
    builder: DiagramBuilder,
    lcm: DrakeLcmInterface,
    scenario: Scenario,
    station: Diagram,
) -> None:
    """Publishes the station's depth image on the image channel, compressed
    (Drake 1.51.1 corrupts uncompressed depth on decode)."""
    hardware = scenario.hardware
    camera = scenario.camera.config
    to_lcm = builder.AddNamedSystem(
        f"{CAMERA_NAME}.to_lcm", ImageToLcmImageArrayT(do_compress=True)
    )
    image_port = to_lcm.DeclareImageInputPort[PixelType.kDepth32F](CAMERA_NAME)
    builder.Connect(
        station.GetOutputPort(f"{CAMERA_NAME}.depth_image"), image_port
    )
    # The camera's hold samples at capture_offset + k / fps; publish just
    # after (a time's publish events run before its updates).
    image_publisher = builder.AddNamedSystem(
        f"{CAMERA_NAME}.image_publisher",
        LcmPublisherSystem.Make(
            channel=hardware.image_channel,
            lcm_type=lcmt_image_array,
            lcm=lcm,
            publish_period=1.0 / camera.fps,
            publish_offset=camera.capture_offset + 1e-4,
            use_cpp_serializer=True,
        ),
    )
    builder.Connect(
        to_lcm.image_array_t_msg_output_port(),
        image_publisher.get_input_port(),
    )


@dataclasses.dataclass(frozen=True)
class SimDriverResult:
    """How a driver run ended.

    Attributes:
        sim_time: Simulated time reached, s.
        wall_time: Wall time of the run (after the build), s.
        real_time_factor: sim_time / wall_time (at most about 1: the
            simulator is paced to real time; below 1 it lagged).
        stop_reason: "duration", "SIGINT" or "SIGTERM".
        counts: The command counts (SimUrDriverState.Counts()).
        q_final: Measured joint positions at the end (6,) [rad].
    """

    sim_time: float
    wall_time: float
    real_time_factor: float
    stop_reason: str
    counts: dict
    q_final: np.ndarray


@contextmanager
def _StopOnSignals(stop: dict) -> Iterator[None]:
    """Records SIGINT/SIGTERM in ``stop`` instead of raising, while active."""

    def handler(signum, frame):
        stop["reason"] = signal.Signals(signum).name

    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def RunSimDriver(
    scenario: Scenario,
    *,
    duration: float | None = None,
    lcm_url: str | None = None,
    stream=None,
) -> SimDriverResult:
    """Serves the simulated station on LCM in real time until stopped.

    The simulator runs at ``target_realtime_rate = 1`` (the real driver's
    clock is the wall clock). It stops cleanly at ``duration`` (simulated
    seconds) or on SIGINT/SIGTERM (handled only while this runs, from the
    main thread).

    Args:
        scenario: The set-up; see MakeSimUrDriver.
        duration: Simulated time to run, s; None runs until a signal.
        lcm_url: LCM URL; default ``scenario.hardware.lcm``.
        stream: Where the start and end lines go (default stderr).

    Returns:
        How the run ended.

    Raises:
        HardwareConfigError: for a non-positive duration.
        StationBuildError: the scenario's station cannot be built.
    """
    if duration is not None and not duration > 0:
        raise HardwareConfigError(
            f"RunSimDriver: duration must be > 0 s; got {duration}."
        )
    stream = stream or sys.stderr
    lcm = MakeDrakeLcm(scenario.hardware.lcm, lcm_url=lcm_url)
    diagram = MakeSimUrDriver(scenario, lcm=lcm)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    hardware = scenario.hardware
    stop = {}
    end = math.inf if duration is None else float(duration)
    with _StopOnSignals(stop):
        simulator.Initialize()
        print(
            f"sim-driver: serving scenario '{scenario.name}' on "
            f"{lcm.get_lcm_url()} (status {hardware.status_channel} at "
            f"{1.0 / UR_STATUS_PERIOD:g} Hz, commands "
            f"{hardware.command_channel}, depth images "
            f"{hardware.image_channel} at {scenario.camera.config.fps:g} Hz)",
            file=stream,
            flush=True,
        )
        wall_start = time.perf_counter()
        while "reason" not in stop and context.get_time() < end:
            simulator.AdvanceTo(min(end, context.get_time() + _RUN_SLICE))
        wall = time.perf_counter() - wall_start
    result = _SimDriverResult(
        diagram, context, wall, stop.get("reason", "duration")
    )
    counts = ", ".join(f"{k} {v}" for k, v in result.counts.items())
    print(
        f"sim-driver: stopped ({result.stop_reason}) at t = "
        f"{result.sim_time:.2f} s after {wall:.2f} s wall (real-time factor "
        f"{result.real_time_factor:.2f}); commands: {counts}",
        file=stream,
        flush=True,
    )
    return result


def _SimDriverResult(
    diagram: Diagram, context: Context, wall: float, stop_reason: str
) -> SimDriverResult:
    """How the run in ``context`` (of MakeSimUrDriver's diagram) ended."""
    command = diagram.GetSubsystemByName("ur3.driver_command")
    station = diagram.GetSubsystemByName("station")
    state = command.get_driver_state_output_port().Eval(
        command.GetMyContextFromRoot(context)
    )
    q_final = np.array(
        station.GetOutputPort("ur3.position_measured").Eval(
            station.GetMyContextFromRoot(context)
        )
    )
    t = context.get_time()
    return SimDriverResult(
        sim_time=t,
        wall_time=wall,
        real_time_factor=t / wall if wall > 0 else math.nan,
        stop_reason=stop_reason,
        counts=state.Counts(),
        q_final=q_final,
    )
