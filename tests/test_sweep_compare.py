"""Two sweeps of the same tasks, paired (drake_shapeservo.sweep.compare):
the counts and tests against independent computations, the refusal of
sweeps of different tasks, both kinds of source, and the command."""

import itertools
import json
import math
import re

import numpy as np
import pytest
from scipy import stats

from drake_shapeservo.cli.app import main
from drake_shapeservo.sweep.compare import (
    CompareSweeps,
    ComparisonMarkdown,
    McNemarExactP,
    ReadSweepRows,
    SweepComparisonError,
)
from drake_shapeservo.sweep.records import WriteRecord
from drake_shapeservo.sweep.summary import RECORDS_CSV, WriteSweepSummary


def _Row(task, outcome, errors, *, length=None, **extra):
    """A records.csv row: final errors (m, m, deg), within_goal from them
    (4 mm / 6 mm / 2 deg), p:rod.length the task's own."""
    r, c, n = errors
    row = {
        "task": task,
        "outcome": outcome,
        "final_radius_m": r,
        "final_center_m": c,
        "final_normal_deg": n,
        "within_goal": r <= 0.004 and c <= 0.006 and n <= 2.0,
        "convergence_time_s": 3.0 + 0.1 * task
        if outcome == "converged"
        else None,
        "p:rod.length": 0.35 + 0.01 * task if length is None else length,
    }
    row.update(extra)
    return row


def _Pair():
    """A and B over tasks 0-9 (B also has 10): B wins 1, 2 and 3
    (converged there, not in A), loses 4; 5 refused in B; 0 identical."""
    ok, bad = (0.001, 0.002, 0.5), (0.01, 0.03, 5.0)
    a = [_Row(0, "converged", ok)]
    b = [_Row(0, "converged", ok, **{"p:controller.coupling": "paper"})]
    for k in (1, 2, 3):
        a.append(_Row(k, "held", bad))
        b.append(_Row(k, "converged", (0.0005 * k, 0.001, 0.2)))
    a.append(_Row(4, "converged", ok))
    b.append(_Row(4, "not_converged", (0.002, 0.007, 1.0)))
    a.append(_Row(5, "converged", ok))
    b.append(_Row(5, "refused", (math.nan,) * 3))
    for k in range(6, 10):
        a.append(_Row(k, "converged", (0.001 * k / 9, 0.002, 0.3)))
        b.append(_Row(k, "converged", (0.0012 * k / 9, 0.002, 0.3)))
    b.append(_Row(10, "converged", ok))
    return a, b


def _BinomialTwoSided(b, c):
    # Independent of McNemarExactP: scipy's exact binomial test.
    return stats.binomtest(b, b + c, 0.5).pvalue


def _SignedRankTwoSided(d):
    # The exact Wilcoxon signed-rank p-value by enumerating every sign
    # pattern of the ranks (no ties, no zeros).
    d = np.asarray(d, dtype=float)
    ranks = stats.rankdata(np.abs(d))
    t = ranks[d > 0].sum()
    totals = [
        sum(r for r, s in zip(ranks, signs, strict=True) if s)
        for signs in itertools.product((0, 1), repeat=len(d))
    ]
    low = np.mean([x <= t for x in totals])
    high = np.mean([x >= t for x in totals])
    return min(1.0, 2.0 * min(low, high))


@pytest.mark.parametrize("b, c", [(3, 1), (0, 5), (7, 7), (12, 2), (1, 0)])
def test_mcnemar_is_the_exact_binomial_test_of_the_discordant_pairs(b, c):
    assert McNemarExactP(b, c) == pytest.approx(_BinomialTwoSided(b, c))
    assert McNemarExactP(0, 0) is None


def test_the_pairs_counts_tests_and_changed_tasks():
    a, b = _Pair()
    dut = CompareSweeps(a, b, label_a="old", label_b="new")
    assert dut.num_paired == 10
    assert dut.only_in_a == () and dut.only_in_b == (10,)
    assert dut.refused == (5,)
    assert dut.one_sided == ("controller.coupling = paper (new only)",)
    converged, within = dut.rates
    # Of the 9 that ran in both: 0, 6-9 converge in both; 1-3 in B only;
    # 4 in A only.
    assert (converged.both, converged.only_a, converged.only_b) == (5, 1, 3)
    assert converged.neither == 0
    assert converged.p_value == pytest.approx(_BinomialTwoSided(1, 3))
    # Within the goal: 4 is (7 mm centre) not in B.
    assert (within.both, within.only_a, within.only_b) == (5, 1, 3)
    radius = dut.quantities[0]
    assert radius.label == "final radius error [mm]"
    assert radius.n == 9 and radius.num_equal == 1  # task 0
    ra = np.array([r["final_radius_m"] for r in a if r["task"] not in (5,)])
    rb = np.array([r["final_radius_m"] for r in b if r["task"] not in (5, 10)])
    diff = 1e3 * (rb - ra)
    assert radius.median_a == pytest.approx(np.median(1e3 * ra))
    assert radius.median_difference == pytest.approx(np.median(diff))
    assert radius.p_value == pytest.approx(
        _SignedRankTwoSided(diff[diff != 0.0])
    )
    time = dut.quantities[-1]
    assert time.label == "convergence time [s]"
    assert time.n == 5  # converged in both: 0, 6-9; times equal
    assert time.num_equal == 5 and time.p_value is None
    assert [ch["task"] for ch in dut.changed] == [1, 2, 3, 4, 5]
    four = dut.changed[3]
    assert (four["outcome_a"], four["outcome_b"]) == (
        "converged",
        "not_converged",
    )
    assert (four["within_goal_a"], four["within_goal_b"]) == (True, False)
    assert four["final_b"] == (0.002, 0.007, 1.0)


def test_the_markdown_gives_the_tables_and_names_the_changed_tasks():
    a, b = _Pair()
    text = ComparisonMarkdown(CompareSweeps(a, b, label_a="old", label_b="new"))
    assert text.startswith("# old against new, task by task")
    assert "refused in either: 5" in text and "Only in new" in text
    assert "| within 4 mm / 6 mm / 2 deg | 5" in text
    assert "## Tasks whose outcome changed (5)" in text
    assert re.search(
        r"\| 4 +\| converged +\| not_converged +\| yes +\| no", text
    )
    assert "2.00 mm / 7.00 mm / 1.00 deg" in text
    same = ComparisonMarkdown(CompareSweeps(a, a))
    assert "None: every task ended as it did" in same


def test_sweeps_of_different_tasks_are_refused_naming_the_parameter():
    a, b = _Pair()
    b[2]["p:rod.length"] = 0.9
    with pytest.raises(SweepComparisonError, match=r"task 2 .*rod\.length"):
        CompareSweeps(a, b)
    # A computed check that moved at rounding is still the same task.
    a, b = _Pair()
    a[0]["p:holding_torque.start_ratio"] = 0.2323377074
    b[0]["p:holding_torque.start_ratio"] = 0.2323377074 * (1 + 2e-10)
    CompareSweeps(a, b)
    with pytest.raises(SweepComparisonError, match="no task in common"):
        CompareSweeps(a[:2], [_Row(50, "converged", (0, 0, 0))])


def _Record(task, outcome, radius):
    return {
        "task": task,
        "name": f"t{task}",
        "coupling": "full",
        "outcome": outcome,
        "final_error": {
            "radius_m": radius,
            "center_m": 0.001,
            "normal_deg": 0.1,
        },
        "convergence_time_s": 2.0 if outcome == "converged" else None,
        "wall_time_s": {"setup": 1.0, "simulation": 9.0, "total": 10.0},
        "parameters": {"rod": {"length": 0.4 + 0.1 * task}},
    }


def test_a_sweep_directory_and_its_records_csv_read_the_same(tmp_path):
    records = [_Record(0, "converged", 0.001), _Record(1, "held", 0.02)]
    for record in records:
        WriteRecord(tmp_path, record)
    WriteSweepSummary(tmp_path, records)
    from_dir = ReadSweepRows(tmp_path)
    from_csv = ReadSweepRows(tmp_path / RECORDS_CSV)
    assert [r["task"] for r in from_csv] == [0, 1]
    for row_dir, row_csv in zip(from_dir, from_csv, strict=True):
        for key in ("task", "outcome", "within_goal", "final_radius_m"):
            assert row_csv[key] == row_dir[key]
        assert row_csv["p:rod.length"] == row_dir["p:rod.length"]
    assert from_csv[1]["within_goal"] is False
    assert from_csv[1]["convergence_time_s"] is None
    with pytest.raises(SweepComparisonError, match="no such file"):
        ReadSweepRows(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SweepComparisonError, match="no task records"):
        ReadSweepRows(tmp_path / "empty")


def test_the_command_prints_and_writes_or_exits_2(tmp_path, capsys):
    a, b = _Pair()
    for name, rows in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        for row in rows:
            record = _Record(row["task"], row["outcome"], row["final_radius_m"])
            record["parameters"] = {"rod": {"length": row["p:rod.length"]}}
            WriteRecord(tmp_path / name, record)
    out = tmp_path / "comparison.md"
    code = main(
        [
            "compare-sweeps",
            str(tmp_path / "a"),
            str(tmp_path / "b"),
            "--labels",
            "old",
            "new",
            "--output",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert printed == out.read_text()
    assert "# old against new" in printed
    record = json.loads(
        (tmp_path / "b" / "task_0002" / "record.json").read_text()
    )
    record["parameters"]["rod"]["length"] = 9.0
    WriteRecord(tmp_path / "b", record)
    code = main(["compare-sweeps", str(tmp_path / "a"), str(tmp_path / "b")])
    assert code == 2
    assert "task 2 is not the same task" in capsys.readouterr().err
