"""Helpers for the drake-ur-driver LCM messages (docs/design.md 4).

The messages themselves are the lcm-gen bindings in
``drake_shapeservo.hardware.lcmtypes.drake_ur_driver``; this module builds
commands,
turns status messages into a plain dataclass, and supplies the wall-clock
timestamp the real driver insists on.
"""

import dataclasses
import struct
import time

import numpy as np
from numpy.typing import ArrayLike

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS

UR_STATUS_PERIOD = 1.0 / 125.0
"""Period of the driver's status messages on CB-series arms, s (125 Hz); the
station's receivers and command sender run at the same rate."""

UR_COMMAND_EXPIRY_MICROSECONDS = 100_000
"""The real driver drops a command whose utime is further than this from its
own wall clock (its ``--expire_sec`` default, 0.1 s)."""

UR_ROBOT_MODE_NAMES = {
    -1: "NO_CONTROLLER",
    lcmt_ur_status.kDisconnected: "DISCONNECTED",
    lcmt_ur_status.kConfirmSafety: "CONFIRM_SAFETY",
    lcmt_ur_status.kBooting: "BOOTING",
    lcmt_ur_status.kPowerOff: "POWER_OFF",
    lcmt_ur_status.kPowerOn: "POWER_ON",
    lcmt_ur_status.kIdle: "IDLE",
    lcmt_ur_status.kBackdrive: "BACKDRIVE",
    lcmt_ur_status.kRunning: "RUNNING",
    lcmt_ur_status.kUpdatingFirmware: "UPDATING_FIRMWARE",
}
"""RTDE robot_mode values by name. The driver copies RTDE's robot_mode
through unchanged, so -1 (no controller) can arrive although the message
definition has no constant for it."""

_JOINT_MODES = (
    lcmt_ur_command.kStatusOnly,
    lcmt_ur_command.kVelocity,
    lcmt_ur_command.kPosition,
)

_STATUS_ARRAY_FIELDS = (
    "joint_position",
    "joint_position_desired",
    "joint_velocity",
    "joint_velocity_desired",
    "joint_acceleration_desired",
    "joint_current",
    "joint_current_desired",
    "tcp_pose",
    "tcp_speed",
    "tcp_force",
    "tcp_pose_desired",
    "tcp_speed_desired",
)

INT64_RANGE = (-(2**63), 2**63 - 1)
"""The values an LCM ``int64_t`` (a ``utime``) can hold."""


class UrMessageError(ShapeServoError, ValueError):
    """Raised for a UR command that cannot be built or a status that cannot
    be decoded."""


def WallClockMicroseconds() -> int:
    """Returns the wall-clock time in integer microseconds since the Unix epoch.

    Stamp every ``lcmt_ur_command`` with this, not with simulation time: the
    driver compares ``utime`` with its own wall clock and drops commands more
    than UR_COMMAND_EXPIRY_MICROSECONDS away.
    """
    return time.time_ns() // 1000


def _JointVector(name: str, value: ArrayLike) -> np.ndarray:
    vector = np.asarray(value, dtype=float)
    if vector.shape != (UR3_NUM_JOINTS,):
        raise UrMessageError(
            f"{name} must have shape ({UR3_NUM_JOINTS},), got shape "
            f"{vector.shape}; pass one value per UR joint, base to wrist 3."
        )
    if not np.all(np.isfinite(vector)):
        raise UrMessageError(
            f"{name} must be finite, got {vector.tolist()}; the driver would "
            "forward a NaN or inf straight to the arm."
        )
    return vector


def MakeUrCommand(
    *,
    q: ArrayLike,
    utime: int,
    mode: int = lcmt_ur_command.kPosition,
    v: ArrayLike | None = None,
) -> lcmt_ur_command:
    """Builds a joint-space ``lcmt_ur_command``.

    Args:
        q: Commanded joint positions [rad], shape (6,), base to wrist 3.
        utime: Wall-clock time [µs] since the Unix epoch, normally
            WallClockMicroseconds(); never simulation time.
        mode: ``control_mode_expected``; one of ``lcmt_ur_command.kPosition``
            (servoj on q), ``kVelocity`` (speedj on v) or ``kStatusOnly``.
            It must equal the driver's ``--control_mode`` or the driver
            skips the command.
        v: Commanded joint velocities [rad/s], shape (6,); required for
            kVelocity, zeros if None otherwise.

    Returns:
        The message, TCP fields zero.

    Raises:
        UrMessageError: for a wrong shape, a non-finite value, an unknown or
            TCP mode, kVelocity without v, or a utime outside int64.
    """
    if mode not in _JOINT_MODES:
        raise UrMessageError(
            f"mode {mode!r} is not a joint-space control mode; use "
            f"lcmt_ur_command.kPosition ({lcmt_ur_command.kPosition}), "
            f"kVelocity ({lcmt_ur_command.kVelocity}) or kStatusOnly "
            f"({lcmt_ur_command.kStatusOnly}). For TCP modes fill an "
            "lcmt_ur_command directly."
        )
    if mode == lcmt_ur_command.kVelocity and v is None:
        raise UrMessageError(
            "mode kVelocity sends joint_velocity to the arm; pass v."
        )
    if isinstance(utime, bool) or not isinstance(utime, int | np.integer):
        raise UrMessageError(
            f"utime must be an integer number of microseconds, got "
            f"{utime!r}; use WallClockMicroseconds()."
        )
    if not INT64_RANGE[0] <= int(utime) <= INT64_RANGE[1]:
        raise UrMessageError(f"utime {utime} does not fit in an int64.")
    q = _JointVector("q", q)
    v = np.zeros(UR3_NUM_JOINTS) if v is None else _JointVector("v", v)
    message = lcmt_ur_command()
    message.utime = int(utime)
    message.joint_position = q.tolist()
    message.joint_velocity = v.tolist()
    message.control_mode_expected = int(mode)
    return message


@dataclasses.dataclass(frozen=True)
class UrStatus:
    """A decoded ``lcmt_ur_status``; field names follow the message.

    Joint arrays have shape (6,), base to wrist 3: positions [rad],
    velocities [rad/s], accelerations [rad/s²], currents [A]. TCP arrays
    have shape (6,) in the robot base frame: pose = position [m] then
    rotation vector [rad]; speed [m/s, rad/s]; force [N, N·m].

    Attributes:
        utime: Driver wall-clock time [µs] since the Unix epoch.
        robot_utime: Controller time [µs] since the controller started.
        robot_mode: RTDE robot mode (UR_ROBOT_MODE_NAMES).
    """

    utime: int
    robot_utime: int
    robot_mode: int
    joint_position: np.ndarray
    joint_position_desired: np.ndarray
    joint_velocity: np.ndarray
    joint_velocity_desired: np.ndarray
    joint_acceleration_desired: np.ndarray
    joint_current: np.ndarray
    joint_current_desired: np.ndarray
    tcp_pose: np.ndarray
    tcp_speed: np.ndarray
    tcp_force: np.ndarray
    tcp_pose_desired: np.ndarray
    tcp_speed_desired: np.ndarray

    @property
    def robot_mode_name(self) -> str:
        """The RTDE name of robot_mode, or ``UNKNOWN(<value>)``."""
        return UR_ROBOT_MODE_NAMES.get(
            self.robot_mode, f"UNKNOWN({self.robot_mode})"
        )

    @property
    def is_running(self) -> bool:
        """Whether the arm is powered, brakes released, and ready to move."""
        return self.robot_mode == lcmt_ur_status.kRunning


def _Decode(lcm_type, data: bytes):
    """Decodes untrusted bytes as ``lcm_type`` (fixed-size fields only, so a
    wrong fingerprint (ValueError) and a short read (struct.error) are all
    that can go wrong)."""
    try:
        return lcm_type.decode(bytes(data))
    except (ValueError, struct.error) as e:
        name = lcm_type.__name__
        raise UrMessageError(
            f"{len(data)} bytes are not an {name} ({e}); check that the "
            f"channel carries drake_ur_driver.{name} built from the same "
            ".lcm definition."
        ) from e


def DecodeUrCommand(data: bytes) -> lcmt_ur_command:
    """Decodes ``lcmt_ur_command`` bytes as an LCM callback receives them.

    Raises:
        UrMessageError: if the bytes are not an lcmt_ur_command (wrong
            fingerprint) or are truncated.
    """
    return _Decode(lcmt_ur_command, data)


def DecodeUrStatus(data: bytes | lcmt_ur_status) -> UrStatus:
    """Decodes a UR status message.

    Args:
        data: Encoded ``lcmt_ur_status`` bytes (as an LCM callback receives
            them) or an already-decoded message (as LcmSubscriberSystem
            outputs it).

    Returns:
        The status, arrays as read-only float numpy arrays.

    Raises:
        UrMessageError: if data are not an lcmt_ur_status (wrong
            fingerprint) or are truncated.
    """
    if isinstance(data, lcmt_ur_status):
        message = data
    else:
        message = _Decode(lcmt_ur_status, data)
    arrays = {}
    for name in _STATUS_ARRAY_FIELDS:
        array = np.array(getattr(message, name), dtype=float)
        array.flags.writeable = False
        arrays[name] = array
    return UrStatus(
        utime=int(message.utime),
        robot_utime=int(message.robot_utime),
        robot_mode=int(message.robot_mode),
        **arrays,
    )


def MakeUrStatus(status: UrStatus) -> lcmt_ur_status:
    """Encodes a UrStatus back into a message (for simulated drivers).

    Raises:
        UrMessageError: if an array does not have shape (6,).
    """
    message = lcmt_ur_status()
    message.utime = int(status.utime)
    message.robot_utime = int(status.robot_utime)
    message.robot_mode = int(status.robot_mode)
    for name in _STATUS_ARRAY_FIELDS:
        array = np.asarray(getattr(status, name), dtype=float)
        if array.shape != (UR3_NUM_JOINTS,):
            raise UrMessageError(
                f"UrStatus.{name} must have shape ({UR3_NUM_JOINTS},), got "
                f"{array.shape}."
            )
        setattr(message, name, array.tolist())
    return message
