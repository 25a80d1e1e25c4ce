"""Swept angles for a sweep recorded before tasks kept them (issue 10).

Sweeps record each arc task's start and target swept angles L / r
(sweep.task.SweptAnglesDeg) since c772de1. For an output directory written
before, this measures them again from every task's scenario file, the way
the task did (targets.MeasureShape at robot.q0; the target through
targets.ResolveTarget, a taught one measured at q_taught; a task whose
set-up was refused keeps none), fills them into
copies of the records and writes the summary of those copies, figures
included, into ``--output`` (the sweep's own files are not touched)::

    python benchmarks/swept_angles.py SWEEP_DIR --output DIR

It then prints the share of tasks that converged, and that ended within
the goal, per bin of the start's swept angle. A task refused at sampling
has no scenario file and keeps no angles. Each measurement renders and
fits as a task's set-up does: about 1 s a task.
"""

import argparse
import copy
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("LP_NUM_THREADS", "0")

BINS_DEG = (0.0, 120.0, 150.0, 165.0, 175.0, 185.0, 195.0, 360.0)


def _Angles(scenario) -> dict:
    """The task's SweptAnglesDeg, measured as its set-up measured (None for
    a task whose set-up is refused: it never ran)."""
    from drake_shapeservo.common.errors import ShapeServoError
    from drake_shapeservo.sweep.task import SweptAnglesDeg
    from drake_shapeservo.targets.shapes import MeasureShape, ResolveTarget

    try:
        initial = MeasureShape(scenario, np.asarray(scenario.robot.q0))
        y_desired = ResolveTarget(scenario, initial=initial)
    except ShapeServoError:
        return {"start": None, "target": None}
    return SweptAnglesDeg(scenario, initial, y_desired)


def WithSweptAngles(sweep_dir: Path) -> list:
    """The records of ``sweep_dir`` (task order), each with
    ``swept_angle_deg`` (measured where missing)."""
    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sweep.records import ReadRecord

    records = []
    tasks = sorted(int(d.name[5:]) for d in sweep_dir.glob("task_*"))
    for k in tasks:
        record = ReadRecord(sweep_dir, k)
        if record is None:  # not run yet
            continue
        record = copy.deepcopy(record)
        scenario_file = record.get("scenario_file")
        if record.get("swept_angle_deg") is None and scenario_file:
            scenario = LoadScenario(filename=sweep_dir / scenario_file)
            if scenario.controller.feature == "arc":
                record["swept_angle_deg"] = _Angles(scenario)
        records.append(record)
        print(f"\rtask {k}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return records


def BinTable(records: list) -> str:
    """Converged and within-goal shares per bin of the start's angle."""
    from drake_shapeservo.sweep.summary import WithinGoal

    lines = [
        "| start swept angle [deg] | tasks | converged | within goal |",
        "|---|---|---|---|",
    ]
    for lo, hi in zip(BINS_DEG[:-1], BINS_DEG[1:], strict=True):
        inside = [
            r
            for r in records
            if (r.get("swept_angle_deg") or {}).get("start") is not None
            and lo <= r["swept_angle_deg"]["start"] < hi
        ]
        if not inside:
            continue
        converged = sum(r["outcome"] == "converged" for r in inside)
        within = sum(bool(WithinGoal(r)) for r in inside)
        lines.append(
            f"| {lo:g}-{hi:g} | {len(inside)} | {converged} | {within} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--output", type=Path, required=True)
    args = parser.parse_args(argv)
    from drake_shapeservo.sweep.summary import WriteSweepSummary

    records = WithSweptAngles(args.sweep_dir)
    args.output.mkdir(parents=True, exist_ok=True)
    WriteSweepSummary(args.output, records)
    print(BinTable(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
