"""The ranking of a sweep's parameters by how they go with its failures
(drake_shapeservo.sweep.associations), against independent computations,
and its place in the summary (summary.md, parameter_associations.csv, the
success figure's order)."""

import csv
import itertools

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
            }
        )
    rows += [
        {"task": n + i, "outcome": "refused", "p:stiffness": 5.0}
        for i in range(3)
    ]
    return rows


_NAMES = ["p:stiffness", "p:noise", "p:fixed", "p:flag"]


def _BruteForceEffect(failed, converged):
    # U by counting pairs (ties a half), then the rank-biserial form.
    u = sum(
        1.0 if f > c else 0.5 if f == c else 0.0
        for f, c in itertools.product(failed, converged)
    )
    return 2.0 * u / (len(failed) * len(converged)) - 1.0


def test_the_parameter_that_decides_the_outcome_ranks_first_and_separates():
    rows = _Rows()
    associations = FailureAssociations(rows, _NAMES)
    # The constant is not tested; the rest are, the stiffness first.
    assert [a.name for a in associations][0] == "p:stiffness"
    assert {a.name for a in associations} == {
        "p:stiffness",
        "p:noise",
        "p:flag",
    }
    first = associations[0]
    assert first.separates and first.p_holm < 1e-4
    assert first.effect > 0.5  # failed tasks are the stiffer ones
    assert first.median_failed > 0.6 > first.median_converged
    assert not any(a.separates for a in associations[1:])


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
    text = AssociationsMarkdown([])
    assert "Not tested" in text and str(MIN_GROUP_SIZE) in text


def test_markdown_names_what_separates_and_what_does_not():
    text = AssociationsMarkdown(FailureAssociations(_Rows(), _NAMES))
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
        FailureAssociations(unrelated, ["p:stiffness", "p:noise"])
    )


def test_the_summary_writes_the_ranking_and_orders_the_figure(
    tmp_path, monkeypatch
):
    rows = _Rows()
    associations = FailureAssociations(rows, _NAMES)
    orders = []
    original = summary._SuccessFigure

    def Spy(rows, associations):
        figure = original(rows, associations)
        orders.append([ax.get_title() for ax in figure.axes])
        return figure

    monkeypatch.setattr(summary, "_SuccessFigure", Spy)
    records = [_Record(r) for r in rows]
    written = summary.WriteSweepSummary(tmp_path, records)
    assert tmp_path / summary.ASSOCIATIONS_CSV in written.files
    with open(tmp_path / summary.ASSOCIATIONS_CSV) as f:
        table = list(csv.DictReader(f))
    assert [r["name"] for r in table] == [a.name for a in associations]
    assert float(table[0]["p_holm"]) == pytest.approx(associations[0].p_holm)
    text = (tmp_path / summary.SUMMARY_MD).read_text()
    assert "## Sampled parameters against failure" in text
    assert "p:stiffness." in text
    # The figure's panels: the ranking first, with its adjusted p-values.
    (titles,) = orders
    assert titles[0].startswith("stiffness (p ")
    assert titles[0].endswith(" Holm)")
    assert [t.split(" (")[0] for t in titles[:3]] == [
        a.name[2:] for a in associations
    ]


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
