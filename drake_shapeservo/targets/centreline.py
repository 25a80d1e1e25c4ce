"""Centreline targets: the rod's M points measured at a pose, and every
centreline target kind resolved (docs/design.md 2.5).

The target is measured the way the loop measures the rod: the robot held
at ``target.q_taught``, the rod at rest there, the simulated camera's
frames (``shapes.RenderRodFrames``) through the loop's cloud chain
(``shapes.MakeRodCloudExtractor``) and the centreline estimator with the
parameters and the rod the loop's CentrelineEstimator uses
(``CentrelineEstimatorArgs``); the mean over the frames is the target. It
is reachable by construction.
"""

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram

from drake_shapeservo.perception.centreline import (
    CentrelineError,
    CentrelineParams,
    EstimateCentreline,
)
from drake_shapeservo.robot.ik import Ur3GraspIk, Ur3IkError
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.scenario.target import CentrelineShape
from drake_shapeservo.sim.station import StationParts
from drake_shapeservo.targets.centreline_sources import (
    CentrelineTargetFromFile,
    ResolveCentrelineSequence,
)
from drake_shapeservo.targets.shapes import (
    MakeRodCloudExtractor,
    RenderRodFrames,
    TargetError,
)


@dc.dataclass(frozen=True)
class MeasuredCentreline:
    """A centreline measured by the simulated camera at one configuration.

    Attributes:
      q: the UR3's joint positions (6,), rad.
      points: (3 M,) the mean estimated points over the frames, point-major
        in W [m] (s_k = k L / M, k = 1..M; the last is G).
      points_std: (3 M,) their standard deviation over the frames [m].
      X_WE: the grasp frame's pose.
      centerline: the rod's true nodes (N+1, 3) in W (analysis only).
    """

    q: np.ndarray
    points: np.ndarray
    points_std: np.ndarray
    X_WE: RigidTransform
    centerline: np.ndarray


def CentrelineEstimatorArgs(scenario: Scenario) -> dict:
    """The rod and parameters the loop's centreline estimator uses:
    ``length`` (the controller's belief, ``faults.ModelRod``), ``radius``,
    ``X_WF`` (as measured) and ``params`` (M = controller.num_points)."""
    rod = scenario.faults.ModelRod(scenario.rod)
    return dict(
        length=rod.length,
        radius=rod.radius,
        X_WF=scenario.X_WF.GetDeterministicValue(),
        params=CentrelineParams(num_points=scenario.controller.num_points),
    )


def MeasureCentreline(
    scenario: Scenario,
    q: np.ndarray,
    *,
    num_frames: int = 5,
    station: tuple[Diagram, StationParts] | None = None,
) -> MeasuredCentreline:
    """Measures the rod's centreline with the robot held at q (simulation).

    Args:
      scenario: the set-up; its camera noise and seed apply.
      q: UR3 joint positions (6,), rad.
      num_frames: noisy frames averaged.
      station: a station built at q to render with (RenderRodFrames).

    Raises:
      TargetError: a frame's centreline cannot be estimated (the refusal's
        reason is in the message), or the given station was built at
        another configuration.
    """
    frames = RenderRodFrames(
        scenario, q, num_frames=num_frames, station=station
    )
    extractor = MakeRodCloudExtractor(scenario)
    args = CentrelineEstimatorArgs(scenario)
    estimates = []
    for depth in frames.depths:
        points = extractor.Extract(depth, frames.X_WC, frames.X_WE, q)
        try:
            estimate = EstimateCentreline(
                points, X_WG=frames.X_WE, X_WC=frames.X_WC, **args
            )
        except CentrelineError as e:
            raise TargetError(
                f"scenario '{scenario.name}': cannot estimate the rod's "
                f"centreline at q = {np.round(q, 4)}: {e}"
            ) from e
        estimates.append(estimate.Flattened())
    estimates = np.array(estimates)
    return MeasuredCentreline(
        q=frames.q,
        points=estimates.mean(axis=0),
        points_std=estimates.std(axis=0),
        X_WE=frames.X_WE,
        centerline=frames.centerline,
    )


@dc.dataclass(frozen=True)
class CentrelineTargets:
    """A centreline run's target, resolved.

    Attributes:
      shapes: (S, 3 M) the desired points of each shape, point-major in W,
        m (S = 1 unless the target is a sequence).
      is_sequence: ``target.kind: sequence`` (the loop steps through the
        shapes with a CentrelineTargetSequence).
      centerline: the last shape's true rest shape (N+1, 3) in W, m, when
        it is taught (simulation knows it), else None (a points file).
    """

    shapes: np.ndarray
    is_sequence: bool
    centerline: np.ndarray | None

    @property
    def last(self) -> np.ndarray:
        """(3 M,) the shape the run ends on."""
        return self.shapes[-1]


def ResolveCentrelineTargets(scenario: Scenario) -> CentrelineTargets:
    """The target of a scenario with feature "centerline" (simulation):
    ``taught`` (the measured points at q_taught), ``initial`` (the
    start's, regulation), ``centreline_file`` (the file's points,
    targets.centreline_sources) or ``sequence`` (each shape's, a taught one
    measured at its q_taught or at the joints IK gives for its X_WG).

    Raises:
      TargetError: an explicit arc target (7 numbers) cannot be a
        centreline, a centreline cannot be measured, a file is refused, or
        a sequence's X_WG is out of the UR3's reach.
    """
    kind = scenario.target.kind
    num_points = scenario.controller.num_points
    if kind in ("taught", "initial"):
        q = scenario.target.q_taught if kind == "taught" else scenario.robot.q0
        target = MeasureCentreline(scenario, np.asarray(q))
        return CentrelineTargets(
            shapes=target.points[None, :],
            is_sequence=False,
            centerline=target.centerline if kind == "taught" else None,
        )
    if kind == "centreline_file":
        points = CentrelineTargetFromFile(
            scenario, scenario.target.centreline_file, num_points
        )
        return CentrelineTargets(
            shapes=points.reshape(1, -1), is_sequence=False, centerline=None
        )
    if kind == "sequence":
        measured = []

        def measure_taught(shape: CentrelineShape) -> np.ndarray:
            target = MeasureCentreline(scenario, _TaughtJoints(scenario, shape))
            measured.append((shape, target.centerline))
            return target.points

        shapes = ResolveCentrelineSequence(
            scenario, num_points, measure_taught=measure_taught
        )
        last = scenario.target.sequence[-1]
        centerline = next(
            (nodes for shape, nodes in measured if shape is last), None
        )
        return CentrelineTargets(
            shapes=shapes.reshape(shapes.shape[0], -1),
            is_sequence=True,
            centerline=centerline,
        )
    raise TargetError(
        f"scenario '{scenario.name}': target.kind {kind!r} gives an arc "
        "(7 numbers), not a centreline: with controller.feature "
        "centerline teach the target (kind: taught, q_taught or X_WG), hold "
        "the start (kind: initial), give points (kind: centreline_file) or "
        "shapes to pass through (kind: sequence)."
    )


def _TaughtJoints(scenario: Scenario, shape: CentrelineShape) -> np.ndarray:
    """A sequence shape's joints: its q_taught, or IK of its X_WG seeded
    at the start's joints (as scenario.poses resolves target.X_WG)."""
    if shape.q_taught:
        return np.asarray(shape.q_taught, dtype=float)
    robot = scenario.robot
    ik = Ur3GraspIk(
        X_WBase=robot.X_WBase.GetDeterministicValue(),
        q_lower=robot.JointLimits()[0],
        q_upper=robot.JointLimits()[1],
    )
    try:
        return np.asarray(
            ik.Solve(shape.X_WG.GetDeterministicValue(), q_seed=robot.q0)
        )
    except Ur3IkError as e:
        raise TargetError(
            f"scenario '{scenario.name}': a target.sequence shape's X_WG: {e}"
        ) from e


def ResolveCentrelineTarget(scenario: Scenario) -> np.ndarray:
    """The desired centreline (3 M,) of a scenario with feature
    "centerline": ResolveCentrelineTargets' last shape (a sequence's
    last).

    Raises:
      TargetError: see ResolveCentrelineTargets.
    """
    return ResolveCentrelineTargets(scenario).last
