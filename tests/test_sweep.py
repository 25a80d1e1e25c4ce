"""RunSweep on a real local process pool: records, resume, dead workers,
Ctrl-C, the summary, the progress line and the command-line helpers.

The pool's workers run the cheap task functions of sweep_tasks.py (one test
runs the real closed loop, briefly), and some kill their own worker
process with SIGKILL mid-task.
"""

import argparse
import csv
import functools
import io
import json
import os
import re
import signal
import sys
import threading
import time

import numpy as np
import pytest
import sweep_tasks

from drake_shapeservo.cli.sweep import (
    EXIT_INTERRUPTED,
    AddSweepArguments,
    RunSweepCommand,
)
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sweep import (
    ClassifyRun,
    LoadSweepSpec,
    RunSweep,
    SweepError,
    SweepExecutorError,
    TaskHash,
    TaskSampler,
)
from drake_shapeservo.sweep.executors import MakeTaskPool
from drake_shapeservo.sweep.progress import FormatDuration, SweepProgress
from drake_shapeservo.sweep.records import ReadRecord, TaskDir
from drake_shapeservo.sweep.runner import CallableId
from drake_shapeservo.sweep.sampling import CodeVersion
from drake_shapeservo.sweep.summary import (
    GOAL_TOLERANCE,
    SweepStats,
    WithinGoal,
    WriteSweepSummary,
)
from drake_shapeservo.sweep.task import ScenarioName

# Rods shorter than 0.5 m "converge" under sweep_tasks.FakeTask; a radius
# of 0.3 m is refused when sampling (a rod that thick is no beam).
SPEC = """
base_scenario: paper_bend
num_tasks: {num_tasks}
seed: 11
vary:
  rod.length: !Uniform {{min: 0.35, max: 0.65}}
  rod.radius: !UniformDiscrete {{values: [0.01, 0.01, 0.01, 0.3]}}
  camera.look_from: !UniformVector
    {{min: [-0.3, 0.9, 0.0], max: [-0.1, 1.0, 0.1]}}
"""


# Nothing varies but each task's noise seed: every task differs, and the
# summary draws no success-rate figure (the slowest part of a small sweep).
PLAIN_SPEC = "num_tasks: {num_tasks}\nseed: 11\n"


def _WriteSpec(tmp_path, num_tasks=6, text=SPEC):
    path = tmp_path / "spec.yaml"
    path.write_text(text.format(num_tasks=num_tasks))
    return path


def _Records(out, num_tasks):
    return [ReadRecord(out, k) for k in range(num_tasks)]


def _Expected(spec_path):
    """Per task: "refused" or FakeTask's outcome, from sampling alone."""
    spec, base = LoadSweepSpec(spec_path)
    sampler = TaskSampler(spec, base)
    expected = []
    for k in range(spec.num_tasks):
        task = sampler.Sample(k)
        if task.refusal is not None:
            expected.append("refused")
        else:
            expected.append(sweep_tasks.FakeTask(task.scenario_yaml)["outcome"])
    return expected


def test_sweep_writes_every_record_and_the_summary(tmp_path):
    spec = _WriteSpec(tmp_path)
    out = tmp_path / "out"
    stream = io.StringIO()
    result = RunSweep(
        spec,
        out,
        workers=2,
        task_fn=sweep_tasks.FakeTask,
        progress_stream=stream,
    )
    expected = _Expected(spec)
    assert set(expected) == {"converged", "not_converged", "refused"}
    sampler = TaskSampler(*LoadSweepSpec(spec))
    records = _Records(out, 6)
    assert [r["outcome"] for r in records] == expected
    assert result.records == records
    assert result.num_run == expected.count("converged") + expected.count(
        "not_converged"
    )
    for k, record in enumerate(records):
        assert record["task"] == k
        assert record["name"] == f"paper_bend_task_{k:04d}"
        # The hash of the task's scenario, the code and the task function.
        task = sampler.Sample(k)
        assert record["task_hash"] == TaskHash(
            task,
            code_version=CodeVersion(),
            task_fn_id="sweep_tasks.FakeTask",
        )
        assert 0.35 <= record["parameters"]["rod.length"] <= 0.65
        assert record["coupling"] == "full"  # the base's exact Jacobian
        if record["outcome"] == "refused":
            assert record["error_type"] == "ScenarioError"
            assert "radius" in record["reason"]
            assert record["scenario_file"] is None
            assert record["attempts"] == 0
            continue
        assert record["attempts"] == 1 and record["retried_after"] is None
        assert record["worker"]["pid"] != os.getpid()
        scenario = LoadScenario(filename=out / record["scenario_file"])
        assert scenario.rod.length == record["parameters"]["rod.length"]
    # The summary: table, failures, numbers, figures.
    with open(out / "records.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["outcome"] for r in rows] == expected
    assert {r["coupling"] for r in rows} == {"full"}
    assert {"p:rod.length", "p:camera.look_from[2]"} <= set(rows[0])
    assert (
        float(rows[0]["p:rod.length"]) == records[0]["parameters"]["rod.length"]
    )
    with open(out / "failures.csv") as f:
        failures = {r["outcome"]: r for r in csv.DictReader(f)}
    assert set(failures) == {"not_converged", "refused"}
    assert int(failures["refused"]["count"]) == expected.count("refused")
    assert failures["refused"]["tasks"].split() == [
        str(k) for k, o in enumerate(expected) if o == "refused"
    ]
    assert "#" in failures["refused"]["reason"]  # numbers masked
    failures_md = (out / "failures.md").read_text()
    assert re.search(r"\n\| refused +\| ScenarioError +\|", failures_md)
    assert failures_md.startswith("# Failures by reason (coupling: full)")
    stats = json.loads((out / "summary.json").read_text())
    assert stats["coupling"] == "full"
    ran = 6 - expected.count("refused")
    assert stats["success_rate"] == pytest.approx(
        expected.count("converged") / ran
    )
    assert stats["counts"]["refused"] == expected.count("refused")
    assert stats["final_error"]["radius_m"]["n"] == ran
    # The true-shape error: a column, quantiles, a row of summary.md.
    ran_rows = [r for r in rows if r["outcome"] != "refused"]
    assert [float(r["true_shape_error_m"]) for r in ran_rows] == [
        r["true_shape_error_m"] for r in records if r["outcome"] != "refused"
    ]
    assert stats["true_shape_error_m"]["n"] == ran
    assert stats["true_shape_error_m"]["median"] == pytest.approx(
        np.median([float(r["true_shape_error_m"]) for r in ran_rows])
    )
    summary_md = (out / "summary.md").read_text()
    assert summary_md.startswith("# Sweep summary (coupling: full)")
    median_mm = 1e3 * stats["true_shape_error_m"]["median"]
    assert re.search(
        rf"\| true-shape error \[mm\] +\| ran +\| {ran} +\| "
        rf"{median_mm:.3g} +\|",
        summary_md,
    ), summary_md
    for name in ("success_by_parameter.png", "final_error_cdf.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert result.summary.stats == stats
    # The progress line ended at 6 of 6.
    assert (
        stream.getvalue()
        .splitlines()[-1]
        .startswith("sweep [####################] 6/6")
    )


def test_resume_keeps_matching_records_and_reruns_the_rest(tmp_path):
    spec = _WriteSpec(tmp_path, num_tasks=4, text=PLAIN_SPEC)
    out = tmp_path / "out"
    logs = tmp_path / "logs"
    logs.mkdir()
    task_fn = functools.partial(sweep_tasks.CountingTask, str(logs), 0.0)
    RunSweep(spec, out, workers=2, task_fn=task_fn, progress=False)
    assert [sweep_tasks.Runs(logs, k) for k in range(4)] == [1, 1, 1, 1]
    with pytest.raises(SweepError, match="pass --resume"):
        RunSweep(spec, out, workers=2, task_fn=task_fn, progress=False)
    # Task 1's record is from other code, task 2's is torn, task 3's gone.
    record_1 = TaskDir(out, 1) / "record.json"
    data = json.loads(record_1.read_text())
    data["task_hash"] = "0" * 64
    record_1.write_text(json.dumps(data))
    (TaskDir(out, 2) / "record.json").write_text('{"task": 2, "outc')
    (TaskDir(out, 3) / "record.json").unlink()
    kept = (TaskDir(out, 0) / "record.json").read_text()
    # And the spec grows by two tasks.
    spec.write_text(spec.read_text().replace("num_tasks: 4", "num_tasks: 6"))
    result = RunSweep(
        spec, out, workers=2, task_fn=task_fn, progress=False, resume=True
    )
    assert [sweep_tasks.Runs(logs, k) for k in range(6)] == [1, 2, 2, 2, 1, 1]
    assert (TaskDir(out, 0) / "record.json").read_text() == kept
    assert result.num_run == 5
    assert len(result.records) == 6
    assert all(r is not None for r in _Records(out, 6))


def test_a_killed_worker_is_retried_once_then_recorded_crashed(tmp_path):
    spec = _WriteSpec(tmp_path, num_tasks=6, text=PLAIN_SPEC)
    out = tmp_path / "out"
    logs = tmp_path / "logs"
    logs.mkdir()
    # Task 1 kills its worker on its first run, task 3 on every run; task 4
    # raises (a bug: recorded at once, not retried).
    task_fn = functools.partial(
        sweep_tasks.KillingTask, str(logs), (1,), (3,), (4,)
    )
    result = RunSweep(spec, out, workers=2, task_fn=task_fn, progress=False)
    records = _Records(out, 6)
    assert all(r is not None for r in records)
    expected = _Expected(spec)
    for k, record in enumerate(records):
        if k in (3, 4):
            assert record["outcome"] == "crashed"
            continue
        assert record["outcome"] == expected[k]
        assert record["attempts"] in (1, 2)
    assert records[1]["attempts"] == 2
    assert "BrokenProcessPool" in records[1]["retried_after"]
    assert sweep_tasks.Runs(logs, 1) == 2
    dead = records[3]
    assert dead["error_type"] == "BrokenProcessPool"
    assert "died running this task, twice" in dead["reason"]
    assert dead["attempts"] == 2 and sweep_tasks.Runs(logs, 3) == 2
    bug = records[4]
    assert bug["error_type"] == "ZeroDivisionError"
    assert "division by zero in a task" in bug["traceback"]
    # Run twice only when a worker died beside it; never more.
    assert bug["attempts"] == sweep_tasks.Runs(logs, 4) <= 2
    assert max(sweep_tasks.Runs(logs, k) for k in range(6)) == 2
    assert result.summary.stats["counts"]["crashed"] == 2


@pytest.fixture
def default_sigint():
    """SIGINT raising KeyboardInterrupt in this process, as in a fresh one.

    The Ctrl-C tests send this process SIGINT. A process started in the
    background by a shell without job control (``pytest ... &`` in a
    script, as CI launchers do) inherits SIGINT ignored, and Python keeps
    an inherited SIG_IGN: the session-5 whole-suite run failed both tests
    so (found in session 6: ``sh -c 'python -c "import signal;
    print(signal.getsignal(signal.SIGINT))" &'`` prints 1, SIG_IGN; no
    test of the suite changes it). The fixture gives these tests a fresh
    process's SIGINT and puts back what it found.
    """
    handler = signal.getsignal(signal.SIGINT)
    blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, handler)
    if signal.SIGINT in blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


def _InterruptAfter(out, num_records, timeout=60.0):
    """Sends this process SIGINT once ``num_records`` records exist."""

    def Watch():
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(list(out.glob("task_*/record.json"))) >= num_records:
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.02)

    thread = threading.Thread(target=Watch, daemon=True)
    thread.start()
    return thread


def _Alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_keeps_finished_records_and_resume_does_the_rest(
    tmp_path, default_sigint
):
    spec = _WriteSpec(tmp_path, num_tasks=6, text=PLAIN_SPEC)
    out = tmp_path / "out"
    logs = tmp_path / "logs"
    logs.mkdir()
    task_fn = functools.partial(sweep_tasks.CountingTask, str(logs), 0.4)
    watcher = _InterruptAfter(out, 2)
    with pytest.raises(KeyboardInterrupt):
        RunSweep(spec, out, workers=2, task_fn=task_fn, progress=False)
    watcher.join()
    finished = {
        k: (TaskDir(out, k) / "record.json").read_text()
        for k in range(6)
        if (TaskDir(out, k) / "record.json").exists()
    }
    assert 2 <= len(finished) < 6
    for text in finished.values():
        json.loads(text)  # whole records only
    assert not list(out.glob("task_*/.record.json.*"))  # no temporary files
    assert (out / "records.csv").exists()  # the summary of what finished
    # The workers were stopped, not left running their tasks.
    pids = {
        int(pid)
        for k in range(6)
        if (logs / f"ran_{k}").exists()
        for pid in (logs / f"ran_{k}").read_text().split()
    }
    deadline = time.monotonic() + 10.0
    while any(_Alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_Alive(p) for p in pids)
    RunSweep(spec, out, workers=2, task_fn=task_fn, progress=False, resume=True)
    assert all(r is not None for r in _Records(out, 6))
    for k, text in finished.items():
        assert (TaskDir(out, k) / "record.json").read_text() == text
        assert sweep_tasks.Runs(logs, k) == 1


def test_the_real_closed_loop_runs_in_a_worker(tmp_path):
    # Two tasks, 0.3 s each: a 0.5 m rod (runs, cannot converge that
    # soon) and a 0.2 m rod, too short to reach the grasp (refused when the
    # station is built).
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "base_scenario: paper_bend\nnum_tasks: 2\nseed: 4\nvary:\n"
        "  duration: 0.3\n"
        "  rod.length: !UniformDiscrete {values: [0.5, 0.2]}\n"
    )
    lengths = [
        TaskSampler(*LoadSweepSpec(spec)).Sample(k).parameters["rod.length"]
        for k in range(2)
    ]
    assert sorted(lengths) == [0.2, 0.5]
    out = tmp_path / "out"
    RunSweep(spec, out, workers=1, progress=False)
    records = {r["parameters"]["rod.length"]: r for r in _Records(out, 2)}
    ran, refused = records[0.5], records[0.2]
    assert refused["outcome"] == "refused"
    assert refused["error_type"] == "StationBuildError"
    assert "only 0.2 m long" in refused["reason"]
    assert ran["outcome"] == "not_converged", ran["reason"]
    assert ran["reason"].startswith("NOT converged after 0.3 s: normalised")
    assert set(ran["final_error"]) >= {"radius_m", "center_m", "normal_deg"}
    assert ran["convergence_time_s"] is None
    assert ran["valid_fraction"] == 1.0
    wall = ran["wall_time_s"]
    assert wall["setup"] > 0 and wall["simulation"] > 0
    assert wall["setup"] + wall["simulation"] <= wall["total"] + 1e-6
    assert ran["real_time_factor"] == pytest.approx(0.3 / wall["simulation"])
    assert ran["metrics"]["num_frames"] == 9
    assert ran["worker"]["pid"] != os.getpid()


def test_callable_id_names_the_function_and_its_bound_arguments():
    assert CallableId(sweep_tasks.FakeTask) == "sweep_tasks.FakeTask"
    dut = CallableId(functools.partial(sweep_tasks.CountingTask, "d", 0.5))
    assert dut == "partial(sweep_tasks.CountingTask, ('d', 0.5), {})"
    assert dut != CallableId(
        functools.partial(sweep_tasks.CountingTask, "d", 0.25)
    )


def test_classify_run_takes_the_runs_own_outcome():
    # The record's outcome is RunOutcome's (in metrics.json), not a rule of
    # the sweep's own: a run held on 96% of its frames that RunOutcome calls
    # not_converged stays not_converged.
    assert ClassifyRun(
        {"outcome": "converged", "outcome_description": "converged in 3 s"}
    ) == ("converged", None)
    for outcome in ("held", "not_converged", "link_lost"):
        words = f"NOT converged ({outcome})"
        assert ClassifyRun(
            {
                "outcome": outcome,
                "outcome_description": words,
                "held_fraction": 0.96,
            }
        ) == (outcome, words)
    with pytest.raises(KeyError):
        ClassifyRun({"convergence_time_s": 3.2})


def _GoalRecord(task, outcome, radius, center, normal):
    final = (
        None
        if radius is None
        else {"radius_m": radius, "center_m": center, "normal_deg": normal}
    )
    return {"task": task, "outcome": outcome, "final_error": final}


def test_within_goal_is_every_final_error_within_its_tolerance(tmp_path):
    r, c, n = (
        GOAL_TOLERANCE[k] for k in ("radius_m", "center_m", "normal_deg")
    )
    records = [
        _GoalRecord(0, "converged", 0.5 * r, 0.5 * c, 0.5 * n),
        # At the tolerance is within; not converged by the relative rule,
        # yet within the absolute goal.
        _GoalRecord(1, "not_converged", r, c, n),
        _GoalRecord(2, "not_converged", 0.1 * r, 1.01 * c, 0.1 * n),
        _GoalRecord(3, "not_converged", 0.1 * r, 0.1 * c, 1.01 * n),
        _GoalRecord(4, "held", 1.01 * r, 0.1 * c, 0.1 * n),
        _GoalRecord(5, "refused", None, None, None),
    ]
    assert [WithinGoal(x) for x in records] == [
        True,
        True,
        False,
        False,
        False,
        None,
    ]
    stats = SweepStats(records)
    assert stats["within_goal"] == 2
    assert stats["within_goal_rate"] == pytest.approx(2 / 5)
    assert stats["success_rate"] == pytest.approx(1 / 5)
    WriteSweepSummary(tmp_path, records)
    summary_md = (tmp_path / "summary.md").read_text()
    assert (
        "6 tasks, 1 refused; of the 5 that ran, converged 1/5 (20%), final "
        "errors within 4 mm / 6 mm / 2 deg 2/5 (40%)." in summary_md
    )
    with open(tmp_path / "records.csv") as f:
        rows = list(csv.DictReader(f))
    assert [row["within_goal"] for row in rows] == [
        "True",
        "True",
        "False",
        "False",
        "False",
        "",
    ]


def test_progress_line_counts_outcomes_and_extrapolates_the_eta():
    now = [100.0]
    stream = io.StringIO()
    dut = SweepProgress(10, stream, clock=lambda: now[0])
    assert dut.Eta() is None
    dut.Add("converged", kept=True)  # from an earlier run: no pace
    assert dut.Eta() is None
    for outcome in ("converged", "not_converged", "refused"):
        now[0] += 4.0
        dut.Add(outcome)
    # 3 tasks in 12 s, 6 to go.
    assert dut.Eta() == pytest.approx(24.0)
    assert dut.Line() == (
        "sweep [########............] 4/10  converged 2/3 (67%)  refused 1"
        "  crashed 0  eta 24s"
    )
    dut.Draw()
    assert stream.getvalue() == dut.Line() + "\n"  # not a terminal

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    tty = Terminal()
    dut = SweepProgress(2, tty)
    dut.Add("crashed")
    dut.Draw()
    dut.Close()
    assert tty.getvalue().startswith("\rsweep [##########..........] 1/2")
    assert tty.getvalue().endswith("\n")
    assert [FormatDuration(s) for s in (None, 9.4, 252, 3900)] == [
        "?",
        "9s",
        "4m12s",
        "1h05m",
    ]


def _Parse(argv):
    parser = argparse.ArgumentParser()
    AddSweepArguments(parser)
    return parser.parse_args(argv)


def test_command_line_helpers_run_a_sweep_and_report(tmp_path, capsys):
    args = _Parse(["spec.yaml", "--output", "d", "--workers", "3"])
    assert (args.spec, args.output, args.workers) == ("spec.yaml", "d", 3)
    assert args.scheduler is None and not args.resume
    for bad in (
        ["s", "--output", "d", "--workers", "2", "--scheduler", "tcp://x:1"],
        ["s", "--output", "d", "--workers", "0"],
        ["s"],
    ):
        with pytest.raises(SystemExit):
            _Parse(bad)
    # Every task refused at sampling: the sweep needs no workers.
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "num_tasks: 2\nvary:\n  rod.radius: 0.3\n  controller.coupling: paper\n"
    )
    out = tmp_path / "out"
    args = _Parse([str(spec), "--output", str(out), "--quiet"])
    assert RunSweepCommand(args) == 0
    text = capsys.readouterr().out
    assert "2 tasks (0 run now), coupling paper:" in text
    assert "refused 2" in text
    # The summary table, plain text (nothing ran: no numbers).
    assert re.search(r"\ntrue-shape error \[mm\] +ran +0 +- +-\n", text), text
    assert "records.csv" in text
    # Records in the way: a ShapeServoError, for the CLI's exit code 2.
    with pytest.raises(ShapeServoError, match="pass --resume"):
        RunSweepCommand(args)
    args.resume = True
    assert RunSweepCommand(args) == 0


def test_command_returns_130_after_ctrl_c(tmp_path, capsys, default_sigint):
    # Many tasks, all refused at sampling (quick, no workers); Ctrl-C comes
    # once the first record is written.
    spec = tmp_path / "spec.yaml"
    spec.write_text("num_tasks: 100000\nvary:\n  rod.radius: 0.3\n")
    out = tmp_path / "out"
    watcher = _InterruptAfter(out, 1)
    args = _Parse([str(spec), "--output", str(out), "--quiet"])
    assert RunSweepCommand(args) == EXIT_INTERRUPTED == 130
    watcher.join()
    assert "rerun with --resume" in capsys.readouterr().err
    records = list(out.glob("task_*/record.json"))
    assert 1 <= len(records) < 100000
    with open(out / "records.csv") as f:
        assert len(list(csv.DictReader(f))) == len(records)


def test_task_pools_refuse_bad_requests(monkeypatch):
    with pytest.raises(SweepExecutorError, match="not both"):
        MakeTaskPool(workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(SweepExecutorError, match="must be >= 1"):
        MakeTaskPool(workers=0)
    # As if the [cluster] extra were not installed.
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(
        SweepExecutorError, match=r"drake_shapeservo\[cluster\]"
    ):
        MakeTaskPool(scheduler="tcp://127.0.0.1:1")


def test_scenario_name_is_the_first_line_of_a_task_file():
    assert ScenarioName("paper_bend_task_0007:\n  seed: 1\n") == (
        "paper_bend_task_0007"
    )
    # Other layouts are read as YAML; none or two scenarios give "".
    assert ScenarioName("# a comment\nmy_cell:\n  seed: 1\n") == "my_cell"
    assert ScenarioName("{a: {seed: 1}}") == "a"
    assert ScenarioName("# a\na: {seed: 1}\nb: {seed: 2}\n") == ""
