"""Sweep throughput: tasks per hour with 1 and with 2 local workers (issue 10).

Runs one small fixed sweep (``--tasks`` short paper_bend variants: the rod
length drawn in [0.48, 0.52] m, ``--duration`` s each, every task its own
noise seed) twice in one process, through RunSweep's local process pool,
first with 1 worker and then with 2, and prints the wall time, the tasks per
hour and the ratio of the two (goal: 2 workers at least 1.8 times 1)::

    python benchmarks/sweep_benchmark.py [--tasks 4] [--duration 2.0]

The pool's forkserver (which preloads the closed loop, sweep.executors) is
started before the first timed sweep, so neither pays for it. The load
average before and after is printed: on a shared machine other processes
take cores from the workers, and the ratio says more than the rates.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = """\
base_scenario: paper_bend
num_tasks: {num_tasks}
seed: 5
vary:
  duration: {duration}
  rod.length: !Uniform {{min: 0.48, max: 0.52}}
"""


def _Load() -> str:
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def _WarmForkserver() -> None:
    """Starts the pool's forkserver (and its preload) before any timing."""
    from drake_shapeservo.sweep.executors import LocalPool

    pool = LocalPool(1)
    pool.Submit(os.getpid).result()
    pool.Close()


def RunOnce(spec: Path, out: Path, workers: int) -> tuple[float, list]:
    """One timed sweep; returns (wall s, records)."""
    from drake_shapeservo.sweep import RunSweep

    start = time.perf_counter()
    result = RunSweep(spec, out, workers=workers, progress=False)
    return time.perf_counter() - start, result.records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=4)
    parser.add_argument("--duration", type=float, default=2.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "bench.yaml"
        spec.write_text(
            SPEC.format(num_tasks=args.tasks, duration=args.duration)
        )
        _WarmForkserver()
        load_before = _Load()
        rows = []
        for workers in (1, 2):
            wall, records = RunOnce(spec, Path(tmp) / f"w{workers}", workers)
            outcomes = sorted({r["outcome"] for r in records})
            if "crashed" in outcomes or "refused" in outcomes:
                print(
                    f"{workers} workers: outcomes {outcomes}", file=sys.stderr
                )
                return 1
            setup = sum(r["wall_time_s"]["setup"] for r in records)
            sim = sum(r["wall_time_s"]["simulation"] for r in records)
            rows.append(
                (workers, wall, 3600.0 * len(records) / wall, setup, sim)
            )
        load_after = _Load()
    print(
        f"sweep benchmark: {args.tasks} paper_bend tasks of "
        f"{args.duration:g} s simulated; {os.cpu_count()} cores; load "
        f"average before {load_before}, after {load_after}"
    )
    print(
        f"{'workers':>7} {'wall s':>8} {'tasks/h':>8} {'ratio':>6} "
        f"{'set-up s':>9} {'sim s':>7}  (set-up, sim: summed over tasks)"
    )
    base = rows[0][2]
    for workers, wall, rate, setup, sim in rows:
        print(
            f"{workers:7d} {wall:8.1f} {rate:8.0f} {rate / base:6.2f} "
            f"{setup:9.1f} {sim:7.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
