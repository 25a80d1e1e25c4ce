"""Measuring a centreline run: its log turned into the metrics dict.

The centreline feature's counterpart of ``measure.MeasureClosedLoop``:
:func:`MeasureCentrelineRun` is ``analysis.centreline_metrics.
CentrelineRunMetrics`` of the log, led by the outcome, which
``outcome.RunOutcome`` decides by the arc run's rules on
:func:`CentrelineConvergenceErrorOfLog` (the max point error over the rod
length, after the same trailing median and with the same
CONVERGENCE_FRACTION as the arc's normalised error, docs/design.md 6).
"""

import numpy as np

from drake_shapeservo.analysis.centreline_metrics import (
    BeforeLastShape,
    CentrelineConvergenceError,
    CentrelineRunMetrics,
    MaxPointError,
    PointErrors,
)
from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.measure import (
    CONVERGENCE_FRACTION,
    CONVERGENCE_SMOOTHING_S,
    OutcomeMetrics,
    RobotMetrics,
)
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.scenario import Scenario


def CentrelineConvergenceErrorOfLog(
    scenario: Scenario, log: ClosedLoopLog, start: int = 0, stop=None
) -> np.ndarray:
    """The error that decides a centreline run's convergence, for the
    frames ``start:stop`` of its log (dimensionless; NaN where no valid
    frame is in the trailing window). With a target sequence, the frames
    before its last shape count as at least the first valid frame's error
    (CentrelineConvergenceError)."""
    run = log.centreline_run
    frames = slice(start, stop)
    errors = PointErrors(
        run.points[frames], run.points_desired[frames], valid=log.valid[frames]
    )
    before = BeforeLastShape(run.target_index, run.target_count)
    first_error = None
    if before is not None and log.valid.any():
        first = int(np.argmax(log.valid))
        first_error = float(
            MaxPointError(
                PointErrors(run.points[first], run.points_desired[first])
            )[0]
        )
    if first_error is None:
        before = None
    return CentrelineConvergenceError(
        log.t[frames],
        MaxPointError(errors),
        rod_length=scenario.rod.length,
        smoothing_s=CONVERGENCE_SMOOTHING_S,
        before_last_shape=None if before is None else before[frames],
        first_error=first_error,
    )


def MeasureCentrelineRun(
    loop: ClosedLoop,
    log: ClosedLoopLog,
    *,
    link_lost: bool = False,
    target_centerline: np.ndarray | None = None,
) -> dict:
    """The metrics of a centreline run (as written to metrics.json).

    Keys: ``outcome``, ``outcome_description``, ``hold_reasons``,
    ``run_time_s`` and ``convergence_error`` {``final``, ``threshold``}
    (as an arc run's, on CentrelineConvergenceErrorOfLog); those of
    CentrelineRunMetrics (``feature``, ``point_error``,
    ``convergence_time_s``, ``held_fraction``, ``singular_values``, the
    true-shape errors in simulation, ...); then ``target_index_final``
    (with a target sequence: the index of the shape it ended on, None
    otherwise), ``hardware`` (over hardware only), ``joint_limit_fraction``
    and ``controller`` {``feature``, ``jacobian``: controller.jacobian}.

    Args:
      loop: the loop that ran.
      log: its log (a centreline run's: ``log.centreline_run`` set).
      link_lost: the run was ended by a lost robot link.
      target_centerline: the target's rest shape (N+1, 3) nodes in W, m,
        when known (a taught target in simulation), for
        ``true_shape_error_m``.

    Raises:
      AnalysisInputError: the log has no valid frame.
      ValueError: the log is an arc run's.
    """
    run = log.centreline_run
    if run is None:
        raise ValueError(
            "MeasureCentrelineRun needs a centreline run's log; measure an "
            "arc run with MeasureClosedLoop."
        )
    scenario = loop.scenario
    metrics = CentrelineRunMetrics(
        t=log.t,
        points=run.points,
        points_desired=run.points_desired,
        valid=log.valid,
        rod_length=scenario.rod.length,
        scenario=scenario.name,
        real_time_factor=log.real_time_factor,
        held=log.held,
        saturated=log.saturated,
        singular_values=run.singular_values,
        p_WE=log.p_WE,
        true_centerline=log.centerline,
        target_centerline=target_centerline,
        target_index=run.target_index,
        target_count=run.target_count,
        fraction=CONVERGENCE_FRACTION,
        smoothing_s=CONVERGENCE_SMOOTHING_S,
    )
    error = CentrelineConvergenceErrorOfLog(scenario, log)
    metrics = {**OutcomeMetrics(log, metrics, error, link_lost), **metrics}
    metrics["target_index_final"] = (
        int(run.target_index[-1]) if run.target_index.size else None
    )
    metrics.update(RobotMetrics(loop, log))
    metrics["controller"] = {
        "feature": "centreline",
        "jacobian": scenario.controller.jacobian,
    }
    return metrics
