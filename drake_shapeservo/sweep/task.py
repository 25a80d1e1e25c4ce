"""One task in a worker: a scenario's YAML in, a JSON-ready record out.

:func:`RunScenarioTask` is what a sweep sends to its workers (a module-level
function, so both a process pool and Dask can pickle it by name). It runs
the closed loop through the one adapter :func:`RunScenario` and classifies
what happened:

- ``converged``, ``not_converged``, ``held``: the run's own outcome
  (``metrics["outcome"]``, closed_loop.outcome.RunOutcome, the same words
  ``simulate`` prints for the task's scenario file); a run with no valid
  frame at all (RunMetrics' AnalysisInputError) is ``held``;
- ``refused``: building the set-up raised a ShapeServoError (an
  unreachable grasp, a rod with no rest shape, an infeasible target, a
  camera that does not see the rod); its message is the reason;
- ``crashed``: a non-project exception (a bug, or Drake failing), with the
  traceback. A worker that dies is the sweep's business (runner.py), not
  this function's.
"""

import math
import os
import re
import socket
import time
import traceback

import numpy as np
from pydrake.common.yaml import yaml_load

from drake_shapeservo.analysis.inputs import AnalysisInputError
from drake_shapeservo.analysis.true_shape import TrueShapeError
from drake_shapeservo.closed_loop import (
    BuildClosedLoop,
    SimulateClosedLoop,
)
from drake_shapeservo.closed_loop.run import MeasureRun
from drake_shapeservo.common.arc_feature import RADIUS
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.robot.ur3 import UR3_JOINT_NAMES
from drake_shapeservo.scenario import LoadScenarioFromString, Scenario
from drake_shapeservo.targets.shapes import MeasuredShape, MeasureShape

OUTCOMES = (
    "converged",
    "not_converged",
    "held",
    "link_lost",
    "refused",
    "crashed",
)
"""Every outcome a record can have."""

STRAIGHT_ELBOW_DEG = 5.0
"""An elbow within this of straight (|sin q_elbow| below its sine) is at
the edge of the UR3's reach: the arm is singular there, and differential
IK stalls a grasp pushed further out (``straight_elbow_fraction``)."""

_ELBOW = UR3_JOINT_NAMES.index("elbow_joint")


def StraightElbowFraction(q: np.ndarray) -> float | None:
    """The share of frames whose elbow is within STRAIGHT_ELBOW_DEG of
    straight, from the measured joints q (K, 6), rad; None without
    frames."""
    q = np.asarray(q, dtype=float).reshape(-1, len(UR3_JOINT_NAMES))
    if not q.shape[0]:
        return None
    limit = np.sin(np.deg2rad(STRAIGHT_ELBOW_DEG))
    return float(np.mean(np.abs(np.sin(q[:, _ELBOW])) < limit))


def ReachLimitNote(fraction: float | None) -> str:
    """What a reason adds for a run that stood at the elbow's singularity
    (empty when it never did)."""
    if not fraction:
        return ""
    return (
        f"; a reach limit: the UR3's elbow was within {STRAIGHT_ELBOW_DEG:g}"
        f" deg of straight, the edge of its reach, on {100 * fraction:.0f}%"
        " of frames, where differential IK stalls the grasp"
    )


def SweptAnglesDeg(
    scenario: Scenario, initial: MeasuredShape, y_desired: np.ndarray
) -> dict:
    """The arc model's swept angles, degrees: ``start`` (the first fitted
    circle's sweep from F to G) and ``target`` (the model's arc length L
    over the target's radius); both None when the model cannot be built
    from the start (the controller then holds: model_init_failed).

    The model is the controller's (ArcShapeModel.FromInitialState on the
    start's points and arc, F the believed clamp): its L = r0 sweep0 is the
    arc from F projected onto the circle, not the rod's length (an
    elastica's clamp lies off its best arc). A derived quantity of a task,
    not a sampled one, recorded because the paper's decoupled Jacobian
    (docs/design.md 2.3) is singular where this angle is 180 deg: the
    sweep's figures show the success rate against it.
    """
    try:
        model = ArcShapeModel.FromInitialState(
            initial.points,
            initial.y,
            initial.X_WE,
            scenario.X_WF.GetDeterministicValue().translation(),
        )
    except ShapeServoError:
        return {"start": None, "target": None}
    length = model.arc_length()
    return {
        "start": math.degrees(length / float(initial.y[RADIUS])),
        "target": math.degrees(length / float(y_desired[RADIUS])),
    }


def _LoopSweptAnglesDeg(loop) -> dict:
    """SweptAnglesDeg of an arc-feature loop; None for a centreline loop
    (its shapes are no arcs)."""
    if loop.scenario.controller.feature != "arc":
        return {"start": None, "target": None}
    return SweptAnglesDeg(loop.scenario, loop.initial, loop.y_desired)


def RunScenario(
    scenario: Scenario, *, stop_when_converged_for: float | None = None
) -> dict:
    """Runs one scenario's closed loop; the sweep's only call into it.

    Args:
      scenario: the task.
      stop_when_converged_for: end the simulation once the run has been
        converged this long, s (closed_loop.SimulateClosedLoop's early
        stop); None runs ``scenario.duration``.

    Returns:
      {``metrics``: the run's metrics dict (closed_loop.MeasureClosedLoop),
      ``log``: its ClosedLoopLog (not part of a record),
      ``true_shape_error_m`` and ``initial_true_shape_error_m``: for a
      taught target, the largest distance between the rod's true
      centreline at the last (first) frame and its rest shape at the taught
      grasp, m (analysis.true_shape.TrueShapeError; None for other
      targets), ``setup_wall_s``, ``simulation_wall_s``: wall-clock
      seconds spent building (rest shape, initial and target
      measurement, the Diagram) and simulating, ``simulated_s``: the
      simulated time, s, ``stopped_early``: whether the early stop
      ended it before ``scenario.duration``, and
      ``straight_elbow_fraction``: StraightElbowFraction of the run,
      ``swept_angle_deg``: SweptAnglesDeg of the loop}.

    Raises:
      ShapeServoError: the set-up was refused (or, AnalysisInputError, the
        run had no valid frame).
    """
    start = time.perf_counter()
    loop, target = _BuildWithTarget(scenario)
    built = time.perf_counter()
    log = SimulateClosedLoop(
        loop,
        duration=scenario.duration,
        progress=False,
        stop_when_converged_for=stop_when_converged_for,
    )
    metrics = MeasureRun(loop, log)
    frame_period = 1.0 / scenario.camera.config.fps
    last_frame = np.floor(scenario.duration / frame_period + 1e-9)
    stopped = bool(log.t[-1] < (last_frame - 0.5) * frame_period)
    simulated = float(log.t[-1]) if stopped else scenario.duration
    initial_error, final_error = None, None
    # A centreline loop keeps its taught target's rest shape itself.
    rest = target.centerline if target is not None else loop.target_centerline
    if rest is not None and log.centerline.size:
        errors = TrueShapeError(log.centerline, rest)
        initial_error, final_error = float(errors[0]), float(errors[-1])
    return {
        "metrics": metrics,
        "log": log,
        "true_shape_error_m": final_error,
        "initial_true_shape_error_m": initial_error,
        "setup_wall_s": built - start,
        # The simulator's own wall time, the one its real-time factor uses;
        # reading the log and measuring the run are in the task's total.
        "simulation_wall_s": simulated / log.real_time_factor,
        "simulated_s": simulated,
        "stopped_early": stopped,
        "straight_elbow_fraction": StraightElbowFraction(log.q),
        "swept_angle_deg": _LoopSweptAnglesDeg(loop),
    }


def _BuildWithTarget(scenario: Scenario):
    """BuildClosedLoop, and for a taught target the shape measured there.

    A taught target is measured here (targets.MeasureShape at q_taught,
    the call ResolveTarget makes) and handed to BuildClosedLoop as its
    y_desired, so the target's true centreline, the rod's rest shape at the
    taught grasp, comes with it at no extra cost. Should that measurement
    fail, BuildClosedLoop alone raises what it would have (the initial
    shape's error first).

    Returns:
      (the ClosedLoop, the target's MeasuredShape or None).
    """
    if scenario.target.kind != "taught" or (
        scenario.controller.feature == "centerline"
    ):  # a centreline loop measures its own target (ClosedLoop)
        return BuildClosedLoop(scenario), None
    try:
        target = MeasureShape(scenario, np.asarray(scenario.target.q_taught))
    except ShapeServoError:
        return BuildClosedLoop(scenario), None
    return BuildClosedLoop(scenario, y_desired=target.y), target


def RunScenarioTask(
    scenario_yaml: str, *, stop_when_converged_for: float | None = None
) -> dict:
    """Runs the task a deterministic scenario describes (in a worker).

    Args:
      scenario_yaml: the task's scenario file's text (one scenario, keyed
        by its name).
      stop_when_converged_for: the spec's early stop, s (RunScenario); the
        sweep binds it with functools.partial, so the task hash names it.

    Returns:
      A JSON-ready record: ``outcome`` (OUTCOMES), ``reason`` (None when
      converged), ``error_type``, ``final_error`` (analysis keys, or None),
      ``true_shape_error_m``, ``initial_true_shape_error_m`` (RunScenario),
      ``convergence_time_s``, ``held_fraction``, ``valid_fraction``,
      ``real_time_factor``, ``wall_time_s`` {``setup``, ``simulation``,
      ``total``}, ``simulated_s``, ``stopped_early`` and
      ``straight_elbow_fraction`` (RunScenario; a run that did not
      converge and stood at the straight elbow says so in its reason,
      ReachLimitNote), ``swept_angle_deg`` {``start``, ``target``}
      (SweptAnglesDeg),
      ``metrics`` (every scalar metric of the run) and
      ``worker`` {``host``, ``pid``}.
    """
    start = time.perf_counter()
    record = {
        "outcome": None,
        "reason": None,
        "error_type": None,
        "final_error": None,
        "true_shape_error_m": None,
        "initial_true_shape_error_m": None,
        "convergence_time_s": None,
        "held_fraction": None,
        "valid_fraction": None,
        "real_time_factor": None,
        "wall_time_s": {"setup": None, "simulation": None, "total": None},
        "simulated_s": None,
        "stopped_early": None,
        "straight_elbow_fraction": None,
        "swept_angle_deg": {"start": None, "target": None},
        "metrics": {},
        "worker": {"host": socket.gethostname(), "pid": os.getpid()},
    }
    try:
        scenario = LoadScenarioFromString(
            scenario_yaml, ScenarioName(scenario_yaml)
        )
        run = RunScenario(
            scenario, stop_when_converged_for=stop_when_converged_for
        )
    except AnalysisInputError as e:
        record.update(outcome="held", error_type=type(e).__name__)
        record["reason"] = f"no valid estimate in the whole run ({e})"
    except ShapeServoError as e:
        record.update(outcome="refused", error_type=type(e).__name__)
        record["reason"] = " ".join(str(e).split())
    except Exception as e:  # noqa: BLE001 (a bug: recorded, not hidden)
        record.update(outcome="crashed", error_type=type(e).__name__)
        record["reason"] = f"{type(e).__name__}: {e}"
        record["traceback"] = traceback.format_exc()
    else:
        _AddRun(record, run, duration=scenario.duration)
    record["wall_time_s"]["total"] = time.perf_counter() - start
    return record


def ScenarioName(scenario_yaml: str) -> str:
    """The one top-level key of a task's scenario file: its first line
    (``paper_bend_task_0007:``, as sampling writes it), else the YAML's
    (read in full only then: parsing a scenario's YAML takes 0.1 s).

    Returns:
      The name, or "" when the text holds no single scenario
      (LoadScenarioFromString, which the caller runs next, then refuses
      it, naming the name it did not find).
    """
    first = scenario_yaml.split("\n", 1)[0]
    if re.fullmatch(r"[A-Za-z_][\w.-]*:", first):
        return first[:-1]
    # Written some other way (comments first, flow style): let YAML say.
    keys = list((yaml_load(data=scenario_yaml) or {}).keys())
    return keys[0] if len(keys) == 1 else ""


def ClassifyRun(metrics: dict) -> tuple[str, str | None]:
    """(outcome, reason) of a run that ended, from its metrics.

    The outcome is the run's own (``metrics["outcome"]``, decided by
    closed_loop.outcome.RunOutcome, docs/design.md 6), so a task's record
    and ``simulate`` on its scenario file never disagree. The reason of a
    run that did not converge is its ``outcome_description``.

    Args:
      metrics: the run's metrics, as MeasureClosedLoop writes them.

    Raises:
      KeyError: metrics without ``outcome`` (not from MeasureClosedLoop).
    """
    outcome = metrics["outcome"]
    if outcome == "converged":
        return outcome, None
    return outcome, metrics.get("outcome_description")


def _IsScalar(value) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


def ScalarMetrics(metrics: dict) -> dict:
    """Every scalar metric of a run, so whatever it measures reaches the
    sweep's table: scalars as they are, a dict of scalars (e.g. the
    centreline's ``estimate_error_m`` {median, p95, final}) as one key per
    entry (``estimate_error_m.median``); lists and deeper dicts are left
    to the run's own metrics.json."""
    out = {}
    for key, value in metrics.items():
        if _IsScalar(value):
            out[key] = value
        elif isinstance(value, dict) and all(map(_IsScalar, value.values())):
            out.update({f"{key}.{sub}": v for sub, v in value.items()})
    return out


def _AddRun(record: dict, run: dict, *, duration: float) -> None:
    metrics = run["metrics"]
    outcome, reason = ClassifyRun(metrics)
    elbow = run.get("straight_elbow_fraction")
    if outcome != "converged" and reason is not None:
        reason += ReachLimitNote(elbow)
    record.update(outcome=outcome, reason=reason)
    record["straight_elbow_fraction"] = elbow
    record["swept_angle_deg"] = run["swept_angle_deg"]
    for key in (
        "final_error",
        "convergence_time_s",
        "held_fraction",
        "valid_fraction",
        "real_time_factor",
    ):
        record[key] = metrics.get(key)
    record["wall_time_s"]["setup"] = run["setup_wall_s"]
    record["wall_time_s"]["simulation"] = run["simulation_wall_s"]
    record["true_shape_error_m"] = run["true_shape_error_m"]
    record["initial_true_shape_error_m"] = run["initial_true_shape_error_m"]
    record["simulated_s"] = run["simulated_s"]
    record["stopped_early"] = run["stopped_early"]
    # final_error is the record's own (its columns final_radius_m, ...).
    record["metrics"] = ScalarMetrics(
        {k: v for k, v in metrics.items() if k != "final_error"}
    )
