"""Taught centreline targets: the rod's M points measured at a pose
(docs/design.md 2.5).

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

from drake_shapeservo.perception.centreline import (
    CentrelineError,
    CentrelineParams,
    EstimateCentreline,
)
from drake_shapeservo.scenario import Scenario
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
    scenario: Scenario, q: np.ndarray, *, num_frames: int = 5
) -> MeasuredCentreline:
    """Measures the rod's centreline with the robot held at q (simulation).

    Args:
      scenario: the set-up; its camera noise and seed apply.
      q: UR3 joint positions (6,), rad.
      num_frames: noisy frames averaged.

    Raises:
      TargetError: a frame's centreline cannot be estimated (the refusal's
        reason is in the message).
    """
    frames = RenderRodFrames(scenario, q, num_frames=num_frames)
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


def ResolveCentrelineTarget(scenario: Scenario) -> np.ndarray:
    """The desired centreline (3 M,) for a scenario with feature
    "centerline": the taught target's measured points, or the start's for
    ``target.kind: initial`` (regulation).

    Raises:
      TargetError: an explicit arc target (7 numbers) cannot be a
        centreline, or the target's centreline cannot be measured.
    """
    kind = scenario.target.kind
    if kind == "taught":
        q = np.asarray(scenario.target.q_taught)
    elif kind == "initial":
        q = np.asarray(scenario.robot.q0)
    else:
        raise TargetError(
            f"scenario '{scenario.name}': target.kind {kind!r} gives an arc "
            "(7 numbers), not a centreline: with controller.feature "
            "centerline teach the target (kind: taught, q_taught or X_WG) "
            "or hold the start (kind: initial)."
        )
    return MeasureCentreline(scenario, q).points
