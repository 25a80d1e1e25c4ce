"""A sweep's summary: the table of records, the failures, the figures.

:func:`WriteSweepSummary` writes into the sweep's directory:

- ``records.csv``: one row per task: the controller's coupling
  (``controller.coupling``: ``full``, the exact Jacobian, or ``paper``),
  outcome, reason, final errors, the true-shape error (the largest
  distance of the final true centreline from the taught rest shape, m;
  empty for other targets),
  convergence time, wall times, real-time factor, every sampled parameter
  as ``p:<key>`` (vectors and poses one column per component:
  ``p:camera.look_from[0]``, ``p:target_grasp.angle_deg``), the derived
  quantities that may explain an outcome as ``d:<key>`` (DerivedQuantities:
  the start's and target's swept angles) and every scalar metric of the
  run as ``metrics.<key>``;
- ``failures.csv`` and ``failures.md`` (its title names the coupling):
  the tasks that did not converge,
  grouped by outcome, error type and reason (numbers in the reason masked
  as ``#``, so "grasp 0.412 m from F" and "grasp 0.398 m from F" are one
  reason), with their count and task numbers;
- ``summary.json``: the coupling(s) of the tasks, counts per outcome,
  success rate (converged over the
  tasks that ran, i.e. not refused), the share of those whose final errors
  are within GOAL_TOLERANCE (``within_goal_rate``; records.csv's
  ``within_goal``), refused share, and the median and
  95th percentile of the final errors and the true-shape error (tasks that
  ran, and converged tasks), of the convergence time (converged tasks) and
  of the wall times;
- ``summary.md``: those quantiles as a table (``SummaryTable``; the
  command prints it);
- ``summary.md`` also ranks the parameters by the evidence that they go
  with the failures (``associations``: the Mann-Whitney U test of the
  failed against the converged tasks' values, by p-value, Holm-adjusted),
  all of them in ``parameter_associations.csv``;
- ``success_by_parameter.png``: per sampled parameter and derived
  quantity that varies, the success rate in bins of it (and the share
  refused), in that ranking (the parameters that go with the failures
  first, their p-values in the panel titles);
- ``final_error_cdf.png``: CDFs of the final radius, centre and normal
  errors, of the true-shape error and of the convergence time.
"""

import csv
import dataclasses as dc
import io
import json
import math
import re
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from drake_shapeservo.analysis.tables import FormatTable, MetricsToJson
from drake_shapeservo.sweep.associations import (
    AssociationsMarkdown,
    FailureAssociations,
    ParameterAssociation,
)
from drake_shapeservo.sweep.records import WriteAtomically
from drake_shapeservo.sweep.task import OUTCOMES

RECORDS_CSV = "records.csv"
FAILURES_CSV = "failures.csv"
FAILURES_MD = "failures.md"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
ASSOCIATIONS_CSV = "parameter_associations.csv"
SUCCESS_FIGURE = "success_by_parameter.png"
CDF_FIGURE = "final_error_cdf.png"

GOAL_TOLERANCE = {"radius_m": 0.004, "center_m": 0.006, "normal_deg": 2.0}
"""Final arc errors (m, m, deg) within which a task that ran counts as
``within_goal``: the sweep issue's goal, 4 mm / 6 mm / 2 deg. It is an
absolute test, next to the run's own outcome (a relative one: 5 % of the
task's first error, docs/design.md 6): with a camera calibrated 1 cm and
2 deg off, a run can end well inside the goal without the error falling to
5 % of its start."""

MAX_BINS = 6
"""Largest number of bins of a parameter in the success-rate figure."""

_DPI = 110
_ERRORS = (
    ("radius_m", "final radius error [mm]", 1e3),
    ("center_m", "final centre error [mm]", 1e3),
    ("normal_deg", "final normal error [deg]", 1.0),
)
CORE_COLUMNS = (
    "task",
    "name",
    "coupling",
    "outcome",
    "reason",
    "error_type",
    "attempts",
    "final_radius_m",
    "final_center_m",
    "final_normal_deg",
    "true_shape_error_m",
    "within_goal",
    "convergence_time_s",
    "held_fraction",
    "valid_fraction",
    "straight_elbow_fraction",
    "real_time_factor",
    "setup_wall_s",
    "simulation_wall_s",
    "total_wall_s",
)
"""records.csv's first columns, in order (then the ``p:`` and ``d:``
columns, then ``metrics.*``)."""
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


@dc.dataclass(frozen=True)
class SweepSummary:
    """The summary's numbers (as in summary.json) and the files written.

    Attributes:
      stats: the contents of summary.json.
      files: the paths written (figures only when there is data for them).
    """

    stats: dict
    files: list


def FlattenParameters(parameters: dict) -> dict:
    """Sampled parameters as one number (or bool) per column name."""
    flat = {}
    for key, value in parameters.items():
        items = value.items() if isinstance(value, dict) else [(None, value)]
        for sub, v in items:
            name = key if sub is None else f"{key}.{sub}"
            if isinstance(v, list):
                for i, x in enumerate(v):
                    flat[f"{name}[{i}]"] = x
            else:
                flat[name] = v
    return flat


def NormaliseReason(reason: str | None) -> str:
    """A reason with its numbers masked (``#``), to group like failures."""
    if not reason:
        return ""
    return _NUMBER.sub("#", " ".join(reason.split()))[:200]


def WriteSweepSummary(output_dir: str | Path, records: list) -> SweepSummary:
    """Writes the summary files of ``records`` (see the module docstring)."""
    out = Path(output_dir)
    rows = [RecordRow(r) for r in records]
    files = [out / RECORDS_CSV, out / FAILURES_CSV, out / FAILURES_MD]
    WriteAtomically(files[0], _Csv(rows, _Columns(rows)))
    failures = FailureTable(records)
    headers = ["outcome", "error_type", "reason", "count", "tasks"]
    table = [
        [f["outcome"], f["error_type"], f["reason"], f["count"], f["tasks"]]
        for f in failures
    ]
    csv_rows = [dict(zip(headers, r, strict=True)) for r in table]
    WriteAtomically(files[1], _Csv(csv_rows, headers))
    WriteAtomically(
        files[2],
        f"# Failures by reason (coupling: {Couplings(records) or '-'})\n\n"
        + (FormatTable(table, headers=headers) if table else "None.")
        + "\n",
    )
    stats = SweepStats(records)
    files.append(out / SUMMARY_JSON)
    WriteAtomically(files[-1], MetricsToJson(stats) + "\n")
    associations = FailureAssociations(rows, _VaryingParameters(rows))
    files.append(out / SUMMARY_MD)
    WriteAtomically(
        files[-1],
        f"# Sweep summary (coupling: {stats['coupling'] or '-'})\n\n"
        + _RatesLine(stats)
        + "\n\n"
        + SummaryTable(stats)
        + "\n\n"
        + AssociationsMarkdown(associations, rows),
    )
    files.append(out / ASSOCIATIONS_CSV)
    columns = [f.name for f in dc.fields(ParameterAssociation)]
    WriteAtomically(
        files[-1], _Csv([dc.asdict(a) for a in associations], columns)
    )
    figures = (
        (SUCCESS_FIGURE, lambda r: _SuccessFigure(r, associations)),
        (CDF_FIGURE, _Cdfs),
    )
    for name, make in figures:
        figure = make(rows)
        if figure is not None:
            figure.savefig(out / name, dpi=_DPI)
            files.append(out / name)
    return SweepSummary(stats=json.loads(MetricsToJson(stats)), files=files)


def RecordRow(record: dict) -> dict:
    """A record as one row of records.csv (column -> value)."""
    final = record.get("final_error") or {}
    wall = record.get("wall_time_s") or {}
    row = {key: record.get(key) for key in CORE_COLUMNS}
    row.update(
        within_goal=WithinGoal(record),
        final_radius_m=final.get("radius_m"),
        final_center_m=final.get("center_m"),
        final_normal_deg=final.get("normal_deg"),
        setup_wall_s=wall.get("setup"),
        simulation_wall_s=wall.get("simulation"),
        total_wall_s=wall.get("total"),
    )
    for key, value in FlattenParameters(record.get("parameters", {})).items():
        row[f"p:{key}"] = value
    for key, value in DerivedQuantities(record).items():
        row[f"d:{key}"] = value
    for key, value in (record.get("metrics") or {}).items():
        row[f"metrics.{key}"] = value
    return row


def DerivedQuantities(record: dict) -> dict:
    """A task's derived, not sampled, quantities that may explain its
    outcome, by column name (without ``d:``): the start's and target's
    swept angles (sweep.task.SweptAnglesDeg), None where not recorded."""
    swept = record.get("swept_angle_deg") or {}
    return {
        "start_swept_angle_deg": swept.get("start"),
        "target_swept_angle_deg": swept.get("target"),
    }


def WithinGoal(record: dict) -> bool | None:
    """Whether a task's final errors are all within GOAL_TOLERANCE (None
    for a task with no final errors: refused or crashed)."""
    final = record.get("final_error") or {}
    values = [final.get(key) for key in GOAL_TOLERANCE]
    if not all(_IsNumber(v) for v in values):
        return None
    return all(
        v <= tol for v, tol in zip(values, GOAL_TOLERANCE.values(), strict=True)
    )


def FailureTable(records: list) -> list[dict]:
    """The tasks that did not converge, grouped; most frequent first."""
    groups = {}
    for r in records:
        if r["outcome"] == "converged":
            continue
        key = (
            r["outcome"],
            r.get("error_type") or "",
            NormaliseReason(r.get("reason")),
        )
        groups.setdefault(key, []).append(r["task"])
    table = [
        {
            "outcome": outcome,
            "error_type": error_type,
            "reason": reason,
            "count": len(tasks),
            "tasks": " ".join(str(t) for t in sorted(tasks)),
        }
        for (outcome, error_type, reason), tasks in groups.items()
    ]
    return sorted(table, key=lambda f: (-f["count"], f["outcome"]))


def Couplings(records: list) -> str:
    """The controller couplings of the records ("full", "paper", or both
    as "full, paper"; empty for records that name none)."""
    return ", ".join(
        sorted({r["coupling"] for r in records if r.get("coupling")})
    )


def SweepStats(records: list) -> dict:
    """The numbers of summary.json (see the module docstring)."""
    counts = {o: sum(r["outcome"] == o for r in records) for o in OUTCOMES}
    ran = [r for r in records if r["outcome"] != "refused"]
    converged = [r for r in records if r["outcome"] == "converged"]
    stats = {
        "num_tasks": len(records),
        "coupling": Couplings(records),
        "counts": counts,
        "success_rate": len(converged) / len(ran) if ran else None,
        "goal_tolerance": dict(GOAL_TOLERANCE),
        "within_goal": sum(WithinGoal(r) is True for r in ran),
        "within_goal_rate": (
            sum(WithinGoal(r) is True for r in ran) / len(ran) if ran else None
        ),
        "refused_share": counts["refused"] / len(records) if records else None,
        "final_error": {},
        "final_error_converged": {},
    }
    for key, _, _ in _ERRORS:
        stats["final_error"][key] = _Quantiles(
            [(r.get("final_error") or {}).get(key) for r in ran]
        )
        stats["final_error_converged"][key] = _Quantiles(
            [(r.get("final_error") or {}).get(key) for r in converged]
        )
    stats["true_shape_error_m"] = _Quantiles(
        [r.get("true_shape_error_m") for r in ran]
    )
    stats["true_shape_error_m_converged"] = _Quantiles(
        [r.get("true_shape_error_m") for r in converged]
    )
    stats["convergence_time_s"] = _Quantiles(
        [r.get("convergence_time_s") for r in converged]
    )
    for part in ("setup", "simulation"):
        stats[f"{part}_wall_s"] = _Quantiles(
            [(r.get("wall_time_s") or {}).get(part) for r in ran]
        )
    return stats


def SummaryTable(stats: dict, *, markdown: bool = True) -> str:
    """The quantiles of summary.json as a table (summary.md; the command
    prints it): per quantity, over which tasks, n, median and 95th
    percentile, in mm, deg and s."""
    rows = []
    for key, label, scale in _ERRORS:
        for over, group in (
            ("ran", "final_error"),
            ("converged", "final_error_converged"),
        ):
            q = stats[group][key]
            rows.append(_QuantileRow(label, over, q, scale))
    for over, key in (
        ("ran", "true_shape_error_m"),
        ("converged", "true_shape_error_m_converged"),
    ):
        rows.append(
            _QuantileRow("true-shape error [mm]", over, stats[key], 1e3)
        )
    rows.append(
        _QuantileRow(
            "convergence time [s]",
            "converged",
            stats["convergence_time_s"],
            1.0,
        )
    )
    for part in ("setup", "simulation"):
        rows.append(
            _QuantileRow(
                f"{part} wall time [s]", "ran", stats[f"{part}_wall_s"], 1.0
            )
        )
    return FormatTable(
        rows,
        headers=["quantity", "tasks", "n", "median", "p95"],
        markdown=markdown,
        float_format=".3g",
    )


def _RatesLine(stats: dict) -> str:
    """One sentence: tasks, refused, converged and within the goal."""
    counts = stats["counts"]
    ran = stats["num_tasks"] - counts["refused"]

    def Share(n):
        return f"{n}/{ran} ({100 * n / ran:.0f}%)" if ran else "-"

    goal = stats["goal_tolerance"]
    return (
        f"{stats['num_tasks']} tasks, {counts['refused']} refused; of the "
        f"{ran} that ran, converged {Share(counts['converged'])}, final "
        f"errors within {1e3 * goal['radius_m']:g} mm / "
        f"{1e3 * goal['center_m']:g} mm / {goal['normal_deg']:g} deg "
        f"{Share(stats['within_goal'])}."
    )


def _QuantileRow(label: str, over: str, q: dict, scale: float) -> list:
    def Scaled(v):
        return None if v is None else scale * v

    return [label, over, q["n"], Scaled(q["median"]), Scaled(q["p95"])]


def _Quantiles(values) -> dict:
    v = np.array([x for x in values if _IsNumber(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "median": None, "p95": None}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
    }


def _IsNumber(x) -> bool:
    return (
        isinstance(x, (int, float))
        and not isinstance(x, bool)
        and math.isfinite(x)
    )


def _Columns(rows: list) -> list[str]:
    columns = list(CORE_COLUMNS)
    extra = {}
    for row in rows:
        for key in row:
            if key not in CORE_COLUMNS:
                extra.setdefault(key, None)
    params = [k for k in extra if k.startswith(("p:", "d:"))]
    return (
        columns + params + [k for k in extra if not k.startswith(("p:", "d:"))]
    )


def _Csv(rows: list, columns: list) -> str:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(
            {k: "" if row.get(k) is None else row.get(k) for k in columns}
        )
    return text.getvalue()


def _VaryingParameters(rows: list) -> list[str]:
    names = []
    for key in _Columns(rows):
        if not key.startswith(("p:", "d:")):
            continue
        values = {
            row.get(key)
            for row in rows
            if _IsNumber(row.get(key)) or isinstance(row.get(key), bool)
        }
        if len(values) > 1:
            names.append(key)
    return names


def _Bins(values: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Bin index per value and bin labels: the distinct values when there
    are few (bools, discrete choices), else equal-width bins."""
    distinct = np.unique(values)
    if distinct.size <= MAX_BINS:
        index = np.searchsorted(distinct, values)
        return index, [f"{v:.3g}" for v in distinct]
    edges = np.linspace(distinct[0], distinct[-1], MAX_BINS + 1)
    index = np.clip(
        np.searchsorted(edges, values, side="right") - 1, 0, MAX_BINS - 1
    )
    centres = (edges[:-1] + edges[1:]) / 2
    labels = [f"{c:.3g}" for c in centres]
    return index, labels


def _SuccessFigure(rows: list, associations: list) -> Figure | None:
    names = _VaryingParameters(rows)
    if not names:
        return None
    # The parameters that go with the failures first (smallest p-value),
    # then the untested ones in column order.
    tested = {a.name: a for a in associations}
    names = [a.name for a in associations if a.name in names] + [
        n for n in names if n not in tested
    ]
    ncols = min(3, len(names))
    nrows = math.ceil(len(names) / ncols)
    # Fixed margins: constrained layout would double the drawing time.
    height = 3.2 * nrows
    figure = Figure(figsize=(4.2 * ncols, height))
    # Margins in inches (the title and the first row's titles 0.8, the last
    # row's labels 0.45), so that a tall figure of many rows has no band of
    # white at the top.
    figure.subplots_adjust(
        left=0.08,
        right=0.98,
        bottom=0.45 / height,
        top=1.0 - 0.8 / height,
        hspace=0.6,
        wspace=0.3,
    )
    for i, name in enumerate(names):
        ax = figure.add_subplot(nrows, ncols, i + 1)
        have = [r for r in rows if r.get(name) is not None]
        values = np.array([float(r[name]) for r in have])
        index, labels = _Bins(values)
        outcome = np.array([r["outcome"] for r in have])
        ran_rate, refused_rate, counts = [], [], []
        for b in range(len(labels)):
            in_bin = outcome[index == b]
            ran = in_bin[in_bin != "refused"]
            counts.append(in_bin.size)
            ran_rate.append(np.mean(ran == "converged") if ran.size else 0)
            refused_rate.append(
                np.mean(in_bin == "refused") if in_bin.size else 0
            )
        x = np.arange(len(labels))
        ax.bar(x, ran_rate, color="tab:green", label="converged / ran")
        ax.plot(x, refused_rate, "rv", label="refused / all")
        for xi, n in zip(x, counts, strict=True):
            ax.annotate(f"n={n}", (xi, 1.02), ha="center", fontsize=7)
        ax.set_xticks(x, labels, fontsize=7, rotation=30)
        ax.set_ylim(0.0, 1.12)
        title = name[2:] if name.startswith("p:") else name
        if name in tested:
            title += f" (p {tested[name].p_holm:.2g} Holm)"
        ax.set_title(title, fontsize=9)
        if i == 0:
            ax.legend(fontsize=7, loc="lower left")
    figure.suptitle(
        "Success rate against each sampled parameter (and derived, d:)",
        y=1.0 - 0.15 / height,
    )
    return figure


def _Cdfs(rows: list) -> Figure | None:
    ran = [r for r in rows if r["outcome"] != "refused"]
    series = [
        (
            label,
            [
                scale * r[f"final_{key}"]
                for r in ran
                if _IsNumber(r.get(f"final_{key}"))
            ],
        )
        for key, label, scale in _ERRORS
    ]
    series.append(
        (
            "true-shape error [mm] (taught targets)",
            [
                1e3 * r["true_shape_error_m"]
                for r in ran
                if _IsNumber(r.get("true_shape_error_m"))
            ],
        )
    )
    series.append(
        (
            "convergence time [s] (converged)",
            [
                r["convergence_time_s"]
                for r in ran
                if _IsNumber(r.get("convergence_time_s"))
            ],
        )
    )
    if not any(values for _, values in series):
        return None
    figure = Figure(figsize=(17.5, 3.4))
    figure.subplots_adjust(
        left=0.05, right=0.98, bottom=0.17, top=0.86, wspace=0.25
    )
    for i, (label, values) in enumerate(series):
        ax = figure.add_subplot(1, len(series), i + 1)
        v = np.sort(np.asarray(values, dtype=float))
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / len(ran), where="post")
            ax.axvline(np.median(v), color="0.6", linestyle=":")
        ax.set_xlabel(label)
        ax.set_ylim(0.0, 1.0)
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.set_ylabel(f"share of the {len(ran)} tasks that ran")
    figure.suptitle("Final errors and convergence time")
    return figure
