"""Running a built closed loop: the Simulator, a progress line, the log.

:func:`SimulateClosedLoop` advances a :class:`~build.ClosedLoop` for the
run's duration (in real time over hardware, ending the run if the robot
status stops) and returns what the run's loggers recorded (``run_log``).
"""

import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.errors import (
    ClosedLoopArgumentError,
    HardwareLinkLostError,
)
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog, ReadRunLog
from drake_shapeservo.common.arc_feature import CENTER, RADIUS
from drake_shapeservo.hardware.ur_messages import WallClockMicroseconds
from drake_shapeservo.scenario import HardwareConfig, Scenario

DEFAULT_LINK_LOST_TIMEOUT = HardwareConfig.link_lost_timeout
"""The default of ``hardware.link_lost_timeout``: age of the latest robot
status, s, at which a hardware run gives up (the station already holds from
hardware.status_timeout on). With the monitor checking every simulator step
(at most 8 ms apart) the run ends well within 0.5 s of the driver's last
status."""

PROGRESS_PERIOD = 0.5
"""Simulated seconds between progress lines (rounded to whole frames)."""


def RunDuration(scenario: Scenario, duration: float | None) -> float:
    """The simulated time of a run, s: ``duration`` or scenario.duration.

    Raises:
      ClosedLoopArgumentError: not > 0.
    """
    duration = scenario.duration if duration is None else float(duration)
    if not duration > 0:
        raise ClosedLoopArgumentError(
            f"duration must be > 0 s; got {duration}."
        )
    return duration


class _Progress:
    """A one-line progress bar on a stream (updated in place on a TTY)."""

    def __init__(self, duration: float, stream, enabled: bool):
        self._duration = duration
        self._stream = stream
        self._enabled = enabled
        self._tty = enabled and hasattr(stream, "isatty") and stream.isatty()

    def Update(self, t: float, wall: float, error_mm: float) -> None:
        if not self._enabled:
            return
        frac = min(1.0, t / self._duration)
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        rtf = t / wall if wall > 0 else float("nan")
        line = (
            f"[{bar}] t = {t:5.1f}/{self._duration:.1f} s  "
            f"rtf {rtf:4.2f}  |e| {error_mm:7.2f} mm"
        )
        if self._tty:
            self._stream.write("\r" + line)
        else:
            self._stream.write(line + "\n")
        self._stream.flush()

    def Close(self) -> None:
        if self._tty:
            self._stream.write("\n")
            self._stream.flush()


def _LinkMonitor(station, link_lost_timeout: float, lost: dict):
    """A Simulator monitor that ends the run when the status stops."""
    status_port = station.GetOutputPort("ur3.status")

    def Monitor(root_context):
        link = status_port.Eval(station.GetMyContextFromRoot(root_context))
        age = link.AgeAt(WallClockMicroseconds())
        if link.has_status and age > link_lost_timeout:
            lost["age"] = age
            lost["sim_time"] = root_context.get_time()
            return EventStatus.ReachedTermination(
                None, f"no robot status for {age:.3f} s"
            )
        return EventStatus.DidNothing()

    return Monitor


def ProgressFrames(num_frames: int, frame_period: float) -> list[int]:
    """The frames at which a run stops to report progress: the first, one
    every PROGRESS_PERIOD and the last (1-based, increasing)."""
    stride = max(1, round(PROGRESS_PERIOD / frame_period))
    frames = list(range(1, num_frames + 1, stride))
    if num_frames >= 1 and frames[-1] != num_frames:
        frames.append(num_frames)
    return frames


def SimulateClosedLoop(
    loop: ClosedLoop,
    *,
    duration: float | None = None,
    progress: bool = True,
    progress_stream=None,
) -> ClosedLoopLog:
    """Simulates a built loop and returns its log.

    Runs to the last whole camera frame within ``duration``; over hardware
    in real time, with a monitor that ends the run when the robot status is
    older than ``loop.link_lost_timeout``. A Meshcat recording is made and
    published when the loop draws to a Meshcat.

    Args:
      loop: from BuildClosedLoop (each call simulates it afresh).
      duration: simulated time, s (default: scenario.duration).
      progress: print a progress line (sim time, real-time factor and
        |[r, p_C] - [r_d, p_Cd]| in mm).
      progress_stream: where progress goes (default stderr).

    Returns:
      The frames k / fps, k = 1 ... floor(duration * fps), and the
      real-time factor (duration over wall time).

    Raises:
      ClosedLoopArgumentError: duration not > 0.
      HardwareLinkLostError: over hardware, the status stopped mid-run (the
        station held from ``hardware.status_timeout`` on).
    """
    scenario = loop.scenario
    duration = RunDuration(scenario, duration)
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    lost = {}
    if loop.hardware:
        simulator.set_target_realtime_rate(1.0)
        simulator.set_monitor(
            _LinkMonitor(loop.systems.station, loop.link_lost_timeout, lost)
        )
    if loop.meshcat is not None:
        loop.meshcat.StartRecording()
    simulator.Initialize()

    y_port = loop.shape_servo.GetOutputPort("shape_feature")
    loop_context = loop.shape_servo.GetMyContextFromRoot(context)
    bar = _Progress(duration, progress_stream or sys.stderr, progress)
    frame_period = 1.0 / scenario.camera.config.fps
    num_frames = int(np.floor(duration / frame_period + 1e-9))
    wall_start = time.perf_counter()
    for k in ProgressFrames(num_frames, frame_period):
        t = k * frame_period
        simulator.AdvanceTo(t)
        if lost:
            break
        e = np.asarray(y_port.Eval(loop_context)) - loop.y_desired
        error_mm = np.hypot(e[RADIUS], np.linalg.norm(e[CENTER])) * 1e3
        bar.Update(t, time.perf_counter() - wall_start, error_mm)
    wall = time.perf_counter() - wall_start
    bar.Close()
    if lost:
        raise HardwareLinkLostError(
            f"no robot status on '{scenario.hardware.status_channel}' for "
            f"{lost['age']:.3f} s (limit {loop.link_lost_timeout} s) at t = "
            f"{lost['sim_time']:.2f} s: the driver stopped or died. The "
            "station held (published no command) from "
            f"{scenario.hardware.status_timeout} s without status on; "
            "stopped the run. Check the driver and the network, then start "
            "again."
        )
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    return ReadRunLog(loop.loggers, context, real_time_factor=duration / wall)
