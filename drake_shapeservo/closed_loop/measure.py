"""Measuring a run: its log turned into the metrics dict (metrics.json).

:func:`MeasureClosedLoop` is ``analysis.metrics.RunMetrics`` of the log
with the scenario's gains and the convergence metric's error scales, plus
what only the closed loop knows: the outcome (``outcome``), the hold
reasons, the shape subspace at the start (arc model), the target and
initial shape, the joint-limit fraction, the controller options and, over
hardware, the LCM channels.

The convergence metric (docs/design.md 6) is defined here once, for the
metrics and for the progress line: :func:`ConvergenceError` is the
normalised error

    e = sqrt((|r - r_d| / L)^2 + (|p_C - p_Cd| / L)^2 + angle(n, n_d)^2)

(L the rod length in m, the angle in rad; dimensionless), after a trailing
median over :data:`CONVERGENCE_SMOOTHING_S`; the run converges at the
first frame from which it stays below :data:`CONVERGENCE_FRACTION` of its
first valid value (:func:`ConvergenceThreshold`).
"""

import numpy as np

from drake_shapeservo.analysis.convergence import TrailingMedian
from drake_shapeservo.analysis.metrics import (
    ErrorScales,
    NormalisedError,
    RunMetrics,
)
from drake_shapeservo.analysis.subspace import AchievableShapeSubspace
from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.outcome import (
    DescribeOutcome,
    HoldReasonCounts,
    RunOutcome,
)
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.scenario import Scenario

CONVERGENCE_FRACTION = 0.05
"""A run converges once its smoothed normalised error stays below this
fraction of its first valid value."""

CONVERGENCE_SMOOTHING_S = 0.2
"""Window of the trailing median of the normalised error, s: a single
noisy frame near the end cannot undo a convergence, a relapse longer than
half the window does (analysis.convergence.TrailingMedian)."""


def ConvergenceErrorScales(scenario: Scenario) -> ErrorScales:
    """The convergence metric's scales: the rod length L for radius and
    centre, 1 rad for the normal.

    One length scale for radius and centre and the angle in radians (an
    angle error of 1 cm / L rad counts like a 1 cm error): components that
    start near their target are not inflated to dominate the convergence
    test with their noise.
    """
    return ErrorScales.Uniform(scenario.rod.length)


def ConvergenceError(
    scenario: Scenario,
    t: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    y_desired: np.ndarray,
) -> np.ndarray:
    """The error that decides convergence, frame by frame (dimensionless).

    The normalised error with :func:`ConvergenceErrorScales` (see the module
    docstring) after a trailing median over CONVERGENCE_SMOOTHING_S: the
    series whose ConvergenceTime with CONVERGENCE_FRACTION is the run's
    ``convergence_time_s`` (plus t[0]), and the value the progress line
    shows.

    Args:
      scenario: the set-up (the rod length).
      t: (K,) frame times, s.
      y: (K, 7) estimated features in W.
      valid: (K,) bool, the frames whose fit was valid.
      y_desired: (7,) the target.

    Returns:
      (K,) the smoothed normalised error; NaN where no valid frame is in
      the window.
    """
    e = NormalisedError(
        y, y_desired, scales=ConvergenceErrorScales(scenario), valid=valid
    )
    return TrailingMedian(t, e, window_s=CONVERGENCE_SMOOTHING_S)


def ConvergenceThreshold(error: np.ndarray) -> float:
    """The value under which ``error`` (ConvergenceError) must stay for the
    run to converge: CONVERGENCE_FRACTION of its first finite value (NaN if
    it has none)."""
    finite = np.asarray(error, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return float("nan")
    return CONVERGENCE_FRACTION * float(finite[0])


def MeasureClosedLoop(
    loop: ClosedLoop, log: ClosedLoopLog, *, link_lost: bool = False
) -> dict:
    """The metrics of a run (as written to metrics.json).

    Keys: ``outcome`` (``converged``, ``not_converged``, ``held`` or
    ``link_lost``; ``outcome.RunOutcome`` defines them),
    ``outcome_description`` (the outcome in words), ``hold_reasons`` (the
    held frames counted by the controller's reason, most first),
    ``run_time_s`` (the time of the last frame, s) and
    ``convergence_error`` {``final``: ConvergenceError at the last frame
    (as the progress line's last value), ``threshold``: the value to stay
    under}; those
    of ``analysis.metrics.RunMetrics`` (``final_error``,
    ``convergence_time_s``, ``real_time_factor``, ``valid_fraction``,
    ``held_fraction``, ...), then ``shape_subspace_at_start``,
    ``y_desired``, ``y_initial``, ``hardware`` (over hardware only: LCM
    URL, channels, initial joints), ``joint_limit_fraction`` and
    ``controller`` (parametrization, coupling, project_admissible).

    Args:
      loop: the loop that ran.
      log: its log (SimulateClosedLoop; over hardware, the frames up to a
        lost link).
      link_lost: the run was ended by a lost robot link (outcome
        ``link_lost``).

    Raises:
      AnalysisInputError: the log has no valid frame.
    """
    scenario = loop.scenario
    metrics = RunMetrics(
        t=log.t,
        y=log.y,
        y_d=loop.y_desired,
        valid=log.valid,
        scenario=scenario.name,
        real_time_factor=log.real_time_factor,
        V_WE=log.V_WE,
        p_WE=log.p_WE,
        held=log.held,
        saturated=log.saturated,
        gains=np.asarray(scenario.controller.gains, dtype=float),
        scales=ConvergenceErrorScales(scenario),
        fraction=CONVERGENCE_FRACTION,
        smoothing_s=CONVERGENCE_SMOOTHING_S,
    )
    # The outcome first: it is what a reader of metrics.json looks for.
    error = ConvergenceError(scenario, log.t, log.y, log.valid, loop.y_desired)
    metrics = {**OutcomeMetrics(log, metrics, error, link_lost), **metrics}
    metrics["shape_subspace_at_start"] = _ShapeSubspaceSummary(loop)
    metrics["y_desired"] = loop.y_desired.tolist()
    metrics["y_initial"] = loop.initial.y.tolist()
    metrics.update(RobotMetrics(loop, log))
    metrics["controller"] = {
        "parametrization": scenario.controller.parametrization,
        "coupling": scenario.controller.coupling,
        "project_admissible": scenario.controller.project_admissible,
    }
    return metrics


def OutcomeMetrics(
    log: ClosedLoopLog, metrics: dict, error: np.ndarray, link_lost: bool
) -> dict:
    """``outcome``, ``outcome_description``, ``hold_reasons``,
    ``run_time_s`` and ``convergence_error`` of a run, for either feature.

    Args:
      log: the run's log.
      metrics: its feature's metrics (RunMetrics or CentrelineRunMetrics;
        ``convergence_time_s`` is read, and DescribeOutcome reads the
        rest).
      error: (K,) the error that decides its convergence, frame by frame
        (ConvergenceError, or the centreline's
        CentrelineConvergenceErrorOfLog; dimensionless).
      link_lost: the run was ended by a lost robot link.
    """
    outcome = {
        "outcome": RunOutcome(
            convergence_time_s=metrics["convergence_time_s"],
            error=error,
            valid=log.valid,
            held=log.held,
            link_lost=link_lost,
        ),
        "hold_reasons": HoldReasonCounts(log.held, log.controller_reason),
        "run_time_s": float(log.t[-1]),
        "convergence_error": {
            "final": float(error[-1]),
            "threshold": ConvergenceThreshold(error),
        },
    }
    description = DescribeOutcome({**metrics, **outcome})
    return {
        "outcome": outcome.pop("outcome"),
        "outcome_description": description,
        **outcome,
    }


def RobotMetrics(loop: ClosedLoop, log: ClosedLoopLog) -> dict:
    """What a run's metrics say of the robot, for either feature:
    ``hardware`` (over hardware only: LCM URL, channels, initial joints)
    and ``joint_limit_fraction`` (JointLimitFraction of the commands)."""
    scenario = loop.scenario
    metrics = {}
    if loop.hardware:
        metrics["hardware"] = {
            "lcm_url": scenario.hardware.lcm.lcm_url,
            "status_channel": scenario.hardware.status_channel,
            "command_channel": scenario.hardware.command_channel,
            "image_channel": scenario.hardware.image_channel,
            "q_initial": loop.initial.q.tolist(),
        }
    metrics["joint_limit_fraction"] = JointLimitFraction(
        log.q_commanded, *scenario.robot.JointLimits()
    )
    return metrics


def _ShapeSubspaceSummary(loop: ClosedLoop) -> dict:
    """What the arc model says the robot can do at the start (analysis).

    The paper's stability argument assumes J_S^+ J_S = I; this records how
    many of the 7 feature directions are admissible (|n| = 1, F on the arc)
    and how many of those move the gripper, and which share of the initial
    error lies in them (unweighted y-space metric).
    """
    initial = loop.initial
    p_WF = loop.scenario.X_WF.GetDeterministicValue().translation()
    try:
        model = ArcShapeModel.FromInitialState(
            initial.points, initial.y, initial.X_WE, p_WF
        )
        subspace = AchievableShapeSubspace(
            model.PoseShapeJacobian(initial.y, initial.X_WE),
            model.AdmissibleProjector(initial.y),
            shape_error=initial.y - loop.y_desired,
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
