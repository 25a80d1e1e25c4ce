"""Running a built closed loop: the Simulator, a progress line, the log.

:func:`SimulateClosedLoop` advances a :class:`~build.ClosedLoop` for the
run's duration (in real time over hardware, ending the run if the robot
status stops) and returns what the run's loggers recorded (``run_log``).

The progress line shows the error that decides convergence
(``measure.ConvergenceError``: the normalised error after its trailing
median, dimensionless) next to the value it must stay under, and its last
line the run's outcome (``outcome.RunOutcome``), e.g. (lines cut)::

    progress: normalised error = sqrt((|r - r_d| / L)^2 + ...
    [######..............] t =   4.5/15.0 s  rtf 1.10  normalised error ...
        0.0123  (converges < 0.00943)
    [####################] t =  15.0/15.0 s  rtf 1.12  normalised error ...
        0.00105 (converges < 0.00943)
    outcome: converged in 4.63 s [converged]

An opt-in early stop (``stop_when_converged_for``, off by default) ends a
simulation once it has converged and stayed converged for a settle window
(:func:`ConvergedSince`); checked where the progress line is (every
PROGRESS_PERIOD), so it adds no work to the simulator's steps. Sweeps turn
it on: a task that converged in 3 s need not simulate the other 22.
"""

import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_shapeservo.analysis.convergence import ConvergenceTime
from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.centreline_measure import (
    CentrelineConvergenceErrorOfLog,
)
from drake_shapeservo.closed_loop.errors import (
    ClosedLoopArgumentError,
    HardwareLinkLostError,
)
from drake_shapeservo.closed_loop.measure import (
    CONVERGENCE_FRACTION,
    CONVERGENCE_SMOOTHING_S,
    ConvergenceError,
    ConvergenceThreshold,
)
from drake_shapeservo.closed_loop.outcome import (
    AT_TARGET_TOLERANCE,
    RunOutcome,
)
from drake_shapeservo.closed_loop.run_log import (
    CENTRELINE_PORT,
    ClosedLoopLog,
    ReadRunLog,
)
from drake_shapeservo.hardware.ur_messages import WallClockMicroseconds
from drake_shapeservo.scenario import HardwareConfig, Scenario

DEFAULT_LINK_LOST_TIMEOUT = HardwareConfig.link_lost_timeout
"""The default of ``hardware.link_lost_timeout``: age of the latest robot
status, s, at which a hardware run gives up (the station already holds from
hardware.status_timeout on). With the monitor checking every simulator step
(at most 8 ms apart) the run ends well within 0.5 s of the driver's last
status."""

PROGRESS_PERIOD = 0.5
"""Simulated seconds between progress lines (rounded to whole frames), and
between the checks of an early stop."""

MIN_SETTLE_S = 1.0
"""Shortest settle window of an early stop, s: the final errors are means
over the last second (analysis.metrics.RunMetrics' final window), which
must then hold converged frames only."""

STOP_MARGIN = 0.5
"""An early stop needs the error that decides convergence to have stayed
below this share of its threshold (measure.ConvergenceThreshold, or
outcome.AT_TARGET_TOLERANCE for a run that started at its target) for the
settle window. A run whose error hovers near its threshold, where a later
frame could still cross it and move the convergence time, runs on to the
end, so an early stop reports the convergence time the full run would."""


def CheckSettleWindow(settle_s: float | None) -> float | None:
    """``stop_when_converged_for`` as a float (None: no early stop).

    Raises:
      ClosedLoopArgumentError: not a finite number >= MIN_SETTLE_S.
    """
    if settle_s is None:
        return None
    settle_s = float(settle_s)
    if not (np.isfinite(settle_s) and settle_s >= MIN_SETTLE_S):
        raise ClosedLoopArgumentError(
            f"stop_when_converged_for must be a settle window of at least "
            f"{MIN_SETTLE_S:g} s (the final errors are averaged over the "
            f"last second); got {settle_s}."
        )
    return settle_s


def ConvergedSince(
    loop: ClosedLoop, log: ClosedLoopLog, *, margin: float = STOP_MARGIN
) -> float | None:
    """Since when the run so far has converged, with a margin, s.

    The frames in ``log`` have the outcome ``converged`` (outcome.RunOutcome
    with the convergence time of measure's metric), and the error that
    decides it (measure.ConvergenceError) has stayed below ``margin`` times
    its threshold since the returned frame time: analysis.convergence's
    ConvergenceTime with ``margin * CONVERGENCE_FRACTION``, or, for a run
    that started at its target (no relative decay), the first valid frame
    if every later error is within ``margin * AT_TARGET_TOLERANCE``.

    Args:
      loop: the loop being simulated.
      log: its frames so far (ReadRunLog).
      margin: in (0, 1].

    Returns:
      A frame time of ``log`` (the simulated time, not from t[0]), or None
      while the run has not converged with the margin.
    """
    if log.t.size == 0 or not log.valid.any():
        return None
    # The last frame's error decides most checks at the cost of one
    # window's median (the whole series' trailing median is a Python loop
    # over every frame): above both margins, the run has not settled.
    last, threshold = ProgressError(loop, log)
    if not last <= margin * max(threshold, AT_TARGET_TOLERANCE):
        return None
    error = RunConvergenceError(loop, log)
    t_conv = ConvergenceTime(log.t, error, fraction=CONVERGENCE_FRACTION)
    outcome = RunOutcome(
        convergence_time_s=None if t_conv is None else t_conv - log.t[0],
        error=error,
        valid=log.valid,
        held=log.held,
    )
    if outcome != "converged":
        return None
    since = ConvergenceTime(
        log.t, error, fraction=margin * CONVERGENCE_FRACTION
    )
    if since is not None:
        return since
    first = int(np.argmax(log.valid))
    finite = error[first:][np.isfinite(error[first:])]
    if np.all(finite <= margin * AT_TARGET_TOLERANCE):
        return float(log.t[first])
    return None


def RunConvergenceError(
    loop: ClosedLoop, log: ClosedLoopLog, start: int = 0, stop=None
) -> np.ndarray:
    """The error that decides convergence for the frames ``start:stop``
    of ``log``: measure.ConvergenceError (the arc's normalised error) or,
    in a centreline run, centreline_measure.CentrelineConvergenceErrorOfLog
    (the max point error over the rod length); both dimensionless after
    the same trailing median."""
    if log.is_centreline:
        return CentrelineConvergenceErrorOfLog(loop.scenario, log, start, stop)
    frames = slice(start, stop)
    return ConvergenceError(
        loop.scenario,
        log.t[frames],
        log.y[frames],
        log.valid[frames],
        loop.y_desired,
    )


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

    def _Write(self, line: str, *, in_place: bool = False) -> None:
        if not self._enabled:
            return
        if self._tty and in_place:
            # Clear to the end of the line: the previous one may be longer.
            self._stream.write("\r" + line + "\x1b[K")
        else:
            self._stream.write(line + "\n")
        self._stream.flush()

    def Start(self, rod_length: float, *, centreline: bool = False) -> None:
        """Names the quantity the lines show."""
        if centreline:
            self._Write(
                "progress: normalised error = max_j |p_j - p_jd| / L over "
                f"the centreline's points (L = {rod_length:g} m; "
                "dimensionless), median over the last "
                f"{CONVERGENCE_SMOOTHING_S:g} s; the run converges once it "
                f"stays below {100 * CONVERGENCE_FRACTION:g}% of its first "
                "value"
            )
            return
        self._Write(
            "progress: normalised error = sqrt((|r - r_d| / L)^2 + "
            f"(|p_C - p_Cd| / L)^2 + angle(n, n_d)^2) (L = {rod_length:g} m,"
            f" angle in rad; dimensionless), median over the last "
            f"{CONVERGENCE_SMOOTHING_S:g} s; the run converges once it "
            f"stays below {100 * CONVERGENCE_FRACTION:g}% of its first value"
        )

    def Update(
        self, t: float, wall: float, error: float, threshold: float
    ) -> None:
        frac = min(1.0, t / self._duration)
        bar = "#" * int(20 * frac) + "." * (20 - int(20 * frac))
        rtf = t / wall if wall > 0 else float("nan")
        self._Write(
            f"[{bar}] t = {t:5.1f}/{self._duration:.1f} s  "
            f"rtf {rtf:4.2f}  normalised error {_Number(error):<7} "
            f"(converges < {_Number(threshold)})",
            in_place=True,
        )

    def Finish(self, outcome: str) -> None:
        """Ends the bar with the run's outcome (a few words)."""
        if self._tty:
            self._stream.write("\n")
        self._Write(f"outcome: {outcome}")


def _Number(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.3g}"


def ProgressError(loop: ClosedLoop, log: ClosedLoopLog) -> tuple[float, float]:
    """What the progress line shows after the last frame of ``log``.

    Args:
      loop: the loop being simulated.
      log: its frames so far (ReadRunLog).

    Returns:
      ``(error, threshold)``: the error that decides convergence
      (measure.ConvergenceError, dimensionless) at the last frame, and the
      value it must stay under (measure.ConvergenceThreshold); NaN while
      no valid frame is in the window, or before the first valid frame.
    """
    if log.t.size == 0:
        return float("nan"), float("nan")
    # The trailing median needs only the frames in its window; the
    # threshold only the first valid frame (there, the median is the
    # frame's own error). Both are measure's functions of those frames.
    tail = max(
        0,
        int(np.searchsorted(log.t, log.t[-1] - CONVERGENCE_SMOOTHING_S)) - 1,
    )
    error = RunConvergenceError(loop, log, tail)[-1]
    if not log.valid.any():
        return float(error), float("nan")
    first = int(np.argmax(log.valid))
    threshold = ConvergenceThreshold(
        RunConvergenceError(loop, log, first, first + 1)
    )
    return float(error), threshold


def ProgressOutcome(
    loop: ClosedLoop, log: ClosedLoopLog, *, link_lost: bool = False
) -> str:
    """The progress line's last words: the run's outcome (RunOutcome, with
    the convergence time of measure's convergence metric)."""
    if log.t.size == 0:
        return "link lost before the first frame" if link_lost else "no frame"
    error = RunConvergenceError(loop, log)
    t_conv = ConvergenceTime(log.t, error, fraction=CONVERGENCE_FRACTION)
    convergence_time_s = None if t_conv is None else t_conv - log.t[0]
    outcome = RunOutcome(
        convergence_time_s=convergence_time_s,
        error=error,
        valid=log.valid,
        held=log.held,
        link_lost=link_lost,
    )
    words = {
        "converged": "converged",
        "not_converged": "NOT converged",
        "held": "NOT converged (the controller held)",
        "link_lost": "NOT converged: robot link lost",
    }[outcome]
    if outcome == "converged" and convergence_time_s is not None:
        words += f" in {convergence_time_s:.2f} s"
    elif outcome == "converged":
        words += " (stayed at the target from the start)"
    return f"{words} [{outcome}]"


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
    stop_when_converged_for: float | None = None,
) -> ClosedLoopLog:
    """Simulates a built loop and returns its log.

    Runs to the last whole camera frame within ``duration`` (or, with
    ``stop_when_converged_for``, until the run has settled); over hardware
    in real time, with a monitor that ends the run when the robot status is
    older than ``loop.link_lost_timeout``. A Meshcat recording is made and
    published when the loop draws to a Meshcat.

    Args:
      loop: from BuildClosedLoop (each call simulates it afresh).
      duration: simulated time, s (default: scenario.duration).
      progress: print a progress line (sim time, real-time factor, the
        error that decides convergence and its threshold; ProgressError)
        and at the end the outcome (ProgressOutcome).
      progress_stream: where progress goes (default stderr).
      stop_when_converged_for: a settle window, s (>= MIN_SETTLE_S): end
        the run at the first check (every PROGRESS_PERIOD) at which it has
        converged and stayed within STOP_MARGIN of its threshold for this
        long (ConvergedSince); None (default) runs the whole duration.
        Its convergence time and outcome are the full run's unless the
        error crosses its threshold again later (a relapse after a whole
        window at under half its threshold).

    Returns:
      The frames k / fps, k = 1 ... floor(duration * fps) (up to the stop,
      if it stopped early), and the real-time factor (the simulated time
      over wall time).

    Raises:
      ClosedLoopArgumentError: duration not > 0, or the settle window
        shorter than MIN_SETTLE_S.
      HardwareLinkLostError: over hardware, the status stopped mid-run (the
        station held from ``hardware.status_timeout`` on); its ``log`` holds
        the frames up to then.
    """
    scenario = loop.scenario
    duration = RunDuration(scenario, duration)
    settle_s = CheckSettleWindow(stop_when_converged_for)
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

    bar = _Progress(duration, progress_stream or sys.stderr, progress)
    bar.Start(
        scenario.rod.length, centreline=CENTRELINE_PORT in loop.loggers.sinks
    )
    frame_period = 1.0 / scenario.camera.config.fps
    num_frames = int(np.floor(duration / frame_period + 1e-9))
    wall_start = time.perf_counter()
    stopped = False
    for k in ProgressFrames(num_frames, frame_period):
        t = k * frame_period
        simulator.AdvanceTo(t)
        if lost:
            break
        check = settle_s is not None and t >= settle_s
        if not (progress or check):
            continue
        so_far = ReadRunLog(loop.loggers, context, real_time_factor=0.0)
        if progress:
            error, threshold = ProgressError(loop, so_far)
            bar.Update(t, time.perf_counter() - wall_start, error, threshold)
        if check:
            since = ConvergedSince(loop, so_far)
            # The frame times are k / fps: allow for their rounding.
            if since is not None and t - since >= settle_s - 1e-9:
                stopped = True
                break
    wall = time.perf_counter() - wall_start
    # A lost link or an early stop ends the run before its duration: the
    # factor is over the time it ran.
    simulated = context.get_time() if (lost or stopped) else duration
    log = ReadRunLog(loop.loggers, context, real_time_factor=simulated / wall)
    if progress:
        bar.Finish(ProgressOutcome(loop, log, link_lost=bool(lost)))
    if lost:
        raise HardwareLinkLostError(
            f"no robot status on '{scenario.hardware.status_channel}' for "
            f"{lost['age']:.3f} s (limit {loop.link_lost_timeout} s) at t = "
            f"{lost['sim_time']:.2f} s: the driver stopped or died. The "
            "station held (published no command) from "
            f"{scenario.hardware.status_timeout} s without status on; "
            "stopped the run. Check the driver and the network, then start "
            "again.",
            log=log,
        )
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    return log
