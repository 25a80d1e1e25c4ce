"""RunSweep: sample the tasks, run them on a pool, keep every record.

The loop keeps at most ``pool.Capacity()`` tasks in flight and writes each
record the moment its task ends (records.py). What can go wrong, and what
the sweep does:

- a task function raises (a bug): the task is recorded ``crashed`` with
  the traceback, at once (running it again would raise again);
- a worker dies (killed, out of memory; ``pool.lost_worker_errors``): the
  task is retried once, then recorded ``crashed`` with both errors. On a
  local pool, whose every task in flight fails when one worker dies, each
  of those tasks is retried alone, so the second failure is its own;
- Ctrl-C: the pool's workers are stopped, the finished records stay, the
  summary of those is written and KeyboardInterrupt propagates; a
  ``resume`` run does the rest.
"""

import concurrent.futures as cf
import dataclasses as dc
import functools
import sys
import traceback
from collections import deque
from pathlib import Path

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.sweep.executors import (
    MakeTaskPool,
    SweepExecutorError,
    TaskPool,
)
from drake_shapeservo.sweep.progress import SweepProgress
from drake_shapeservo.sweep.records import (
    SCENARIO_FILE,
    SPEC_FILE,
    HasRecords,
    ReadRecord,
    TaskDir,
    WriteAtomically,
    WriteRecord,
)
from drake_shapeservo.sweep.sampling import (
    CodeVersion,
    SweepTask,
    TaskHash,
    TaskSampler,
)
from drake_shapeservo.sweep.spec import LoadSweepSpec, SweepSpec
from drake_shapeservo.sweep.summary import SweepSummary, WriteSweepSummary
from drake_shapeservo.sweep.task import OUTCOMES, RunScenarioTask


class SweepError(ShapeServoError, RuntimeError):
    """A sweep cannot start as asked (e.g. it would overwrite records)."""


@dc.dataclass(frozen=True)
class SweepResult:
    """What a sweep left behind.

    Attributes:
      output_dir: the sweep's directory.
      records: one record per task, in task order.
      summary: the summary's numbers and files.
      num_run: how many tasks ran in this call (the rest were refused at
        sampling or kept from an earlier run).
    """

    output_dir: Path
    records: list
    summary: SweepSummary
    num_run: int


@dc.dataclass(frozen=True)
class _Job:
    task: SweepTask
    task_hash: str
    attempt: int = 1
    first_error: str | None = None


def RunSweep(
    spec_path: str | Path,
    output_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    task_fn=None,
    progress: bool = True,
    progress_stream=None,
    tasks=None,
) -> SweepResult:
    """Runs every task of a sweep spec and writes records and a summary.

    Args:
      spec_path: the sweep spec (YAML, see the package docstring).
      output_dir: where the task directories and the summary go.
      workers: local worker processes (default: os.cpu_count()).
      scheduler: a Dask scheduler's address; the tasks then run on its
        workers (needs the ``[cluster]`` extra).
      resume: keep the records whose task hash matches and run the rest;
        without it, a directory that holds records is refused.
      task_fn: what runs one task: a picklable callable from the task's
        scenario YAML to a record dict with an ``outcome`` (default
        RunScenarioTask, with the spec's ``stop_when_converged_for``; a
        task function given here is called as it is).
      progress: draw the progress line.
      progress_stream: where it goes (default stderr).
      tasks: if given, the indices of the tasks to run (each in [0,
        num_tasks), in any order, repeats ignored): only these are sampled,
        run and summarised, each as in the whole sweep (task k is drawn
        from (seed, k) alone), to rerun a few tasks of a large sweep.

    Returns:
      The records and the summary.

    Raises:
      SweepSpecError, ScenarioError: the spec or its base scenario.
      SweepError: records exist and ``resume`` is False, or ``tasks``
        names an index outside the spec's tasks.
      SweepExecutorError: the workers cannot be had (or were lost).
      KeyboardInterrupt: on Ctrl-C, after stopping the workers; the
        finished records and their summary are on disk.
    """
    spec, base = LoadSweepSpec(spec_path)
    indices = SelectTasks(spec.num_tasks, tasks)
    output_dir = Path(output_dir)
    if not resume and HasRecords(output_dir):
        raise SweepError(
            f"{output_dir} holds the records of an earlier sweep; pass "
            "--resume to continue it, or choose an empty directory."
        )
    task_fn = DefaultTaskFunction(spec) if task_fn is None else task_fn
    version = CodeVersion()
    fn_id = CallableId(task_fn)
    WriteAtomically(output_dir / SPEC_FILE, Path(spec_path).read_text())
    bar = SweepProgress(
        len(indices),
        (progress_stream or sys.stderr) if progress else None,
    )
    records = {}

    def Keep(record: dict, *, kept: bool = False) -> None:
        if not kept:
            WriteRecord(output_dir, record)
        records[record["task"]] = record
        bar.Add(record["outcome"], kept=kept)
        if not kept:  # a resumed sweep draws its kept records once
            bar.Draw()

    try:
        jobs = _SampleJobs(
            TaskSampler(spec, base),
            indices,
            output_dir,
            resume,
            version,
            fn_id,
            Keep,
        )
        bar.Draw()
        if jobs:
            _RunJobs(
                MakeTaskPool(workers=workers, scheduler=scheduler),
                jobs,
                task_fn,
                lambda job, result: Keep(_Record(job, result, version)),
            )
    except KeyboardInterrupt:
        _Summarise(output_dir, records, bar)
        raise
    summary = _Summarise(output_dir, records, bar)
    return SweepResult(
        output_dir=output_dir,
        records=[records[k] for k in sorted(records)],
        summary=summary,
        num_run=len(jobs),
    )


def SelectTasks(num_tasks: int, tasks=None) -> list[int]:
    """The sorted task indices a sweep runs: all ``num_tasks``, or those of
    ``tasks`` (see RunSweep).

    Raises:
      SweepError: ``tasks`` is empty or names an index outside [0,
        num_tasks).
    """
    if tasks is None:
        return list(range(num_tasks))
    indices = sorted({int(k) for k in tasks})
    outside = [k for k in indices if not 0 <= k < num_tasks]
    if not indices or outside:
        raise SweepError(
            f"tasks {outside or '(none)'}: the spec has tasks 0 to "
            f"{num_tasks - 1}; name at least one of them."
        )
    return indices


def _SampleJobs(sampler, indices, output_dir, resume, version, fn_id, keep):
    """Samples the tasks; keeps valid old records and refusals, returns
    the jobs to run."""
    jobs = []
    for index in indices:
        task = sampler.Sample(index)
        task_hash = TaskHash(task, code_version=version, task_fn_id=fn_id)
        if task.scenario_yaml is not None:
            path = TaskDir(output_dir, index) / SCENARIO_FILE
            WriteAtomically(path, task.scenario_yaml)
        old = ReadRecord(output_dir, index) if resume else None
        if old is not None and old.get("task_hash") == task_hash:
            keep(old, kept=True)
        elif task.scenario_yaml is None:
            keep(_RefusedAtSampling(task, task_hash, version))
        else:
            jobs.append(_Job(task, task_hash))
    return jobs


def DefaultTaskFunction(spec: SweepSpec):
    """RunScenarioTask with the spec's options bound (functools.partial,
    so that the task hash, by CallableId, names them): the early stop,
    ``stop_when_converged_for``."""
    if spec.stop_when_converged_for is None:
        return RunScenarioTask
    return functools.partial(
        RunScenarioTask, stop_when_converged_for=spec.stop_when_converged_for
    )


def CallableId(fn) -> str:
    """A task function's identity in the task hash (module and name)."""
    if isinstance(fn, functools.partial):
        return f"partial({CallableId(fn.func)}, {fn.args!r}, {fn.keywords!r})"
    name = getattr(fn, "__qualname__", type(fn).__qualname__)
    return f"{getattr(fn, '__module__', '?')}.{name}"


def _Summarise(output_dir, records, bar) -> SweepSummary:
    bar.Close()
    return WriteSweepSummary(output_dir, [records[k] for k in sorted(records)])


def _RunJobs(pool: TaskPool, jobs, task_fn, on_result):
    """Runs the jobs on the pool; calls on_result(job, result) per task."""
    fresh = deque(jobs)
    suspects = deque()
    in_flight = {}

    def Start(job: _Job) -> None:
        in_flight[pool.Submit(task_fn, job.task.scenario_yaml)] = job

    try:
        while fresh or suspects or in_flight:
            if suspects:
                # Retry alone where the pool cannot say whose task killed it.
                if not in_flight or not pool.isolate_retries:
                    Start(suspects.popleft())
            else:
                while fresh and len(in_flight) < pool.Capacity():
                    Start(fresh.popleft())
            done, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
            for future in done:
                job = in_flight.pop(future)
                result = _Outcome(future, job, pool)
                if result is None:
                    suspects.append(
                        dc.replace(
                            job,
                            attempt=2,
                            first_error=_ErrorText(future.exception()),
                        )
                    )
                else:
                    on_result(job, result)
    except BaseException:
        # Ctrl-C included: end the running tasks, keep what finished.
        pool.Stop()
        raise
    pool.Close()


def _Outcome(future: cf.Future, job: _Job, pool: TaskPool) -> dict | None:
    """The task's result dict, or None when its worker died the first time."""
    try:
        result = future.result()
    except cf.CancelledError as e:
        raise SweepExecutorError(
            f"task {job.task.index} was cancelled by the executor (the "
            "scheduler went away?); rerun with --resume."
        ) from e
    except pool.lost_worker_errors as e:
        if job.attempt == 1:
            return None
        return {
            "outcome": "crashed",
            "error_type": type(e).__name__,
            "reason": (
                "the worker died running this task, twice (first: "
                f"{job.first_error}; then: {_ErrorText(e)})"
            ),
        }
    except Exception as e:  # noqa: BLE001 (the task function raised)
        return {
            "outcome": "crashed",
            "error_type": type(e).__name__,
            "reason": _ErrorText(e),
            "traceback": "".join(traceback.format_exception(e)),
        }
    if not isinstance(result, dict) or result.get("outcome") not in OUTCOMES:
        return {
            "outcome": "crashed",
            "error_type": type(result).__name__,
            "reason": (
                "the task function returned no record with an outcome in "
                f"{OUTCOMES}: {str(result)[:200]}"
            ),
        }
    return result


def _ErrorText(e: BaseException) -> str:
    return " ".join(f"{type(e).__name__}: {e}".split())


def _Record(job: _Job, result: dict, version: str) -> dict:
    task = job.task
    identity = {
        "task": task.index,
        "name": task.name,
        "task_hash": job.task_hash,
        "code_version": version,
        "coupling": task.coupling,
    }
    # Identity first in the file, and the sweep's, whatever the task
    # function returned under those keys.
    return {
        **identity,
        "reason": None,
        "error_type": None,
        **result,
        **identity,
        "parameters": task.parameters,
        "attempts": job.attempt,
        "retried_after": job.first_error,
        "scenario_file": f"{TaskDir('.', task.index).name}/{SCENARIO_FILE}",
    }


def _RefusedAtSampling(task: SweepTask, task_hash: str, version: str):
    return {
        "task": task.index,
        "name": task.name,
        "task_hash": task_hash,
        "code_version": version,
        "coupling": task.coupling,
        "outcome": "refused",
        "reason": " ".join(task.refusal.split()),
        "error_type": task.refusal_type,
        "parameters": task.parameters,
        "attempts": 0,
        "retried_after": None,
        "scenario_file": None,
    }
