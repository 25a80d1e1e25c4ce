"""Sampling task k of a sweep: a plain deterministic scenario from (seed, k).

Each sampled quantity (a ``vary`` or ``poses`` key, ``start_grasp``,
``target_grasp``, ``clamp``, ``camera_cap``, the scenario's own noise seed)
has its own Drake ``RandomGenerator``, seeded with :func:`TaskSeed` of
(spec seed, k, key).
Task k therefore depends on the spec's seed and k only, never on the other
tasks, and adding a key to a spec leaves the values of the others as they
were (the same rods, with a fault added, say).

A task's scenario is written as YAML (``yaml_dump_typed``, every field
explicit), keyed by the task's name, so ``drake-shapeservo simulate
--scenario-file task_0007/scenario.yaml`` reruns it. :func:`TaskHash` of
that text, the code version and the task function identifies a task's
record.

Order within a task: the ``vary`` keys, the ``poses``, then the rod
(drawn again while beyond ``rod_limits``), the start grasp, the clamp
(from the start grasp and the sampled rod length), the target grasp and
the camera (around the rod between clamp and start grasp); with
``holding``, the rod and these placements again, continuing their
generators, while the UR3 cannot hold the task's start or target.
"""

import copy
import dataclasses as dc
import hashlib
import importlib.metadata
import json
import math

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.schema import Transform, Uniform
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

import drake_shapeservo
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ik import Ur3GraspIk, Ur3IkError
from drake_shapeservo.robot.ur3 import UR3_JOINT_EFFORT_LIMITS, UR3_JOINT_NAMES
from drake_shapeservo.scenario import RodConfig, Scenario, ValidateScenario
from drake_shapeservo.sim.holding_torque import (
    CalcTrueHoldingTorques,
    HoldingTorqueError,
)
from drake_shapeservo.sweep.spec import (
    CameraCap,
    ClampPlacement,
    ResolveFieldPath,
    SweepSpec,
    SweepSpecError,
)


class RodBeyondLimitsError(ShapeServoError, ValueError):
    """No rod drawn for a task was within the spec's rod_limits."""


class GraspUnreachableError(ShapeServoError, ValueError):
    """None of a task's grasp draws was reachable by the UR3."""


_ELBOW = UR3_JOINT_NAMES.index("elbow_joint")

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
      coupling: the task's ``controller.coupling`` ("full", the exact
        Jacobian, or "paper"), sampled or the base scenario's, for the
        records and the summary.
    """

    index: int
    name: str
    parameters: dict
    scenario_yaml: str | None
    refusal: str | None = None
    refusal_type: str | None = None
    coupling: str = ""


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
            generators = {}
            for key, value in self._spec.vary.items():
                generators[key] = self._Generator(index, key)
                parameters[key] = self._SampleValue(key, value, generators[key])
                _SetField(scenario, key, parameters[key])
            for key, value in self._spec.poses.items():
                X = value.Sample(self._Generator(index, key))
                parameters[key] = _PoseParameters(X)
                _SetField(scenario, key, Transform(X))
            self._SampleRodAndPlacements(
                index, scenario, parameters, generators
            )
            ValidateScenario(scenario)
        except ShapeServoError as e:
            return SweepTask(
                index=index,
                name=name,
                parameters=parameters,
                scenario_yaml=None,
                refusal=str(e),
                refusal_type=type(e).__name__,
                coupling=scenario.controller.coupling,
            )
        return SweepTask(
            index=index,
            name=name,
            parameters=parameters,
            scenario_yaml=yaml_dump_typed(scenario, child_name=name),
            coupling=scenario.controller.coupling,
        )

    def _SampleRodAndPlacements(
        self, index, scenario, parameters, generators
    ) -> None:
        """The rod within rod_limits, then the placements; with ``holding``
        both again while the UR3 cannot hold the task (HoldingLimits).

        Raises:
          HoldingTorqueError: no draw was within holding.max_torque_ratio.
        """
        spec = self._spec
        placements = {}  # The placements' generators, kept over draws.
        rod_keys = [k for k in spec.vary if k.startswith("rod.")]
        draws = 1 if spec.holding is None else spec.draws
        for draw in range(1, draws + 1):
            if draw > 1:
                for key in rod_keys:
                    value = spec.vary[key]
                    parameters[key] = self._SampleValue(
                        key, value, generators[key]
                    )
                    _SetField(scenario, key, parameters[key])
            if spec.rod_limits is not None:
                self._LimitRod(scenario, parameters, generators)
            self._SamplePlacements(index, scenario, parameters, placements)
            if spec.holding is None:
                return
            worst = self._RecordHolding(scenario, parameters, draw)
            if worst is None:
                return
        where, torques = worst
        k = int(np.argmax(torques.ratios))
        raise HoldingTorqueError(
            f"the UR3 cannot hold the task at its {where}: "
            f"{abs(torques.torques[k]):.1f} N m at {UR3_JOINT_NAMES[k]}, "
            f"{torques.ratios[k]:.2f} times its rating "
            f"{UR3_JOINT_EFFORT_LIMITS[k]:g} N m, above "
            f"holding.max_torque_ratio {spec.holding.max_torque_ratio:g}, "
            f"in all {draws} draws of its rod and grasps; raise draws, or "
            "sample softer or thinner rods.",
            joint=UR3_JOINT_NAMES[k],
            torque=float(torques.torques[k]),
            rating=float(UR3_JOINT_EFFORT_LIMITS[k]),
        )

    def _RecordHolding(self, scenario, parameters, draw):
        """Records the task's holding torques (parameters["holding_torque"]);
        returns None when within holding.max_torque_ratio, else (where,
        HoldingTorques) of the worst pose."""
        poses = {"start": scenario.robot.q0}
        if scenario.target.kind == "taught" and scenario.target.q_taught:
            poses["target"] = scenario.target.q_taught
        record = {}
        worst = None
        for where, q in poses.items():
            torques = CalcTrueHoldingTorques(scenario, np.asarray(q))
            record[f"{where}_ratio"] = torques.max_ratio()
            record[f"{where}_joint"] = torques.worst_joint()
            limit = self._spec.holding.max_torque_ratio
            if torques.max_ratio() > limit and (
                worst is None or torques.max_ratio() > worst[1].max_ratio()
            ):
                worst = (where, torques)
        if self._spec.draws > 1:
            record["draws"] = draw
        parameters["holding_torque"] = record
        return worst

    def _Generator(self, index: int, key: str) -> RandomGenerator:
        return RandomGenerator(TaskSeed(self._spec.seed, index, key))

    def _SampleValue(self, key: str, value, generator: RandomGenerator):
        field = self._fields[key]
        if field.kind == "str":
            return value
        if isinstance(value, float):
            sample = value
        else:
            sample = value.Sample(generator)
        if field.kind == "vector":
            return [float(v) for v in np.asarray(sample).reshape(-1)]
        if field.kind == "bool":
            return bool(round(float(sample)))
        if field.kind == "int":
            return int(round(float(sample)))
        return float(sample)

    def _LimitRod(self, scenario, parameters, generators) -> None:
        """Draws the rod again until it is within rod_limits; damps it.

        Raises:
          RodBeyondLimitsError: no draw was within max_bending_moment.
        """
        limits = self._spec.rod_limits
        rod_keys = [k for k in self._spec.vary if k.startswith("rod.")]
        for draw in range(1, self._spec.draws + 1):
            moment = BendingMoment(scenario.rod)
            parameters["rod_limits"] = {"bending_moment_Nm": moment}
            if self._spec.draws > 1:
                parameters["rod_limits"]["draws"] = draw
            within = (
                limits.max_bending_moment is None
                or moment <= limits.max_bending_moment
            )
            if within or draw == self._spec.draws:
                break
            for key in rod_keys:
                value = self._spec.vary[key]
                parameters[key] = self._SampleValue(key, value, generators[key])
                _SetField(scenario, key, parameters[key])
        if not within:
            rod = scenario.rod
            raise RodBeyondLimitsError(
                f"the rod (L {rod.length:.3f} m, radius {rod.radius:.4f} m, "
                f"E {rod.youngs_modulus:.3g} Pa) needs {moment:.2f} N m to "
                "bend into its start U, above rod_limits.max_bending_moment "
                f"{limits.max_bending_moment} N m, in all {self._spec.draws} "
                "draws; raise draws or the limit."
            )
        if limits.damping_time_constant is not None:
            scenario.rod.joint_damping = (
                limits.damping_time_constant * scenario.rod.BendingStiffness()
            )
            parameters["rod.joint_damping"] = scenario.rod.joint_damping

    def _SamplePlacements(self, index, scenario, parameters, generators):
        """The grasps (by IK), the clamp and the camera, in that order.

        ``generators`` holds each placement's generator (made on first
        use), so that a task drawn again continues them."""
        spec = self._spec
        placements = (
            spec.start_grasp,
            spec.target_grasp,
            spec.clamp,
            spec.camera_cap,
        )
        if all(p is None for p in placements):
            return
        lo, hi = scenario.robot.JointLimits()
        X_WBase = scenario.robot.X_WBase.GetDeterministicValue()
        ik = Ur3GraspIk(X_WBase=X_WBase, q_lower=lo, q_upper=hi)
        q_base = np.asarray(self._base.robot.q0, dtype=float)
        X_WG0 = ik.CalcX_WG(q_base)
        # The start grasp: where the task's q0 puts the grasp frame, unless
        # sampled (and then solved to q0).
        X_WGs = ik.CalcX_WG(np.asarray(scenario.robot.q0, dtype=float))
        if spec.start_grasp is not None:
            X_WGs, q0 = self._SolveGrasp(
                index,
                "start_grasp",
                ik,
                X_WG0,
                q_base,
                parameters,
                generators,
                X_WBase,
            )
            scenario.robot.q0 = q0.tolist()
        if spec.clamp is not None:
            scenario.X_WF = Transform(
                self._SampleClamp(
                    self._Gen(generators, index, "clamp"),
                    spec.clamp,
                    scenario,
                    X_WGs,
                    parameters,
                )
            )
        if spec.target_grasp is not None:
            q_start = np.asarray(scenario.robot.q0, dtype=float)
            _, q_taught = self._SolveGrasp(
                index,
                "target_grasp",
                ik,
                X_WGs,
                q_start,
                parameters,
                generators,
                X_WBase,
            )
            scenario.target.kind = "taught"
            scenario.target.y_desired = []
            scenario.target.q_taught = q_taught.tolist()
        if spec.camera_cap is not None:
            self._SampleCamera(
                self._Gen(generators, index, "camera_cap"),
                spec.camera_cap,
                scenario,
                X_WGs,
                parameters,
            )

    def _Gen(self, generators, index, key) -> RandomGenerator:
        if key not in generators:
            generators[key] = self._Generator(index, key)
        return generators[key]

    def _SolveGrasp(
        self, index, key, ik, X_WRef, q_seed, parameters, generators, X_WBase
    ):
        """Draws grasp ``key`` and solves it to joints, nearest ``q_seed``.

        A pose the IK cannot reach (with spec.max_joint_move: within that
        of every joint of ``q_seed``; with spec.min_elbow_bend_deg: with
        the elbow bent at least that far) is drawn again, up to spec.draws
        times in all, from the same generator.

        Returns:
          (X_WG, q).

        Raises:
          GraspUnreachableError: no draw was reachable.
        """
        grasp = getattr(self._spec, key)
        draws = self._spec.draws
        generator = self._Gen(generators, index, key)
        move = self._spec.max_joint_move
        window = ik
        if move is not None:
            lo, hi = ik.joint_limits()
            window = Ur3GraspIk(
                X_WBase=X_WBase,
                q_lower=np.maximum(lo, q_seed - move),
                q_upper=np.minimum(hi, q_seed + move),
            )
        for draw in range(1, draws + 1):
            X = grasp.Sample(generator)
            X_WG = X if grasp.base_frame == "world" else X_WRef.multiply(X)
            parameters[key] = _GraspParameters(X, X_WRef, X_WG)
            if draws > 1:
                parameters[key]["draws"] = draw
            try:
                q = window.Solve(X_WG, q_seed=q_seed)
            except Ur3IkError as e:
                unreachable = e
                continue
            straight = self._StraightElbow(q)
            if straight is None:
                return X_WG, q
            unreachable = straight
        where = ""
        if move is not None:
            where = (
                f" within max_joint_move {move:g} rad of every joint of "
                f"{'the start' if key == 'target_grasp' else 'robot.q0'} "
                "(its arm configuration)"
            )
        if draws == 1:
            raise GraspUnreachableError(
                f"{key}: unreachable{where}: {unreachable}"
            ) from unreachable
        raise GraspUnreachableError(
            f"{key}: none of {draws} draws was reachable{where}; the last: "
            f"{unreachable}"
        ) from unreachable

    def _StraightElbow(self, q: np.ndarray) -> GraspUnreachableError | None:
        """Why q's elbow is too near straight for spec.min_elbow_bend_deg,
        or None."""
        bend = self._spec.min_elbow_bend_deg
        if bend is None:
            return None
        elbow = float(q[_ELBOW])
        away = np.rad2deg(np.arcsin(min(1.0, abs(np.sin(elbow)))))
        if away >= bend:
            return None
        return GraspUnreachableError(
            f"the elbow would be {away:.1f} deg from straight or folded "
            f"(q_elbow {np.rad2deg(elbow):.1f} deg), nearer than "
            f"min_elbow_bend_deg {bend:g}: the arm's singularity (straight: "
            "the edge of its reach)"
        )

    def _SampleClamp(
        self,
        generator: RandomGenerator,
        clamp: ClampPlacement,
        scenario: Scenario,
        X_WGs: RigidTransform,
        parameters: dict,
    ) -> RigidTransform:
        """X_WF = (R_WF, p_WGs + L offset_per_length); see ClampPlacement."""
        offset = _SampleVector(clamp.offset_per_length, generator)
        rpy_deg = _SampleVector(clamp.rpy_deg, generator)
        L = scenario.rod.length
        p_WF = X_WGs.translation() + L * offset
        parameters["clamp"] = {
            "offset_per_length": offset.tolist(),
            "rpy_deg": rpy_deg.tolist(),
            "distance_m": float(L * np.linalg.norm(offset)),
            "distance_per_length": float(np.linalg.norm(offset)),
        }
        return RigidTransform(RollPitchYaw(np.deg2rad(rpy_deg)), p_WF)

    def _SampleCamera(
        self,
        generator: RandomGenerator,
        cap: CameraCap,
        scenario: Scenario,
        X_WGs: RigidTransform,
        parameters: dict,
    ) -> None:
        """Sets camera.look_from and look_at on the cap; see CameraCap."""
        # Uniform over the cap's area: cos(angle) uniform, azimuth uniform.
        cos_max = np.cos(np.deg2rad(cap.max_angle_deg))
        cos_angle = Uniform(min=cos_max, max=1.0).Sample(generator)
        azimuth = Uniform(min=0.0, max=2.0 * np.pi).Sample(generator)
        ratio = _SampleScalar(cap.distance_per_length, generator)
        if not ratio > 0.0:
            raise SweepSpecError(
                f"camera_cap.distance_per_length sampled {ratio}; the camera "
                "must lie away from the rod: keep the distribution above 0."
            )
        L = scenario.rod.length
        p_WF = scenario.X_WF.GetDeterministicValue().translation()
        p_WM = 0.5 * (p_WF + X_WGs.translation())
        p_WM[2] -= cap.depth_per_length * L
        sin_angle = np.sqrt(max(0.0, 1.0 - cos_angle**2))
        u_A = [
            sin_angle * np.cos(azimuth),
            sin_angle * np.sin(azimuth),
            cos_angle,
        ]
        # Any frame A whose z is the axis: the azimuth is uniform anyway.
        axis = np.asarray(cap.axis, dtype=float)
        R_WA = RotationMatrix.MakeFromOneVector(axis / np.linalg.norm(axis), 2)
        p_WEye = p_WM + ratio * L * (R_WA.matrix() @ u_A)
        scenario.camera.look_at = p_WM.tolist()
        scenario.camera.look_from = p_WEye.tolist()
        parameters["camera_cap"] = {
            "look_from": scenario.camera.look_from,
            "look_at": scenario.camera.look_at,
            "distance_m": float(ratio * L),
            "distance_per_length": float(ratio),
            "angle_deg": float(np.rad2deg(np.arccos(min(1.0, cos_angle)))),
            "azimuth_deg": float(np.rad2deg(azimuth)),
        }


def BendingMoment(rod: RodConfig) -> float:
    """pi E I / L, N m: the moment that bends a rod into a half circle.

    The moment at the ends of a U that is a half circle of length L (radius
    L / pi), without gravity: rod_limits.max_bending_moment's measure.
    """
    return math.pi * rod.youngs_modulus * rod.SecondMomentOfArea() / rod.length


def _SampleVector(value, generator: RandomGenerator) -> np.ndarray:
    if isinstance(value, list):
        return np.asarray(value, dtype=float)
    return np.asarray(value.Sample(generator), dtype=float).reshape(-1)


def _SampleScalar(value, generator: RandomGenerator) -> float:
    if isinstance(value, float):
        return value
    return float(value.Sample(generator))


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
