"""Running a few tasks of a sweep: RunSweep(tasks=...) and --tasks."""

import argparse
import csv
import json

import pytest

from drake_shapeservo.cli.sweep import AddSweepArguments, RunSweepCommand
from drake_shapeservo.sweep import RunSweep
from drake_shapeservo.sweep.records import ReadRecord, TaskDir
from drake_shapeservo.sweep.runner import SelectTasks, SweepError

# Every task is refused at sampling (a rod radius the scenario refuses), so
# the sweep needs no workers, but each keeps its sampled rod length.
_SPEC = """num_tasks: 8
seed: 4
vary:
  rod.radius: 0.3
  rod.length: !Uniform {min: 0.35, max: 0.7}
"""


def _Parse(argv):
    parser = argparse.ArgumentParser()
    AddSweepArguments(parser)
    return parser.parse_args(argv)


def test_select_tasks_sorts_and_checks_the_indices():
    assert SelectTasks(4) == [0, 1, 2, 3]
    assert SelectTasks(10, [7, 2, 7]) == [2, 7]
    for bad in ([10], [-1, 2], []):
        with pytest.raises(SweepError, match="the spec has tasks 0 to 9"):
            SelectTasks(10, bad)


def test_a_sweep_of_some_tasks_samples_them_as_the_whole_sweep(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text(_SPEC)
    whole = RunSweep(spec, tmp_path / "whole", progress=False)
    some = RunSweep(spec, tmp_path / "some", tasks=[6, 1], progress=False)
    assert [r["task"] for r in some.records] == [1, 6]
    for record in some.records:
        same = whole.records[record["task"]]
        assert record["parameters"] == same["parameters"]
        assert record["task_hash"] == same["task_hash"]
    # Only the selected tasks have directories, rows and counts.
    assert sorted(p.name for p in (tmp_path / "some").glob("task_*")) == [
        TaskDir(".", 1).name,
        TaskDir(".", 6).name,
    ]
    with open(tmp_path / "some" / "records.csv") as f:
        assert [int(r["task"]) for r in csv.DictReader(f)] == [1, 6]
    stats = json.loads((tmp_path / "some" / "summary.json").read_text())
    assert stats["num_tasks"] == 2


def test_the_tasks_option_takes_numbers_and_ranges(tmp_path, capsys):
    assert _Parse(["s", "--output", "d"]).tasks is None
    args = _Parse(["s", "--output", "d", "--tasks", "10, 3,5-7"])
    assert args.tasks == [10, 3, 5, 6, 7]
    for bad in ("x", "3-1", "-2", "1,,2"):
        with pytest.raises(SystemExit):
            _Parse(["s", "--output", "d", "--tasks", bad])
    spec = tmp_path / "spec.yaml"
    spec.write_text(_SPEC)
    out = tmp_path / "out"
    args = _Parse(
        [str(spec), "--output", str(out), "--tasks", "2-3", "--quiet"]
    )
    assert RunSweepCommand(args) == 0
    assert "2 tasks (0 run now)" in capsys.readouterr().out
    assert [ReadRecord(out, k) is not None for k in range(5)] == [
        False,
        False,
        True,
        True,
        False,
    ]
