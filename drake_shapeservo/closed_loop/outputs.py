"""Writing a run's outputs: metrics.json, the figures, log.npz, a replay.

An arc run writes the arc's figures (shape_errors.png, shape_features.png,
gripper_trajectory.png); a centreline run writes ``point_errors.png`` (each
point's distance to its target, the max and the RMS over time) and
``centreline_shapes.png`` (the target, start and final rods) instead
(analysis.centreline_plots).
"""

from pathlib import Path

import numpy as np

from drake_shapeservo.analysis.centreline_metrics import PointErrors
from drake_shapeservo.analysis.centreline_plots import (
    DistinctTargets,
    PlotCentrelineShapes,
    PlotPointErrors,
)
from drake_shapeservo.analysis.metrics import ShapeErrors
from drake_shapeservo.analysis.plots import (
    PlotGripperTrajectory,
    PlotShapeErrors,
    PlotShapeFeatures,
)
from drake_shapeservo.analysis.tables import MetricsToJson
from drake_shapeservo.closed_loop.build import ClosedLoop
from drake_shapeservo.closed_loop.replay import AddFittedArcsToReplay
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog


def WriteClosedLoopOutputs(
    output_dir: str | Path,
    loop: ClosedLoop,
    log: ClosedLoopLog,
    metrics: dict,
) -> list[Path]:
    """Writes what a user looks at after a run into ``output_dir``.

    ``metrics.json`` (the metrics, strict JSON), ``shape_errors.png``,
    ``shape_features.png``, ``gripper_trajectory.png``, ``log.npz`` (the
    per-frame arrays of the log and ``y_desired``) and, when the loop drew
    to a Meshcat, ``replay.html`` (a standalone replay of its recording,
    framed on the rod, with the target arc and the fitted arc animated;
    closed_loop.replay).

    Args:
      output_dir: created if missing.
      loop: the loop that ran.
      log: its log.
      metrics: its metrics (MeasureClosedLoop).

    A centreline run (``log.is_centreline``) writes ``point_errors.png``
    and ``centreline_shapes.png`` in place of the three arc figures, a
    log.npz without ``y_desired`` (its per-frame target points are in the
    log), and a replay without the fitted arcs.

    Returns:
      The paths written, in that order.
    """
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(MetricsToJson(metrics) + "\n")
    files = [path]
    if log.is_centreline:
        files += WriteCentrelineFigures(out, loop, log, metrics)
        path = out / "log.npz"
        np.savez_compressed(path, **log.Arrays())
        files.append(path)
        if loop.meshcat is not None:
            path = out / "replay.html"
            path.write_text(loop.meshcat.StaticHtml())
            files.append(path)
        return files
    name = loop.scenario.name
    y_d = np.broadcast_to(loop.y_desired, log.y.shape)
    files.append(
        PlotShapeErrors(
            out / "shape_errors.png",
            log.t,
            ShapeErrors(log.y, y_d, valid=log.valid),
            convergence_time_s=metrics["convergence_time_s"],
            title=f"{name}: shape errors",
        )
    )
    files.append(
        PlotShapeFeatures(
            out / "shape_features.png",
            log.t,
            log.y,
            y_d,
            title=f"{name}: shape features",
        )
    )
    files.append(
        PlotGripperTrajectory(
            out / "gripper_trajectory.png",
            log.p_WE,
            rod_centerlines=log.centerline if log.centerline.size else None,
            y=np.where(log.valid[:, None], log.y, np.nan),
            title=f"{name}: gripper and rod",
        )
    )
    path = out / "log.npz"
    np.savez_compressed(path, y_desired=loop.y_desired, **log.Arrays())
    files.append(path)
    if loop.meshcat is not None:
        AddFittedArcsToReplay(loop.meshcat, loop, log)
        path = out / "replay.html"
        path.write_text(loop.meshcat.StaticHtml())
        files.append(path)
    return files


def WriteCentrelineFigures(
    out: Path, loop: ClosedLoop, log: ClosedLoopLog, metrics: dict
) -> list[Path]:
    """``point_errors.png`` and ``centreline_shapes.png`` of a centreline
    run in ``out``: the start and final rods are the first and last valid
    frames' estimates (and true centrelines in simulation), the targets
    the distinct shapes commanded (a sequence's in order)."""
    name = loop.scenario.name
    run = log.centreline_run
    errors = PointErrors(run.points, run.points_desired, valid=log.valid)
    files = [
        PlotPointErrors(
            out / "point_errors.png",
            log.t,
            errors,
            convergence_time_s=metrics["convergence_time_s"],
            title=f"{name}: centreline point errors",
        )
    ]
    valid = np.flatnonzero(log.valid)
    first, last = (valid[0], valid[-1]) if valid.size else (None, None)
    true = log.centerline if log.centerline.size else None
    files.append(
        PlotCentrelineShapes(
            out / "centreline_shapes.png",
            loop.scenario.X_WF.GetDeterministicValue().translation(),
            DistinctTargets(run.points_desired),
            start=None if first is None else run.points[first],
            final=None if last is None else run.points[last],
            true_start=None if true is None else true[0],
            true_final=None if true is None else true[-1],
            p_WG_start=log.p_WE[0],
            p_WG_final=log.p_WE[-1],
            title=f"{name}: target, start and final rods",
        )
    )
    return files
