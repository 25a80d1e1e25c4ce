"""Runs the closed loop for a scenario and writes what a user looks at.

``RunClosedLoop(scenario, output_dir=...)`` measures the initial shape,
resolves the target (taught, explicit or initial), builds the Diagram,
simulates it with a progress line (sim time, real-time factor, shape error),
logs every camera frame, and writes to ``output_dir``:

- ``metrics.json``: ``final_error`` {``radius_m``, ``center_m``,
  ``normal_deg``, per-axis centre errors}, ``convergence_time_s``,
  ``real_time_factor``, ``scenario``, ``valid_fraction`` and more (see
  ``analysis.metrics.RunMetrics``);
- ``shape_errors.png`` (the paper's six error plots), ``shape_features.png``,
  ``gripper_trajectory.png``;
- ``log.npz``: the logged arrays (t, y, y_d, valid, p_WE, R_WE, V_WE, q,
  held, saturated, rod centrelines);
- ``replay.html`` when a Meshcat is given: a standalone Meshcat replay.

With ``hardware=True`` the same Diagram runs against the LCM hardware
station (MakeHardwareStation) in real time, and writes the same outputs
(without the rod centrelines, which only a simulation knows). Nothing is
simulated on the controller side then: the initial shape comes from the
camera over LCM (hardware_targets.MeasureShapeOverLcm), with the arm
standing still, and so does the target:

- ``target.kind: initial``: the measured initial shape (regulation);
- ``target.kind: explicit``: ``target.y_desired``, checked for feasibility
  against the arc model identified from the measured initial shape;
- ``target.kind: taught``: ``q_taught`` cannot be visited without moving
  the robot, so the caller must pass ``y_desired`` (measured beforehand
  with the robot standing at ``q_taught``, e.g. by MeasureShapeOverLcm);
  it is used as given, as in simulation. A taught target without
  ``y_desired`` is a TargetError.

The controller builds its arc model from the first valid frame of the run.
A robot status older than ``hardware.status_timeout`` makes the station
hold (it publishes no command); one older than
``hardware.link_lost_timeout`` ends the run with HardwareLinkLostError (the
driver died or stalled). No depth image for ``hardware.image_timeout``
makes the station's image no data: the estimator goes invalid and the
controller holds until images resume (the run goes on).
"""

import dataclasses as dc
import logging
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_shapeservo.analysis.metrics import (
    ErrorScales,
    RunMetrics,
    ShapeErrors,
)
from drake_shapeservo.analysis.plots import (
    PlotGripperTrajectory,
    PlotShapeErrors,
    PlotShapeFeatures,
)
from drake_shapeservo.analysis.subspace import AchievableShapeSubspace
from drake_shapeservo.analysis.tables import MetricsToJson
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.hardware.ur_messages import (
    WallClockMicroseconds,
)
from drake_shapeservo.scenario import HardwareConfig, Scenario
from drake_shapeservo.targets.hardware import (
    MeasureShapeOverLcm,
    ResolveHardwareTarget,
)
from drake_shapeservo.targets.shapes import (
    MeasureShape,
    ResolveTarget,
)

_logger = logging.getLogger(__name__)

DEFAULT_LINK_LOST_TIMEOUT = HardwareConfig.link_lost_timeout
"""The default of ``hardware.link_lost_timeout``: age of the latest robot
status, s, at which a hardware run gives up (the station already holds from
hardware.status_timeout on). With the monitor checking every simulator step
(at most 8 ms apart) the run ends well within 0.5 s of the driver's last
status."""


class HardwareLinkLostError(ShapeServoError, RuntimeError):
    """The robot status stopped arriving during a hardware run."""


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
      q_commanded: (K, 6) joint positions commanded to the station, rad.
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
    q_commanded: list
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
        ``drake-shapeservo sim-driver``) in real time; see the module
        docstring for how the initial shape and the target are measured.
      link_lost_timeout: over hardware, end the run when the robot status
        is older than this, s (> hardware.status_timeout); default
        ``hardware.link_lost_timeout`` (this overrides it).

    Returns:
      The metrics, log and target.

    Raises:
      HardwareTimeoutError: over hardware, no status or image at the start.
      HardwareLinkLostError: over hardware, the status stopped mid-run
        (the station held from ``hardware.status_timeout`` on).
      TargetError: the target cannot be measured or is infeasible.
    """
    duration = scenario.duration if duration is None else float(duration)
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s; got {duration}.")
    lost = {}
    if hardware:
        if link_lost_timeout is None:
            link_lost_timeout = scenario.hardware.link_lost_timeout
        if not link_lost_timeout > scenario.hardware.status_timeout:
            raise ValueError(
                f"link_lost_timeout ({link_lost_timeout} s; "
                "hardware.link_lost_timeout or --link-timeout) must exceed "
                f"hardware.status_timeout ({scenario.hardware.status_timeout}"
                " s), or the run would end before the station holds."
            )
        # Imported here: the simulated path does not need LCM systems.
        from drake_shapeservo.hardware.station import MakeHardwareStation

        lcm = MakeDrakeLcm(scenario.hardware.lcm)
        initial = MeasureShapeOverLcm(scenario, lcm=lcm)
        y_desired = ResolveHardwareTarget(scenario, initial, y_desired)
        # Until the station's first image (or once images stop) its depth
        # image is no data: the estimator reports TOO_FEW_POINTS and the
        # controller holds. No image at all was reported above, by
        # MeasureShapeOverLcm, naming the channel.
        station = MakeHardwareStation(scenario, lcm=lcm)
        diagram, systems = BuildShapeServoDiagram(
            scenario, y_desired, station=station
        )
    else:
        initial = MeasureShape(scenario, np.asarray(scenario.robot.q0))
        if y_desired is None:
            y_desired = ResolveTarget(scenario, initial=initial)
        diagram, systems = BuildShapeServoDiagram(
            scenario, np.asarray(y_desired, dtype=float), meshcat=meshcat
        )
    y_desired = np.asarray(y_desired, dtype=float)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if hardware:
        simulator.set_target_realtime_rate(1.0)
        simulator.set_monitor(
            _LinkMonitor(systems.station, link_lost_timeout, lost)
        )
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
    q_cmd_port = systems.station.GetInputPort("ur3.position")
    has_truth = systems.station.HasOutputPort("rod.centerline")

    log = ClosedLoopLog.Empty()
    bar = _Progress(duration, progress_stream or sys.stderr, progress)
    frame_period = 1.0 / scenario.camera.config.fps
    num_frames = int(np.floor(duration / frame_period + 1e-9))
    wall_start = time.perf_counter()
    for k in range(1, num_frames + 1):
        t = k * frame_period
        simulator.AdvanceTo(t)
        if lost:
            break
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
        log.q_commanded.append(np.array(q_cmd_port.Eval(st_context)))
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
    if lost:
        raise HardwareLinkLostError(
            f"no robot status on '{scenario.hardware.status_channel}' for "
            f"{lost['age']:.3f} s (limit {link_lost_timeout} s) at t = "
            f"{lost['sim_time']:.2f} s: the driver stopped or died. The "
            "station held (published no command) from "
            f"{scenario.hardware.status_timeout} s without status on; "
            "stopped the run. Check the driver and the network, then start "
            "again."
        )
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
        # One length scale for radius and centre (the rod length L) and the
        # angle in radians (an angle error of 1 cm / L rad counts like a
        # 1 cm error): components that start near their target are not
        # inflated to dominate the convergence test with their noise.
        scales=ErrorScales.Uniform(scenario.rod.length),
    )
    metrics["shape_subspace_at_start"] = _ShapeSubspaceSummary(
        scenario, initial, y_desired
    )
    metrics["y_desired"] = y_desired.tolist()
    metrics["y_initial"] = initial.y.tolist()
    if hardware:
        metrics["hardware"] = {
            "lcm_url": scenario.hardware.lcm.lcm_url,
            "status_channel": scenario.hardware.status_channel,
            "command_channel": scenario.hardware.command_channel,
            "image_channel": scenario.hardware.image_channel,
            "q_initial": initial.q.tolist(),
        }
    metrics["joint_limit_fraction"] = JointLimitFraction(
        arrays["q_commanded"], *scenario.robot.JointLimits()
    )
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


def _ShapeSubspaceSummary(scenario, initial, y_desired) -> dict:
    """What the arc model says the robot can do at the start (analysis).

    The paper's stability argument assumes J_S^+ J_S = I; this records how
    many of the 7 feature directions are admissible (|n| = 1, F on the arc)
    and how many of those move the gripper, and which share of the initial
    error lies in them (unweighted y-space metric).
    """
    p_WF = scenario.X_WF.GetDeterministicValue().translation()
    try:
        model = ArcShapeModel.FromInitialState(
            initial.points, initial.y, initial.X_WE, p_WF
        )
        subspace = AchievableShapeSubspace(
            model.PoseShapeJacobian(initial.y, initial.X_WE),
            model.AdmissibleProjector(initial.y),
            shape_error=initial.y - y_desired,
        )
    except ValueError as e:
        return {"error": str(e)}
    return {
        "admissible_dim": subspace.admissible_dim,
        "achievable_dim": subspace.achievable_dim,
        "singular_values": subspace.singular_values.tolist(),
        "initial_error_fraction": subspace.error_fraction,
    }


def JointLimitFraction(
    q_commanded: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> float:
    """Share of frames in which some commanded joint sits at its limit.

    The differential IK clamps the command to the (software) joint limits,
    so a target that needs more shows up as frames pinned at a limit.

    Args:
      q_commanded: (K, 6) commanded joint positions, rad.
      lower, upper: (6,) joint limits, rad.
    """
    q = np.asarray(q_commanded, dtype=float)
    if q.size == 0:
        return float("nan")
    tol = 1e-6
    at_limit = np.any((q <= lower + tol) | (q >= upper - tol), axis=1)
    return float(np.mean(at_limit))
