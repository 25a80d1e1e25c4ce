"""Sampling task k of a sweep: a plain deterministic scenario from (seed, k).

Each sampled quantity (a ``vary`` or ``poses`` key, ``start_grasp``,
``target_grasp``, the scenario's own noise seed) has its own Drake
``RandomGenerator``, seeded with :func:`TaskSeed` of (spec seed, k, key).
Task k therefore depends on the spec's seed and k only, never on the other
tasks, and adding a key to a spec leaves the values of the others as they
were (the same rods, with a fault added, say).

A task's scenario is written as YAML (``yaml_dump_typed``, every field
explicit), keyed by the task's name, so ``drake-shapeservo simulate
--scenario-file task_0007/scenario.yaml`` reruns it. :func:`TaskHash` of
that text, the code version and the task function identifies a task's
record.
"""

import copy
import dataclasses as dc
import hashlib
import importlib.metadata
import json

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform

import drake_shapeservo
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ik import Ur3GraspIk
from drake_shapeservo.scenario import Scenario, ValidateScenario
from drake_shapeservo.sweep.spec import (
    ResolveFieldPath,
    ScalarDistribution,
    SweepSpec,
)

SCENARIO_SEED_KEY = "seed"
"""Key of the scenario's noise seed in TaskSeed (overridden by a ``vary``
entry for ``seed``)."""


@dc.dataclass(frozen=True)
class SweepTask:
    """One sampled task.

    Attributes:
      index: k, 0-based.
      name: the scenario's name, ``{base}_task_{k:04d}``.
      parameters: the sampled values, JSON-ready: ``vary`` keys -> number,
        bool or list; ``poses`` keys, ``start_grasp`` and ``target_grasp``
        -> {``translation`` (m), ``rpy_deg``} as sampled (the grasps in the
        frame their ``base_frame`` names), the grasps also with
        ``distance_m`` and ``angle_deg`` from their reference grasp (the
        base grasp for the start, the start for the target).
      scenario_yaml: the deterministic scenario, or None when sampling
        refused the task.
      refusal: why the task was refused at sampling (an unreachable grasp,
        a sampled value the scenario rejects), else None.
      refusal_type: the refusing error's class name, else None.
    """

    index: int
    name: str
    parameters: dict
    scenario_yaml: str | None
    refusal: str | None = None
    refusal_type: str | None = None


def TaskSeed(seed: int, index: int, key: str) -> int:
    """The RandomGenerator seed of one sampled key of task ``index``.

    The first 4 bytes (big-endian) of SHA-256 of ``"{seed}/{index}/{key}"``:
    a 32-bit seed (Drake's generator is a 32-bit Mersenne twister) that is
    the same on every machine and Python version.
    """
    digest = hashlib.sha256(f"{seed}/{index}/{key}".encode()).digest()
    return int.from_bytes(digest[:4], "big")


def CodeVersion() -> str:
    """The versions that decide what a task computes (part of TaskHash)."""
    try:
        drake = importlib.metadata.version("drake")
    except importlib.metadata.PackageNotFoundError:
        drake = "unknown"
    return f"drake_shapeservo {drake_shapeservo.__version__}; drake {drake}"


def TaskHash(task: SweepTask, *, code_version: str, task_fn_id: str) -> str:
    """SHA-256 (hex) of what a task's record depends on.

    That is the deterministic scenario YAML (or, for a task refused at
    sampling, its parameters and reason), the code version and the task
    function's identity.
    """
    if task.scenario_yaml is not None:
        what = task.scenario_yaml
    else:
        what = json.dumps([task.parameters, task.refusal], sort_keys=True)
    text = f"{what}\n{code_version}\n{task_fn_id}\n"
    return hashlib.sha256(text.encode()).hexdigest()


class TaskSampler:
    """Samples the tasks of one spec over its base scenario.

    Args:
      spec: a checked spec (LoadSweepSpec).
      base: its base scenario.
    """

    def __init__(self, spec: SweepSpec, base: Scenario):
        self._spec = spec
        self._base = base
        self._fields = {
            key: ResolveFieldPath(base, key, where="spec")
            for key in list(spec.vary) + list(spec.poses)
        }

    def Sample(self, index: int) -> SweepTask:
        """Task ``index``: its scenario, or the reason it was refused."""
        name = f"{self._base.name}_task_{index:04d}"
        scenario = copy.deepcopy(self._base)
        scenario.name = name
        scenario.seed = TaskSeed(self._spec.seed, index, SCENARIO_SEED_KEY)
        parameters = {}
        try:
            for key, value in self._spec.vary.items():
                parameters[key] = self._SampleValue(index, key, value)
                _SetField(scenario, key, parameters[key])
            for key, value in self._spec.poses.items():
                X = value.Sample(self._Generator(index, key))
                parameters[key] = _PoseParameters(X)
                _SetField(scenario, key, Transform(X))
            self._SampleGrasps(index, scenario, parameters)
            ValidateScenario(scenario)
        except ShapeServoError as e:
            return SweepTask(
                index=index,
                name=name,
                parameters=parameters,
                scenario_yaml=None,
                refusal=str(e),
                refusal_type=type(e).__name__,
            )
        return SweepTask(
            index=index,
            name=name,
            parameters=parameters,
            scenario_yaml=yaml_dump_typed(scenario, child_name=name),
        )

    def _Generator(self, index: int, key: str) -> RandomGenerator:
        return RandomGenerator(TaskSeed(self._spec.seed, index, key))

    def _SampleValue(self, index: int, key: str, value: ScalarDistribution):
        field = self._fields[key]
        if isinstance(value, float):
            sample = value
        else:
            sample = value.Sample(self._Generator(index, key))
        if field.kind == "vector":
            return [float(v) for v in np.asarray(sample).reshape(-1)]
        if field.kind == "bool":
            return bool(round(float(sample)))
        if field.kind == "int":
            return int(round(float(sample)))
        return float(sample)

    def _SampleGrasps(self, index, scenario, parameters) -> None:
        spec = self._spec
        if spec.start_grasp is None and spec.target_grasp is None:
            return
        lo, hi = scenario.robot.JointLimits()
        ik = Ur3GraspIk(
            X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
            q_lower=lo,
            q_upper=hi,
        )
        q_base = np.asarray(self._base.robot.q0, dtype=float)
        X_WG0 = ik.CalcX_WG(q_base)
        X_WGs = X_WG0
        if spec.start_grasp is not None:
            X = spec.start_grasp.Sample(self._Generator(index, "start_grasp"))
            world = spec.start_grasp.base_frame == "world"
            X_WGs = X if world else X_WG0.multiply(X)
            parameters["start_grasp"] = _GraspParameters(X, X_WG0, X_WGs)
            scenario.robot.q0 = ik.Solve(X_WGs, q_seed=q_base).tolist()
        if spec.target_grasp is not None:
            X = spec.target_grasp.Sample(self._Generator(index, "target_grasp"))
            world = spec.target_grasp.base_frame == "world"
            X_WGt = X if world else X_WGs.multiply(X)
            parameters["target_grasp"] = _GraspParameters(X, X_WGs, X_WGt)
            q_start = np.asarray(scenario.robot.q0, dtype=float)
            scenario.target.kind = "taught"
            scenario.target.y_desired = []
            scenario.target.q_taught = ik.Solve(X_WGt, q_seed=q_start).tolist()


def _SetField(scenario: Scenario, key: str, value) -> None:
    *parents, leaf = key.split(".")
    owner = scenario
    for part in parents:
        owner = getattr(owner, part)
    setattr(owner, leaf, value)


def _PoseParameters(X: RigidTransform) -> dict:
    return {
        "translation": X.translation().tolist(),
        "rpy_deg": np.rad2deg(X.rotation().ToRollPitchYaw().vector()).tolist(),
    }


def _GraspParameters(X_sampled, X_WRef, X_WG) -> dict:
    X_RefG = X_WRef.InvertAndCompose(X_WG)
    return {
        **_PoseParameters(X_sampled),
        "distance_m": float(np.linalg.norm(X_RefG.translation())),
        "angle_deg": float(np.rad2deg(X_RefG.rotation().ToAngleAxis().angle())),
    }
