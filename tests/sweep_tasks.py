"""Cheap task functions for the sweep tests, run in real worker processes.

Kept apart from the test modules and free of heavy imports, so that a
worker (a Dask worker in particular, which imports the module a pickled
function comes from) starts in a moment. A task function takes a task's
scenario YAML and returns a record dict, as
drake_shapeservo.sweep.RunScenarioTask does.
"""

import os
import re
import signal
import time
from pathlib import Path


def TaskIndex(scenario_yaml: str) -> int:
    """k of a task's scenario (its name is ``{base}_task_{k:04d}``)."""
    name = scenario_yaml.splitlines()[0].rstrip(":")
    return int(name.rsplit("_", 1)[1])


def RodLength(scenario_yaml: str) -> float:
    """The task's ``rod.length``, read from the YAML text."""
    match = re.search(r"\n  rod:\n    length: (\S+)\n", scenario_yaml)
    return float(match.group(1))


def FakeTask(scenario_yaml: str) -> dict:
    """A record that depends on the rod length: short rods "converge"."""
    length = RodLength(scenario_yaml)
    converged = length < 0.5
    return {
        "outcome": "converged" if converged else "not_converged",
        "reason": None if converged else "did not converge within 1 s",
        "final_error": {
            "radius_m": 0.01 * length,
            "center_m": 0.02 * length,
            "normal_deg": 3.0 * length,
        },
        "true_shape_error_m": 0.005 * length,
        "convergence_time_s": 10.0 * length if converged else None,
        "wall_time_s": {"setup": 0.1, "simulation": 0.2, "total": 0.3},
        "worker": {"pid": os.getpid()},
    }


def _CountRun(log_dir: str, index: int) -> None:
    with open(Path(log_dir) / f"ran_{index}", "a") as f:
        f.write(f"{os.getpid()}\n")


def Runs(log_dir: str | Path, index: int) -> int:
    """How many times task ``index`` started under CountingTask/KillingTask."""
    path = Path(log_dir) / f"ran_{index}"
    return len(path.read_text().splitlines()) if path.exists() else 0


def CountingTask(log_dir: str, delay: float, scenario_yaml: str) -> dict:
    """FakeTask after ``delay`` s, counting the runs of each task."""
    index = TaskIndex(scenario_yaml)
    _CountRun(log_dir, index)
    time.sleep(delay)
    return FakeTask(scenario_yaml)


def KillingTask(
    log_dir: str,
    kill_once: tuple,
    kill_always: tuple,
    raise_in: tuple,
    scenario_yaml: str,
) -> dict:
    """Kills its own worker process (SIGKILL) mid-task for some tasks.

    Tasks in ``kill_once`` kill their worker on their first run only (a
    marker file remembers it), those in ``kill_always`` on every run; those
    in ``raise_in`` raise ZeroDivisionError (a bug in a task); the others
    return FakeTask's record.
    """
    index = TaskIndex(scenario_yaml)
    _CountRun(log_dir, index)
    time.sleep(0.2)
    if index in raise_in:
        raise ZeroDivisionError("division by zero in a task")
    kill = index in kill_always
    if index in kill_once:
        try:
            open(Path(log_dir) / f"killed_{index}", "x").close()
            kill = True
        except FileExistsError:
            pass
    if kill:
        os.kill(os.getpid(), signal.SIGKILL)
    return FakeTask(scenario_yaml)
