"""Issue 11's table: the arc servo and the centreline Jacobians on the same
tasks (benchmarks/shape-30*.yaml), from their sweeps' records.

    python benchmarks/shape_servo_table.py --output shape-30/table \\
        arc=shape-30/arc model=shape-30/model \\
        model_adaptive=shape-30/model-adaptive broyden=shape-30/broyden

Each argument is LABEL=DIR (or DIR, labelled by its name), a sweep output
directory (task_NNNN/record.json, sweep.records). A task succeeds when its
true-shape error (the largest distance between the rod's final and target
true centrelines, the record's ``true_shape_error_m``) is below 3 mm and
it converged (outcome ``converged``) within 20 s. Per variant: the tasks
with a record, the successes and success rate, the median and 95th
percentile of the true-shape error (mm, over the tasks that measured one;
a refused task has none) and the median convergence time (s, over the
converged tasks); then the tasks where a centreline variant succeeds and
the arc (the variant labelled ``arc``) fails, by number. Writes
``shape_servo_table.md`` and ``shape_servo_table.csv`` to --output and
prints the markdown.
"""

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path

import numpy as np

#: A success's largest true-shape error, m, and latest convergence, s.
SUCCESS_TRUE_SHAPE_ERROR_M = 0.003
SUCCESS_CONVERGENCE_S = 20.0
#: The label of the arc servo's variant (the baseline of the last column).
ARC_LABEL = "arc"
#: The model-free variant (the baseline of the speed-up lines).
BROYDEN_LABEL = "broyden"

COLUMNS = (
    "variant",
    "tasks",
    "successes",
    "success_rate",
    "true_shape_error_median_mm",
    "true_shape_error_p95_mm",
    "true_shape_error_measured",
    "convergence_time_median_s",
    "convergence_time_p95_s",
    "estimate_error_median_mm",
    "estimate_error_p95_mm",
    "succeeds_where_arc_fails",
)


def ReadVariant(directory) -> dict[int, dict]:
    """The records of a sweep output directory, by task number."""
    records = {}
    for path in sorted(Path(directory).glob("task_*/record.json")):
        record = json.loads(path.read_text())
        index = record.get("task", int(path.parent.name.split("_")[1]))
        records[int(index)] = record
    return records


def _Finite(value) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def Succeeded(record: dict) -> bool:
    """True-shape error < 3 mm and converged within 20 s."""
    error = _Finite(record.get("true_shape_error_m"))
    time = _Finite(record.get("convergence_time_s"))
    return (
        record.get("outcome") == "converged"
        and error is not None
        and error < SUCCESS_TRUE_SHAPE_ERROR_M
        and time is not None
        and time <= SUCCESS_CONVERGENCE_S
    )


def VariantRow(label: str, records: dict[int, dict]) -> dict:
    """One row of the table (COLUMNS but the last)."""
    errors = [
        e
        for e in (
            _Finite(r.get("true_shape_error_m")) for r in records.values()
        )
        if e is not None
    ]
    times = [
        t
        for t in (
            _Finite(r.get("convergence_time_s"))
            for r in records.values()
            if r.get("outcome") == "converged"
        )
        if t is not None
    ]
    successes = sum(Succeeded(r) for r in records.values())
    medians = _MetricValues(records, "estimate_error_m.median")
    p95s = _MetricValues(records, "estimate_error_m.p95")
    return {
        "variant": label,
        "tasks": len(records),
        "successes": successes,
        "success_rate": successes / len(records) if records else None,
        "true_shape_error_median_mm": (
            1e3 * float(np.median(errors)) if errors else None
        ),
        "true_shape_error_p95_mm": (
            1e3 * float(np.percentile(errors, 95)) if errors else None
        ),
        "true_shape_error_measured": len(errors),
        "convergence_time_median_s": float(np.median(times)) if times else None,
        "convergence_time_p95_s": (
            float(np.percentile(times, 95)) if times else None
        ),
        "estimate_error_median_mm": (
            1e3 * float(np.median(medians)) if medians else None
        ),
        "estimate_error_p95_mm": (
            1e3 * float(np.percentile(p95s, 95)) if p95s else None
        ),
    }


def _MetricValues(records: dict[int, dict], key: str) -> list[float]:
    """The finite values of one of the records' scalar metrics."""
    values = (
        _Finite((r.get("metrics") or {}).get(key)) for r in records.values()
    )
    return [v for v in values if v is not None]


def SpeedUp(
    fast: dict[int, dict], slow: dict[int, dict]
) -> tuple[float, int] | None:
    """How many times faster the variant of records ``fast`` converges than
    that of ``slow``: the median over the tasks both converged on of the
    ratio of their convergence times, and how many tasks that is (None
    without any), so that neither side is timed on tasks of its own."""
    ratios = []
    for k in sorted(fast.keys() & slow.keys()):
        times = [
            _Finite(r.get("convergence_time_s"))
            if r.get("outcome") == "converged"
            else None
            for r in (fast[k], slow[k])
        ]
        if None not in times and times[0] > 0:
            ratios.append(times[1] / times[0])
    return (float(np.median(ratios)), len(ratios)) if ratios else None


def WinsOverArc(records: dict[int, dict], arc: dict[int, dict]) -> list[int]:
    """The tasks (of both) this variant succeeds on and the arc fails."""
    return sorted(
        k
        for k in records
        if k in arc and Succeeded(records[k]) and not (Succeeded(arc[k]))
    )


def Table(variants: dict[str, dict[int, dict]]) -> list[dict]:
    """The rows, in the order given; ``succeeds_where_arc_fails`` is the
    task list (None for the arc's own row or without an arc variant)."""
    arc = variants.get(ARC_LABEL)
    rows = []
    for label, records in variants.items():
        row = VariantRow(label, records)
        row["succeeds_where_arc_fails"] = (
            None
            if arc is None or label == ARC_LABEL
            else WinsOverArc(records, arc)
        )
        rows.append(row)
    return rows


def _Cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        return " ".join(str(v) for v in value) if value else "none"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e3 else f"{value:.0f}"
    return str(value)


def SpeedUpLines(variants: dict[str, dict[int, dict]]) -> list[str]:
    """The model-based variants' speed-up over broyden, a line each."""
    lines = []
    for fast in ("model", "model_adaptive"):
        if fast not in variants or BROYDEN_LABEL not in variants:
            continue
        speed = SpeedUp(variants[fast], variants[BROYDEN_LABEL])
        if speed is not None:
            ratio, count = speed
            lines.append(
                f"{fast} converges {ratio:.2f}x as fast as {BROYDEN_LABEL} "
                f"(median ratio of convergence times over the {count} "
                "tasks both converged on)."
            )
    return lines


def ToMarkdown(rows: list[dict], notes: list[str] = ()) -> str:
    head = [
        "variant",
        "tasks",
        "success",
        "success rate",
        "true-shape error median [mm]",
        "true-shape error p95 [mm]",
        "measured",
        "convergence median [s]",
        "convergence p95 [s]",
        "estimate error median [mm]",
        "estimate error p95 [mm]",
        "succeeds where arc fails (tasks)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [_Cell(row[c]) for c in COLUMNS]
        if row["success_rate"] is not None:
            cells[3] = f"{100 * row['success_rate']:.0f} %"
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"Success: true-shape error < {1e3 * SUCCESS_TRUE_SHAPE_ERROR_M:g} "
        f"mm and converged within {SUCCESS_CONVERGENCE_S:g} s. Estimate "
        "error: the largest distance of a frame's estimated centreline "
        "points from the true ones, median over the task's frames (its "
        "median over the tasks) and 95th percentile (over the tasks' 95th "
        "percentiles); it includes each task's clamp fault, since the "
        "estimate is anchored at the clamp the controller believes."
    )
    lines.extend(notes)
    return "\n".join(lines) + "\n"


def ToCsv(rows: list[dict]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        row = dict(row)
        wins = row["succeeds_where_arc_fails"]
        row["succeeds_where_arc_fails"] = (
            "" if wins is None else " ".join(map(str, wins))
        )
        writer.writerow({k: "" if v is None else v for k, v in row.items()})
    return out.getvalue()


def _ParseVariants(arguments: list[str]) -> dict[str, Path]:
    variants = {}
    for argument in arguments:
        label, _, directory = argument.rpartition("=")
        directory = Path(directory)
        label = label or directory.name
        if not directory.is_dir():
            raise SystemExit(f"{directory}: no such sweep output directory.")
        if label in variants:
            raise SystemExit(f"variant {label!r} given twice.")
        variants[label] = directory
    return variants


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("variants", nargs="+", metavar="[LABEL=]DIR")
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args(argv)
    variants = {
        label: ReadVariant(d)
        for label, d in _ParseVariants(args.variants).items()
    }
    rows = Table(variants)
    markdown = ToMarkdown(rows, SpeedUpLines(variants))
    if args.output is not None:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "shape_servo_table.md").write_text(markdown)
        (args.output / "shape_servo_table.csv").write_text(ToCsv(rows))
    sys.stdout.write(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
