"""Which sampled parameters go with a sweep's failures (pure functions).

The question a sweep answers after "how often does it work?" is "what
breaks it?". For every parameter that varies over the tasks that ran (the
records' sampled ``p:`` and derived ``d:`` columns, e.g. the rod's
stiffness, the camera's extrinsic error, the arcs' swept angles), the
values of the tasks that did not converge are compared with those of the
tasks that did by the Mann-Whitney U test (two-sided; rank-based, so it
needs no distribution and handles bools and discrete choices through
ties), and the parameters are ranked by its p-value. With dozens of
parameters some small p-values come by chance, so each p-value is also
given Holm-adjusted (the family-wise error over all the parameters
tested); only an adjusted p-value below 0.05 says that a parameter
separates the failures.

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

import numpy as np
from scipy.stats import mannwhitneyu

MIN_GROUP_SIZE = 3
"""Fewest failed and fewest converged tasks with a value for which a
parameter is tested."""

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


def HolmAdjusted(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values, in the input's order: the k-th
    smallest of m is multiplied by (m - k + 1), kept non-decreasing in that
    order and capped at 1."""
    p = np.asarray(p_values, dtype=float)
    m = p.size
    order = np.argsort(p, kind="stable")
    scaled = p[order] * (m - np.arange(m))
    adjusted = np.minimum(np.maximum.accumulate(scaled), 1.0)
    out = np.empty(m)
    out[order] = adjusted
    return out


def FailureAssociations(rows: list, names: list[str]) -> list:
    """The ParameterAssociation of each of ``names`` (columns of ``rows``,
    records.csv rows as dicts) that has at least MIN_GROUP_SIZE values in
    both groups of the tasks that ran (outcome not refused or crashed):
    converged, and not (not_converged, held). Sorted by p-value, smallest
    first (ties by name); empty when too few tasks failed or converged."""
    ran = [r for r in rows if r.get("outcome") not in ("refused", "crashed")]
    tested = []
    for name in names:
        failed = _Values(ran, name, converged=False)
        converged = _Values(ran, name, converged=True)
        if min(failed.size, converged.size) < MIN_GROUP_SIZE:
            continue
        if np.ptp(np.concatenate([failed, converged])) == 0:
            continue
        test = mannwhitneyu(failed, converged, alternative="two-sided")
        effect = 2.0 * test.statistic / (failed.size * converged.size) - 1.0
        tested.append(
            (
                name,
                failed,
                converged,
                float(effect),
                float(test.pvalue),
            )
        )
    adjusted = HolmAdjusted([t[4] for t in tested])
    associations = [
        ParameterAssociation(
            name=name,
            num_failed=int(failed.size),
            num_converged=int(converged.size),
            median_failed=float(np.median(failed)),
            median_converged=float(np.median(converged)),
            effect=effect,
            p_value=p,
            p_holm=float(p_holm),
        )
        for (name, failed, converged, effect, p), p_holm in zip(
            tested, adjusted, strict=True
        )
    ]
    return sorted(associations, key=lambda a: (a.p_value, a.name))


def AssociationsMarkdown(associations: list, *, most: int = 8) -> str:
    """A section for summary.md: the ``most`` parameters with the smallest
    p-values, and which of them separate the failures."""
    title = "## Sampled parameters against failure (not converged)\n\n"
    if not associations:
        return (
            title + "Not tested: fewer than "
            f"{MIN_GROUP_SIZE} tasks failed or converged.\n"
        )
    separating = [a.name for a in associations if a.separates]
    lead = (
        "Separating the failures (Holm-adjusted p < "
        f"{SIGNIFICANCE}): {', '.join(separating)}."
        if separating
        else "No parameter separates the failures (every Holm-adjusted "
        f"p >= {SIGNIFICANCE}, over {len(associations)} tested)."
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


def _Values(rows: list, name: str, *, converged: bool) -> np.ndarray:
    values = [
        float(r[name])
        for r in rows
        if (r.get("outcome") == "converged") == converged
        and _IsValue(r.get(name))
    ]
    return np.array(values, dtype=float)


def _IsValue(x) -> bool:
    if isinstance(x, bool):
        return True
    return isinstance(x, (int, float)) and math.isfinite(x)


def _Number(x: float) -> str:
    return f"{x:.3g}"
