"""Which sampled parameters go with a sweep's failures (pure functions).

The question a sweep answers after "how often does it work?" is "what
breaks it?". The tasks that ran to an end are split in two: converged,
and failed (every other outcome of a task that ran: not_converged, held,
link_lost; refused tasks did not run and crashed ones did not end, so
both are left out). For every parameter that varies over them (the
records' sampled ``p:`` and derived ``d:`` columns, e.g. the rod's
stiffness, the camera's extrinsic error, the arcs' swept angles; not the
sampler's redraw counts, ``*.draws``, and not a column that orders the
tasks exactly as an earlier one does), the failed tasks' values are
compared with the converged ones' by the Mann-Whitney U test (two-sided;
rank-based, so it needs no distribution and handles bools and discrete
choices through ties), and the parameters are ranked by its p-value, the
strength of the evidence (not the size of the effect). With dozens of
parameters some small p-values come by chance, so each p-value is also
given Holm-adjusted (the family-wise error over all the parameters
tested); only an adjusted p-value below 0.05 says that a parameter
separates the failures. With few failures only a large effect can pass:
with 15 failed tasks and 54 parameters a raw p-value must be below about
0.001.

The test finds parameters whose failed tasks lie higher or lower than the
converged ones. It does not find a failure rate that peaks inside a
parameter's range, nor one that depends on two parameters together: the
paper's coupling fails where the start or the target arc is near a half
circle, which neither swept angle alone shows to it (README, random-100).
The binned success rates of success_by_parameter.png show such shapes.

The effect size is the rank-biserial correlation ``(2 U / (n_f n_c)) - 1``,
U counting the (failed, converged) pairs in which the failed task's value
is the larger (ties count a half): +1 when every failed task has a larger
value than every converged one, -1 for smaller, 0 for no tendency.
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import mannwhitneyu, rankdata

MIN_GROUP_SIZE = 3
"""Fewest failed and fewest converged tasks with a value for which a
parameter is tested."""

_NOT_RUN = ("refused", "crashed")

SIGNIFICANCE = 0.05
"""Holm-adjusted p-value below which a parameter is said to separate the
failures."""


@dc.dataclass(frozen=True)
class ParameterAssociation:
    """One parameter against failure.

    Attributes:
      name: the column (``p:...`` sampled, ``d:...`` derived).
      num_failed, num_converged: the tasks with a value in each group.
      median_failed, median_converged: the parameter's median in each.
      effect: the rank-biserial correlation in [-1, 1] (module docstring).
      p_value: the Mann-Whitney U test's two-sided p-value.
      p_holm: p_value Holm-adjusted over all parameters tested.
    """

    name: str
    num_failed: int
    num_converged: int
    median_failed: float
    median_converged: float
    effect: float
    p_value: float
    p_holm: float

    @property
    def separates(self) -> bool:
        """Whether the adjusted p-value is below SIGNIFICANCE."""
        return self.p_holm < SIGNIFICANCE


def HolmAdjusted(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values.

    Args:
      p_values: m p-values.

    Returns:
      (m,) the adjusted p-values in the input's order: the k-th smallest of
      the m multiplied by (m - k + 1), kept non-decreasing in that order
      and capped at 1.
    """
    p = np.asarray(p_values, dtype=float)
    m = p.size
    order = np.argsort(p, kind="stable")
    scaled = p[order] * (m - np.arange(m))
    adjusted = np.minimum(np.maximum.accumulate(scaled), 1.0)
    out = np.empty(m)
    out[order] = adjusted
    return out


def OutcomeGroups(rows: list) -> tuple[list, list]:
    """(failed, converged): the rows (records.csv rows as dicts) of the
    tasks that ran to an end, split as the module docstring says."""
    ran = [r for r in rows if r.get("outcome") not in _NOT_RUN]
    return (
        [r for r in ran if r.get("outcome") != "converged"],
        [r for r in ran if r.get("outcome") == "converged"],
    )


def FailureAssociations(rows: list, names: list[str]) -> list:
    """Each tested parameter against failure.

    Args:
      rows: records.csv rows as dicts (column -> number, bool or None).
      names: the columns to consider; tested are those with at least
        MIN_GROUP_SIZE values in both groups (`OutcomeGroups`) that vary,
        except redraw counts (``*.draws``) and columns whose values order
        the tasks exactly as an earlier tested column's do.

    Returns:
      A ParameterAssociation per tested column, by p-value, smallest first
      (ties by name); empty when none is tested.
    """
    failed_rows, converged_rows = OutcomeGroups(rows)
    tested, orders = [], []
    for name in names:
        if name.endswith(".draws"):
            continue
        failed = _Values(failed_rows, name)
        converged = _Values(converged_rows, name)
        if min(failed.size, converged.size) < MIN_GROUP_SIZE:
            continue
        both = np.concatenate([failed, converged])
        if np.ptp(both) == 0:
            continue
        if both.size == len(failed_rows) + len(converged_rows):
            # Every task has a value: a column that ranks the tasks as an
            # earlier one does (or exactly reversed) is the same test.
            ranks = rankdata(both)
            if any(
                np.array_equal(ranks, r)
                or np.array_equal(ranks, both.size + 1 - r)
                for r in orders
            ):
                continue
            orders.append(ranks)
        test = mannwhitneyu(failed, converged, alternative="two-sided")
        tested.append(
            ParameterAssociation(
                name=name,
                num_failed=int(failed.size),
                num_converged=int(converged.size),
                median_failed=float(np.median(failed)),
                median_converged=float(np.median(converged)),
                effect=float(
                    2.0 * test.statistic / (failed.size * converged.size) - 1.0
                ),
                p_value=float(test.pvalue),
                p_holm=math.nan,  # Set below, over all tested.
            )
        )
    adjusted = HolmAdjusted([a.p_value for a in tested])
    associations = [
        dc.replace(a, p_holm=float(p_holm))
        for a, p_holm in zip(tested, adjusted, strict=True)
    ]
    return sorted(associations, key=lambda a: (a.p_value, a.name))


def AssociationsMarkdown(
    associations: list, rows: list, *, most: int = 8
) -> str:
    """A section for summary.md.

    Args:
      associations: `FailureAssociations(rows, ...)`.
      rows: the records.csv rows they were computed from.
      most: how many parameters to list, smallest p-value first.

    Returns:
      Markdown: the groups' sizes, which parameters separate the failures
      (or why none was tested), and the table.
    """
    failed, converged = OutcomeGroups(rows)
    title = (
        "## Sampled parameters against failure\n\n"
        f"{len(failed)} failed tasks (ran to an end, not converged) against "
        f"{len(converged)} converged.\n\n"
    )
    if min(len(failed), len(converged)) < MIN_GROUP_SIZE:
        return (
            title + f"Not tested: fewer than {MIN_GROUP_SIZE} tasks failed "
            "or converged.\n"
        )
    if not associations:
        return (
            title + "Not tested: no parameter varies with values in both "
            "groups.\n"
        )
    separating = [a.name for a in associations if a.separates]
    lead = (
        "Separating the failures (Holm-adjusted p < "
        f"{SIGNIFICANCE}): {', '.join(separating)}."
        if separating
        else "No parameter separates the failures (every Holm-adjusted "
        f"p >= {SIGNIFICANCE}, over {len(associations)} tested; with "
        f"{len(failed)} failures only a large effect could)."
    )
    header = (
        "| parameter | median, failed | median, converged | effect "
        "| p | p (Holm) |\n|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {a.name} | {_Number(a.median_failed)} (n={a.num_failed}) "
        f"| {_Number(a.median_converged)} (n={a.num_converged}) "
        f"| {a.effect:+.2f} | {a.p_value:.2g} | {a.p_holm:.2g} |"
        for a in associations[:most]
    ]
    return (
        title
        + lead
        + " Mann-Whitney U, two-sided; effect: rank-biserial, + when failed"
        " tasks have the larger values.\n\n" + header + "\n".join(lines) + "\n"
    )


def _Values(rows: list, name: str) -> np.ndarray:
    values = [float(r[name]) for r in rows if _IsValue(r.get(name))]
    return np.array(values, dtype=float)


def _IsValue(x) -> bool:
    # bool is an int: bools count, as 0 and 1.
    return isinstance(x, (int, float)) and math.isfinite(x)


def _Number(x: float) -> str:
    return f"{x:.3g}"
