"""RunSweep on a real Dask cluster: a LocalCluster with 2 worker processes.

The same code path as the local pool (RunSweep(..., scheduler=ADDRESS)),
with the cheap task functions of sweep_tasks.py; one task kills its Dask
worker process mid-task.
"""

import functools
import os
import time

import pytest
import sweep_tasks

from drake_shapeservo.sweep import LoadSweepSpec, RunSweep, TaskSampler
from drake_shapeservo.sweep.records import ReadRecord

distributed = pytest.importorskip("distributed")
dask = pytest.importorskip("dask")

SPEC = """
base_scenario: paper_bend
num_tasks: 5
seed: 11
vary:
  rod.length: !Uniform {min: 0.35, max: 0.65}
"""


@pytest.fixture(scope="module")
def cluster():
    # allowed-failures 0: Dask reports a task whose worker died at once (its
    # default reruns it 3 times first), so the sweep's own retry is tested.
    config = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with dask.config.set(config):
        with distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
        ) as cluster:
            yield cluster


def _WorkerPids(cluster) -> set[int]:
    # Right after a worker dies the scheduler may still list it until its
    # heartbeat lapses, and a broadcast to it fails: ask again until both
    # live workers answer.
    deadline = time.monotonic() + 60.0
    with distributed.Client(cluster.scheduler_address) as client:
        while True:
            client.wait_for_workers(2, timeout=60)
            try:
                pids = set(client.run(os.getpid).values())
            except (distributed.comm.CommClosedError, OSError):
                pids = set()
            if len(pids) == 2 or time.monotonic() > deadline:
                return pids
            time.sleep(0.5)


def test_a_dask_cluster_runs_the_sweep_and_retries_a_dead_workers_task(
    cluster, tmp_path
):
    spec = tmp_path / "spec.yaml"
    spec.write_text(SPEC)
    logs = tmp_path / "logs"
    logs.mkdir()
    # Task 2 kills its Dask worker process on its first run.
    task_fn = functools.partial(
        sweep_tasks.KillingTask, str(logs), (2,), (), ()
    )
    workers = _WorkerPids(cluster)
    result = RunSweep(
        spec,
        tmp_path / "out",
        scheduler=cluster.scheduler_address,
        task_fn=task_fn,
        progress=False,
    )
    # The nanny restarted the killed worker: a new process.
    workers_after = _WorkerPids(cluster)
    assert len(workers) == len(workers_after) == 2
    assert workers != workers_after
    records = [ReadRecord(tmp_path / "out", k) for k in range(5)]
    assert records == result.records
    spec_, base = LoadSweepSpec(spec)
    sampler = TaskSampler(spec_, base)
    for k, record in enumerate(records):
        task = sampler.Sample(k)
        assert (
            record["outcome"]
            == sweep_tasks.FakeTask(task.scenario_yaml)["outcome"]
        )
        assert record["parameters"] == task.parameters
        assert record["worker"]["pid"] in workers | workers_after
    assert records[2]["attempts"] == 2
    assert "KilledWorker" in records[2]["retried_after"]
    assert sweep_tasks.Runs(logs, 2) == 2
    assert (tmp_path / "out" / "records.csv").exists()
    assert result.summary.stats["counts"]["crashed"] == 0
