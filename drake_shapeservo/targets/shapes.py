"""Desired shapes: measured (taught) or explicit, checked for feasibility.

A taught target is measured the way the loop measures shapes: the robot is
placed at ``target.q_taught``, the rod rests there, the simulated camera
takes a few frames, and the mean of their arc fits is y_d. It is known to be
reachable. An explicit target is checked against the arc model identified at
the initial state: F must lie on the target arc and the rod's arc length
must fit on it (``ArcShapeModel.CheckTargetFeasible``); one that does not is
refused with the nearest one that does (``projection``), as YAML to paste.
"""

import dataclasses as dc
import warnings

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram

from drake_shapeservo.common.arc_feature import ArcFeatureErrors
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian import (
    ArcShapeModel,
    InfeasibleShapeError,
)
from drake_shapeservo.perception.arc_fit import ArcFit, ArcFitError
from drake_shapeservo.perception.cloud_processing import (
    PinholeIntrinsics,
    RodCloudExtractor,
)
from drake_shapeservo.perception.rod_fit import FitRodPoints
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.scenario.target import (
    NormalizedExplicitTarget,
    TargetConfigError,
    TargetNormalizedWarning,
)
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig
from drake_shapeservo.sim.station import MakeSimulatedStation, StationParts
from drake_shapeservo.targets.projection import (
    FormatTargetYaml,
    NearestFeasibleTarget,
)


class TargetError(ShapeServoError, ValueError):
    """The desired shape cannot be measured or is not feasible."""


@dc.dataclass(frozen=True)
class MeasuredShape:
    """A shape measured by the simulated camera at one robot configuration.

    Attributes:
      q: the UR3's joint positions, rad.
      y: the mean fitted feature [r, p_C, n] in W over the frames.
      y_std: the per-component standard deviation of the fits.
      points: the rod points of the last frame (N, 3) in W.
      X_WE: the grasp frame's pose.
      centerline: the rod's true centreline (N+1, 3) in W (analysis only).
    """

    q: np.ndarray
    y: np.ndarray
    y_std: np.ndarray
    points: np.ndarray
    X_WE: RigidTransform
    centerline: np.ndarray


def MakeRodCloudExtractor(scenario: Scenario) -> RodCloudExtractor:
    """The rod-cloud pipeline the loop uses, for this scenario's camera."""
    info = CameraIntrinsicsFromConfig(scenario.camera.config)
    return RodCloudExtractor(
        PinholeIntrinsics.FromCameraInfo(info),
        scenario.perception,
        p_WF=scenario.X_WF.GetDeterministicValue().translation(),
        rod_length=scenario.rod.length,
        rod_radius=scenario.rod.radius,
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
    )


def FitRodFrame(
    scenario: Scenario,
    extractor: RodCloudExtractor,
    depth: np.ndarray,
    X_WC: RigidTransform,
    X_WE: RigidTransform,
    *,
    where: str,
    q: np.ndarray | None = None,
) -> tuple[ArcFit, np.ndarray]:
    """Fits one depth frame the way the loop does; returns (ArcFit, points).

    The same chain as the loop's DepthCloudProcessor and ArcEstimator: the
    extractor's pipeline, then perception.rod_fit.FitRodPoints with every
    option of ``scenario.perception`` (loss, ransac with the scenario's
    seed, min_points, normal_hint) and the rod's radius. A single frame has
    no previous fit: it is fitted as the loop fits its first frame.

    Args:
      scenario: the set-up (perception, rod radius, seed).
      extractor: the rod-cloud pipeline (MakeRodCloudExtractor).
      depth: the (H, W) z-depth image [m].
      X_WC: the camera's pose in W.
      X_WE: the grasp frame's pose in W (the gripper exclusion).
      where: what to say about the frame if it cannot be fitted (which
        robot configuration, which channel).
      q: the robot's joint positions (6,) [rad] in the frame, for the
        extractor's self filter (needed when it is on).

    Raises:
      TargetError: the frame's rod points cannot be fitted (too few, or
        FitArc's reasons).
    """
    points = extractor.Extract(depth, X_WC, X_WE, q)
    try:
        fit = FitRodPoints(
            points,
            scenario.perception,
            tube_radius=scenario.rod.radius,
            seed=scenario.seed,
        )
    except ArcFitError as e:
        raise TargetError(
            f"scenario '{scenario.name}': cannot fit the rod in {where}: {e}"
        ) from e
    return fit, points


@dc.dataclass(frozen=True)
class RenderedRodFrames:
    """Depth frames of the rod at rest with the robot held at q (simulation).

    Attributes:
      q: the UR3's joint positions (6,), rad.
      depths: the (H, W) z-depth images [m], one per frame, noisy as the
        scenario's camera is.
      X_WC: the camera pose the loop believes (its calibration).
      X_WE: the grasp frame's pose.
      centerline: the rod's true centreline (N+1, 3) in W (analysis only).
    """

    q: np.ndarray
    depths: tuple
    X_WC: RigidTransform
    X_WE: RigidTransform
    centerline: np.ndarray


def RenderRodFrames(
    scenario: Scenario,
    q: np.ndarray,
    *,
    num_frames: int,
    station: tuple[Diagram, StationParts] | None = None,
) -> RenderedRodFrames:
    """Renders the simulated camera's frames with the robot held at q, the
    rod at its rest shape there (one noise draw a frame, frame k at k / fps).

    Args:
      scenario: the set-up.
      q: UR3 joint positions (6,), rad.
      num_frames: frames to render.
      station: a simulated station of this scenario already built at q
        (``MakeSimulatedStation`` with ``robot.q0`` = q), to render in a
        context of its own instead of building one: the loop measures its
        start on the station it then runs (closed_loop.build).

    Raises:
      StationBuildError: the rod cannot rest there.
      TargetError: the given station was built at another configuration.
    """
    if station is None:
        at_q = dc.replace(
            scenario, robot=dc.replace(scenario.robot, q0=list(map(float, q)))
        )
        station = MakeSimulatedStation(at_q)
    station, parts = station
    _CheckBuiltAt(parts, q)
    context = station.CreateDefaultContext()
    noise = station.GetSubsystemByName("camera0_noise")
    # The scene stands still, so one render serves every frame: the clean
    # image goes to the noise stage in a context of its own (the station's
    # seed), which draws frame k's noise at t = k / fps as in the loop.
    in_station = noise.GetMyContextFromRoot(context)
    frame_context = noise.CreateDefaultContext()
    noise.SetSeed(frame_context, noise.GetSeed(in_station))
    noise.get_depth_image_input_port().FixValue(
        frame_context, noise.get_depth_image_input_port().Eval(in_station)
    )
    fps = scenario.camera.config.fps
    depths = []
    for k in range(num_frames):
        frame_context.SetTime(k / fps)
        image = noise.get_output_port().Eval(frame_context)
        depths.append(np.array(image.data).squeeze())
    nodes = station.GetOutputPort("rod.centerline").Eval(context)
    return RenderedRodFrames(
        q=np.asarray(q, dtype=float),
        depths=tuple(depths),
        X_WC=scenario.camera.CalcX_WC(),
        X_WE=parts.X_WE0,
        centerline=np.asarray(nodes).reshape(-1, 3),
    )


def _CheckBuiltAt(parts: StationParts, q: np.ndarray) -> None:
    """Raises TargetError unless the station's arm starts at q."""
    q_built = parts.plant.GetDefaultPositions(parts.ur3)
    if not np.array_equal(q_built, np.asarray(q, dtype=float)):
        raise TargetError(
            f"the station given to render at q = {np.round(q, 4)} was built "
            f"at robot.q0 = {np.round(q_built, 4)}: build it at q "
            "(MakeSimulatedStation of the scenario with robot.q0 = q), or "
            "pass no station."
        )


def MeasureShape(
    scenario: Scenario,
    q: np.ndarray,
    *,
    num_frames: int = 5,
    station: tuple[Diagram, StationParts] | None = None,
) -> MeasuredShape:
    """Measures the rod's arc with the robot held at q (simulation).

    Args:
      scenario: the set-up; its camera noise and seed apply.
      q: UR3 joint positions (6,), rad.
      num_frames: noisy frames averaged.
      station: a station built at q to render with (RenderRodFrames).

    Raises:
      TargetError: the rod cannot rest there or the camera cannot fit it,
        or the given station was built at another configuration.
    """
    frames = RenderRodFrames(
        scenario, q, num_frames=num_frames, station=station
    )
    extractor = MakeRodCloudExtractor(scenario)
    fits = []
    for depth in frames.depths:
        fit, points = FitRodFrame(
            scenario,
            extractor,
            depth,
            frames.X_WC,
            frames.X_WE,
            where=f"the simulated camera's frame at q = {np.round(q, 4)}",
            q=q,
        )
        fits.append(fit.y)
    fits = np.array(fits)
    return MeasuredShape(
        q=np.asarray(q, dtype=float),
        y=fits.mean(axis=0),
        y_std=fits.std(axis=0),
        points=points,
        X_WE=frames.X_WE,
        centerline=frames.centerline,
    )


def ResolveTarget(
    scenario: Scenario, *, initial: MeasuredShape | None = None
) -> np.ndarray:
    """The desired feature y_d (7,) for a scenario.

    An explicit target's normal is normalised first when it is within 2 %
    of unit length (a TargetNormalizedWarning says so;
    ``scenario.target.NormalizedExplicitTarget``), then the target is
    checked against the arc model of the initial state; an infeasible one
    is refused with the nearest feasible target (projection.
    NearestFeasibleTarget) in the message, as YAML to paste.

    Args:
      scenario: the set-up.
      initial: the shape measured at q0 (computed if needed).

    Raises:
      TargetError: an explicit target is malformed (its normal more than
        2 % from unit length) or infeasible, or a taught target cannot be
        measured.
    """
    target = scenario.target
    if target.kind == "taught":
        return MeasureShape(scenario, np.asarray(target.q_taught)).y
    y_d = None
    if target.kind == "explicit":
        y_d = _ExplicitTarget(scenario)
    if initial is None:
        initial = MeasureShape(scenario, np.asarray(scenario.robot.q0))
    if target.kind == "initial":
        return initial.y
    model = ArcShapeModel.FromInitialState(
        initial.points,
        initial.y,
        initial.X_WE,
        scenario.X_WF.GetDeterministicValue().translation(),
    )
    try:
        model.CheckTargetFeasible(y_d, tol=target.feasibility_tolerance)
    except InfeasibleShapeError as e:
        raise TargetError(
            f"scenario '{scenario.name}': target.y_desired is not a shape "
            f"this rod can take: {e} {_NearestFeasibleWords(y_d, model)}"
        ) from e
    return y_d


def _ExplicitTarget(scenario: Scenario) -> np.ndarray:
    """target.y_desired with its normal normalised (warned) or refused."""
    try:
        y_d, note = NormalizedExplicitTarget(scenario.target.y_desired)
    except TargetConfigError as e:
        raise TargetError(
            f"scenario '{scenario.name}': target.{e.field}: {e.problem}"
        ) from e
    if note is not None:
        warnings.warn(
            f"scenario '{scenario.name}': {note}",
            TargetNormalizedWarning,
            stacklevel=3,
        )
    return y_d


def _NearestFeasibleWords(y_d: np.ndarray, model: ArcShapeModel) -> str:
    """The nearest feasible target, how far it is, and the YAML to paste."""
    nearest = NearestFeasibleTarget(
        y_d, p_WF=model.p_WF(), arc_length=model.arc_length()
    )
    errors = {k: float(v[0]) for k, v in ArcFeatureErrors(nearest, y_d).items()}
    F = np.round(model.p_WF(), 4).tolist()
    return (
        f"The nearest feasible target (its arc through F = {F} m, the clamp "
        "point on the first fitted circle, with room for the rod's "
        f"L = {model.arc_length():.4f} m) moves the radius by "
        f"{errors['radius_m'] * 1e3:.1f} mm, the centre by "
        f"{errors['center_m'] * 1e3:.1f} mm and the normal by "
        f"{np.degrees(errors['normal_rad']):.2f} deg (|y - y_d| = "
        f"{errors['norm']:.4g}); to use it, paste into the scenario: "
        f"{FormatTargetYaml(nearest)}"
    )
