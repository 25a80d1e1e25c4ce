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
  Binomial(only A + only B, 1/2)).
- **Paired quantities** (final radius, centre and normal errors, the
  true-shape error; the convergence time of the tasks that converged in
  both): medians in A and B, the median of the per-task difference B - A,
  how many tasks are equal to the bit (reruns of unchanged code are), and
  the Wilcoxon signed-rank test of the unequal differences (two-sided).
- **Changed tasks**: every task whose outcome or within-goal verdict
  differs, with its final errors in both.

Either side is a sweep's output directory (its ``task_*/record.json``) or
its ``records.csv`` (as kept in benchmarks/results). Before anything is
compared, every shared task's sampled parameters (the ``p:`` columns) must
agree, else the sweeps did not run the same tasks and the comparison is
refused, naming the task and the parameters that differ.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import math
from pathlib import Path

import numpy as np
from scipy import stats as scipy_stats

from drake_shapeservo.analysis.tables import FormatTable
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.sweep.records import RECORD_FILE, ReadRecord
from drake_shapeservo.sweep.summary import GOAL_TOLERANCE, RecordRow

_NOT_RUN = ("refused",)
"""Outcomes of a task that did not run its loop; left out of the rates."""

_PARAMETER_RTOL = 1e-6
"""Relative tolerance of "the same sampled parameter". Sampled values are
drawn bit for bit alike from (seed, task) and read back exactly from a
records.csv; the ``p:`` columns also hold a task's computed checks (the
holding-torque ratios of its rest shapes), which move at rounding between
code versions (1e-10 between SLSQP and Newton rest shapes). Another seed
or distribution moves every value by far more."""

_QUANTITIES = (
    ("final_radius_m", "final radius error [mm]", 1e3),
    ("final_center_m", "final centre error [mm]", 1e3),
    ("final_normal_deg", "final normal error [deg]", 1.0),
    ("true_shape_error_m", "true-shape error [mm]", 1e3),
    ("convergence_time_s", "convergence time [s]", 1.0),
)
"""(column, label, scale to the label's unit) of the paired quantities;
the convergence time is paired over the tasks converged in both."""


class SweepComparisonError(ShapeServoError, ValueError):
    """Raised when two sweeps cannot be compared task by task: a source
    holds no records, or the sweeps did not sample the same tasks."""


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
      num_equal: tasks with B == A to the bit.
      p_value: the Wilcoxon signed-rank test's two-sided p-value over the
        unequal pairs; None if every pair is equal or there is none.
    """

    label: str
    n: int
    median_a: float | None
    median_b: float | None
    median_difference: float | None
    num_equal: int
    p_value: float | None


@dc.dataclass(frozen=True)
class SweepComparison:
    """Two sweeps of the same tasks, paired (see the module docstring).

    Attributes:
      label_a, label_b: the sweeps' names in the tables.
      num_paired: tasks in both.
      only_in_a, only_in_b: tasks one sweep has and the other not.
      refused: tasks refused in either sweep (left out of the rates).
      one_sided: the ``p:`` columns of one sweep only, as
        ``"controller.coupling = paper (B only)"``: settings the other
        sweep's spec leaves at their defaults.
      rates: converged and within the goal.
      quantities: the paired numbers.
      changed: per task whose outcome or within-goal verdict differs:
        ``task``, ``outcome_a``, ``outcome_b``, ``within_goal_a``,
        ``within_goal_b`` and the final errors ``final_a`` and
        ``final_b`` as (radius m, centre m, normal deg).
    """

    label_a: str
    label_b: str
    num_paired: int
    only_in_a: tuple[int, ...]
    only_in_b: tuple[int, ...]
    refused: tuple[int, ...]
    one_sided: tuple[str, ...]
    rates: tuple[PairedRate, ...]
    quantities: tuple[PairedQuantity, ...]
    changed: tuple[dict, ...]


def ReadSweepRows(source: str | Path) -> list[dict]:
    """A sweep's rows, records.csv's columns with typed values.

    Args:
      source: a sweep's output directory (its ``task_*/record.json``) or a
        records.csv file.

    Returns:
      One dict per task (``task`` an int; numbers as floats, True/False as
      bools, empty cells as None), in task order.

    Raises:
      SweepComparisonError: no such file or directory, or no record in it.
    """
    path = Path(source)
    if path.is_dir():
        indices = sorted(
            int(p.parent.name.removeprefix("task_"))
            for p in path.glob(f"task_*/{RECORD_FILE}")
        )
        rows = [RecordRow(r) for i in indices if (r := ReadRecord(path, i))]
    elif path.is_file():
        with path.open(newline="") as f:
            rows = [
                {k: _Parse(v) for k, v in row.items()}
                for row in csv.DictReader(f)
            ]
    else:
        raise SweepComparisonError(
            f"{source}: no such file or directory; give a sweep's output "
            "directory or its records.csv."
        )
    rows = [r for r in rows if r.get("task") is not None]
    if not rows:
        raise SweepComparisonError(
            f"{source}: no task records in it (a sweep's output directory "
            "holds task_*/record.json; a records.csv a row per task)."
        )
    for row in rows:
        row["task"] = int(row["task"])
    return sorted(rows, key=lambda r: r["task"])


def McNemarExactP(only_a: int, only_b: int) -> float | None:
    """McNemar's exact two-sided p-value of the discordant pair counts
    (None for none): twice the smaller binomial tail of
    Binomial(only_a + only_b, 1/2), at most 1."""
    n = only_a + only_b
    if n == 0:
        return None
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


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

    Raises:
      SweepComparisonError: no task in both, or a shared task whose
        sampled parameters differ (the sweeps ran different tasks).
    """
    by_a = {r["task"]: r for r in rows_a}
    by_b = {r["task"]: r for r in rows_b}
    shared = sorted(by_a.keys() & by_b.keys())
    if not shared:
        raise SweepComparisonError(
            f"{label_a} and {label_b} have no task in common (tasks "
            f"{_Span(by_a)} against {_Span(by_b)})."
        )
    for task in shared:
        _CheckSameTask(task, by_a[task], by_b[task], label_a, label_b)
    pairs = [(by_a[t], by_b[t]) for t in shared]
    refused = tuple(
        t
        for t, (a, b) in zip(shared, pairs, strict=True)
        if a.get("outcome") in _NOT_RUN or b.get("outcome") in _NOT_RUN
    )
    ran = [
        (a, b)
        for t, (a, b) in zip(shared, pairs, strict=True)
        if t not in refused
    ]
    rates = (
        _Rate("converged", ran, lambda r: r.get("outcome") == "converged"),
        _Rate("within_goal", ran, lambda r: r.get("within_goal") is True),
    )
    quantities = []
    for column, label, scale in _QUANTITIES:
        chosen = ran
        if column == "convergence_time_s":
            chosen = [
                (a, b)
                for a, b in ran
                if a.get("outcome") == b.get("outcome") == "converged"
            ]
        quantities.append(_Quantity(label, column, scale, chosen))
    changed = tuple(
        _Changed(a, b)
        for a, b in pairs
        if a.get("outcome") != b.get("outcome")
        or a.get("within_goal") != b.get("within_goal")
    )
    return SweepComparison(
        label_a=label_a,
        label_b=label_b,
        num_paired=len(shared),
        only_in_a=tuple(sorted(by_a.keys() - by_b.keys())),
        only_in_b=tuple(sorted(by_b.keys() - by_a.keys())),
        refused=refused,
        one_sided=_OneSided(pairs[0], label_a, label_b),
        rates=rates,
        quantities=tuple(quantities),
        changed=changed,
    )


def ComparisonMarkdown(comparison: SweepComparison) -> str:
    """The comparison as markdown: the rates, the paired quantities and
    the changed tasks."""
    c = comparison
    a, b = c.label_a, c.label_b
    lines = [f"# {a} against {b}, task by task", ""]
    ran = c.num_paired - len(c.refused)
    lines.append(
        f"{c.num_paired} tasks in both, {ran} of them ran in both"
        + (f" (refused in either: {_List(c.refused)})" if c.refused else "")
        + "."
    )
    if c.one_sided:
        lines.append(f"Set in one sweep only: {'; '.join(c.one_sided)}.")
    for tasks, where in ((c.only_in_a, a), (c.only_in_b, b)):
        if tasks:
            lines.append(f"Only in {where} (not compared): {_List(tasks)}.")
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
                "equal",
                "Wilcoxon p",
            ],
            rows=[
                [
                    q.label,
                    q.n,
                    _G(q.median_a),
                    _G(q.median_b),
                    _G(q.median_difference),
                    q.num_equal,
                    _P(q.p_value),
                ]
                for q in c.quantities
            ],
            markdown=True,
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
                    ch["task"],
                    ch["outcome_a"],
                    ch["outcome_b"],
                    _YesNo(ch["within_goal_a"]),
                    _YesNo(ch["within_goal_b"]),
                    _Errors(ch["final_a"]),
                    _Errors(ch["final_b"]),
                ]
                for ch in c.changed
            ],
            markdown=True,
        )
    )
    return "\n".join(lines) + "\n"


def _Parse(text: str):
    """A records.csv cell as a value: None, bool, float or the string."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return text


def _CheckSameTask(task, row_a, row_b, label_a, label_b) -> None:
    # A column set on one side only is a setting the other's spec leaves
    # at its default (controller.coupling: paper); _OneSided names it.
    keys = sorted(
        k
        for k in row_a.keys() | row_b.keys()
        if k.startswith("p:")
        and row_a.get(k) is not None
        and row_b.get(k) is not None
    )
    differ = [k for k in keys if not _Same(row_a[k], row_b[k])]
    if not differ:
        return
    shown = ", ".join(
        f"{k[2:]} {row_a.get(k)!r} ({label_a}) vs {row_b.get(k)!r} ({label_b})"
        for k in differ[:3]
    )
    more = f" and {len(differ) - 3} more" if len(differ) > 3 else ""
    raise SweepComparisonError(
        f"task {task} is not the same task in {label_a} and {label_b}: "
        f"{shown}{more}. A paired comparison needs sweeps of the same "
        "tasks (the same spec distributions, seed and num_tasks; fixed "
        "settings such as controller.coupling may differ)."
    )


def _OneSided(pair, label_a, label_b) -> tuple[str, ...]:
    row_a, row_b = pair
    out = []
    for row, other, label in ((row_a, row_b, label_a), (row_b, row_a, label_b)):
        for key in sorted(row):
            if (
                key.startswith("p:")
                and row[key] is not None
                and other.get(key) is None
            ):
                out.append(f"{key[2:]} = {row[key]} ({label} only)")
    return tuple(out)


def _Same(x, y) -> bool:
    if isinstance(x, bool) or isinstance(y, bool):
        return x is y
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        return math.isclose(x, y, rel_tol=_PARAMETER_RTOL, abs_tol=0.0) or (
            math.isnan(x) and math.isnan(y)
        )
    return x == y


def _Rate(name, pairs, success) -> PairedRate:
    counts = {(True, True): 0, (True, False): 0, (False, True): 0}
    counts[(False, False)] = 0
    for a, b in pairs:
        counts[(success(a), success(b))] += 1
    only_a, only_b = counts[(True, False)], counts[(False, True)]
    return PairedRate(
        name=name,
        both=counts[(True, True)],
        only_a=only_a,
        only_b=only_b,
        neither=counts[(False, False)],
        p_value=McNemarExactP(only_a, only_b),
    )


def _Quantity(label, column, scale, pairs) -> PairedQuantity:
    values = [
        (a.get(column), b.get(column))
        for a, b in pairs
        if _IsFinite(a.get(column)) and _IsFinite(b.get(column))
    ]
    if not values:
        return PairedQuantity(label, 0, None, None, None, 0, None)
    va = np.array([x for x, _ in values]) * scale
    vb = np.array([y for _, y in values]) * scale
    difference = vb - va
    unequal = difference[difference != 0.0]
    p_value = None
    if unequal.size:
        p_value = float(scipy_stats.wilcoxon(unequal).pvalue)
    return PairedQuantity(
        label=label,
        n=len(values),
        median_a=float(np.median(va)),
        median_b=float(np.median(vb)),
        median_difference=float(np.median(difference)),
        num_equal=int(difference.size - unequal.size),
        p_value=p_value,
    )


def _Changed(a, b) -> dict:
    def Final(row):
        return tuple(
            row.get(k)
            for k in ("final_radius_m", "final_center_m", "final_normal_deg")
        )

    return {
        "task": a["task"],
        "outcome_a": a.get("outcome"),
        "outcome_b": b.get("outcome"),
        "within_goal_a": a.get("within_goal"),
        "within_goal_b": b.get("within_goal"),
        "final_a": Final(a),
        "final_b": Final(b),
    }


def _IsFinite(x) -> bool:
    return (
        isinstance(x, (int, float))
        and not isinstance(x, bool)
        and math.isfinite(x)
    )


def _Span(rows: dict) -> str:
    return f"{min(rows)}-{max(rows)}" if rows else "none"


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


def _G(x) -> str:
    return "" if x is None else f"{x:.3g}"


def _P(p) -> str:
    return "" if p is None else f"{p:.2g}"


def _YesNo(x) -> str:
    return {True: "yes", False: "no"}.get(x, "")


def _Errors(final) -> str:
    r, c, n = final
    if not all(_IsFinite(x) for x in final):
        return ""
    return f"{r * 1e3:.2f} mm / {c * 1e3:.2f} mm / {n:.2f} deg"
