"""The paper's Jacobian validation: an open-loop motion, computed vs measured.

The robot moves open loop: the grasp pose E makes a smooth sinusoidal
excursion (:class:`PoseExcursion`, a few millimetres and degrees, one
frequency per axis) about a centre pose; the joint trajectory is solved
beforehand by Newton IK at 50 Hz, splined, and fed to the station's
``ur3.position`` (the arm's PD servo tracks it, with its lag). At every
camera frame the loop's own perception (DepthCloudProcessor + ArcEstimator
on ``camera0.depth_image``) gives the feature y_k, and forward kinematics of
``ur3.position_measured`` at the frame's capture time gives X_WE_k.

Over every interval [k, k + step] (sliding, one sample per frame):

- measured increment: ``dx = [rotation vector of R_WE,k+step R_WE,k^T ;
  p_WE,k+step - p_WE,k]`` (world frame, rad and m);
- computed increment: ``J_S(y_k, X_WE_k) (y_k+step - y_k)`` for
  ``coupling="full"`` (exact) and ``coupling="paper"`` (the paper's form;
  the model comes from ``ArcShapeModel.FromInitialState`` on the first
  frame, so the paper's left offset ``R_WE0 R_WB0^T`` is the start-up one).

The run also writes ``jacobian_validation_log.npz`` (per-frame t, y, the
true-centreline fits, R_WE, p_WE and the increments).

Per axis: ``analysis.statistics.SignAgreement`` (samples whose measured
|dx| is below 5% of the axis's largest are skipped) and
``analysis.statistics.Correlation``.

Observability. The arc model has 4 shape degrees of freedom given F and L
(tangent direction at F, curvature, rotation of the plane about that
tangent); J_S maps them onto a 4-dimensional subspace of the 6-D pose
increments, so 2 pose directions are invisible to the arc. For paper_bend's
U in W's x-z plane these are, measured, the gripper's rotation about the
arc normal (rot_y: the clamped elastica bends near G in a way no arc
through F reproduces; correlation ~0.1 even on the true centreline) and
about the vertical (rot_z, ~0.4). The default excursion therefore excites
mostly G's translations (x, z 12 mm, y 8 mm) and the out-of-plane tilt
(rot_x, 3 deg), with 1 deg on rot_y and rot_z. :data:`EXCITED_AXES` names
the axes judged on; all six are reported.

Step. Frame-to-frame feature increments at 30 Hz are dominated by fit noise
for millimetre motions; ``step`` (default 3 frames, 0.1 s) trades time
resolution for signal.

Centre pose. The default centre is q0's grasp pose moved 3 cm away from F
(arc opened, f . d_C / r^2 ~ -0.82): at q0 paper_bend's rod is a half
circle, where the paper's arccos form is singular (theta = pi), and the
fitted circle misses G by ~1 cm, so the measured f . d_C / r^2 falls below
-1 and the paper form is undefined on every frame. Intervals where it is
singular anyway give NaN for the paper form and are counted.
"""

from __future__ import annotations

import dataclasses as dc
import json
import math
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_shapeservo.analysis.plots import PlotJacobianValidation
from drake_shapeservo.analysis.statistics import Correlation, SignAgreement
from drake_shapeservo.analysis.tables import MetricsToJson
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian import (
    ArcShapeModel,
    BranchDetectionError,
    InfeasibleShapeError,
    ShapeFeatureError,
    SingularBranchError,
)
from drake_shapeservo.diagram import AddPerception
from drake_shapeservo.experiments.identify import JointsForGraspPose
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.station import GraspPoseAt, MakeSimulatedStation

#: Names of the 6 pose-increment axes, rotation first (world frame).
AXES = ("rot_x", "rot_y", "rot_z", "x", "y", "z")

#: The axes the default excursion excites most and the arc model observes
#: (for an arc in W's x-z plane, as paper_bend's): translation along x, y, z
#: and the gripper's tilt out of the plane (rotation about x).
EXCITED_AXES = ("rot_x", "x", "y", "z")

# A clamped elastica is not an arc: its ends lie up to ~1-2 cm off the
# fitted circle on paper_bend's excursions (8 mm for F at the default
# centre), so the start-up check is looser than the controller's 1 cm.
_END_TOLERANCE = 0.02

# IK samples of the joint trajectory, s.
_IK_SAMPLE_PERIOD = 0.02


class JacobianValidationError(ShapeServoError, ValueError):
    """The validation run is misconfigured or produced no usable frames."""


@dc.dataclass(frozen=True)
class PoseExcursion:
    """A smooth sinusoidal excursion of the grasp pose about a centre pose.

    ``dx_i(t) = A_i s(t) sin(2 pi f_i t)`` per axis i (world axes: rotation
    about x, y, z at E's origin, then translation along x, y, z), with the
    envelope ``s(t)`` rising smoothly from 0 to 1 over ``ramp`` seconds so
    the arm starts at rest.

    Attributes:
      rotation_amplitude_deg: A for the rotations (3,), degrees.
      translation_amplitude: A for the translations (3,), m.
      frequency: f (6,), Hz (distinct, so the axes are told apart).
      ramp: envelope rise time, s.
      center_offset: the centre pose is q0's grasp pose translated by this
        (3,), m, in W.
    """

    rotation_amplitude_deg: tuple = (3.0, 1.0, 1.0)
    translation_amplitude: tuple = (0.012, 0.008, 0.012)
    frequency: tuple = (0.55, 0.8, 0.65, 0.9, 0.6, 0.7)
    ramp: float = 0.3
    center_offset: tuple = (0.03, 0.0, 0.0)

    def Offset(self, t: float) -> np.ndarray:
        """[rotation vector (3) rad; translation (3) m] at time t (s)."""
        x = min(max(t / self.ramp, 0.0), 1.0) if self.ramp > 0 else 1.0
        envelope = x * x * (3.0 - 2.0 * x)
        amplitude = np.concatenate(
            [
                np.radians(np.asarray(self.rotation_amplitude_deg, float)),
                np.asarray(self.translation_amplitude, float),
            ]
        )
        f = np.asarray(self.frequency, dtype=float)
        return envelope * amplitude * np.sin(2.0 * np.pi * f * t)

    def Pose(self, X_WE_center: RigidTransform, t: float) -> RigidTransform:
        """The commanded grasp pose at time t."""
        d = self.Offset(t)
        angle = float(np.linalg.norm(d[:3]))
        R = RotationMatrix()
        if angle > 0.0:
            R = RotationMatrix(AngleAxis(angle, d[:3] / angle))
        return RigidTransform(
            R @ X_WE_center.rotation(), X_WE_center.translation() + d[3:]
        )


def RotationVector(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, rad) of a 3x3 rotation."""
    aa = RotationMatrix(np.asarray(R)).ToAngleAxis()
    return aa.angle() * aa.axis()


def MeasuredPoseIncrements(
    R_WE: np.ndarray, p_WE: np.ndarray, step: int
) -> np.ndarray:
    """Pose increments over [k, k + step] in W, (K - step, 6).

    Rows ``[rotation vector of R_k+step R_k^T (rad); p_k+step - p_k (m)]``.
    """
    K = len(p_WE)
    out = np.zeros((max(K - step, 0), 6))
    for k in range(K - step):
        out[k, :3] = RotationVector(R_WE[k + step] @ R_WE[k].T)
        out[k, 3:] = p_WE[k + step] - p_WE[k]
    return out


def ComputedPoseIncrements(
    model: ArcShapeModel,
    y: np.ndarray,
    R_WE: np.ndarray,
    p_WE: np.ndarray,
    step: int,
    *,
    coupling: str,
) -> tuple[np.ndarray, int]:
    """``J_S(y_k, X_WE_k) (y_k+step - y_k)``, (K - step, 6), and the number
    of intervals where J_S is singular (NaN rows, e.g. the paper's arccos
    form at theta = pi) or y is invalid."""
    K = len(y)
    out = np.full((max(K - step, 0), 6), np.nan)
    singular = 0
    for k in range(K - step):
        dy = y[k + step] - y[k]
        if not np.all(np.isfinite(dy)):
            singular += 1
            continue
        X_WE = RigidTransform(RotationMatrix(R_WE[k]), p_WE[k])
        try:
            J = model.PoseShapeJacobian(y[k], X_WE, coupling=coupling)
        except (SingularBranchError, ShapeFeatureError):
            singular += 1
            continue
        out[k] = J @ dy
    return out, singular


def _PlanJointTrajectory(scenario, excursion, duration):
    q0 = np.asarray(scenario.robot.q0, dtype=float)
    X_WE0 = GraspPoseAt(scenario, q0)
    X_WE_center = RigidTransform(
        X_WE0.rotation(),
        X_WE0.translation() + np.asarray(excursion.center_offset, float),
    )
    q_center = JointsForGraspPose(scenario, X_WE_center, q_seed=q0)
    # A little beyond the run, so the spline is defined at its end.
    times = np.arange(0.0, duration + 0.2, _IK_SAMPLE_PERIOD)
    qs = []
    q = q_center
    for t in times:
        q = JointsForGraspPose(
            scenario, excursion.Pose(X_WE_center, t), q_seed=q
        )
        qs.append(q)
    trajectory = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times, np.array(qs).T, np.zeros(6), np.zeros(6)
    )
    return trajectory, q_center, X_WE_center


def _BuildDiagram(scenario, trajectory):
    station, _ = MakeSimulatedStation(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    source = builder.AddNamedSystem(
        "ur3.position_trajectory", TrajectorySource(trajectory)
    )
    builder.Connect(
        source.get_output_port(), station.GetInputPort("ur3.position")
    )
    perception = AddPerception(builder, scenario, station)
    diagram = builder.Build()
    diagram.set_name("jacobian_validation")
    return diagram, station, perception


@dc.dataclass(frozen=True)
class _Motion:
    """What the open-loop motion recorded, one row per camera frame.

    Attributes:
      t: (K,) capture times, s.
      y: (K, 7) the loop's arc fits (NaN rows where the fit was invalid).
      y_true: (K, 7) fits of the true centreline.
      nodes: (K, N+1, 3) the true centreline, W.
      R_WE, p_WE: (K, 3, 3), (K, 3) the grasp pose at the capture.
      first_points: the rod points of the first valid frame (None if none).
    """

    t: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    nodes: np.ndarray
    R_WE: np.ndarray
    p_WE: np.ndarray
    first_points: np.ndarray | None

    @property
    def valid(self) -> np.ndarray:
        return np.all(np.isfinite(self.y), axis=1)


def _RecordMotion(scenario, trajectory, num_frames: int) -> _Motion:
    """Simulates the motion; per frame the pose and true centreline at the
    capture time and the loop's fit of that frame."""
    diagram, station, perception = _BuildDiagram(scenario, trajectory)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    st_ctx = station.GetMyContextFromRoot(context)
    fk_ctx = perception.gripper_pose.GetMyContextFromRoot(context)
    est_ctx = perception.estimator.GetMyContextFromRoot(context)
    proc_ctx = perception.processor.GetMyContextFromRoot(context)
    X_port = perception.gripper_pose.get_output_port()
    y_port = perception.estimator.GetOutputPort("shape_feature")
    status_port = perception.estimator.GetOutputPort("fit_status")
    points_port = perception.processor.GetOutputPort("rod_points")
    truth_port = station.GetOutputPort("rod.centerline")
    hint = np.asarray(scenario.perception.normal_hint, dtype=float)
    fps = scenario.camera.config.fps
    capture = scenario.camera.config.capture_offset
    rows = {key: [] for key in ("t", "y", "y_true", "nodes", "R_WE", "p_WE")}
    first_points = None
    for k in range(num_frames):
        t_capture = capture + k / fps
        # The pose (and true centreline) at the capture: the state the
        # camera's hold samples.
        simulator.AdvanceTo(t_capture)
        X_WE = X_port.Eval(fk_ctx)
        nodes = np.asarray(truth_port.Eval(st_ctx)).reshape(-1, 3)
        # The estimator fits this frame 1 ms after the capture.
        simulator.AdvanceTo(t_capture + 2e-3)
        status = status_port.Eval(est_ctx)
        y = np.array(y_port.Eval(est_ctx))
        if first_points is None and status.valid:
            first_points = np.array(points_port.Eval(proc_ctx))
        rows["t"].append(t_capture)
        rows["y"].append(y if status.valid else np.full(7, np.nan))
        rows["y_true"].append(FitArc(nodes, normal_hint=hint).y)
        rows["nodes"].append(nodes)
        rows["R_WE"].append(X_WE.rotation().matrix().copy())
        rows["p_WE"].append(X_WE.translation().copy())
    return _Motion(
        **{key: np.array(value) for key, value in rows.items()},
        first_points=first_points,
    )


def _ArcModels(scenario, motion: _Motion, step: int):
    """The arc models of the loop's fits and of the true centreline, both
    from the first valid frame."""
    valid = motion.valid
    if motion.first_points is None or valid.sum() < step + 3:
        raise JacobianValidationError(
            f"scenario '{scenario.name}': only {int(valid.sum())} of "
            f"{len(valid)} frames gave a valid arc fit; check the camera "
            "and crop box."
        )
    k0 = int(np.flatnonzero(valid)[0])
    p_WF = scenario.X_WF.GetDeterministicValue().translation()
    X_WE0 = RigidTransform(RotationMatrix(motion.R_WE[k0]), motion.p_WE[k0])
    try:
        model = ArcShapeModel.FromInitialState(
            motion.first_points, motion.y[k0], X_WE0, p_WF, tol=_END_TOLERANCE
        )
        truth_model = ArcShapeModel.FromInitialState(
            motion.nodes[k0], motion.y_true[k0], X_WE0, p_WF, tol=_END_TOLERANCE
        )
    except (InfeasibleShapeError, BranchDetectionError) as e:
        raise JacobianValidationError(
            f"scenario '{scenario.name}': no arc model at the first frame "
            f"of the motion: {e} Move the centre pose "
            "(PoseExcursion.center_offset)."
        ) from e
    return model, truth_model


def _NanMean(values) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _Summary(computed, measured, excited_index):
    agree = SignAgreement(computed, measured)
    corr = Correlation(computed, measured)
    return {
        "sign_agreement": dict(zip(AXES, agree.tolist(), strict=True)),
        "correlation": dict(zip(AXES, corr.tolist(), strict=True)),
        "mean_sign_agreement_excited": _NanMean(agree[excited_index]),
        "mean_correlation_excited": _NanMean(corr[excited_index]),
        "mean_sign_agreement_all": _NanMean(agree),
    }


def _CheckedArguments(scenario, duration, step) -> tuple[int, int]:
    """``(step, num_frames)`` after checking duration and step."""
    if not (math.isfinite(duration) and duration > 0):
        raise JacobianValidationError(
            f"duration must be > 0 s, got {duration}."
        )
    if int(step) != step or step < 1:
        raise JacobianValidationError(
            f"step must be an integer >= 1, got {step}."
        )
    step = int(step)
    fps = scenario.camera.config.fps
    num_frames = int(math.floor(duration * fps + 1e-9))
    if num_frames < step + 3:
        raise JacobianValidationError(
            f"duration {duration} s gives {num_frames} frames at {fps} Hz; "
            f"need at least {step + 3} for increments over {step} frames."
        )
    return step, num_frames


def RunJacobianValidation(
    scenario: Scenario,
    *,
    duration: float = 6.0,
    step: int = 3,
    excursion: PoseExcursion | None = None,
    output_dir: str | Path | None = None,
) -> dict:
    """Runs the open-loop motion and compares computed with measured motion.

    Args:
      scenario: the set-up; its q0 (moved by ``excursion.center_offset``) is
        the centre of the motion.
      duration: simulated time, s.
      step: frames per increment (>= 1).
      excursion: the motion (default :class:`PoseExcursion`).
      output_dir: where jacobian_validation.png and jacobian_validation.json
        go (nothing written if None).

    Returns:
      A JSON-ready dict: ``scenario``, ``duration_s``, ``step_frames``,
      ``step_s``, ``num_frames``, ``valid_fraction``, ``num_increments``,
      ``excited_axes``, ``exact`` and ``paper`` (each: ``sign_agreement``
      and ``correlation`` per axis, means over the excited axes and over
      all, ``singular_intervals``), ``truth_exact`` (the exact J_S applied
      to fits of the true centreline: the noise-free reference),
      ``excursion``, ``output_files``.

    Raises:
      JacobianValidationError: bad arguments, or too few valid frames.
      IdentificationError: the excursion is out of the arm's reach.
      StationBuildError: the station cannot be built at the centre pose.
    """
    excursion = excursion or PoseExcursion()
    step, num_frames = _CheckedArguments(scenario, duration, step)
    fps = scenario.camera.config.fps
    trajectory, q_center, _ = _PlanJointTrajectory(
        scenario, excursion, duration
    )
    at_center = dc.replace(
        scenario,
        robot=dc.replace(scenario.robot, q0=[float(v) for v in q_center]),
    )
    motion = _RecordMotion(at_center, trajectory, num_frames)
    model, truth_model = _ArcModels(scenario, motion, step)
    measured = MeasuredPoseIncrements(motion.R_WE, motion.p_WE, step)
    excited = [AXES.index(a) for a in EXCITED_AXES]
    result = {
        "scenario": scenario.name,
        "duration_s": float(duration),
        "step_frames": step,
        "step_s": step / fps,
        "num_frames": num_frames,
        "valid_fraction": float(motion.valid.mean()),
        "num_increments": int(len(measured)),
        "axes": list(AXES),
        "excited_axes": list(EXCITED_AXES),
        "q_center": q_center,
        "excursion": dc.asdict(excursion),
    }
    computed = {}
    for name, coupling, arc_model, y in (
        ("exact", "full", model, motion.y),
        ("paper", "paper", model, motion.y),
        ("truth_exact", "full", truth_model, motion.y_true),
    ):
        dx, singular = ComputedPoseIncrements(
            arc_model, y, motion.R_WE, motion.p_WE, step, coupling=coupling
        )
        computed[name] = dx
        result[name] = _Summary(dx, measured, excited)
        result[name]["singular_intervals"] = singular
    result["output_files"] = []
    if output_dir is not None:
        result["output_files"] = _WriteOutputs(
            Path(output_dir), scenario, result, motion, computed, measured
        )
    return json.loads(MetricsToJson(result))


def _WriteOutputs(out, scenario, result, motion, computed, measured):
    """Writes the figure, the log and (last, listing all three) the JSON;
    returns the paths as strings."""
    out.mkdir(parents=True, exist_ok=True)
    step = result["step_frames"]
    png = PlotJacobianValidation(
        out / "jacobian_validation.png",
        motion.t[: len(measured)],
        {name: computed[name] for name in ("exact", "paper")},
        measured,
        title=(
            f"{scenario.name}: pose increments over {step} frames "
            f"({1e3 * result['step_s']:.0f} ms), computed J_S dy vs measured"
        ),
        # The plot greys the axes the summary does not judge.
        excited=[AXES.index(a) for a in result["excited_axes"]],
    )
    log = out / "jacobian_validation_log.npz"
    np.savez_compressed(
        log,
        t=motion.t,
        y=motion.y,
        y_true=motion.y_true,
        R_WE=motion.R_WE,
        p_WE=motion.p_WE,
        measured=measured,
        computed_exact=computed["exact"],
        computed_paper=computed["paper"],
    )
    path = out / "jacobian_validation.json"
    files = [str(png), str(path), str(log)]
    path.write_text(MetricsToJson({**result, "output_files": files}) + "\n")
    return files
