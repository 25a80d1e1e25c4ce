"""Where tasks run: a local process pool, or a Dask cluster.

Both are a ``concurrent.futures.Executor`` behind one small interface
(:class:`TaskPool`), so the sweep's loop (runner.py) is one code path:

- :class:`LocalPool`: a ``ProcessPoolExecutor`` of ``workers`` processes
  started by the ``forkserver`` method (no fork of a parent with threads;
  Python 3.14's default), the server preloading this package's task module
  so every worker, also one restarted after a crash, starts with the closed
  loop's imports done. Workers ignore SIGINT: Ctrl-C reaches the sweep,
  which stops them itself. A worker that dies breaks the whole pool
  (``BrokenProcessPool`` for every task in flight), so the pool cannot say
  whose task killed it: the sweep retries those tasks one at a time.
- :class:`DaskPool`: ``distributed.Client(address).get_executor()``, with
  ``distributed`` imported only here (the ``[cluster]`` extra). Dask
  reports a task whose worker died as ``KilledWorker``, after rerunning it
  up to the scheduler's ``distributed.scheduler.allowed-failures`` times
  (default 3); the sweep then retries it once more.
"""

import abc
import concurrent.futures as cf
import multiprocessing
import os
import signal
from concurrent.futures.process import BrokenProcessPool

from drake_shapeservo.common.errors import ShapeServoError

_PRELOAD = ["__main__", "drake_shapeservo.sweep.task"]
"""What the forkserver imports before it forks workers: the main module
(Python's default, so functions defined there unpickle) and the task
module with the whole closed loop."""


class SweepExecutorError(ShapeServoError, RuntimeError):
    """The sweep cannot get (or lost) the workers it was asked to use."""


class TaskPool(abc.ABC):
    """What the sweep needs from an executor.

    Attributes:
      lost_worker_errors: exceptions from ``future.result()`` that mean the
        worker died (its task is retried), not that the task raised.
      isolate_retries: whether a retried task must run alone, because the
        executor cannot attribute a death to one task.
    """

    lost_worker_errors: tuple = ()
    isolate_retries: bool = False

    @abc.abstractmethod
    def Capacity(self) -> int:
        """How many tasks to keep in flight."""

    @abc.abstractmethod
    def Submit(self, fn, *args) -> cf.Future:
        """Starts ``fn(*args)`` on a worker."""

    @abc.abstractmethod
    def Close(self) -> None:
        """Shuts down once every submitted task has ended."""

    @abc.abstractmethod
    def Stop(self) -> None:
        """Cancels what is queued and ends what runs (on Ctrl-C)."""


def _IgnoreSigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalPool(TaskPool):
    """A process pool on this machine (see the module docstring).

    Args:
      workers: number of worker processes, >= 1; None means os.cpu_count().
    """

    lost_worker_errors = (BrokenProcessPool,)
    isolate_retries = True

    def __init__(self, workers: int | None = None):
        workers = (os.cpu_count() or 1) if workers is None else int(workers)
        if workers < 1:
            raise SweepExecutorError(f"--workers must be >= 1; got {workers}.")
        self._workers = workers
        self._context = multiprocessing.get_context("forkserver")
        # Only takes effect when the forkserver starts, i.e. on the first
        # pool of this process.
        self._context.set_forkserver_preload(_PRELOAD)
        self._executor = self._NewExecutor()

    def _NewExecutor(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            max_workers=self._workers,
            mp_context=self._context,
            initializer=_IgnoreSigint,
        )

    def Capacity(self) -> int:
        # No more in flight than running: then every task a broken pool
        # fails was running, so it is a suspect, and none was only queued.
        return self._workers

    def Submit(self, fn, *args) -> cf.Future:
        try:
            return self._executor.submit(fn, *args)
        except BrokenProcessPool:
            # A worker died: the pool is unusable; start a fresh one.
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = self._NewExecutor()
            return self._executor.submit(fn, *args)

    def Close(self) -> None:
        self._executor.shutdown(wait=True)

    def Stop(self) -> None:
        executor = self._executor
        terminate = getattr(executor, "terminate_workers", None)
        if terminate is not None:  # Python >= 3.14
            terminate()
            return
        # Before 3.14 the pool has no public way to end running tasks; its
        # processes are read before shutdown() drops them.
        processes = list((getattr(executor, "_processes", None) or {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=5.0)


class DaskPool(TaskPool):
    """The workers of a Dask scheduler (see the module docstring).

    Args:
      address: the scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
      timeout: how long to try to reach it, s.

    Raises:
      SweepExecutorError: ``distributed`` is not installed, or the
        scheduler cannot be reached.
    """

    isolate_retries = False

    def __init__(self, address: str, *, timeout: float = 30.0):
        try:
            import distributed
        except ImportError as e:
            raise SweepExecutorError(
                f"--scheduler needs the 'distributed' package ({e}); install "
                "the cluster extra: pip install 'drake_shapeservo[cluster]'."
            ) from e
        self.lost_worker_errors = (distributed.KilledWorker,)
        try:
            self._client = distributed.Client(address, timeout=timeout)
        except (OSError, TimeoutError) as e:
            raise SweepExecutorError(
                f"cannot reach the Dask scheduler at '{address}' within "
                f"{timeout:g} s ({e}); start it with `dask scheduler` and "
                "pass the address it prints."
            ) from e
        # pure=False: a retried task is a new Dask task, not the failed one.
        self._executor = self._client.get_executor(pure=False)

    def Capacity(self) -> int:
        threads = sum(self._client.nthreads().values())
        # Twice the threads: workers never wait for the next task.
        return max(1, 2 * threads)

    def Submit(self, fn, *args) -> cf.Future:
        return self._executor.submit(fn, *args)

    def Close(self) -> None:
        self._executor.shutdown(wait=True)
        self._client.close()

    def Stop(self) -> None:
        self._executor.shutdown(wait=False)
        self._client.close()


def MakeTaskPool(
    *, workers: int | None = None, scheduler: str | None = None
) -> TaskPool:
    """A Dask pool when ``scheduler`` is given, else a local one.

    Raises:
      SweepExecutorError: both are given (the cluster decides the workers),
        or the pool cannot be made.
    """
    if scheduler:
        if workers is not None:
            raise SweepExecutorError(
                "give --workers or --scheduler, not both: a Dask cluster "
                "runs as many tasks at once as it has worker threads."
            )
        return DaskPool(scheduler)
    return LocalPool(workers)
