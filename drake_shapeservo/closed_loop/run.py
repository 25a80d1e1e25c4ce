"""RunClosedLoop: build, simulate, measure and write, in one call."""

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat

from drake_shapeservo.analysis.tables import MetricsToJson
from drake_shapeservo.closed_loop.build import BuildClosedLoop, ClosedLoop
from drake_shapeservo.closed_loop.centreline_measure import (
    MeasureCentrelineRun,
)
from drake_shapeservo.closed_loop.errors import HardwareLinkLostError
from drake_shapeservo.closed_loop.measure import MeasureClosedLoop
from drake_shapeservo.closed_loop.outputs import WriteClosedLoopOutputs
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.closed_loop.simulate import (
    RunDuration,
    SimulateClosedLoop,
)
from drake_shapeservo.scenario import Scenario


@dc.dataclass(frozen=True)
class ClosedLoopResult:
    """What a run produced.

    Attributes:
      metrics: the metrics (as written to metrics.json).
      log: the per-frame arrays (as written to log.npz).
      y_desired: the target feature: the arc's (7,), or a centreline
        run's desired points (3 M,), point-major in W, m.
      y_initial: the feature measured at the start (the same layout).
      output_files: paths written.
    """

    metrics: dict
    log: dict
    y_desired: np.ndarray
    y_initial: np.ndarray
    output_files: list


def RunClosedLoop(
    scenario: Scenario,
    *,
    duration: float | None = None,
    output_dir: str | Path | None = None,
    meshcat: Meshcat | None = None,
    progress: bool = True,
    progress_stream=None,
    y_desired: np.ndarray | None = None,
    hardware: bool = False,
    link_lost_timeout: float | None = None,
) -> ClosedLoopResult:
    """Runs the closed loop from y0 to y_d, simulated or over LCM.

    BuildClosedLoop, SimulateClosedLoop, MeasureClosedLoop and (with an
    ``output_dir``) WriteClosedLoopOutputs, in turn. A run ended by a lost
    robot link is measured up to the loss (outcome ``link_lost``, in the
    error's ``metrics``) and, with an ``output_dir``, its metrics.json is
    written before the error propagates (the figures and log.npz are not:
    a controller whose driver died should end at once).

    Args:
      scenario: the set-up.
      duration: simulated time, s (default: scenario.duration).
      output_dir: where to write metrics, plots and logs (nothing is
        written if None).
      meshcat: draw the scene there and save a replay.
      progress: print a progress line.
      progress_stream: where progress goes (default stderr).
      y_desired: override the scenario's target (over hardware: required
        for a taught target).
      hardware: run against the LCM hardware station (drake-ur-driver or
        ``drake-shapeservo sim-driver``) in real time; see the package
        docstring for how the initial shape and the target are measured.
      link_lost_timeout: over hardware, end the run when the robot status
        is older than this, s (> hardware.status_timeout); default
        ``hardware.link_lost_timeout`` (this overrides it).

    Returns:
      The metrics, log and target.

    Raises:
      ClosedLoopArgumentError: duration or link_lost_timeout out of range.
      HardwareTimeoutError: over hardware, no status or image at the start.
      HardwareLinkLostError: over hardware, the status stopped mid-run
        (the station held from ``hardware.status_timeout`` on); its
        ``metrics`` are those of the frames before (None if none was
        valid).
      TargetError: the target cannot be measured or is infeasible.
    """
    # Checked before the (slow) build.
    duration = RunDuration(scenario, duration)
    loop = BuildClosedLoop(
        scenario,
        meshcat=meshcat,
        y_desired=y_desired,
        hardware=hardware,
        link_lost_timeout=link_lost_timeout,
    )
    try:
        log = SimulateClosedLoop(
            loop,
            duration=duration,
            progress=progress,
            progress_stream=progress_stream,
        )
    except HardwareLinkLostError as lost:
        RecordLinkLost(loop, lost, output_dir)
        raise
    metrics = MeasureRun(loop, log)
    files = []
    if output_dir is not None:
        files = WriteClosedLoopOutputs(output_dir, loop, log, metrics)
    return ClosedLoopResult(
        metrics=metrics,
        log=log.Arrays(),
        y_desired=loop.y_desired,
        y_initial=(
            loop.initial.points if loop.is_centreline else loop.initial.y
        ),
        output_files=files,
    )


def TargetRestShape(loop: ClosedLoop) -> np.ndarray | None:
    """The target's rest shape, (N+1, 3) nodes in W, m, when the loop
    knows it (a taught centreline target in simulation: the loop's
    ``target_centerline``), else None (hardware, a points file)."""
    nodes = loop.target_centerline
    if nodes is None or np.size(nodes) == 0:
        return None
    return np.asarray(nodes, dtype=float).reshape(-1, 3)


def MeasureRun(
    loop: ClosedLoop, log: ClosedLoopLog, *, link_lost: bool = False
) -> dict:
    """The run's metrics: MeasureClosedLoop of an arc run's log,
    MeasureCentrelineRun (with TargetRestShape) of a centreline run's."""
    if log.is_centreline:
        return MeasureCentrelineRun(
            loop,
            log,
            link_lost=link_lost,
            target_centerline=TargetRestShape(loop),
        )
    return MeasureClosedLoop(loop, log, link_lost=link_lost)


def RecordLinkLost(
    loop: ClosedLoop, lost: HardwareLinkLostError, output_dir
) -> None:
    """Measures the frames before a lost link into ``lost.metrics`` and
    writes them as output_dir/metrics.json.

    Nothing is measured without a valid frame (there is nothing to
    measure), and nothing else is written: the figures take seconds, and a
    controller whose driver died should end at once.

    Args:
      loop: the loop that ran.
      lost: the error SimulateClosedLoop raised (its ``log``).
      output_dir: where metrics.json goes (created); None writes nothing.
    """
    if lost.log is None or not lost.log.valid.any():
        return
    lost.metrics = MeasureRun(loop, lost.log, link_lost=True)
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(MetricsToJson(lost.metrics) + "\n")
