"""Where one sweep task's wall time goes, cold and warm (issue 10).

Runs two tasks of a sweep spec (default benchmarks/random-100.yaml, tasks
0 and 1, shortened to ``--duration`` s) one after the other in a fresh
Python process, the way a sweep worker runs them (sweep.task's
RunScenarioTask), and prints per phase the wall time of the first (cold:
the process imports everything, nothing is cached) and of the second task
(warm: a worker's second task)::

    python benchmarks/task_breakdown.py [--spec SPEC] [--tasks 0 1]
                                        [--duration 2.0]

Phases, timed by wrapping the project's functions in the child process
(so nothing is sampled and nothing in the library changes):

- imports: ``import drake_shapeservo.sweep.task`` (the whole closed loop;
  a sweep's forkserver does it once before it forks its workers);
- scenario parsing: LoadScenarioFromString of the task's YAML;
- target measurement: targets.MeasureShape at q_taught (a station built
  there: models parsed, the rod's rest shape solved, the holding torques
  checked; frames rendered and fitted);
- the loop's station: sim.station.MakeSimulatedStation at q0, built once
  (closed_loop.BuildClosedLoop): the start is measured on it and the loop
  runs it;
- start measurement: targets.MeasureShape at q0 on that station;
- target resolution: targets.ResolveTarget, for a target that is not
  taught (checked against the start's arc model; a taught one is measured
  above);
- diagram build: diagram.BuildShapeServoDiagram (the loop around the
  station, the controller plants);
- simulation: closed_loop.SimulateClosedLoop; measuring: MeasureRun;
- rest of the task: the record, the log read, the true-shape error (and
  a centreline loop's start and target measurements, not timed apart);

and, inside those ("of which"): every rest-shape solve
(sim.rod.SolveRodEquilibrium), model parsing (robot.ur3.AddUr3 and the
station's scene models, sim.station._AddScene), controller plants
(robot.ur3.MakeUr3ControllerPlant), and station builds
(sim.station.MakeSimulatedStation), each with its number of calls.
"""

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SPEC = ROOT / "benchmarks" / "random-100.yaml"

# (label, module, attribute): a phase is wrapped in that module alone, where
# its call is made (_Instrument); a part in every module that holds it.
PHASES = (
    (
        "scenario parsing",
        "drake_shapeservo.sweep.task",
        "LoadScenarioFromString",
    ),
    ("target measurement", "drake_shapeservo.sweep.task", "MeasureShape"),
    (
        "the loop's station (q0)",
        "drake_shapeservo.closed_loop.build",
        "MakeSimulatedStation",
    ),
    (
        "start measurement",
        "drake_shapeservo.closed_loop.build",
        "MeasureShape",
    ),
    (
        "target resolution (not taught)",
        "drake_shapeservo.closed_loop.build",
        "ResolveTarget",
    ),
    (
        "diagram build",
        "drake_shapeservo.closed_loop.build",
        "BuildShapeServoDiagram",
    ),
    ("simulation", "drake_shapeservo.sweep.task", "SimulateClosedLoop"),
    ("measuring the run", "drake_shapeservo.sweep.task", "MeasureRun"),
)
PARTS = (
    ("station builds", "drake_shapeservo.sim.station", "MakeSimulatedStation"),
    ("rest-shape solves", "drake_shapeservo.sim.rod", "SolveRodEquilibrium"),
    ("UR3 model parsing", "drake_shapeservo.robot.ur3", "AddUr3"),
    (
        "scene models parsing",
        "drake_shapeservo.sim.station",
        "_AddScene",
    ),
    (
        "controller plants",
        "drake_shapeservo.robot.ur3",
        "MakeUr3ControllerPlant",
    ),
)


def _Instrument(
    module_name: str,
    attribute: str,
    label: str,
    totals: dict,
    *,
    everywhere: bool,
):
    """Replaces a function by a timing wrapper: in every loaded module of
    the project that holds it (its home and every ``from ... import``), or
    (``everywhere`` False) only in ``module_name``, where the phase's call
    is made, so that phases do not nest."""
    module = sys.modules[module_name]
    original = getattr(module, attribute)

    @functools.wraps(original)
    def Timed(*args, **kwargs):
        start, cpu = time.perf_counter(), time.process_time()
        try:
            return original(*args, **kwargs)
        finally:
            entry = totals.setdefault(label, [0.0, 0, 0.0])
            entry[0] += time.perf_counter() - start
            entry[1] += 1
            entry[2] += time.process_time() - cpu

    if not everywhere:
        setattr(module, attribute, Timed)
        return
    for name, other in list(sys.modules.items()):
        if not name.startswith("drake_shapeservo") or other is None:
            continue
        for key, value in list(vars(other).items()):
            if value is original:
                setattr(other, key, Timed)


def _Child(spec_path: str, tasks: list[int], duration: float) -> None:
    """Runs the tasks in this process; prints one JSON line per task."""
    start, cpu = time.perf_counter(), time.process_time()
    import drake_shapeservo.sweep.task as task_module  # noqa: F401

    imports = [time.perf_counter() - start, 1, time.process_time() - cpu]
    import importlib

    for _, module, _ in PHASES + PARTS:
        importlib.import_module(module)
    from drake_shapeservo.sweep.sampling import TaskSampler
    from drake_shapeservo.sweep.spec import LoadSweepSpec

    spec, base = LoadSweepSpec(spec_path)
    spec.vary["duration"] = float(duration)
    sampler = TaskSampler(spec, base)
    yamls = [sampler.Sample(k).scenario_yaml for k in tasks]
    totals = {}
    # Parts first: a phase then wraps a part's wrapper where both are the
    # same function (the loop's station build), and both count it.
    for label, module, attribute in PARTS:
        _Instrument(module, attribute, label, totals, everywhere=True)
    for label, module, attribute in PHASES:
        _Instrument(module, attribute, label, totals, everywhere=False)
    task_fn = task_module.RunScenarioTask
    for k, text in zip(tasks, yamls, strict=True):
        if text is None:
            raise SystemExit(f"task {k} is refused at sampling; pick another")
        totals.clear()
        begin, cpu = time.perf_counter(), time.process_time()
        record = task_fn(text)
        total = [time.perf_counter() - begin, 1, time.process_time() - cpu]
        print(
            json.dumps(
                {
                    "task": k,
                    "imports": imports,
                    "total": total,
                    "phases": dict(totals),
                    "outcome": record["outcome"],
                    "reason": record["reason"],
                    "record_wall": record["wall_time_s"],
                }
            ),
            flush=True,
        )
        imports = [0.0, 0, 0.0]


def _Row(label: str, cold: list, warm: list) -> str:
    """One line: wall s, CPU s and calls, cold then warm."""
    return (
        f"{label:<34} {cold[0]:7.2f} {cold[2]:6.2f} {cold[1]:5d}   "
        f"{warm[0]:7.2f} {warm[2]:6.2f} {warm[1]:5d}"
    )


def _Table(cold: dict, warm: dict) -> str:
    """The breakdown: each phase's wall and CPU time and calls."""
    none = [0.0, 0, 0.0]
    phases = [label for label, *_ in PHASES]
    lines = [
        f"{'':<34} {'--------- cold':>20}   {'--------- warm':>20}",
        f"{'phase':<34} {'wall s':>7} {'cpu s':>6} {'calls':>5}   "
        f"{'wall s':>7} {'cpu s':>6} {'calls':>5}",
        "-" * 78,
        _Row("imports", cold["imports"], warm["imports"]),
    ]
    for label in phases:
        lines.append(
            _Row(
                label,
                cold["phases"].get(label, none),
                warm["phases"].get(label, none),
            )
        )

    def Rest(run):
        wall = run["total"][0] - sum(
            run["phases"].get(k, none)[0] for k in phases
        )
        cpu = run["total"][2] - sum(
            run["phases"].get(k, none)[2] for k in phases
        )
        return [wall, 1, cpu]

    def SetUp(run):
        sim = run["phases"]["simulation"]
        return [
            run["imports"][0] + run["total"][0] - sim[0],
            1,
            run["imports"][2] + run["total"][2] - sim[2],
        ]

    lines.append(_Row("rest of the task", Rest(cold), Rest(warm)))
    lines.append(
        _Row("total (the task, no imports)", cold["total"], warm["total"])
    )
    lines.append(_Row("set-up excluding simulation", SetUp(cold), SetUp(warm)))
    for label, *_ in PARTS:
        lines.append(
            _Row(
                f"  of which {label}",
                cold["phases"].get(label, none),
                warm["phases"].get(label, none),
            )
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=str(DEFAULT_SPEC))
    parser.add_argument("--tasks", type=int, nargs=2, default=[0, 1])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _Child(args.spec, args.tasks, args.duration)
        return 0
    env = dict(
        os.environ,
        PYTHONPATH=f"{ROOT}{os.pathsep}" + os.environ.get("PYTHONPATH", ""),
    )
    env.setdefault("MPLBACKEND", "Agg")
    command = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        "--spec",
        args.spec,
        "--tasks",
        *map(str, args.tasks),
        "--duration",
        str(args.duration),
    ]
    result = subprocess.run(
        command, env=env, capture_output=True, text=True, cwd=ROOT
    )
    if result.returncode != 0:
        sys.stderr.write(result.stderr)
        return result.returncode
    runs = [
        json.loads(line)
        for line in result.stdout.splitlines()
        if line.startswith("{")
    ]
    cold, warm = runs
    print(
        f"task breakdown: {Path(args.spec).name} tasks {cold['task']} (cold: "
        f"a fresh process) then {warm['task']} (warm: the same process), "
        f"{args.duration:g} s simulated each; load average "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    for run in runs:
        print(f"  task {run['task']}: {run['outcome']} {run['reason'] or ''}")
    print(_Table(cold, warm))
    return 0


if __name__ == "__main__":
    sys.exit(main())
