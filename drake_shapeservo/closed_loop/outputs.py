"""Writing a run's outputs: metrics.json, the figures, log.npz, a replay."""

from pathlib import Path

import numpy as np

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

    Returns:
      The paths written, in that order.
    """
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = loop.scenario.name
    path = out / "metrics.json"
    path.write_text(MetricsToJson(metrics) + "\n")
    files = [path]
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
