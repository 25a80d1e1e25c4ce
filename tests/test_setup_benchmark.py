"""benchmarks/setup_benchmark.py: a warm worker's per-task set-up, run on
two short paper_bend tasks in real child processes, and its statistics on
synthetic times."""

import json
import os
import shutil
from pathlib import Path

import pytest
from script_modules import LoadScript

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "setup_benchmark.py"
SPEC = """\
base_scenario: paper_bend
num_tasks: 3
seed: 5
vary:
  duration: 1.0
  rod.length: !Uniform {min: 0.48, max: 0.52}
"""


@pytest.fixture(scope="module")
def bench():
    return LoadScript(SCRIPT)


@pytest.fixture
def spec_file(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(SPEC)
    return path


def test_main_times_each_task_up_to_the_simulation(
    bench, spec_file, tmp_path, capsys
):
    out = tmp_path / "times.json"
    argv = ["--spec", str(spec_file), "--tasks", "0", "2", "--json", str(out)]
    assert bench.main(argv + ["--workers", "2"]) == 0
    captured = capsys.readouterr()
    data = json.loads(out.read_text())
    (entry,) = data["checkouts"].values()
    assert Path(entry["package"]) == ROOT / "drake_shapeservo"
    # Each worker's warm-up is the task after the range, not counted.
    assert [w["task"] for w in entry["warm_up"]] == [2, 2]
    workers = {w["pid"] for w in entry["warm_up"]}
    assert len(workers) == 2 and os.getpid() not in workers
    assert [r["task"] for r in entry["tasks"]] == [0, 1]
    for r in entry["tasks"]:
        # "built" only when the stand-in for SimulateClosedLoop was
        # reached: the task's whole set-up ran and nothing was simulated.
        assert r["status"] == bench.BUILT, r
        assert 0.0 < r["setup_s"] < 60.0
        assert r["sampling_s"] > 0.0
        assert r["pid"] in workers
    stats = data["statistics"]["this"]["all"]
    assert stats["n"] == 2
    times = sorted(r["setup_s"] for r in entry["tasks"])
    assert stats["max"] == pytest.approx(times[-1])
    assert stats["median"] == pytest.approx(sum(times) / 2)
    assert "median" in captured.out and "p95" in captured.out
    assert f"{stats['median']:8.2f}" in captured.out
    assert "task 2 of 2" in captured.err


def test_against_takes_turns_by_chunks(bench, spec_file, tmp_path, capsys):
    # The other checkout: a copy of this one's package and models, so that
    # the report shows which package each side imported.
    other = tmp_path / "other"
    for name in ("drake_shapeservo", "models"):
        shutil.copytree(
            ROOT / name,
            other / name,
            ignore=shutil.ignore_patterns("__pycache__"),
        )
    out = tmp_path / "times.json"
    argv = ["--spec", str(spec_file), "--tasks", "0", "2", "--chunk", "1"]
    argv += ["--against", str(other), "--json", str(out)]
    assert bench.main(argv) == 0
    captured = capsys.readouterr()
    data = json.loads(out.read_text())
    assert set(data["checkouts"]) == {"this", "against"}
    assert Path(data["checkouts"]["this"]["package"]) == (
        ROOT / "drake_shapeservo"
    )
    assert Path(data["checkouts"]["against"]["package"]) == (
        other / "drake_shapeservo"
    )
    pids = set()
    for entry in data["checkouts"].values():
        assert [r["task"] for r in entry["tasks"]] == [0, 1]
        assert {r["status"] for r in entry["tasks"]} == {bench.BUILT}
        pids |= {r["pid"] for r in entry["tasks"]}
    assert len(pids) == 2
    progress = [
        line.split(" task ")[0] + line.split("(index")[1][:2]
        for line in captured.err.splitlines()
        if "(index" in line
    ]
    assert progress == ["[this] 0", "[against] 0", "[against] 1", "[this] 1"]
    assert "ratio this/against (all tasks): median" in captured.out


def test_turns_alternate_abba_by_chunks(bench):
    assert bench.Turns(["a", "b"], 3, 5, 2) == [
        ("a", [3, 4]),
        ("b", [3, 4]),
        ("b", [5, 6]),
        ("a", [5, 6]),
        ("a", [7]),
        ("b", [7]),
    ]
    assert bench.Turns(["a"], 0, 2, 10) == [("a", [0, 1])]


def _Task(index, status, setup, sampling=0.1):
    return {
        "task": index,
        "sampling_s": sampling,
        "setup_s": setup,
        "cpu_s": setup,
        "status": status,
        "reason": f"reason {index}",
        "pid": 1,
    }


def test_refusals_count_with_their_time_and_are_reported_apart(bench):
    tasks = [_Task(k, bench.BUILT, 1.0 + 0.1 * k) for k in range(10)]
    tasks += [
        _Task(10, "refused", 3.0),
        _Task(11, bench.SAMPLING_REFUSED, None, sampling=0.5),
        _Task(12, "crashed", 0.2),
    ]
    summary = bench.Summarise(tasks)
    assert summary["all"]["n"] == 11
    assert summary["all"]["max"] == 3.0
    assert summary["all"]["over_goal"] == 1
    assert summary["all"]["median"] == pytest.approx(1.5)
    assert summary["built"]["n"] == 10
    assert summary["built"]["p95"] == pytest.approx(1.855)
    assert summary["refused"]["n"] == 1
    assert summary["sampling"]["n"] == 13
    assert summary["refused_at_sampling"] == [11]
    assert summary["crashed"] == [12]
    entry = {"dir": "/x", "commit": "abc", "package": "/x/p", "tasks": tasks}
    half = [
        dict(t, setup_s=t["setup_s"] / 2, cpu_s=t["cpu_s"] / 2)
        for t in tasks
        if t["setup_s"]
    ]
    other = dict(entry, tasks=half)
    report = bench.Report(
        {"this": entry, "against": other},
        {"this": summary, "against": bench.Summarise(half)},
    )
    assert "refused task 10 (3.00 s): reason 10" in report
    assert "refused_at_sampling: tasks [11]" in report
    assert "crashed: tasks [12]" in report
    assert (
        "ratio this/against (all tasks): median 2.00, p95 2.00; of the "
        "median CPU s 2.00" in report
    )
