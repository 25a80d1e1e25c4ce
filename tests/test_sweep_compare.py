"""Two sweeps of the same tasks, paired (drake_shapeservo.sweep.compare):
the counts and tests against independent computations, what counts as
the same tasks, both kinds of source, and the command."""

import csv
import itertools
import json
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

_OK, _BAD = (0.001, 0.002, 0.5), (0.01, 0.03, 5.0)


def _Row(task, outcome, errors=None, **extra):
    """A ReadSweepRows row: final errors (m, m, deg) or None (refused,
    crashed), within_goal from them (4 mm / 6 mm / 2 deg), a sampled
    p:rod.length of the task's own."""
    r, c, n = errors or (None, None, None)
    row = {
        "task": task,
        "outcome": outcome,
        "final_radius_m": r,
        "final_center_m": c,
        "final_normal_deg": n,
        "within_goal": None
        if errors is None
        else (r <= 0.004 and c <= 0.006 and n <= 2.0),
        "convergence_time_s": 3.0 + 0.1 * task
        if outcome == "converged"
        else None,
        "p:rod.length": 0.35 + 0.01 * task,
    }
    row.update(extra)
    return row


def _Pair():
    """A and B over tasks 0-11 (B also has 12). B wins 1, 2, 3 (converged
    there, held in A) and 7 (crashed in A); loses 4 (converged in A, not
    within the goal in B); 5 is refused in B, 11 in A; 6 ends within the
    goal in both but converges in A only; 0 is identical; coupling is set
    in B only, duration differs."""
    a = [_Row(0, "converged", _OK, **{"p:duration": 25.0})]
    b = [
        _Row(
            0,
            "converged",
            _OK,
            **{"p:duration": 15.0, "p:controller.coupling": "paper"},
        )
    ]
    for k in (1, 2, 3):
        a.append(_Row(k, "held", _BAD))
        b.append(_Row(k, "converged", (0.0005 * k, 0.001, 0.2)))
    a.append(_Row(4, "converged", _OK))
    b.append(_Row(4, "not_converged", (0.002, 0.007, 1.0)))
    a.append(_Row(5, "converged", _OK))
    b.append(_Row(5, "refused"))
    a.append(_Row(6, "converged", (0.002, 0.003, 0.5)))
    b.append(_Row(6, "not_converged", (0.0021, 0.0031, 0.6)))
    a.append(_Row(7, "crashed"))
    b.append(_Row(7, "converged", _OK))
    for k in range(8, 11):
        a.append(_Row(k, "converged", (0.001 * k / 9, 0.002, 0.3)))
        b.append(_Row(k, "converged", (0.0012 * k / 9, 0.002, 0.3)))
    a.append(_Row(11, "refused"))
    b.append(_Row(11, "converged", _OK))
    b.append(_Row(12, "converged", _OK))
    return a, b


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


@pytest.mark.parametrize(
    "b, c", [(3, 1), (0, 5), (7, 7), (12, 2), (1, 0), (400, 620), (0, 1500)]
)
def test_mcnemar_is_the_exact_binomial_test_of_the_discordant_pairs(b, c):
    # Against scipy's exact binomial test, an independent implementation;
    # counts past 1024 pairs (2**n beyond a float) included.
    assert McNemarExactP(b, c) == pytest.approx(
        stats.binomtest(b, b + c, 0.5).pvalue, rel=1e-9, abs=1e-300
    )
    assert McNemarExactP(0, 0) is None
    assert McNemarExactP(600, 600) == 1.0


def test_the_pairs_counts_tests_and_changed_tasks():
    a, b = _Pair()
    dut = CompareSweeps(a, b, label_a="old", label_b="new")
    assert dut.num_paired == 12
    assert dut.only_in_a == () and dut.only_in_b == (12,)
    assert dut.refused_a == (11,) and dut.refused_b == (5,)
    assert dut.settings == (
        "controller.coupling: - (old), paper (new)",
        "duration: 25 (old), 15 (new)",
    )
    converged, within = dut.rates
    # Of the 10 that ran in both (not 5, 11): 0, 8-10 converge in both;
    # 1-3 and 7 (crashed in A) in B only; 4 and 6 in A only.
    assert (converged.both, converged.only_a, converged.only_b) == (4, 2, 4)
    assert converged.neither == 0
    assert converged.p_value == pytest.approx(stats.binomtest(2, 6, 0.5).pvalue)
    # Within the goal: 6 is in both, 4 (7 mm centre) in A only.
    assert (within.both, within.only_a, within.only_b) == (5, 1, 4)
    assert within.neither == 0
    radius = dut.quantities[0]
    assert radius.label == "final radius error [mm]"
    # Paired where both have errors: 0-4, 6, 8-10 (7 crashed in A).
    tasks = [0, 1, 2, 3, 4, 6, 8, 9, 10]
    assert radius.n == len(tasks) and radius.num_equal == 1  # task 0
    ra = 1e3 * np.array([a[t]["final_radius_m"] for t in tasks])
    rb = 1e3 * np.array([b[t]["final_radius_m"] for t in tasks])
    diff = rb - ra
    assert radius.median_a == pytest.approx(np.median(ra))
    assert radius.median_b == pytest.approx(np.median(rb))
    assert radius.median_difference == pytest.approx(np.median(diff))
    assert radius.median_change == pytest.approx(np.median(np.abs(diff)))
    assert radius.p_value == pytest.approx(
        _SignedRankTwoSided(diff[diff != 0.0])
    )
    time = dut.quantities[-1]
    assert time.label == "convergence time [s]"
    assert time.n == 4  # converged in both: 0, 8-10; times equal
    assert time.num_equal == 4 and time.p_value is None
    assert [ch.task for ch in dut.changed] == [1, 2, 3, 4, 5, 6, 7, 11]
    four = dut.changed[3]
    assert (four.outcome_a, four.outcome_b) == ("converged", "not_converged")
    assert (four.within_goal_a, four.within_goal_b) == (True, False)
    assert four.final_b == (0.002, 0.007, 1.0)
    crashed = dut.changed[6]
    assert crashed.within_goal_a is None and crashed.final_a == (None,) * 3


def test_the_markdown_gives_the_tables_and_names_the_changed_tasks():
    a, b = _Pair()
    text = ComparisonMarkdown(CompareSweeps(a, b, label_a="old", label_b="new"))
    assert text.startswith("# old against new, task by task")
    assert "12 tasks in both, 10 of them ran in both." in text
    assert "Refused in old: 11." in text and "Refused in new: 5." in text
    assert "Only in new (not compared): 12." in text
    assert (
        "Settings that differ: controller.coupling: - (old), paper (new);"
        in text
    )
    assert re.search(r"\| within 4 mm / 6 mm / 2 deg \| 5 +\| 1 +\| 4 ", text)
    assert "## Tasks whose outcome changed (8)" in text
    assert re.search(
        r"\| 4 +\| converged +\| not_converged +\| yes +\| no", text
    )
    assert "2.00 mm / 7.00 mm / 1.00 deg" in text
    assert re.search(r"\| 7 +\| crashed +\| converged +\| +\| yes", text)
    same = ComparisonMarkdown(CompareSweeps(a, a))
    assert "None: every task ended as it did" in same
    assert "Settings that differ" not in same


def test_sweeps_of_different_tasks_are_refused_naming_the_parameter():
    a, b = _Pair()
    b[2]["p:rod.length"] = 0.9
    with pytest.raises(
        SweepComparisonError, match=r"task 2 .*rod\.length is 0\.37"
    ):
        CompareSweeps(a, b)
    # A parameter sampled in one sweep only: another task distribution.
    a, b = _Pair()
    for k, row in enumerate(b):
        row["p:faults.image_latency"] = 0.001 * k
    with pytest.raises(
        SweepComparisonError, match="image_latency is sampled in B"
    ):
        CompareSweeps(a, b)
    # A computed check that moved at rounding (8e-9 between SLSQP and
    # Newton rest shapes) is still the same task.
    a, b = _Pair()
    for k, (row_a, row_b) in enumerate(zip(a, b, strict=False)):
        row_a["p:holding_torque.start_ratio"] = 0.2 + 0.01 * k
        row_b["p:holding_torque.start_ratio"] = (0.2 + 0.01 * k) * (1 + 8e-9)
    assert CompareSweeps(a, b).num_paired == 12
    # A task refused at sampling keeps only what was drawn before.
    a, b = _Pair()
    del a[11]["p:rod.length"]
    assert CompareSweeps(a, b).num_paired == 12
    with pytest.raises(SweepComparisonError, match="no task in common"):
        CompareSweeps(a[:2], [_Row(50, "converged", _OK)])


def _Record(task, outcome, radius, length):
    final = None
    if radius is not None:
        final = {"radius_m": radius, "center_m": 0.001, "normal_deg": 0.1}
    return {
        "task": task,
        "name": f"t{task}",
        "coupling": "full",
        "outcome": outcome,
        "final_error": final,
        "convergence_time_s": 2.0 if outcome == "converged" else None,
        "wall_time_s": {"setup": 1.0, "simulation": 9.0, "total": 10.0},
        "attempts": 1,
        "parameters": {"rod": {"length": length, "draws": 2}, "flag": True},
        "metrics": {"num_frames": 25, "outcome": outcome},
    }


def test_a_sweep_directory_and_its_records_csv_read_the_same(tmp_path):
    records = [
        _Record(0, "converged", 0.001, 0.41),
        _Record(1, "held", 0.02, 0.52),
        _Record(2, "crashed", None, 0.63),
    ]
    for record in records:
        WriteRecord(tmp_path, record)
    WriteSweepSummary(tmp_path, records)
    from_dir = ReadSweepRows(tmp_path)
    from_csv = ReadSweepRows(tmp_path / RECORDS_CSV)
    assert from_csv == from_dir
    assert [r["task"] for r in from_csv] == [0, 1, 2]
    assert from_csv[1]["within_goal"] is False
    assert from_csv[2]["within_goal"] is None
    assert from_csv[2]["final_radius_m"] is None
    assert from_csv[0]["p:rod.length"] == 0.41 and from_csv[0]["p:flag"] is True
    assert from_csv[0]["metrics.num_frames"] == "25"  # not compared: text


def test_bad_sources_are_refused_with_what_to_do(tmp_path):
    with pytest.raises(SweepComparisonError, match="no such file"):
        ReadSweepRows(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SweepComparisonError, match="no task records"):
        ReadSweepRows(tmp_path / "empty")
    (tmp_path / "odd" / "task_extra").mkdir(parents=True)
    (tmp_path / "odd" / "task_extra" / "record.json").write_text("{}")
    with pytest.raises(SweepComparisonError, match="not a task record"):
        ReadSweepRows(tmp_path / "odd")
    rows = [
        {"task": "3", "outcome": "converged"},
        {"task": "3", "outcome": "held"},
    ]
    for name, tasks in (("twice.csv", ("3", "3")), ("bad.csv", ("3", "7.5"))):
        with (tmp_path / name).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["task", "outcome"])
            writer.writeheader()
            for row, task in zip(rows, tasks, strict=True):
                writer.writerow({**row, "task": task})
    with pytest.raises(
        SweepComparisonError, match="tasks 3 appear more than once"
    ):
        ReadSweepRows(tmp_path / "twice.csv")
    with pytest.raises(
        SweepComparisonError, match="line 3: the task column is '7.5'"
    ):
        ReadSweepRows(tmp_path / "bad.csv")
    for cut in ("task,outcome\n3,converged\n4\n", "task,outcome\n3,held,9\n"):
        (tmp_path / "cut.csv").write_text(cut)
        with pytest.raises(SweepComparisonError, match="not as many cells"):
            ReadSweepRows(tmp_path / "cut.csv")
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(SweepComparisonError, match="no 'task' column"):
        ReadSweepRows(tmp_path / "other.csv")


def test_the_command_prints_and_writes_or_exits_2(tmp_path, capsys):
    for name, lengths in (("old", (0.4, 0.5, 0.6)), ("new", (0.4, 0.5, 0.6))):
        (tmp_path / name).mkdir()
        for k, length in enumerate(lengths):
            WriteRecord(
                tmp_path / name,
                _Record(k, "converged", 0.001 * (k + 1), length),
            )
    out = tmp_path / "comparison.md"
    code = main(
        [
            "compare-sweeps",
            str(tmp_path / "old"),
            str(tmp_path / "new"),
            "--output",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert printed == out.read_text()
    assert printed.startswith("# old against new")  # the directories' names
    # Two records.csv files: their directories' names.
    for name in ("old", "new"):
        WriteSweepSummary(
            tmp_path / name,
            [
                json.loads(p.read_text())
                for p in sorted((tmp_path / name).glob("task_*/record.json"))
            ],
        )
    code = main(
        [
            "compare-sweeps",
            str(tmp_path / "old" / RECORDS_CSV),
            str(tmp_path / "new" / RECORDS_CSV),
        ]
    )
    assert code == 0 and capsys.readouterr().out.startswith("# old against new")
    record = _Record(2, "converged", 0.003, 9.0)
    WriteRecord(tmp_path / "new", record)
    code = main(
        ["compare-sweeps", str(tmp_path / "old"), str(tmp_path / "new")]
    )
    assert code == 2
    assert "task 2 is not the same task" in capsys.readouterr().err


def test_same_default_labels_are_told_apart(tmp_path, capsys):
    for parent in ("x", "y"):
        (tmp_path / parent / "run").mkdir(parents=True)
        WriteRecord(
            tmp_path / parent / "run", _Record(0, "converged", 0.001, 0.4)
        )
    code = main(
        [
            "compare-sweeps",
            str(tmp_path / "x" / "run"),
            str(tmp_path / "y" / "run"),
        ]
    )
    assert code == 0
    assert capsys.readouterr().out.startswith("# run (A) against run (B)")
