"""The ranking of a sweep's parameters by how they go with its failures
(drake_shapeservo.sweep.associations), against independent computations,
and its place in the summary (summary.md, parameter_associations.csv, the
success figure's order)."""

import csv
import itertools
import math

import numpy as np
import pytest

from drake_shapeservo.sweep import summary
from drake_shapeservo.sweep.associations import (
    MIN_GROUP_SIZE,
    AssociationsMarkdown,
    FailureAssociations,
    HolmAdjusted,
)


def _Rows(n=60, seed=0):
    """Tasks whose outcome depends on p:stiffness alone (failed above
    0.6, with a few exceptions), with an unrelated p:noise, a constant
    p:fixed, a bool p:flag and a few refused tasks (no effect)."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        stiffness = float(rng.uniform(0.0, 1.0))
        failed = stiffness > 0.6 if k % 10 else stiffness <= 0.6
        rows.append(
            {
                "task": k,
                "outcome": "not_converged" if failed else "converged",
                "p:stiffness": stiffness,
                "p:noise": float(rng.normal()),
                "p:fixed": 2.0,
                "p:flag": bool(k % 2),
                # The same order as the stiffness, and reversed: not tested
                # again; the sampler's redraw count: never tested.
                "d:stiffness_cubed": stiffness**3,
                "d:compliance": 1.0 / (0.1 + stiffness),
                "p:rod_limits.draws": int(stiffness > 0.6) + 1,
            }
        )
    rows += [
        {"task": n + i, "outcome": "refused", "p:stiffness": 5.0}
        for i in range(3)
    ]
    return rows


_NAMES = [
    "p:stiffness",
    "p:noise",
    "p:fixed",
    "p:flag",
    "d:stiffness_cubed",
    "d:compliance",
    "p:rod_limits.draws",
]


def _BruteForceEffect(failed, converged):
    # U by counting pairs (ties a half), then the rank-biserial form.
    u = sum(
        1.0 if f > c else 0.5 if f == c else 0.0
        for f, c in itertools.product(failed, converged)
    )
    return 2.0 * u / (len(failed) * len(converged)) - 1.0


def test_the_parameter_that_decides_the_outcome_ranks_first_and_separates():
    rows = _Rows()
    dut = FailureAssociations(rows, _NAMES)
    # Not tested: the constant, the two columns that order the tasks as the
    # stiffness does, and the redraw count; the stiffness ranks first.
    assert [a.name for a in dut][0] == "p:stiffness"
    assert {a.name for a in dut} == {"p:stiffness", "p:noise", "p:flag"}
    first = dut[0]
    assert first.separates and first.p_holm < 1e-4
    assert first.effect > 0.5  # failed tasks are the stiffer ones
    assert first.median_failed > 0.6 > first.median_converged
    assert not any(a.separates for a in dut[1:])


def test_groups_effect_and_medians_match_independent_computations():
    rows = _Rows()
    ran = [r for r in rows if r["outcome"] != "refused"]
    failed = [r["p:stiffness"] for r in ran if r["outcome"] != "converged"]
    converged = [r["p:stiffness"] for r in ran if r["outcome"] == "converged"]
    (a,) = [
        a for a in FailureAssociations(rows, _NAMES) if a.name == "p:stiffness"
    ]
    # Refused tasks (stiffness 5) are left out of both groups.
    assert (a.num_failed, a.num_converged) == (len(failed), len(converged))
    assert a.median_failed == pytest.approx(np.median(failed))
    assert a.median_converged == pytest.approx(np.median(converged))
    assert a.effect == pytest.approx(_BruteForceEffect(failed, converged))
    # A bool is ranked through ties: the same pair count.
    (flag,) = [
        a for a in FailureAssociations(rows, _NAMES) if a.name == "p:flag"
    ]
    flags_failed = [
        float(r["p:flag"]) for r in ran if r["outcome"] != "converged"
    ]
    flags_converged = [
        float(r["p:flag"]) for r in ran if r["outcome"] == "converged"
    ]
    assert flag.effect == pytest.approx(
        _BruteForceEffect(flags_failed, flags_converged)
    )


def test_p_value_and_a_negative_effect_by_hand():
    # Failed tasks with the smaller values, no ties: U from the rank sum,
    # then the normal approximation with continuity correction.
    rng = np.random.default_rng(3)
    values = rng.permutation(np.arange(40, dtype=float))
    rows = [
        {"outcome": "converged" if v >= 12 or k % 7 == 0 else "held", "p:x": v}
        for k, v in enumerate(values)
    ]
    failed = [r["p:x"] for r in rows if r["outcome"] == "held"]
    converged = [r["p:x"] for r in rows if r["outcome"] == "converged"]
    n_f, n_c = len(failed), len(converged)
    ranks = np.argsort(np.argsort(failed + converged)) + 1.0
    u = ranks[:n_f].sum() - n_f * (n_f + 1) / 2
    z = (abs(u - n_f * n_c / 2) - 0.5) / math.sqrt(
        n_f * n_c * (n_f + n_c + 1) / 12
    )
    p = math.erfc(z / math.sqrt(2))
    (dut,) = FailureAssociations(rows, ["p:x"])
    assert dut.effect == pytest.approx(2 * u / (n_f * n_c) - 1)
    assert dut.effect < -0.5
    assert dut.p_value == pytest.approx(p, rel=1e-9)
    assert dut.p_holm == dut.p_value  # one parameter tested


def test_holm_adjustment_by_hand():
    p = [0.01, 0.04, 0.03, 0.2]
    # Sorted 0.01, 0.03, 0.04, 0.2 times 4, 3, 2, 1: 0.04, 0.09, 0.08 ->
    # kept non-decreasing 0.09, 0.2; back in the input's order.
    np.testing.assert_allclose(HolmAdjusted(p), [0.04, 0.09, 0.09, 0.2])
    np.testing.assert_allclose(HolmAdjusted([0.5, 0.6]), [1.0, 1.0])
    assert HolmAdjusted([]).size == 0


def test_too_few_failures_are_not_tested_and_say_so():
    rows = _Rows()
    converged_only = [
        r
        for r in rows
        if r["outcome"] == "converged"
        or r["task"] in {k for k in range(MIN_GROUP_SIZE - 1)}
    ]
    failed = [r for r in converged_only if r["outcome"] == "not_converged"]
    assert len(failed) < MIN_GROUP_SIZE
    assert FailureAssociations(converged_only, _NAMES) == []
    text = AssociationsMarkdown([], converged_only)
    assert f"Not tested: fewer than {MIN_GROUP_SIZE} tasks failed" in text
    # Enough of both, but nothing that varies: said so, not "too few".
    constant = [r | {"p:noise": 1.0} for r in _Rows()]
    assert FailureAssociations(constant, ["p:fixed", "p:noise"]) == []
    text = AssociationsMarkdown([], constant)
    assert "no parameter varies" in text and "fewer than" not in text


def test_markdown_names_what_separates_and_what_does_not():
    rows = _Rows()
    text = AssociationsMarkdown(FailureAssociations(rows, _NAMES), rows)
    num_failed = sum(
        r["outcome"] == "not_converged" for r in rows
    )  # The refused ones are neither.
    assert f"{num_failed} failed tasks (ran to an end, not converged)" in text
    assert "Separating the failures (Holm-adjusted p < 0.05): p:stiffness." in (
        text
    )
    assert text.index("| p:stiffness |") < text.index("| p:noise |")
    unrelated = [
        r | {"p:stiffness": float(np.random.default_rng(r["task"]).uniform())}
        for r in _Rows()
        if r["outcome"] != "refused"
    ]
    assert "No parameter separates the failures" in AssociationsMarkdown(
        FailureAssociations(unrelated, ["p:stiffness", "p:noise"]), unrelated
    )


def test_the_summary_writes_the_ranking_and_orders_the_figure(tmp_path):
    rows = _Rows()
    associations = FailureAssociations(rows, _NAMES)
    written = summary.WriteSweepSummary(tmp_path, [_Record(r) for r in rows])
    assert tmp_path / summary.ASSOCIATIONS_CSV in written.files
    with open(tmp_path / summary.ASSOCIATIONS_CSV) as f:
        table = list(csv.DictReader(f))
    assert [r["name"] for r in table] == [a.name for a in associations]
    assert float(table[0]["p_holm"]) == pytest.approx(associations[0].p_holm)
    text = (tmp_path / summary.SUMMARY_MD).read_text()
    assert "## Sampled parameters against failure" in text
    assert "p:stiffness." in text
    # The figure's panels: the ranking first, with its adjusted p-values,
    # then the untested columns.
    dut = summary._SuccessFigure(
        [summary.RecordRow(_Record(r)) for r in rows], associations
    )
    titles = [ax.get_title() for ax in dut.axes]
    assert titles[0].startswith("stiffness (p ")
    assert titles[0].endswith(" Holm)")
    assert [t.split(" (")[0] for t in titles[:3]] == [
        a.name[2:] for a in associations
    ]
    assert "(p " not in " ".join(titles[3:])


def _Record(row):
    """A task record (as a sweep writes it) with row's outcome and
    parameters."""
    ran = row["outcome"] != "refused"
    return {
        "task": row["task"],
        "name": f"task_{row['task']:04d}",
        "coupling": "full",
        "outcome": row["outcome"],
        "reason": None if row["outcome"] == "converged" else "test",
        "error_type": None,
        "attempts": 1,
        "final_error": (
            {"radius_m": 1e-4, "center_m": 2e-4, "normal_deg": 0.1}
            if ran
            else None
        ),
        "true_shape_error_m": 1e-3 if ran else None,
        "convergence_time_s": 3.0 if row["outcome"] == "converged" else None,
        "held_fraction": 0.0,
        "valid_fraction": 1.0,
        "real_time_factor": 0.5,
        "wall_time_s": {"setup": 1.0, "simulation": 10.0, "total": 11.0},
        "parameters": {k[2:]: v for k, v in row.items() if k.startswith("p:")},
    }
