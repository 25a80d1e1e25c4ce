"""Runs the closed loop for a scenario and writes what a user looks at.

``RunClosedLoop(scenario, output_dir=...)`` measures the initial shape,
resolves the target (taught, explicit or initial), builds the Diagram,
simulates it with a progress line (sim time, real-time factor, shape error),
logs every camera frame, and writes to ``output_dir``:

- ``metrics.json``: ``final_error`` {``radius_m``, ``center_m``,
  ``normal_deg``, per-axis centre errors}, ``convergence_time_s``,
  ``real_time_factor``, ``scenario``, ``valid_fraction`` and more (see
  ``analysis.RunMetrics``);
- ``shape_errors.png`` (the paper's six error plots), ``shape_features.png``,
  ``gripper_trajectory.png``;
- ``log.npz``: the logged arrays (t, y, y_d, valid, p_WE, R_WE, V_WE, q,
  held, saturated, rod centrelines);
- ``replay.html`` when a Meshcat is given: a standalone Meshcat replay.
"""

import dataclasses as dc
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from drake_shapeservo.analysis import MetricsToJson, RunMetrics, ShapeErrors
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.plots import (
    PlotGripperTrajectory,
    PlotShapeErrors,
    PlotShapeFeatures,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.targets import MeasureShape, ResolveTarget


@dc.dataclass
class ClosedLoopLog:
    """Per-frame records of a run (K frames at the camera rate).

    Attributes:
      t: (K,) s.
      y: (K, 7) estimated feature (NaN before the first fit).
      valid: (K,) whether the frame's fit was valid.
      p_WE, R_WE: (K, 3), (K, 3, 3) measured grasp pose.
      V_WE: (K, 6) commanded spatial velocity [w; v].
      q: (K, 6) measured joint positions, rad.
      fit_code: (K,) the estimator's FitStatusCode of the frame.
      held, saturated: (K,) controller flags.
      centerline: (K, N+1, 3) true rod centreline (simulation only).
    """

    t: list
    y: list
    valid: list
    fit_code: list
    p_WE: list
    R_WE: list
    V_WE: list
    q: list
    held: list
    saturated: list
    centerline: list

    @staticmethod
    def Empty() -> "ClosedLoopLog":
        return ClosedLoopLog(*[[] for _ in dc.fields(ClosedLoopLog)])

    def Arrays(self) -> dict[str, np.ndarray]:
        return {
            f.name: np.asarray(getattr(self, f.name)) for f in dc.fields(self)
        }


@dc.dataclass(frozen=True)
class ClosedLoopResult:
    """What a run produced.

    Attributes:
      metrics: the metrics (as written to metrics.json).
      log: the per-frame arrays.
      y_desired: the target feature.
      y_initial: the feature measured at the start.
      output_files: paths written.
    """

    metrics: dict
    log: dict
    y_desired: np.ndarray
    y_initial: np.ndarray
    output_files: list


class _Progress:
    """A one-line progress bar on a stream (updated in place on a TTY)."""

    def __init__(self, duration: float, stream, enabled: bool):
        self._duration = duration
        self._stream = stream
        self._enabled = enabled
        self._tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self._last = -1.0

    def Update(self, t: float, wall: float, error_mm: float) -> None:
        if not self._enabled or (t - self._last < 0.5 and t < self._duration):
            return
        self._last = t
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


def RunClosedLoop(
    scenario: Scenario,
    *,
    duration: float | None = None,
    output_dir: str | Path | None = None,
    meshcat: Meshcat | None = None,
    progress: bool = True,
    progress_stream=None,
    y_desired: np.ndarray | None = None,
) -> ClosedLoopResult:
    """Simulates the closed loop from y0 to y_d.

    Args:
      scenario: the set-up.
      duration: simulated time, s (default: scenario.duration).
      output_dir: where to write metrics, plots and logs (nothing is
        written if None).
      meshcat: draw the scene there and save a replay.
      progress: print a progress line.
      progress_stream: where progress goes (default stderr).
      y_desired: override the scenario's target.

    Returns:
      The metrics, log and target.
    """
    duration = scenario.duration if duration is None else float(duration)
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s; got {duration}.")
    initial = MeasureShape(scenario, np.asarray(scenario.robot.q0))
    if y_desired is None:
        y_desired = ResolveTarget(scenario, initial=initial)
    y_desired = np.asarray(y_desired, dtype=float)
    diagram, systems = BuildShapeServoDiagram(
        scenario, y_desired, meshcat=meshcat
    )
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if meshcat is not None:
        meshcat.StartRecording()
    simulator.Initialize()

    est_context = systems.estimator.GetMyContextFromRoot(context)
    ctl_context = systems.controller.GetMyContextFromRoot(context)
    fk_context = systems.gripper_pose.GetMyContextFromRoot(context)
    st_context = systems.station.GetMyContextFromRoot(context)
    y_port = systems.estimator.GetOutputPort("shape_feature")
    status_port = systems.estimator.GetOutputPort("fit_status")
    ctl_port = systems.controller.GetOutputPort("controller_status")
    V_port = systems.controller.GetOutputPort("V_WE_commanded")
    X_port = systems.gripper_pose.get_output_port()
    q_port = systems.station.GetOutputPort("ur3.position_measured")
    has_truth = systems.station.HasOutputPort("rod.centerline")

    log = ClosedLoopLog.Empty()
    bar = _Progress(duration, progress_stream or sys.stderr, progress)
    frame_period = 1.0 / scenario.camera.config.fps
    num_frames = int(np.floor(duration / frame_period + 1e-9))
    wall_start = time.perf_counter()
    for k in range(1, num_frames + 1):
        t = k * frame_period
        simulator.AdvanceTo(t)
        y = np.array(y_port.Eval(est_context))
        status = status_port.Eval(est_context)
        ctl = ctl_port.Eval(ctl_context)
        X_WE = X_port.Eval(fk_context)
        log.t.append(t)
        log.y.append(y)
        log.valid.append(bool(status.valid))
        log.fit_code.append(int(status.code))
        log.p_WE.append(X_WE.translation().copy())
        log.R_WE.append(X_WE.rotation().matrix().copy())
        log.V_WE.append(np.array(V_port.Eval(ctl_context)))
        log.q.append(np.array(q_port.Eval(st_context)))
        log.held.append(bool(ctl.held))
        log.saturated.append(bool(ctl.saturated))
        if has_truth:
            log.centerline.append(
                np.array(
                    systems.station.GetOutputPort("rod.centerline").Eval(
                        st_context
                    )
                ).reshape(-1, 3)
            )
        error = np.linalg.norm((y - y_desired)[:4]) * 1e3
        bar.Update(t, time.perf_counter() - wall_start, error)
    wall = time.perf_counter() - wall_start
    bar.Close()
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()

    arrays = log.Arrays()
    metrics = RunMetrics(
        t=arrays["t"],
        y=arrays["y"],
        y_d=y_desired,
        valid=arrays["valid"],
        scenario=scenario.name,
        real_time_factor=duration / wall,
        V_WE=arrays["V_WE"],
        p_WE=arrays["p_WE"],
        held=arrays["held"],
        saturated=arrays["saturated"],
        gains=np.asarray(scenario.controller.gains, dtype=float),
    )
    metrics["y_desired"] = y_desired.tolist()
    metrics["y_initial"] = initial.y.tolist()
    metrics["controller"] = {
        "parametrization": scenario.controller.parametrization,
        "coupling": scenario.controller.coupling,
        "project_admissible": scenario.controller.project_admissible,
    }
    files = []
    if output_dir is not None:
        files = _WriteOutputs(
            Path(output_dir),
            scenario=scenario,
            metrics=metrics,
            arrays=arrays,
            y_desired=y_desired,
            meshcat=meshcat,
        )
    return ClosedLoopResult(
        metrics=metrics,
        log=arrays,
        y_desired=y_desired,
        y_initial=initial.y,
        output_files=files,
    )


def _WriteOutputs(out, *, scenario, metrics, arrays, y_desired, meshcat):
    out.mkdir(parents=True, exist_ok=True)
    files = []
    path = out / "metrics.json"
    path.write_text(MetricsToJson(metrics) + "\n")
    files.append(path)
    t, y = arrays["t"], arrays["y"]
    y_d = np.broadcast_to(y_desired, y.shape)
    files.append(
        PlotShapeErrors(
            out / "shape_errors.png",
            t,
            ShapeErrors(y, y_d, valid=arrays["valid"]),
            convergence_time_s=metrics["convergence_time_s"],
            title=f"{scenario.name}: shape errors",
        )
    )
    files.append(
        PlotShapeFeatures(
            out / "shape_features.png",
            t,
            y,
            y_d,
            title=f"{scenario.name}: shape features",
        )
    )
    centerlines = arrays["centerline"]
    files.append(
        PlotGripperTrajectory(
            out / "gripper_trajectory.png",
            arrays["p_WE"],
            rod_centerlines=centerlines if centerlines.size else None,
            y=np.where(arrays["valid"][:, None], y, np.nan),
            title=f"{scenario.name}: gripper and rod",
        )
    )
    path = out / "log.npz"
    np.savez_compressed(path, y_desired=y_desired, **arrays)
    files.append(path)
    if meshcat is not None:
        path = out / "replay.html"
        path.write_text(meshcat.StaticHtml())
        files.append(path)
    return files
