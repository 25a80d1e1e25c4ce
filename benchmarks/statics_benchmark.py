"""The rest-shape solves of a sweep's set-up: Newton against SLSQP (issue 10).

For each of the first ``--tasks`` tasks of a sweep spec (default
benchmarks/random-100.yaml, 100 tasks), sampled by the sweep's own
TaskSampler, solves the rest shapes its set-up solves: the rod held at the
grasp pose for robot.q0 and, where the target is taught, for q_taught,
between the clamp where it truly is (sim.faults.TrueClampPose) and the
grasp (sim.station.GraspPoseAt): the station's rest shape, and the holding
torques' (sim.holding_torque.CalcTrueHoldingTorques solves the same one).
Each rest shape is solved, interleaved (the order rotating from shape to
shape, so that the machine's load falls on all alike), by

- newton: ``SolveRodEquilibrium`` (Newton, falling back to SLSQP);
- slsqp: ``SolveRodEquilibrium(..., method="slsqp")``, the former solver
  in today's module (with its faster Hermite guess and stability check:
  slsqp against former measures those, newton against slsqp the solver);
- former: ``SolveRodEquilibrium`` of rod_statics.py at ``--baseline``
  (default 25a7546, the commit before Newton), read with ``git show``
  and imported beside today's (skipped with ``--baseline ''``);

and the benchmark prints each one's median, 95th percentile and largest
wall time, their ratios to newton's, the largest node distance between
newton's rest shape and each other's, how often newton fell back to
SLSQP, any shape where the solvers disagree on solving or refusing, and
the five shapes the slowest solver took longest on::

    nice python benchmarks/statics_benchmark.py [--spec SPEC] [--tasks 100]
                                                [--baseline COMMIT]

The tasks' sampling (which itself solves these rest shapes for the
holding torques, with today's solver) is timed apart and not counted.
About 1.5 minutes at the defaults on a loaded 2-core machine.
"""

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_SPEC = ROOT / "benchmarks" / "random-100.yaml"
DEFAULT_BASELINE = "25a7546"
STATICS_PATH = "drake_shapeservo/mechanics/rod_statics.py"


def RestShapeProblems(spec_path: Path, num_tasks: int):
    """[(label, rod, X_WF, X_WG, gravity)]: the start (and taught target)
    rest shapes of the spec's first num_tasks tasks, refused tasks left
    out; and the sampling's wall time [s]."""
    from drake_shapeservo.scenario import LoadScenarioFromString
    from drake_shapeservo.sim.faults import TrueClampPose
    from drake_shapeservo.sim.station import GraspPoseAt
    from drake_shapeservo.sweep.sampling import TaskSampler
    from drake_shapeservo.sweep.spec import LoadSweepSpec

    spec, base = LoadSweepSpec(spec_path)
    sampler = TaskSampler(spec, base)
    problems = []
    start = time.perf_counter()
    for k in range(min(num_tasks, spec.num_tasks)):
        task = sampler.Sample(k)
        if task.scenario_yaml is None:
            continue
        scenario = LoadScenarioFromString(task.scenario_yaml, task.name)
        poses = {"start": scenario.robot.q0}
        if scenario.target.kind == "taught" and scenario.target.q_taught:
            poses["target"] = scenario.target.q_taught
        for where, q in poses.items():
            problems.append(
                (
                    f"task {k} {where}",
                    scenario.rod,
                    TrueClampPose(scenario),
                    GraspPoseAt(scenario, np.asarray(q, dtype=float)),
                    scenario.gravity,
                )
            )
    return problems, time.perf_counter() - start


def FormerSolver(commit: str):
    """SolveRodEquilibrium of rod_statics.py at commit, imported under
    another name (its own imports are today's kinematics and stiffness,
    which the Newton change left alone)."""
    source = subprocess.run(
        ["git", "show", f"{commit}:{STATICS_PATH}"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    directory = Path(tempfile.mkdtemp(prefix="statics_benchmark_"))
    path = directory / "former_rod_statics.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("former_rod_statics", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SolveRodEquilibrium, module.RodEquilibriumError


def _Solve(solve, error_type, problem, **kwargs):
    """(wall time [s], solution or the refusal's text)."""
    _, rod, X_WF, X_WG, gravity = problem
    start = time.perf_counter()
    try:
        result = solve(rod, X_WF, X_WG, gravity=gravity, **kwargs)
    except error_type as e:
        result = str(e)
    return time.perf_counter() - start, result


def RunSolvers(problems, solvers):
    """{solver: ([times], [results])}, every problem solved by each solver
    in turn, the order rotating from problem to problem."""
    runs = {name: ([], []) for name in solvers}
    names = list(solvers)
    for i, problem in enumerate(problems):
        order = names[i % len(names) :] + names[: i % len(names)]
        for name in order:
            solve, error_type, kwargs = solvers[name]
            elapsed, result = _Solve(solve, error_type, problem, **kwargs)
            runs[name][0].append(elapsed)
            runs[name][1].append(result)
    return runs


def _Ms(values) -> str:
    v = 1e3 * np.asarray(values)
    return (
        f"median {np.median(v):7.1f}  p95 {np.percentile(v, 95):7.1f}  "
        f"max {v.max():7.1f} ms"
    )


def Report(problems, runs) -> None:
    newton_times, newton = runs["newton"]
    for name, (times, _) in runs.items():
        line = f"{name:7s} {_Ms(times)}"
        if name != "newton":
            median = np.median(times) / np.median(newton_times)
            p95 = np.percentile(times, 95) / np.percentile(newton_times, 95)
            line += f"  ({median:.1f}x newton's median, {p95:.1f}x its p95)"
        print(line)
    solved = [r for r in newton if not isinstance(r, str)]
    fallbacks = sum(r.solver != "newton" for r in solved)
    print(
        f"newton fell back to SLSQP on {fallbacks} of {len(solved)} solved "
        f"rest shapes; refused {len(newton) - len(solved)}"
    )
    for name, (_, results) in runs.items():
        if name == "newton":
            continue
        distances, disagreements = [], []
        for problem, a, b in zip(problems, newton, results, strict=True):
            if isinstance(a, str) or isinstance(b, str):
                if isinstance(a, str) != isinstance(b, str):
                    disagreements.append(problem[0])
                continue
            distances.append(
                np.linalg.norm(a.centerline - b.centerline, axis=1).max()
            )
        if distances:
            print(
                f"largest node distance newton - {name}: "
                f"{max(distances):.2e} m (median {np.median(distances):.1e})"
            )
        print(
            f"shapes solved by one of newton and {name} only: "
            f"{', '.join(disagreements) or 'none'}"
        )
    slowest = "slsqp" if "former" not in runs else "former"
    times = runs[slowest][0]
    print(f"the 5 slowest rest shapes of {slowest}:")
    for i in np.argsort(times)[::-1][:5]:
        rod = problems[i][1]
        print(
            f"  {problems[i][0]:18s} (L {rod.length:.2f} m, radius "
            f"{1e3 * rod.radius:.1f} mm, E {rod.youngs_modulus / 1e6:.0f} "
            f"MPa): {1e3 * times[i]:6.1f} ms, newton "
            f"{1e3 * newton_times[i]:5.1f} ms"
        )
    residuals = [r.relative_residual for r in solved]
    print(
        f"newton's relative residuals: largest {max(residuals):.1e}, "
        f"median {np.median(residuals):.1e}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, default=DEFAULT_SPEC)
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument(
        "--baseline",
        default=DEFAULT_BASELINE,
        help="commit of the former rod_statics.py ('' to skip it)",
    )
    args = parser.parse_args(argv)
    from drake_shapeservo.mechanics.rod_statics import (
        RodEquilibriumError,
        SolveRodEquilibrium,
    )

    solvers = {
        "newton": (SolveRodEquilibrium, RodEquilibriumError, {}),
        "slsqp": (
            SolveRodEquilibrium,
            RodEquilibriumError,
            {"method": "slsqp"},
        ),
    }
    if args.baseline:
        solvers["former"] = (*FormerSolver(args.baseline), {})
    problems, sampling = RestShapeProblems(args.spec, args.tasks)
    print(
        f"{len(problems)} rest shapes of the first {args.tasks} tasks of "
        f"{args.spec.name} (sampled in {sampling:.0f} s); load "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    start = time.perf_counter()
    runs = RunSolvers(problems, solvers)
    Report(problems, runs)
    print(
        f"solves took {time.perf_counter() - start:.0f} s; load "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
