"""Sweeps: hundreds of randomised tasks, on one machine or a Dask cluster.

``RunSweep(spec, output_dir)`` (or ``drake-shapeservo sweep SPEC --output
DIR``) samples the tasks of a spec, runs each one's closed loop on a pool
of worker processes (or on a Dask cluster, ``scheduler=ADDRESS``), writes
each task's record the moment it ends, and summarises them: a CSV table,
the failures by reason, and figures of the success rate against each
sampled parameter and of the final errors' distributions.

The spec
--------
A spec is a scenario with distributions, in Drake's stochastic schema
(``pydrake.common.schema``: ``!Uniform``, ``!Gaussian``,
``!UniformDiscrete``, ``!Deterministic``, ``!UniformVector``,
``!GaussianVector``, ``!DeterministicVector``, and ``Transform`` with
random translation and rotation, e.g. ``rotation: !Rpy {deg:
!UniformVector {...}}`` or ``!Uniform {}`` for a uniformly random
rotation). It is loaded with ``yaml_load_typed`` (``spec.SweepSpec``)::

    base_scenario: paper_bend        # from models/scenarios.yaml
    # scenarios_file: my_cell.yaml   # or a file of your own
    num_tasks: 20
    seed: 1
    vary:                            # dotted scenario field -> value
      duration: 20.0                 # a plain number: fixed in every task
      rod.length: !Uniform {min: 0.35, max: 0.7}
      rod.radius: !Uniform {min: 0.004, max: 0.012}
      rod.youngs_modulus: !Uniform {min: 3.0e7, max: 5.0e8}
      camera.config.noise_enabled: !UniformDiscrete {values: [0, 1]}
      camera.look_from: !UniformVector
        min: [-0.30, 0.85, 0.00]
        max: [-0.10, 1.00, 0.15]
    poses:                           # Transform fields, world frame
      X_WF:
        translation: !UniformVector
          min: [-0.378, 0.29, -0.01]
          max: [-0.358, 0.31, 0.01]
        rotation: !Rpy {deg: [0.0, 180.0, 0.0]}
    start_grasp:                     # X_G0Gs: from the base's grasp G0
      translation: !UniformVector {min: [-0.01, -0.01, -0.01],
                                   max: [0.01, 0.01, 0.01]}
    target_grasp:                    # X_GsGt: from the start grasp Gs
      translation: !UniformVector {min: [-0.05, -0.05, -0.05],
                                   max: [0.05, 0.05, 0.05]}
      rotation: !Rpy
        deg: !UniformVector {min: [-20, -20, -20], max: [20, 20, 20]}

``vary`` takes any number, bool or list-of-numbers field of
``drake_shapeservo.scenario.Scenario`` by its dotted path (unknown paths
and distributions of the wrong kind are errors naming the key), so a field
a later scenario gains (a fault's parameter, say) is swept without a change
here; a string field takes a plain string, the same in every task (e.g.
``controller.coupling: paper``, the paper's decoupled Jacobian in place of
the exact one, ``full``: ``benchmarks/random-100-paper.yaml``). With
``stop_when_converged_for: 3.0`` each task's simulation ends once it has
been converged for 3 s (closed_loop.SimulateClosedLoop's early stop), with
the convergence time and outcome of the full run.

Grasp poses are solved to ``robot.q0`` and a taught target's
``q_taught`` by inverse kinematics (``robot.ik.Ur3GraspIk``, the IK of
the scenario's pose keys); see ``spec.SweepSpec`` for the frames.

What depends on other sampled values has sections of its own (see
``spec``): ``clamp`` places X_WF from the start grasp in units of the
sampled rod length, so that rods of any length rest as the same U;
``camera_cap`` puts the camera on a spherical cap around the rod's middle,
looking at it; ``rod_limits`` damps every rod with one time constant and
draws a rod again while it needs more than a given moment to bend; and
``draws`` says how often a rod or an unreachable grasp is drawn again
before its task is refused. ``benchmarks/random-100.yaml`` uses them all.

Tasks and records
-----------------
Task k is drawn from (seed, k) alone with Drake's ``RandomGenerator`` (one
generator per sampled key, seeded by ``sampling.TaskSeed``) and written as
a plain deterministic scenario, ``DIR/task_0007/scenario.yaml``, which
``drake-shapeservo simulate --scenario-file DIR/task_0007/scenario.yaml``
reruns. Its record, ``DIR/task_0007/record.json``, holds the outcome
(converged / not_converged / held / refused / crashed, ``task.OUTCOMES``)
with its reason, the controller's coupling, the final errors, for a taught
target the true-shape error (the largest distance between the rod's true
final centreline and its rest shape at the taught grasp,
``analysis.true_shape``), the convergence time, the time simulated (less
than the duration after an early stop), the wall times (set-up and
simulation), the real-time factor, the sampled parameters and
the task hash (of the scenario text and the code version), by which
``resume`` knows a record is still valid. Records are written atomically
as each task ends; a worker that dies has its task retried once, then
recorded ``crashed``; Ctrl-C keeps every finished record.

On a cluster
------------
Start a scheduler on one machine and workers on the others (each with
drake_shapeservo and the ``[cluster]`` extra installed, at the same
version: the task hash names it), one single-threaded worker process per
core, then point the sweep at the scheduler::

    dask scheduler                       # prints tcp://10.0.0.5:8786
    dask worker tcp://10.0.0.5:8786 --nworkers 8 --nthreads 1
    drake-shapeservo sweep SPEC --output DIR --scheduler tcp://10.0.0.5:8786

On a SLURM cluster, ``dask-jobqueue`` (``SLURMCluster``) starts the
workers as batch jobs; pass its ``scheduler_address``. Dask reruns a task
whose worker died up to ``distributed.scheduler.allowed-failures`` times
(default 3) before it reports the task's ``KilledWorker``; the sweep then
retries it once more before recording it ``crashed``.

Modules: ``spec`` (the schema and its checks), ``sampling`` (task k,
grasp poses solved by ``robot.ik``), ``task`` (one task in a worker,
and the adapter to the closed loop), ``executors`` (local pool, Dask),
``records`` (files), ``runner`` (RunSweep), ``progress``, ``summary``,
and the command line in :mod:`drake_shapeservo.cli.sweep`.
"""

from drake_shapeservo.sweep.executors import SweepExecutorError
from drake_shapeservo.sweep.runner import (
    RunSweep,
    SweepError,
    SweepResult,
)
from drake_shapeservo.sweep.sampling import (
    SweepTask,
    TaskHash,
    TaskSampler,
    TaskSeed,
)
from drake_shapeservo.sweep.spec import (
    LoadSweepSpec,
    SweepSpec,
    SweepSpecError,
)
from drake_shapeservo.sweep.summary import SweepSummary, WriteSweepSummary
from drake_shapeservo.sweep.task import (
    OUTCOMES,
    ClassifyRun,
    RunScenario,
    RunScenarioTask,
)

__all__ = [
    "OUTCOMES",
    "ClassifyRun",
    "LoadSweepSpec",
    "RunScenario",
    "RunScenarioTask",
    "RunSweep",
    "SweepError",
    "SweepExecutorError",
    "SweepResult",
    "SweepSpec",
    "SweepSpecError",
    "SweepSummary",
    "SweepTask",
    "TaskHash",
    "TaskSampler",
    "TaskSeed",
    "WriteSweepSummary",
]
