"""The paper's identification experiment: arcs fitted to four rod shapes.

The robot holds the rod in four configurations; at each, the simulated
depth camera takes one noisy frame, the loop's cloud pipeline extracts the
rod's surface points (``targets.MeasureShape``) and ``FitArc`` fits the arc
with the tube correction (tube radius = rod radius), exactly as the closed
loop does. For reference the rod's true centreline (simulation only) is
fitted too (no tube), and the difference between the two fits is reported.

Outputs (``RunIdentification(..., output_dir=DIR)``):

- ``identification.png``: one panel per configuration, the cloud (green),
  the fitted circle and its plane (``plots.PlotArcFits``);
- ``table1.md`` and ``table1.json``: the paper's Table 1 (mean and variance
  of the per-point residual ``f1^2 + f2^2``, ``FitArc.residual_mean`` and
  ``residual_variance``; SI units, m^2 and m^4 mixed as in the paper) plus
  the orthogonal RMS distance to the fitted tube (mm), the number of points,
  the fit time (ms, median of several runs) and the fit's error against the
  ground-truth centreline fit (radius and centre in mm, normal in degrees).

The default configurations (:func:`DefaultConfigurations`) are the
scenario's q0, two grasp poses moved from q0's by a few centimetres and
degrees (solved by :func:`JointsForGraspPose`), and the taught target's
joints when the scenario has one (otherwise a fourth moved pose).
"""

from __future__ import annotations

import dataclasses as dc
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_shapeservo.analysis.metrics import ShapeErrors
from drake_shapeservo.analysis.plots import PlotArcFits
from drake_shapeservo.analysis.tables import FormatTable, MetricsToJson
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
from drake_shapeservo.perception.rod_fit import FitRodPoints
from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    UR3_JOINT_POSITION_LIMITS,
    MakeUr3ControllerPlant,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.station import GraspPoseAt
from drake_shapeservo.targets.shapes import MeasureShape, TargetError

#: Headers of the printed Table 1 (units in the header).
TABLE1_HEADERS = (
    "case",
    "r [mm]",
    "residual mean",
    "residual variance",
    "rms distance [mm]",
    "points",
    "fit [ms]",
    "dr vs truth [mm]",
    "dp_C vs truth [mm]",
    "dn vs truth [deg]",
)

# FitArc is timed as the median of this many identical runs (one run's
# wall time on a shared machine is mostly scheduling noise).
_TIMING_REPEATS = 5


class IdentificationError(ShapeServoError, ValueError):
    """An identification configuration is invalid or cannot be measured."""


@dc.dataclass(frozen=True)
class RodConfiguration:
    """One robot configuration holding the rod.

    Attributes:
      name: a label for plots and tables.
      q: UR3 joint positions (6,), rad.
    """

    name: str
    q: np.ndarray


def JointsForGraspPose(
    scenario: Scenario,
    X_WE_desired: RigidTransform,
    *,
    q_seed: np.ndarray,
    tolerance: float = 1e-9,
    max_iterations: int = 50,
) -> np.ndarray:
    """UR3 joints placing the grasp frame E at X_WE_desired (Newton's method).

    Meant for poses a few centimetres and degrees from ``q_seed``'s, so the
    solution stays on the seed's IK branch (elbow, wrist).

    Args:
      scenario: gives the UR3's base pose.
      X_WE_desired: desired pose of E in W.
      q_seed: start of the iteration (6,), rad.
      tolerance: on the pose error norm (rad and m combined).
      max_iterations: Newton steps allowed.

    Returns:
      q (6,), rad.

    Raises:
      IdentificationError: no convergence (out of reach or singular), or the
        solution leaves the joint limits.
    """
    plant = MakeUr3ControllerPlant(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue()
    )
    context = plant.CreateDefaultContext()
    frame_E = plant.GetFrameByName(GRASP_FRAME_NAME)
    world = plant.world_frame()
    q = np.asarray(q_seed, dtype=float).copy()
    error = np.inf
    for _ in range(max_iterations):
        plant.SetPositions(context, q)
        X_WE = plant.CalcRelativeTransform(context, world, frame_E)
        dR = (X_WE_desired.rotation() @ X_WE.rotation().inverse()).ToAngleAxis()
        e = np.concatenate(
            [
                dR.angle() * dR.axis(),
                X_WE_desired.translation() - X_WE.translation(),
            ]
        )
        error = float(np.linalg.norm(e))
        if error < tolerance:
            break
        J = plant.CalcJacobianSpatialVelocity(
            context,
            JacobianWrtVariable.kQDot,
            frame_E,
            np.zeros(3),
            world,
            world,
        )
        # Damped least squares: well-behaved near a wrist singularity.
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), e)
    else:
        raise IdentificationError(
            f"scenario '{scenario.name}': no joint configuration reaches the "
            f"grasp pose p = {np.round(X_WE_desired.translation(), 4)} from "
            f"q = {np.round(q_seed, 4)} (pose error {error:.2g} left): move "
            "the pose closer to the seed's."
        )
    lo, hi = UR3_JOINT_POSITION_LIMITS
    if np.any(q < lo) or np.any(q > hi):
        raise IdentificationError(
            f"scenario '{scenario.name}': the joints reaching p = "
            f"{np.round(X_WE_desired.translation(), 4)} ({np.round(q, 4)}) "
            "are outside the UR3's joint limits."
        )
    return q


def MovedGraspPose(
    X_WE: RigidTransform, *, dp_W: Sequence[float], rpy_W_deg: Sequence[float]
) -> RigidTransform:
    """X_WE translated by dp_W (m) and rotated about W's axes at E's origin.

    The rotation ``RollPitchYaw(rpy_W_deg)`` (degrees) is applied on the left
    (world axes), so e.g. ``[0, 15, 0]`` turns the gripper 15 degrees about
    W's y axis.
    """
    R = RotationMatrix(RollPitchYaw(np.radians(np.asarray(rpy_W_deg, float))))
    return RigidTransform(
        R @ X_WE.rotation(), X_WE.translation() + np.asarray(dp_W, float)
    )


# The moved grasp poses of the default configurations, relative to q0's
# (W axes): on paper_bend (U in W's x-z plane, F at -x) the first tightens
# the U (G 6 cm towards F: r 159 -> 123 mm), the second opens it and tilts
# the gripper in the plane (G 3 cm away and 5 cm down, 15 deg about y:
# r -> 181 mm); the third (used when there is no taught target) moves G out
# of the plane and tilts it (4 cm along -y, 10 deg about x).
_DEFAULT_MOVES = (
    ("G 6 cm towards F", [-0.06, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ("G 3 cm away, 5 cm down, 15 deg", [0.03, 0.0, -0.05], [0.0, 15.0, 0.0]),
    ("G 4 cm out of plane, 10 deg", [0.0, -0.04, 0.0], [10.0, 0.0, 0.0]),
)


def DefaultConfigurations(scenario: Scenario) -> list[RodConfiguration]:
    """Four configurations that bend the rod into visibly different arcs.

    q0; q0's grasp pose moved towards F (a tighter arc); moved away, down
    and tilted in the arc's plane (a wider, asymmetric arc); and the taught
    target's joints (``target.q_taught``) if the scenario has them,
    otherwise q0's pose moved out of the plane and tilted.

    Raises:
      IdentificationError: a moved pose cannot be reached.
    """
    q0 = np.asarray(scenario.robot.q0, dtype=float)
    X_WE0 = GraspPoseAt(scenario, q0)
    configurations = [RodConfiguration("q0", q0)]
    has_taught = len(scenario.target.q_taught) == 6
    for name, dp, rpy in _DEFAULT_MOVES[: 2 if has_taught else 3]:
        X_WE = MovedGraspPose(X_WE0, dp_W=dp, rpy_W_deg=rpy)
        q = JointsForGraspPose(scenario, X_WE, q_seed=q0)
        configurations.append(RodConfiguration(name, q))
    if has_taught:
        configurations.append(
            RodConfiguration(
                "q_taught", np.asarray(scenario.target.q_taught, dtype=float)
            )
        )
    return configurations


def _AsConfigurations(configurations) -> list[RodConfiguration]:
    result = []
    for k, c in enumerate(configurations):
        if not isinstance(c, RodConfiguration):
            c = RodConfiguration(f"case {k + 1}", np.asarray(c, dtype=float))
        q = np.asarray(c.q, dtype=float).reshape(-1)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise IdentificationError(
                f"configuration '{c.name}': q must be 6 finite joint angles "
                f"(rad), got {c.q!r}."
            )
        result.append(RodConfiguration(c.name, q))
    if not 1 <= len(result) <= 4:
        raise IdentificationError(
            f"give 1 to 4 rod configurations (the figure has up to 4 "
            f"panels), got {len(result)}."
        )
    return result


def _TimedFit(scenario: Scenario, points: np.ndarray):
    # The loop's own fit of a frame (every perception option), timed.
    times = []
    for _ in range(_TIMING_REPEATS):
        start = time.perf_counter()
        fit = FitRodPoints(
            points,
            scenario.perception,
            tube_radius=scenario.rod.radius,
            seed=scenario.seed,
        )
        times.append(time.perf_counter() - start)
    return fit, float(np.median(times))


def _IdentifyOne(scenario: Scenario, config: RodConfiguration) -> dict:
    try:
        shape = MeasureShape(scenario, config.q, num_frames=1)
    except TargetError as e:
        raise IdentificationError(str(e)) from e
    hint = np.asarray(scenario.perception.normal_hint, dtype=float)
    try:
        fit, seconds = _TimedFit(scenario, shape.points)
        truth = FitArc(shape.centerline, normal_hint=hint)
    except ArcFitError as e:
        raise IdentificationError(
            f"configuration '{config.name}': the arc fit failed: {e}"
        ) from e
    errors = ShapeErrors(fit.y, truth.y)
    X_WE = shape.X_WE
    return {
        "name": config.name,
        "q": config.q,
        "p_WE": X_WE.translation(),
        "rpy_WE_deg": np.degrees(RollPitchYaw(X_WE.rotation()).vector()),
        "y": fit.y,
        "y_centerline": truth.y,
        "residual_mean": fit.residual_mean,
        "residual_variance": fit.residual_variance,
        "rms_distance_mm": 1e3 * fit.rms_distance,
        "num_points": int(fit.num_points),
        "num_inliers": fit.num_inliers,
        "swept_angle_deg": float(np.degrees(fit.swept_angle)),
        "fit_time_ms": 1e3 * seconds,
        "centerline_rms_distance_mm": 1e3 * truth.rms_distance,
        "error_vs_centerline": {
            "radius_mm": 1e3 * float(errors["radius_m"][0]),
            "center_mm": 1e3 * float(errors["center_m"][0]),
            "normal_deg": float(errors["normal_deg"][0]),
        },
        "_points": shape.points,
    }


def Table1Rows(cases: Sequence[dict]) -> list[list]:
    """The rows of Table 1 (see TABLE1_HEADERS) from the per-case results."""
    return [
        [
            c["name"],
            1e3 * float(c["y"][0]),
            c["residual_mean"],
            c["residual_variance"],
            c["rms_distance_mm"],
            c["num_points"],
            c["fit_time_ms"],
            c["error_vs_centerline"]["radius_mm"],
            c["error_vs_centerline"]["center_mm"],
            c["error_vs_centerline"]["normal_deg"],
        ]
        for c in cases
    ]


def FormatTable1(cases: Sequence[dict], *, markdown: bool = True) -> str:
    """Table 1 as text (markdown or aligned plain text)."""
    return FormatTable(
        Table1Rows(cases), headers=TABLE1_HEADERS, markdown=markdown
    )


def RunIdentification(
    scenario: Scenario,
    *,
    configurations: Sequence[RodConfiguration | np.ndarray] | None = None,
    output_dir: str | Path | None = None,
) -> dict:
    """Measures and fits the rod in up to four configurations.

    Args:
      scenario: the set-up (camera, noise seed, rod radius, filters).
      configurations: RodConfiguration or plain joint vectors (6,) rad, 1
        to 4 of them; default :func:`DefaultConfigurations`.
      output_dir: where identification.png, table1.md and table1.json go
        (nothing is written if None).

    Returns:
      A dict: ``scenario``, ``cases`` (one dict per configuration: ``name``,
      ``q``, ``p_WE``, ``rpy_WE_deg``, ``y`` (the fit), ``y_centerline``
      (the fit of the true centreline), ``residual_mean``,
      ``residual_variance``, ``rms_distance_mm``, ``num_points``,
      ``num_inliers``, ``swept_angle_deg``, ``fit_time_ms``,
      ``centerline_rms_distance_mm``, ``error_vs_centerline`` {``radius_mm``,
      ``center_mm``, ``normal_deg``}), ``table`` (markdown Table 1),
      ``units`` and ``output_files``.

    Raises:
      IdentificationError: a configuration is malformed or cannot be
        measured or fitted.
      StationBuildError: the rod cannot rest in a configuration or the
        camera does not see it.
    """
    if configurations is None:
        configurations = DefaultConfigurations(scenario)
    configs = _AsConfigurations(configurations)
    cases = [_IdentifyOne(scenario, c) for c in configs]
    clouds = [c.pop("_points") for c in cases]
    result = {
        "scenario": scenario.name,
        "rod_radius_m": scenario.rod.radius,
        "loss": scenario.perception.loss,
        "cases": cases,
        "table": FormatTable1(cases),
        "units": {
            "residual_mean": "mean of f1^2 + f2^2 over the points, f1 in m "
            "and f2 in m^2 (FitArc.residual_mean; the paper's Table 1 "
            "statistic, mixed units)",
            "residual_variance": "population variance of the same",
            "rms_distance_mm": "RMS orthogonal distance of the points to the "
            "fitted tube surface, mm",
            "fit_time_ms": f"median of {_TIMING_REPEATS} FitArc runs, ms",
            "error_vs_centerline": "fit minus the fit of the simulated "
            "rod's true centreline nodes: |dr|, |dp_C| in mm, angle of n "
            "in degrees",
        },
        "output_files": [],
    }
    if output_dir is not None:
        result["output_files"] = _WriteOutputs(
            Path(output_dir), scenario, result, clouds
        )
    # The returned dict is JSON-ready (lists, floats, None for NaN).
    return json.loads(MetricsToJson(result))


def _WriteOutputs(out: Path, scenario, result: dict, clouds) -> list[str]:
    """Writes the figure, table1.md and (last, listing all three)
    table1.json; returns the paths as strings."""
    out.mkdir(parents=True, exist_ok=True)
    cases = result["cases"]
    files = [
        PlotArcFits(
            out / "identification.png",
            clouds,
            [c["y"] for c in cases],
            titles=[c["name"] for c in cases],
            elev=15.0,
            azim=-75.0,
        )
    ]
    path = out / "table1.md"
    path.write_text(
        f"# Table 1: arc fits, scenario {scenario.name}\n\n"
        + result["table"]
        + "\n\nResidual mean and variance: of the paper's per-point "
        "residual f1^2 + f2^2 (f1 in m, f2 in m^2). The truth columns "
        "compare with a fit of the simulated rod's true centreline.\n"
    )
    files.append(path)
    path = out / "table1.json"
    files = [str(f) for f in [*files, path]]
    path.write_text(MetricsToJson({**result, "output_files": files}) + "\n")
    return files
