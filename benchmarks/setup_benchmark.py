"""A warm worker's set-up of each task, one checkout or two (issue 10).

Issue 10's goal: a warm worker reuses imports and parsed models, so a
task's set-up excluding the simulation is under 2 s (its 95th percentile).
This runs tasks K..K+N-1 of a sweep spec (default benchmarks/random-100.yaml,
all its tasks) in one warm Python process per checkout and prints the
median, p95 and max set-up time and the number of tasks over 2 s::

    python benchmarks/setup_benchmark.py [--spec SPEC] [--tasks K N]
        [--against DIR] [--workers W] [--chunk 10] [--json FILE]

What is timed is the sweep worker's own call, sweep.task.RunScenarioTask on
the task's scenario YAML (with the spec's options, sweep.runner's
DefaultTaskFunction), from its start to the moment it calls
SimulateClosedLoop: parsing the YAML, the target measurement, the closed
loop and its station, the start measurement, the target resolution and the
diagram build, everything a sweep's record counts as set-up plus the
parsing before it. The child replaces ``SimulateClosedLoop`` in the task
module (the name RunScenario calls) by a stop that raises a BaseException,
which RunScenarioTask's ``except Exception`` lets through: nothing of the
task is copied here, and a checkout whose task runs differently is timed
as it runs. A task refused at build (a ShapeServoError, RunScenarioTask's
``refused`` record) counts with its time to refusal and is also reported
apart; one that crashes is reported apart and left out. Sampling
(TaskSampler.Sample) is the sweep's parent's work, before any worker runs:
its time is reported on its own line, and a task refused there has no
worker set-up and is only counted.

Each process (``--child``) imports the closed loop and runs one warm-up
task, not counted: the first task after the range (or before it, or the
range's first when the range is the whole spec) that sampling does not
refuse. It then reads task indices on stdin and answers each with a JSON
line, so it stays warm between chunks.

``--against DIR`` times a second checkout (e.g. ``git worktree add
/tmp/old COMMIT``) in its own processes, run with cwd DIR and DIR first on
PYTHONPATH (the venv's editable install is after it), so it imports DIR's
package and samples with DIR's own code. The two take turns by chunks of
``--chunk`` tasks (ABBA order: this checkout, the other, the other, this
one, ...) so that both see the same machine load, and the ratios this/other
of the medians and p95s are printed. ``--workers W`` runs W processes of
each checkout at once, each taking the chunk's next task when it is free
(the way a W-worker sweep loads the machine); the statistics are over all
tasks. ``--json FILE`` writes every task's times. Progress goes to stderr.
"""

import argparse
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SPEC = ROOT / "benchmarks" / "random-100.yaml"
GOAL_S = 2.0
"""Issue 10's goal for a warm worker's set-up, s."""

BUILT = "built"
"""A task whose set-up ran to the simulation (the stop was reached)."""
SAMPLING_REFUSED = "refused_at_sampling"
"""A task TaskSampler refused: the sweep records it without a worker."""


class _SimulationReached(BaseException):
    """Raised by the child's stand-in for SimulateClosedLoop: the set-up is
    over. A BaseException, so RunScenarioTask does not record it."""


def _StopBeforeSimulating(*args, **kwargs):
    raise _SimulationReached(time.perf_counter())


# ---------------------------------------------------------------- the child


class _Child:
    """One warm worker process of one checkout (run with ``--child``)."""

    def __init__(self, spec_path: str):
        import drake_shapeservo
        import drake_shapeservo.sweep.task as task_module
        from drake_shapeservo.sweep.runner import DefaultTaskFunction
        from drake_shapeservo.sweep.sampling import TaskSampler
        from drake_shapeservo.sweep.spec import LoadSweepSpec

        if not hasattr(task_module, "SimulateClosedLoop"):
            raise SystemExit(
                f"{task_module.__file__} does not call SimulateClosedLoop by "
                "that name: this benchmark cannot stop its tasks before "
                "the simulation"
            )
        task_module.SimulateClosedLoop = _StopBeforeSimulating
        self.package = str(Path(drake_shapeservo.__file__).parent)
        spec, base = LoadSweepSpec(spec_path)
        self.num_tasks = spec.num_tasks
        self._sampler = TaskSampler(spec, base)
        self._task_fn = DefaultTaskFunction(spec)

    def Run(self, index: int) -> dict:
        """Samples task ``index`` and times its worker's set-up."""
        start = time.perf_counter()
        task = self._sampler.Sample(index)
        sampling = time.perf_counter() - start
        out = {
            "task": index,
            "sampling_s": sampling,
            "setup_s": None,
            "cpu_s": None,
            "status": SAMPLING_REFUSED,
            "reason": task.refusal,
            "pid": os.getpid(),
        }
        if task.scenario_yaml is None:
            return out
        cpu = time.process_time()
        start = time.perf_counter()
        try:
            record = self._task_fn(task.scenario_yaml)
        except _SimulationReached as stop:
            end = stop.args[0]
            out.update(status=BUILT, reason=None)
        else:
            end = time.perf_counter()
            out.update(status=record["outcome"], reason=record["reason"])
        out["setup_s"] = end - start
        out["cpu_s"] = time.process_time() - cpu
        return out

    def WarmUp(self, first: int, count: int) -> dict:
        """Runs the warm-up task (see the module docstring)."""
        outside = list(range(first + count, self.num_tasks))
        outside += list(range(first - 1, -1, -1))
        for index in outside + [first]:
            result = self.Run(index)
            if result["status"] != SAMPLING_REFUSED:
                return result
        return result


def _ChildMain(spec_path: str, first: int, count: int) -> int:
    # The protocol's lines go to the real stdout; whatever the library
    # prints (Python or C++) goes to stderr.
    protocol = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    start = time.perf_counter()
    child = _Child(spec_path)
    warm_up = child.WarmUp(first, count)
    ready = {
        "ready": True,
        "package": child.package,
        "num_tasks": child.num_tasks,
        "warm_up": warm_up,
        "start_s": time.perf_counter() - start,
    }
    protocol.write(json.dumps(ready) + "\n")
    for line in sys.stdin:
        if not line.strip():
            break
        protocol.write(json.dumps(child.Run(int(line))) + "\n")
    return 0


# --------------------------------------------------------------- the parent


class _Worker:
    """A child process of one checkout, driven over its stdin/stdout."""

    def __init__(self, checkout: Path, spec: str, first: int, count: int):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(checkout)] + [p for p in [env.get("PYTHONPATH")] if p]
        )
        env.setdefault("MPLBACKEND", "Agg")
        command = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            "--spec",
            spec,
            "--tasks",
            str(first),
            str(count),
        ]
        self._process = subprocess.Popen(
            command,
            cwd=checkout,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self.ready = None

    def _Read(self) -> dict:
        line = self._process.stdout.readline()
        if not line:
            code = self._process.wait()
            raise RuntimeError(
                f"a benchmark process ended (exit code {code}); its "
                "stderr above says why"
            )
        return json.loads(line)

    def WaitReady(self) -> dict:
        self.ready = self._Read()
        return self.ready

    def Run(self, index: int) -> dict:
        self._process.stdin.write(f"{index}\n")
        self._process.stdin.flush()
        return self._Read()

    def Close(self) -> None:
        if self._process.poll() is None:
            self._process.stdin.close()
            self._process.wait(timeout=60)


def _RunChunk(workers: list, chunk: list, on_result) -> None:
    """Runs a chunk's tasks on the workers at once, each taking the next
    task when it is free."""
    todo = queue.SimpleQueue()
    for index in chunk:
        todo.put(index)
    errors = []

    def Serve(worker):
        try:
            while True:
                try:
                    index = todo.get_nowait()
                except queue.Empty:
                    return
                on_result(worker.Run(index))
        except Exception as e:  # noqa: BLE001 (re-raised below)
            errors.append(e)

    threads = [threading.Thread(target=Serve, args=(w,)) for w in workers]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if errors:
        raise errors[0]


def Turns(labels: list, first: int, count: int, chunk: int) -> list:
    """[(label, task indices)] in the order the checkouts take turns: the
    tasks in chunks of ``chunk``, each chunk run by every checkout, the
    order reversed every other chunk (ABBA), so that a load that rises or
    falls through the run weighs on both alike."""
    indices = list(range(first, first + count))
    turns = []
    for turn, start in enumerate(range(0, count, chunk)):
        order = labels if turn % 2 == 0 else labels[::-1]
        turns += [(label, indices[start : start + chunk]) for label in order]
    return turns


def _Commit(checkout: Path) -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes)."""

    def Git(*arguments):
        return subprocess.run(
            ["git", "-C", str(checkout), *arguments],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    try:
        head = Git("rev-parse", "--short", "HEAD")
        status = Git("status", "--porcelain", "-uno")
    except (OSError, subprocess.CalledProcessError):
        return "?"
    return head + ("+dirty" if status else "")


def RunBenchmark(
    checkouts: dict,
    spec: str,
    first: int,
    count: int,
    *,
    workers: int = 1,
    chunk: int = 10,
    stream=None,
) -> dict:
    """Times tasks first..first+count-1 on each checkout.

    Args:
      checkouts: label -> checkout directory (the package's parent).
      spec: the sweep spec's path.
      first, count: the tasks.
      workers: processes per checkout running at once.
      chunk: tasks per checkout's turn.
      stream: where progress goes (default sys.stderr).

    Returns:
      label -> {``dir``, ``commit``, ``package``, ``warm_up``, ``tasks``
      (one dict per task: ``task``, ``sampling_s``, ``setup_s``,
      ``cpu_s``, ``status``, ``reason``, ``pid``)}.
    """
    stream = sys.stderr if stream is None else stream
    groups = {
        label: [_Worker(Path(d), spec, first, count) for _ in range(workers)]
        for label, d in checkouts.items()
    }
    results = {}
    try:
        for label, group in groups.items():
            for worker in group:
                worker.WaitReady()
            ready = group[0].ready
            results[label] = {
                "dir": str(checkouts[label]),
                "commit": _Commit(Path(checkouts[label])),
                "package": ready["package"],
                "warm_up": [w.ready["warm_up"] for w in group],
                "start_s": [w.ready["start_s"] for w in group],
                "tasks": [],
            }
            num_tasks = ready["num_tasks"]
            if not 0 <= first < first + count <= num_tasks:
                raise SystemExit(
                    f"--tasks {first} {count}: the spec has tasks 0 to "
                    f"{num_tasks - 1}"
                )
        lock = threading.Lock()
        for label, tasks in Turns(list(groups), first, count, chunk):

            def Keep(result, label=label):
                with lock:
                    done = results[label]["tasks"]
                    done.append(result)
                    setup = result["setup_s"]
                    took = "-" if setup is None else f"{setup:.2f} s"
                    print(
                        f"[{label}] task {len(done)} of {count} (index "
                        f"{result['task']}): {took} {result['status']}",
                        file=stream,
                        flush=True,
                    )

            _RunChunk(groups[label], tasks, Keep)
    finally:
        for group in groups.values():
            for worker in group:
                worker.Close()
    for entry in results.values():
        entry["tasks"].sort(key=lambda r: r["task"])
    return results


def Statistics(times: list) -> dict | None:
    """median, p95 (linear interpolation), max, s, and the number over
    GOAL_S of some set-up times; None for no times."""
    import numpy as np

    if not times:
        return None
    t = np.asarray(times, dtype=float)
    return {
        "n": int(t.size),
        "median": float(np.median(t)),
        "p95": float(np.percentile(t, 95)),
        "max": float(t.max()),
        "over_goal": int(np.sum(t > GOAL_S)),
    }


def Summarise(tasks: list) -> dict:
    """The statistics of one checkout's tasks: ``all`` (every task a worker
    ran, refused at build with its time to refusal), ``built``,
    ``refused`` (at build), ``sampling`` (every task's sampling time) and
    the indices of tasks ``refused_at_sampling`` and ``crashed``."""
    ran = [r for r in tasks if r["status"] in (BUILT, "refused")]
    return {
        "all": Statistics([r["setup_s"] for r in ran]),
        "built": Statistics(
            [r["setup_s"] for r in ran if r["status"] == BUILT]
        ),
        "refused": Statistics(
            [r["setup_s"] for r in ran if r["status"] == "refused"]
        ),
        "sampling": Statistics([r["sampling_s"] for r in tasks]),
        "cpu_median_s": (
            Statistics([r["cpu_s"] for r in ran])["median"] if ran else None
        ),
        "refused_at_sampling": [
            r["task"] for r in tasks if r["status"] == SAMPLING_REFUSED
        ],
        "crashed": [
            r["task"]
            for r in tasks
            if r["status"] not in (BUILT, "refused", SAMPLING_REFUSED)
        ],
    }


def _Row(label: str, stats: dict | None) -> str:
    if stats is None:
        return f"  {label:<26} {'(none)':>5}"
    return (
        f"  {label:<26} {stats['n']:5d} {stats['median']:8.2f} "
        f"{stats['p95']:8.2f} {stats['max']:8.2f} {stats['over_goal']:7d}"
    )


def Report(results: dict, summaries: dict) -> str:
    """The printed table: per checkout its statistics, then the ratios of
    the first checkout's medians and p95s (and median CPU time) over the
    second's."""
    lines = []
    for label, entry in results.items():
        summary = summaries[label]
        cpu = summary["cpu_median_s"]
        lines += [
            f"{label}: {entry['dir']} at {entry['commit']} (package "
            f"{entry['package']}); median CPU s of a set-up "
            + ("-" if cpu is None else f"{cpu:.2f}"),
            f"  {'set-up wall s':<26} {'tasks':>5} {'median':>8} "
            f"{'p95':>8} {'max':>8} {'> 2 s':>7}",
            _Row("all (refused included)", summary["all"]),
            _Row("built (to the simulation)", summary["built"]),
            _Row("refused at build", summary["refused"]),
            _Row("sampling (the parent's)", summary["sampling"]),
        ]
        for key in ("refused_at_sampling", "crashed"):
            if summary[key]:
                lines.append(f"  {key}: tasks {summary[key]}")
        refused = [r for r in entry["tasks"] if r["status"] == "refused"]
        for r in refused:
            lines.append(
                f"  refused task {r['task']} ({r['setup_s']:.2f} s): "
                f"{(r['reason'] or '')[:100]}"
            )
    labels = list(results)
    if len(labels) == 2:
        new, old = (summaries[label]["all"] for label in labels)
        if new and old:
            cpu_new, cpu_old = (summaries[k]["cpu_median_s"] for k in labels)
            lines.append(
                f"ratio {labels[0]}/{labels[1]} (all tasks): median "
                f"{new['median'] / old['median']:.2f}, p95 "
                f"{new['p95'] / old['p95']:.2f}; of the median CPU s "
                f"{cpu_new / cpu_old:.2f} (less swayed by other load)"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=str(DEFAULT_SPEC))
    parser.add_argument(
        "--tasks",
        type=int,
        nargs=2,
        metavar=("K", "N"),
        default=None,
        help="tasks K..K+N-1 (default: all of the spec's)",
    )
    parser.add_argument("--against", type=Path, default=None)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--chunk", type=int, default=10)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    spec = str(Path(args.spec).resolve())
    if args.tasks is None:
        from pydrake.common.yaml import yaml_load

        args.tasks = [0, int(yaml_load(filename=spec)["num_tasks"])]
    first, count = args.tasks
    if args.child:
        return _ChildMain(spec, first, count)
    if count < 1 or args.workers < 1 or args.chunk < 1:
        parser.error("N, --workers and --chunk must be at least 1")
    checkouts = {"this": ROOT}
    if args.against is not None:
        checkouts["against"] = args.against.resolve()
    load_before = os.getloadavg()
    start = time.perf_counter()
    results = RunBenchmark(
        checkouts,
        spec,
        first,
        count,
        workers=args.workers,
        chunk=args.chunk,
    )
    wall = time.perf_counter() - start
    summaries = {k: Summarise(v["tasks"]) for k, v in results.items()}
    print(
        f"setup benchmark: {Path(spec).name} tasks {first} to "
        f"{first + count - 1}, {args.workers} process(es) per checkout, "
        f"chunks of {args.chunk}; {wall:.0f} s in all; load average "
        f"before {', '.join(f'{x:.2f}' for x in load_before)}, after "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(Report(results, summaries))
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "spec": spec,
                    "tasks": [first, count],
                    "workers": args.workers,
                    "wall_s": wall,
                    "checkouts": results,
                    "statistics": summaries,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
