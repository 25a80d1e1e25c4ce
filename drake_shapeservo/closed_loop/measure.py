"""Measuring a run: its log turned into the metrics dict (metrics.json).

:func:`MeasureClosedLoop` is ``analysis.metrics.RunMetrics`` of the log
with the scenario's gains and error scales, plus what only the closed loop
knows: the shape subspace at the start (arc model), the target and initial
shape, the joint-limit fraction, the controller options and, over hardware,
the LCM channels.
"""

import numpy as np

from drake_shapeservo.analysis.metrics import ErrorScales, RunMetrics
from drake_shapeservo.analysis.subspace import AchievableShapeSubspace
from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.control.jacobian import ArcShapeModel


def MeasureClosedLoop(loop: ClosedLoop, log: ClosedLoopLog) -> dict:
    """The metrics of a run (as written to metrics.json).

    Keys: those of ``analysis.metrics.RunMetrics`` (``final_error``,
    ``convergence_time_s``, ``real_time_factor``, ``valid_fraction``, ...),
    then ``shape_subspace_at_start``, ``y_desired``, ``y_initial``,
    ``hardware`` (over hardware only: LCM URL, channels, initial joints),
    ``joint_limit_fraction`` and ``controller`` (parametrization, coupling,
    project_admissible).

    Args:
      loop: the loop that ran.
      log: its log (SimulateClosedLoop).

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
        # One length scale for radius and centre (the rod length L) and the
        # angle in radians (an angle error of 1 cm / L rad counts like a
        # 1 cm error): components that start near their target are not
        # inflated to dominate the convergence test with their noise.
        scales=ErrorScales.Uniform(scenario.rod.length),
    )
    metrics["shape_subspace_at_start"] = _ShapeSubspaceSummary(loop)
    metrics["y_desired"] = loop.y_desired.tolist()
    metrics["y_initial"] = loop.initial.y.tolist()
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
    metrics["controller"] = {
        "parametrization": scenario.controller.parametrization,
        "coupling": scenario.controller.coupling,
        "project_admissible": scenario.controller.project_admissible,
    }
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
