"""Two sweeps of the same tasks, side by side: what a change did.

A lab changes the controller (the coupling, a gain, a fix) and reruns the
same spec; the question is then not "what share converges" but "which
tasks did the change win or lose, and is that more than chance". Both
sweeps sampled the same tasks (same distributions, seed and number of
tasks; fixed settings such as ``controller.coupling`` may differ), so
task k of one is task k of the other, and the comparison is paired:

- **Rates** (converged; final errors within the goal, summary.GOAL_TOLERANCE):
  over the tasks that ran in both (refused in neither), how many succeed in
  both, only in A, only in B, in neither, and McNemar's exact test of the
  discordant pairs (two-sided: under "no difference" a task that succeeds
  in one sweep only is as likely to be A's as B's, so ``only A`` is
  Binomial(only A + only B, 1/2)). A crashed task counts as a failure; the
  tasks refused in one sweep only are listed per sweep.
- **Paired quantities** (final radius, centre and normal errors, the
  true-shape error; the convergence time of the tasks that converged in
  both): medians in A and B, the median of the per-task difference B - A
  (its sign: which way the change moved them), the median of |B - A| (how
  far they moved at all), how many tasks are equal to the bit (reruns of
  unchanged code are), and the Wilcoxon signed-rank test of the unequal
  differences (two-sided: whether they move one way more than the other).
- **Changed tasks**: every task whose outcome or within-goal verdict
  differs, with its final errors in both.

Either side is a sweep's output directory (its ``task_*/record.json``) or
its ``records.csv`` (as kept in benchmarks/results). Which ``p:`` columns
are sampled and which are settings is read from the data: a column with
one value over a sweep's tasks is a setting (it may differ between the
sweeps, and the comparison names it), one whose values vary is sampled
and must agree task by task, else the sweeps did not run the same tasks
and the comparison is refused, naming the task and the parameters.
"""

from __future__ import annotations

import collections
import csv
import dataclasses as dc
import math
import re
from pathlib import Path

import numpy as np
from scipy import stats as scipy_stats

from drake_shapeservo.analysis.tables import FormatTable
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.sweep.records import RECORD_FILE, ReadRecord
from drake_shapeservo.sweep.summary import (
    CORE_COLUMNS,
    GOAL_TOLERANCE,
    RecordRow,
)

_REFUSED = "refused"
"""The outcome of a task that did not run its loop; left out of the rates
(a crashed task ran, and counts as a failure: unlike the ranking of
associations.py, which leaves both out, a comparison must see a change
that makes tasks crash)."""

_PARAMETER_RTOL = 1e-6
"""Relative tolerance of "the same sampled parameter". Sampled values are
drawn bit for bit alike from (seed, task) and read back exactly from a
records.csv; the ``p:`` columns also hold a task's computed checks (the
holding-torque ratios of its rest shapes), which move at rounding between
code versions (up to 8e-9 between SLSQP and Newton rest shapes). Another
seed or distribution moves every value by far more."""

_PARAMETER_ATOL = 1e-12
"""Absolute tolerance of the same, for computed checks near zero."""

_TEXT_COLUMNS = ("name", "coupling", "outcome", "reason", "error_type")
_NUMERIC_COLUMNS = tuple(
    c for c in CORE_COLUMNS if c not in (*_TEXT_COLUMNS, "task", "within_goal")
)
"""The records.csv columns read as numbers (with ``p:`` and ``d:``, which
may also hold a bool or a string; every other column stays text)."""

_QUANTITIES = (
    ("final_radius_m", "final radius error [mm]", 1e3),
    ("final_center_m", "final centre error [mm]", 1e3),
    ("final_normal_deg", "final normal error [deg]", 1.0),
    ("true_shape_error_m", "true-shape error [mm]", 1e3),
    ("convergence_time_s", "convergence time [s]", 1.0),
)
"""(column, label, scale to the label's unit) of the paired quantities;
the convergence time is paired over the tasks converged in both."""

_FINAL_ERRORS = ("final_radius_m", "final_center_m", "final_normal_deg")


class SweepComparisonError(ShapeServoError, ValueError):
    """Raised when two sweeps cannot be compared task by task: a source
    holds no readable records, or the sweeps did not sample the same
    tasks."""


@dc.dataclass(frozen=True)
class PairedRate:
    """A yes/no result of the tasks that ran in both sweeps.

    Attributes:
      name: ``converged`` or ``within_goal``.
      both, only_a, only_b, neither: task counts.
      p_value: McNemar's exact two-sided p-value; None without a
        discordant pair (nothing to test).
    """

    name: str
    both: int
    only_a: int
    only_b: int
    neither: int
    p_value: float | None


@dc.dataclass(frozen=True)
class PairedQuantity:
    """A number of every task both sweeps have it for.

    Attributes:
      label: what it is, with its unit (``final centre error [mm]``).
      n: tasks paired.
      median_a, median_b: medians in A and B, in the label's unit.
      median_difference: median of B - A per task (negative: B smaller).
      median_change: median of |B - A| per task.
      num_equal: tasks with B == A to the bit.
      p_value: the Wilcoxon signed-rank test's two-sided p-value over the
        unequal pairs; None if every pair is equal or there is none.
    """

    label: str
    n: int
    median_a: float | None
    median_b: float | None
    median_difference: float | None
    median_change: float | None
    num_equal: int
    p_value: float | None


@dc.dataclass(frozen=True)
class ChangedTask:
    """A task whose outcome or within-goal verdict differs.

    Attributes:
      task: its number.
      outcome_a, outcome_b: its outcomes.
      within_goal_a, within_goal_b: its verdicts (None: no final errors).
      final_a, final_b: final errors (radius m, centre m, normal deg),
        None where missing.
    """

    task: int
    outcome_a: str | None
    outcome_b: str | None
    within_goal_a: bool | None
    within_goal_b: bool | None
    final_a: tuple
    final_b: tuple


@dc.dataclass(frozen=True)
class SweepComparison:
    """Two sweeps of the same tasks, paired (see the module docstring).

    Attributes:
      label_a, label_b: the sweeps' names in the tables.
      num_paired: tasks in both.
      only_in_a, only_in_b: tasks one sweep has and the other not.
      refused_a, refused_b: tasks of both refused in A (B), left out of
        the rates.
      settings: the fixed ``p:`` settings that differ, as
        ``"controller.coupling: full (A), paper (B)"`` (``-``: not set,
        the spec's default).
      rates: converged and within the goal.
      quantities: the paired numbers.
      changed: the tasks whose outcome or within-goal verdict differs.
    """

    label_a: str
    label_b: str
    num_paired: int
    only_in_a: tuple[int, ...]
    only_in_b: tuple[int, ...]
    refused_a: tuple[int, ...]
    refused_b: tuple[int, ...]
    settings: tuple[str, ...]
    rates: tuple[PairedRate, ...]
    quantities: tuple[PairedQuantity, ...]
    changed: tuple[ChangedTask, ...]


def ReadSweepRows(source: str | Path) -> list[dict]:
    """A sweep's rows: records.csv's columns, the compared ones typed.

    Args:
      source: a sweep's output directory (its ``task_*/record.json``) or a
        records.csv file.

    Returns:
      One dict per task, in task order: ``task`` an int, the numeric
      columns floats (NaN and empty cells None), ``within_goal`` a bool or
      None, ``p:`` and ``d:`` columns numbers, bools or strings, the rest
      strings; a directory's rows (summary.RecordRow) agree with its
      records.csv's on all of these.

    Raises:
      SweepComparisonError: no such file or directory, nothing readable
        in it, a task number that is not a whole number, or a task twice
        (a records.csv of two sweeps: compare each on its own).
    """
    path = Path(source)
    if path.is_dir():
        rows = _DirectoryRows(path)
    elif path.is_file():
        rows = _CsvRows(path)
    else:
        raise SweepComparisonError(
            f"{source}: no such file or directory; give a sweep's output "
            "directory or its records.csv."
        )
    if not rows:
        raise SweepComparisonError(
            f"{source}: no task records in it (a sweep's output directory "
            "holds task_*/record.json; a records.csv a row per task)."
        )
    counts = collections.Counter(r["task"] for r in rows)
    twice = sorted(t for t, n in counts.items() if n > 1)
    if twice:
        raise SweepComparisonError(
            f"{source}: tasks {_List(twice)} appear more than once (rows of "
            "more than one sweep, e.g. of two couplings); compare each "
            "sweep's records on their own."
        )
    return sorted(rows, key=lambda r: r["task"])


def McNemarExactP(only_a: int, only_b: int) -> float | None:
    """McNemar's exact two-sided p-value of the discordant pairs.

    Args:
      only_a, only_b: the tasks that succeed in A only, in B only (>= 0).

    Returns:
      Twice the smaller tail of Binomial(only_a + only_b, 1/2), at most 1
      (computed in integers, so any count works); None for no pair.
    """
    n = only_a + only_b
    if n == 0:
        return None
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return min(1.0, 2 * tail / 2**n)


def CompareSweeps(
    rows_a: list[dict],
    rows_b: list[dict],
    *,
    label_a: str = "A",
    label_b: str = "B",
) -> SweepComparison:
    """Pairs two sweeps' rows by task and compares them.

    Args:
      rows_a, rows_b: ReadSweepRows of each sweep.
      label_a, label_b: names for the tables.

    Returns:
      The SweepComparison.

    Raises:
      SweepComparisonError: no task in both, or the sweeps did not sample
        the same tasks (a sampled parameter differs, or is sampled in one
        sweep only).
    """
    by_a = {r["task"]: r for r in rows_a}
    by_b = {r["task"]: r for r in rows_b}
    shared = sorted(by_a.keys() & by_b.keys())
    if not shared:
        raise SweepComparisonError(
            f"{label_a} (tasks {_List(by_a)}) and {label_b} (tasks "
            f"{_List(by_b)}) have no task in common; compare two sweeps of "
            "the same spec (or --tasks runs of it) over the same tasks."
        )
    pairs = [(by_a[t], by_b[t]) for t in shared]
    settings = _CheckSameTasks(pairs, label_a, label_b)
    ran = [
        (a, b)
        for a, b in pairs
        if a.get("outcome") != _REFUSED and b.get("outcome") != _REFUSED
    ]
    rates = (
        _Rate("converged", ran, lambda r: r.get("outcome") == "converged"),
        _Rate("within_goal", ran, lambda r: r.get("within_goal") is True),
    )
    both_converged = [
        (a, b)
        for a, b in ran
        if a.get("outcome") == b.get("outcome") == "converged"
    ]
    quantities = tuple(
        _Quantity(
            label,
            column,
            scale,
            both_converged if column == "convergence_time_s" else ran,
        )
        for column, label, scale in _QUANTITIES
    )
    return SweepComparison(
        label_a=label_a,
        label_b=label_b,
        num_paired=len(shared),
        only_in_a=tuple(sorted(by_a.keys() - by_b.keys())),
        only_in_b=tuple(sorted(by_b.keys() - by_a.keys())),
        refused_a=tuple(
            a["task"] for a, _ in pairs if a.get("outcome") == _REFUSED
        ),
        refused_b=tuple(
            b["task"] for _, b in pairs if b.get("outcome") == _REFUSED
        ),
        settings=settings,
        rates=rates,
        quantities=quantities,
        changed=tuple(
            _Changed(a, b)
            for a, b in pairs
            if a.get("outcome") != b.get("outcome")
            or a.get("within_goal") != b.get("within_goal")
        ),
    )


def ComparisonMarkdown(comparison: SweepComparison) -> str:
    """The comparison as markdown.

    Args:
      comparison: a CompareSweeps result.

    Returns:
      The text: what was paired, the settings that differ, the rates, the
      paired quantities and the changed tasks, ending in a newline.
    """
    c = comparison
    a, b = c.label_a, c.label_b
    ran = c.num_paired - len(set(c.refused_a) | set(c.refused_b))
    lines = [
        f"# {a} against {b}, task by task",
        "",
        f"{c.num_paired} tasks in both, {ran} of them ran in both.",
    ]
    for tasks, what in (
        (c.refused_a, f"Refused in {a}"),
        (c.refused_b, f"Refused in {b}"),
        (c.only_in_a, f"Only in {a} (not compared)"),
        (c.only_in_b, f"Only in {b} (not compared)"),
    ):
        if tasks:
            lines.append(f"{what}: {_List(tasks)}.")
    if c.settings:
        lines.append(f"Settings that differ: {'; '.join(c.settings)}.")
    tol = GOAL_TOLERANCE
    goal = (
        f"{tol['radius_m'] * 1e3:g} mm / {tol['center_m'] * 1e3:g} mm / "
        f"{tol['normal_deg']:g} deg"
    )
    names = {"converged": "converged", "within_goal": f"within {goal}"}
    lines += [
        "",
        FormatTable(
            headers=[
                "",
                "both",
                f"only {a}",
                f"only {b}",
                "neither",
                "McNemar p",
            ],
            rows=[
                [
                    names[r.name],
                    r.both,
                    r.only_a,
                    r.only_b,
                    r.neither,
                    _P(r.p_value),
                ]
                for r in c.rates
            ],
            markdown=True,
        ),
        "",
        FormatTable(
            headers=[
                "paired quantity",
                "n",
                f"median {a}",
                f"median {b}",
                f"median {b} - {a}",
                f"median abs({b} - {a})",
                "equal",
                "Wilcoxon p",
            ],
            rows=[
                [
                    q.label,
                    q.n,
                    q.median_a,
                    q.median_b,
                    q.median_difference,
                    q.median_change,
                    q.num_equal,
                    _P(q.p_value),
                ]
                for q in c.quantities
            ],
            markdown=True,
            float_format=".3g",
        ),
        "",
        f"## Tasks whose outcome changed ({len(c.changed)})",
        "",
    ]
    if not c.changed:
        lines.append("None: every task ended as it did in the other sweep.")
        return "\n".join(lines) + "\n"
    lines.append(
        FormatTable(
            headers=[
                "task",
                f"outcome {a}",
                f"outcome {b}",
                f"within goal {a}",
                f"within goal {b}",
                f"final error {a}",
                f"final error {b}",
            ],
            rows=[
                [
                    ch.task,
                    ch.outcome_a,
                    ch.outcome_b,
                    _YesNo(ch.within_goal_a),
                    _YesNo(ch.within_goal_b),
                    _Errors(ch.final_a),
                    _Errors(ch.final_b),
                ]
                for ch in c.changed
            ],
            markdown=True,
        )
    )
    return "\n".join(lines) + "\n"


# ---- reading -----------------------------------------------------------------

_TASK_DIR = re.compile(r"task_(\d+)")


def _DirectoryRows(path: Path) -> list[dict]:
    rows = []
    for record_file in sorted(path.glob(f"task_*/{RECORD_FILE}")):
        match = _TASK_DIR.fullmatch(record_file.parent.name)
        record = ReadRecord(path, int(match.group(1))) if match else None
        if record is None or not isinstance(record.get("task"), int):
            raise SweepComparisonError(
                f"{record_file}: not a task record (a sweep writes "
                "task_NNNN/record.json with its task number); move it out of "
                "the sweep's directory."
            )
        rows.append(_Typed(RecordRow(record)))
    return rows


def _CsvRows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames or "task" not in reader.fieldnames:
            raise SweepComparisonError(
                f"{path}: not a sweep's records.csv (no 'task' column)."
            )
        rows = []
        for line, raw in enumerate(reader, start=2):
            if None in raw or None in raw.values():
                raise SweepComparisonError(
                    f"{path}, line {line}: not as many cells as the header's "
                    f"{len(reader.fieldnames)} columns (a cut or hand-edited "
                    "file); compare the sweep's output directory instead."
                )
            row = _Typed(
                {
                    k: _Cell(v) if _IsTyped(k) else (v or None)
                    for k, v in raw.items()
                }
            )
            if row["task"] is None:
                raise SweepComparisonError(
                    f"{path}, line {line}: the task column is "
                    f"{raw['task']!r}, not a task number."
                )
            rows.append(row)
    return rows


def _IsTyped(key: str) -> bool:
    """Whether a column is read as a value (the rest stay text)."""
    return (
        key in ("task", "within_goal")
        or key in _NUMERIC_COLUMNS
        or key.startswith(("p:", "d:"))
    )


def _Cell(text: str):
    """A records.csv cell: None (empty), a bool, a number or the text."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return text


def _Typed(row: dict) -> dict:
    """The compared columns of a row, typed alike from either source."""
    out = {}
    for key, value in row.items():
        if key == "task":
            value = _TaskNumber(value)
        elif key == "within_goal":
            value = value if isinstance(value, bool) else None
        elif _IsTyped(key):
            if isinstance(value, str) and key in _NUMERIC_COLUMNS:
                value = None
            elif isinstance(value, (int, float)) and not isinstance(
                value, bool
            ):
                value = float(value) if math.isfinite(value) else None
        else:
            value = None if value is None else str(value)
        out[key] = value
    return out


def _TaskNumber(value) -> int | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if not (math.isfinite(value) and value == int(value) and value >= 0):
        return None
    return int(value)


# ---- the same tasks ----------------------------------------------------------


def _CheckSameTasks(pairs, label_a, label_b) -> tuple[str, ...]:
    """The settings that differ; raises if the tasks differ (see the module
    docstring). pairs: (A's row, B's row) of each shared task."""
    rows_a = [a for a, _ in pairs]
    rows_b = [b for _, b in pairs]
    keys = sorted({k for r in rows_a + rows_b for k in r if k.startswith("p:")})
    settings = []
    for key in keys:
        values_a = _Values(rows_a, key)
        values_b = _Values(rows_b, key)
        fixed_a, fixed_b = _IsFixed(values_a), _IsFixed(values_b)
        if fixed_a and fixed_b:
            value_a = values_a[0] if values_a else None
            value_b = values_b[0] if values_b else None
            if not _Same(value_a, value_b):
                settings.append(
                    f"{key[2:]}: {_Text(value_a)} ({label_a}), "
                    f"{_Text(value_b)} ({label_b})"
                )
            continue
        if not values_a or not values_b:
            where = label_a if values_a else label_b
            raise SweepComparisonError(
                f"{key[2:]} is sampled in {where} only: the sweeps did not "
                "sample the same tasks. " + _SAME_TASKS_HINT
            )
        for row_a, row_b in pairs:
            x, y = row_a.get(key), row_b.get(key)
            # A task refused at sampling keeps only what was drawn so far.
            if x is not None and y is not None and not _Same(x, y):
                raise SweepComparisonError(
                    f"task {row_a['task']} is not the same task in {label_a} "
                    f"and {label_b}: {key[2:]} is {_Text(x)} in {label_a}, "
                    f"{_Text(y)} in {label_b}. " + _SAME_TASKS_HINT
                )
    return tuple(settings)


_SAME_TASKS_HINT = (
    "A paired comparison needs sweeps of the same tasks: the same spec "
    "distributions, seed and num_tasks (fixed settings such as "
    "controller.coupling may differ)."
)


def _Values(rows, key) -> list:
    return [r[key] for r in rows if r.get(key) is not None]


def _IsFixed(values) -> bool:
    """One value over a sweep's tasks (or none): a setting, not sampled."""
    return all(_Same(v, values[0]) for v in values[1:])


def _Same(x, y) -> bool:
    if isinstance(x, bool) or isinstance(y, bool):
        return x is y
    if isinstance(x, float) and isinstance(y, float):
        return math.isclose(
            x, y, rel_tol=_PARAMETER_RTOL, abs_tol=_PARAMETER_ATOL
        )
    return x == y


# ---- the comparison ----------------------------------------------------------


def _Rate(name, pairs, success) -> PairedRate:
    outcomes = [(success(a), success(b)) for a, b in pairs]
    only_a = outcomes.count((True, False))
    only_b = outcomes.count((False, True))
    return PairedRate(
        name=name,
        both=outcomes.count((True, True)),
        only_a=only_a,
        only_b=only_b,
        neither=outcomes.count((False, False)),
        p_value=McNemarExactP(only_a, only_b),
    )


def _Quantity(label, column, scale, pairs) -> PairedQuantity:
    values = [
        (a[column], b[column])
        for a, b in pairs
        if a.get(column) is not None and b.get(column) is not None
    ]
    if not values:
        return PairedQuantity(label, 0, None, None, None, None, 0, None)
    va = np.array([x for x, _ in values]) * scale
    vb = np.array([y for _, y in values]) * scale
    difference = vb - va
    unequal = difference[difference != 0.0]
    return PairedQuantity(
        label=label,
        n=len(values),
        median_a=float(np.median(va)),
        median_b=float(np.median(vb)),
        median_difference=float(np.median(difference)),
        median_change=float(np.median(np.abs(difference))),
        num_equal=int(difference.size - unequal.size),
        p_value=(
            float(scipy_stats.wilcoxon(unequal).pvalue)
            if unequal.size
            else None
        ),
    )


def _Changed(a, b) -> ChangedTask:
    return ChangedTask(
        task=a["task"],
        outcome_a=a.get("outcome"),
        outcome_b=b.get("outcome"),
        within_goal_a=a.get("within_goal"),
        within_goal_b=b.get("within_goal"),
        final_a=tuple(a.get(k) for k in _FINAL_ERRORS),
        final_b=tuple(b.get(k) for k in _FINAL_ERRORS),
    )


# ---- formatting --------------------------------------------------------------


def _List(tasks) -> str:
    """Task numbers with runs as ranges: ``3 5-9 12``."""
    parts, tasks = [], sorted(tasks)
    i = 0
    while i < len(tasks):
        j = i
        while j + 1 < len(tasks) and tasks[j + 1] == tasks[j] + 1:
            j += 1
        parts.append(str(tasks[i]) if i == j else f"{tasks[i]}-{tasks[j]}")
        i = j + 1
    return " ".join(parts)


def _Text(value) -> str:
    if value is None:
        return "-"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _P(p) -> str | None:
    # Two digits of a p-value; None stays None, FormatTable's "-".
    return None if p is None else f"{p:.2g}"


def _YesNo(x) -> str:
    return {True: "yes", False: "no"}.get(x, "")


def _Errors(final) -> str:
    if any(x is None for x in final):
        return ""
    r, c, n = final
    return f"{r * 1e3:.2f} mm / {c * 1e3:.2f} mm / {n:.2f} deg"
