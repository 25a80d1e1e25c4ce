"""The sweep specification: a scenario with distributions.

A spec names a base scenario and says which of its fields are random, using
Drake's stochastic schema (``pydrake.common.schema``). See the package
docstring (``drake_shapeservo.sweep``) for the format and an example.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import copy
import dataclasses as dc
import types
import typing
from pathlib import Path

import numpy as np
from pydrake.common.schema import (
    Deterministic,
    DeterministicVectorX,
    Gaussian,
    GaussianVectorX,
    Transform,
    Uniform,
    UniformDiscrete,
    UniformVectorX,
)
from pydrake.common.yaml import yaml_load_typed

from drake_shapeservo.closed_loop.simulate import MIN_SETTLE_S
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import (
    DEFAULT_SCENARIO_NAME,
    LoadScenario,
    Scenario,
    ValidateScenario,
)

ScalarDistribution = (
    float | Deterministic | Gaussian | Uniform | UniformDiscrete
)
"""A number or a scalar distribution (Drake's DistributionVariant)."""

VectorDistribution = DeterministicVectorX | GaussianVectorX | UniformVectorX
"""A vector distribution (Drake's DistributionVectorVariant)."""

_SCALAR_TYPES = (float, Deterministic, Gaussian, Uniform, UniformDiscrete)

Vector = list[float] | VectorDistribution
"""A list of numbers or a vector distribution."""

START_GRASP_FRAMES = ("base_grasp", "world")
"""Values of ``start_grasp.base_frame`` (None means the first)."""
TARGET_GRASP_FRAMES = ("start_grasp", "world")
"""Values of ``target_grasp.base_frame`` (None means the first)."""


class SweepSpecError(ShapeServoError, ValueError):
    """A sweep spec is malformed or names fields the scenario lacks."""


@dc.dataclass
class RodLimits:
    """Rods the cell can simulate and the UR3 can bend, for a sweep.

    The ``rod.*`` keys of ``vary`` draw each rod property on its own; these
    limits act on their combination.

    Attributes:
      damping_time_constant: if set, s: each task's ``rod.joint_damping`` is
        this times its rod's bending joint stiffness k_b
        (RodConfig.BendingStiffness), so every rod has this damping time
        constant (RodConfig.DampingTimeConstant; paper_bend's is 4.8 ms).
        One joint_damping for rods whose stiffness spans three orders of
        magnitude leaves the stiff ones' below half the plant step (the
        station refuses them: the simulation would diverge) and the soft
        ones' up to 200 times paper_bend's.
      max_bending_moment: if set, N m: a rod whose start U needs a larger
        moment at its ends than this, pi E I / L (a half circle of length
        L), is drawn again (every ``rod.*`` key of ``vary`` anew, from its
        generator), up to ``draws`` times in all, then its task is refused.
        A rod the UR3's wrists (12 N m each) cannot hold bent is not one a
        lab would servo with it.
    """

    damping_time_constant: float | None = None
    max_bending_moment: float | None = None


@dc.dataclass
class HoldingLimits:
    """Tasks a UR3 can hold, for a sweep (sim/holding_torque.py).

    Every task's holding torques (the arm's weight and the grasped rod's
    push, sim.holding_torque.CalcTrueHoldingTorques) are computed at its
    start (``robot.q0``) and, for a taught target, at ``q_taught``, and
    recorded in its parameters (``holding_torque``: the largest ratio of
    torque to the joint's rating at each, and the joint). A task whose
    ratio exceeds ``max_torque_ratio`` at either is drawn again: its rod
    (every ``rod.*`` key of ``vary``, within ``rod_limits``) and its
    placements (start grasp, clamp, target grasp, camera), each from its
    own generator, up to ``draws`` times in all; then it is refused with a
    HoldingTorqueError naming the joint. So the sweep samples what a UR3
    can hold instead of refusing it when it is built (the station's check,
    sim.station.MakeSimulatedStation, stays as the safety net).

    Attributes:
      max_torque_ratio: the largest holding torque allowed at any joint,
        as a fraction of its rated torque, in (0, 1].
    """

    max_torque_ratio: float = 1.0


@dc.dataclass
class ClampPlacement:
    """The clamp F placed from the start grasp, scaled by the rod's length.

    p_WF = p_WGs + L offset_per_length and R_WF from ``rpy_deg``, where G_s
    is the start grasp (robot.q0 once ``start_grasp`` is solved) and L the
    task's sampled ``rod.length``: a rod of any length then hangs between
    F and G_s as the same U (a half circle when the offset is 2 / pi along
    the chord).

    Attributes:
      offset_per_length: p_GsF_W / L, from the start grasp's origin to F in
        W, in rod lengths (3 numbers or a vector distribution).
      rpy_deg: R_WF as roll-pitch-yaw, deg (3 numbers or a vector
        distribution).
    """

    offset_per_length: Vector = dc.field(
        default_factory=lambda: [-2.0 / np.pi, 0.0, 0.0]
    )
    rpy_deg: Vector = dc.field(default_factory=lambda: [0.0, 180.0, 0.0])


@dc.dataclass
class CameraCap:
    """The camera on a spherical cap around the rod's middle, looking at it.

    The rod's middle M is the midpoint of F and the start grasp's origin,
    ``depth_per_length`` L lower (-z of W): the middle of a U hanging
    between them (for a half circle, 1 / (2 pi) of L below its chord).
    ``camera.look_at`` = M and ``camera.look_from`` = M + d u, d = L
    ``distance_per_length`` and u a unit direction drawn uniformly over
    the cap's area: within ``max_angle_deg`` of ``axis``. The scenario's
    ``camera.up`` stays.

    Attributes:
      axis: the cap's centre direction from M, in W (3, need not be unit).
      max_angle_deg: the cap's half-angle, deg, in [0, 90).
      distance_per_length: d / L (a number or a scalar distribution).
      depth_per_length: how far M lies below the chord's midpoint, in rod
        lengths.
    """

    axis: list[float] = dc.field(default_factory=lambda: [0.0, 1.0, 0.0])
    max_angle_deg: float = 0.0
    distance_per_length: ScalarDistribution = 1.3
    depth_per_length: float = 1.0 / (2.0 * np.pi)


@dc.dataclass
class SweepSpec:
    """Which tasks a sweep runs: a base scenario and what to randomise.

    Attributes:
      base_scenario: name of the scenario every task starts from.
      scenarios_file: the file that holds it; empty means the project's
        ``models/scenarios.yaml``. A relative path is relative to the spec.
      num_tasks: number of tasks, >= 1.
      seed: the sweep's seed; task k's values are drawn from (seed, k)
        alone (see ``sampling.TaskSeed``).
      vary: dotted scenario field -> number or distribution. A float field
        takes a scalar distribution (``!Uniform``, ``!Gaussian``,
        ``!UniformDiscrete``, ``!Deterministic`` or a plain number); an int
        field a plain integer or ``!UniformDiscrete`` over integers; a bool
        field 0 or 1 the same way (``!UniformDiscrete {values: [0, 1]}`` is
        a fair coin); a list-of-floats field a vector distribution
        (``!UniformVector``, ``!GaussianVector``, ``!DeterministicVector``)
        of the field's length, or ``!DeterministicVector {value: []}``,
        which empties it in every task (``perception.box_min`` and
        ``box_max`` empty: the automatic crop, docs/design.md 6; the
        scenario's own checks decide whether the field may be empty); a
        string field (an option such as
        ``controller.coupling``) a plain string, the same in every task (a
        base scenario the scenario's own checks accept, else an error
        naming the key). A plain number fixes the field in every task.
      poses: dotted scenario field of type Transform (``X_WF``,
        ``camera.X_WC``, ``robot.X_WBase``) -> a Transform whose
        translation and rotation may be random; the sample replaces the
        field. The scenario reads its Transforms without a base frame, so
        ``base_frame`` must be unset or ``world``.
      start_grasp: the start grasp pose G_s, solved to ``robot.q0`` by
        inverse kinematics (nearest to the base scenario's q0). With
        ``base_frame`` unset or ``base_grasp`` it is X_G0Gs, relative to the
        base scenario's grasp pose G0 at its q0 (expressed in G0); with
        ``world`` it is X_WGs.
      target_grasp: the target grasp pose G_t, solved to a taught target
        (``target.kind: taught``, ``q_taught`` nearest to the start q0).
        With ``base_frame`` unset or ``start_grasp`` it is X_GsGt, relative
        to the start grasp (expressed in G_s); with ``world`` it is X_WGt.
      draws: how many times a grasp pose (start or target) the UR3 cannot
        reach, or a rod beyond ``rod_limits``, is drawn before its task is
        refused, >= 1. Draws after the first sample the part of the
        distribution the UR3 reaches (or can bend); each comes from the
        key's own generator, so task k still depends on (seed, k) alone.
      max_joint_move: if set, rad: every grasp is solved within this of
        each joint of its seed (the start grasp: the base's ``robot.q0``;
        the target: the task's ``robot.q0``), on the seed's arm
        configuration (shoulder, elbow and wrist branch), and a pose out
        of that reach is drawn again like an unreachable one. The closed
        loop moves the arm continuously from q0 (differential IK): a
        target the IK reaches only on another configuration (the elbow
        would have to be straighter than straight on the start's) is
        one it cannot reach.
      min_elbow_bend_deg: if set, deg, in (0, 90): every grasp's elbow is
        bent at least this far from straight and from folded (|sin
        q_elbow| at least its sine), and a pose nearer either is drawn
        again like an unreachable one. A straight elbow is the arm's
        singularity at the edge of its reach: differential IK cannot push
        the grasp further out there, so a target at it stalls the loop
        (random-100's task 17 at d131958: its target's elbow 5.6 deg from
        straight, stood there on 93% of frames).
      rod_limits: what every task's rod must satisfy beyond the ranges of
        its ``rod.*`` keys (RodLimits).
      holding: if set, every task's holding torques are recorded and a
        task the UR3 cannot hold is drawn again (HoldingLimits).
      clamp: X_WF placed from the start grasp and the sampled rod length
        (ClampPlacement), so that every rod rests; replaces ``poses.X_WF``.
      camera_cap: the camera placed around the rod's middle (CameraCap);
        sets ``camera.look_from`` and ``camera.look_at``.
      stop_when_converged_for: if set, a settle window, s (at least
        closed_loop.simulate.MIN_SETTLE_S): each task's simulation ends
        once it has converged and stayed converged this long
        (SimulateClosedLoop's early stop), not at ``duration``; its
        convergence time and outcome are those of the full run. The
        task's scenario.yaml, rerun with ``simulate``, runs the whole
        duration.
    """

    base_scenario: str = DEFAULT_SCENARIO_NAME
    scenarios_file: str = ""
    num_tasks: int = 1
    seed: int = 0
    vary: dict[str, ScalarDistribution | VectorDistribution | str] = dc.field(
        default_factory=dict
    )
    poses: dict[str, Transform] = dc.field(default_factory=dict)
    start_grasp: Transform | None = None
    target_grasp: Transform | None = None
    draws: int = 1
    max_joint_move: float | None = None
    min_elbow_bend_deg: float | None = None
    rod_limits: RodLimits | None = None
    holding: HoldingLimits | None = None
    clamp: ClampPlacement | None = None
    camera_cap: CameraCap | None = None
    stop_when_converged_for: float | None = None


@dc.dataclass(frozen=True)
class FieldPath:
    """A resolved ``vary`` or ``poses`` key.

    Attributes:
      path: the dotted key, e.g. ``rod.length``.
      kind: "float", "int", "bool", "str", "vector" or "transform".
      size: the vector length the base scenario has (vectors only; None
        when the base's list is empty and any length is accepted).
    """

    path: str
    kind: str
    size: int | None = None


def LoadSweepSpec(filename: str | Path) -> tuple[SweepSpec, Scenario]:
    """Loads a spec and its base scenario, and checks every key.

    Args:
      filename: the spec's YAML file.

    Returns:
      (spec, base scenario).

    Raises:
      SweepSpecError: the file is missing or malformed, or a key names no
        field of the scenario or gives it a distribution of the wrong kind.
      ScenarioError: the base scenario cannot be loaded.
    """
    path = Path(filename)
    if not path.is_file():
        raise SweepSpecError(f"{path}: no such sweep spec file.")
    try:
        spec = yaml_load_typed(schema=SweepSpec, filename=str(path))
    except Exception as e:  # noqa: BLE001 (yaml's own error types vary)
        raise SweepSpecError(
            f"{path}: not a valid sweep spec: {e}".replace("\n", " ")
        ) from e
    scenarios_file = None
    if spec.scenarios_file:
        scenarios_file = Path(spec.scenarios_file)
        if not scenarios_file.is_absolute():
            scenarios_file = path.parent / scenarios_file
    base = LoadScenario(spec.base_scenario, filename=scenarios_file)
    CheckSweepSpec(spec, base, where=str(path))
    return spec, base


def CheckSweepSpec(spec: SweepSpec, base: Scenario, *, where: str) -> None:
    """Checks what the YAML schema cannot (see LoadSweepSpec)."""

    def need(cond: bool, key: str, msg: str) -> None:
        if not cond:
            raise SweepSpecError(f"{where}: {key}: {msg}")

    need(spec.num_tasks >= 1, "num_tasks", "must be >= 1.")
    need(spec.seed >= 0, "seed", "must be >= 0.")
    need(spec.draws >= 1, "draws", "must be >= 1.")
    for key, value in spec.vary.items():
        need(
            key != "name",
            "vary.name",
            "is set per task ({base}_task_{k:04d}); it cannot be varied.",
        )
        field = ResolveFieldPath(base, key, where=where)
        need(
            field.kind != "transform",
            f"vary.{key}",
            "is a pose (Transform): give it under 'poses' instead.",
        )
        _CheckDistributionKind(field, value, f"{where}: vary.{key}")
    _CheckStrings(spec, base, where)
    for key, value in spec.poses.items():
        field = ResolveFieldPath(base, key, where=where)
        need(
            field.kind == "transform",
            f"poses.{key}",
            f"is a {field.kind} field, not a pose: give it under 'vary'.",
        )
        need(
            value.base_frame in (None, "world"),
            f"poses.{key}.base_frame",
            f"'{value.base_frame}': the scenario reads its poses without a "
            "base frame (leave base_frame unset or 'world').",
        )
    if "camera.X_WC" in spec.poses:
        need(
            not base.camera.look_at,
            "poses.camera.X_WC",
            f"the base scenario '{base.name}' places the camera with "
            "look_from/look_at, which override X_WC; vary camera.look_from "
            "and camera.look_at instead.",
        )
    grasps = (
        ("start_grasp", spec.start_grasp, START_GRASP_FRAMES),
        ("target_grasp", spec.target_grasp, TARGET_GRASP_FRAMES),
    )
    for key, value, frames in grasps:
        if value is not None:
            need(
                value.base_frame in (None, *frames),
                f"{key}.base_frame",
                f"'{value.base_frame}' is not one of {', '.join(frames)}.",
            )
    _CheckPlacements(spec, need)
    _CheckRodLimits(spec, need)
    move = spec.max_joint_move
    need(
        move is None or (np.isfinite(move) and move > 0),
        "max_joint_move",
        f"{move} must be a finite angle > 0 rad (or unset).",
    )
    bend = spec.min_elbow_bend_deg
    need(
        bend is None or (np.isfinite(bend) and 0.0 < bend < 90.0),
        "min_elbow_bend_deg",
        f"{bend} must be an angle in (0, 90) deg (or unset).",
    )
    ratio = None if spec.holding is None else spec.holding.max_torque_ratio
    need(
        ratio is None or (np.isfinite(ratio) and 0.0 < ratio <= 1.0),
        "holding.max_torque_ratio",
        f"{ratio} must lie in (0, 1]: the station refuses any pose beyond "
        "a joint's rating.",
    )
    settle = spec.stop_when_converged_for
    need(
        settle is None or (np.isfinite(settle) and settle >= MIN_SETTLE_S),
        "stop_when_converged_for",
        f"{settle} must be a settle window of at least {MIN_SETTLE_S:g} s "
        "(the final errors are averaged over the last second), or unset.",
    )
    for key in ("robot.q0", "target.q_taught", "target.kind"):
        grasp = "start_grasp" if key == "robot.q0" else "target_grasp"
        need(
            key not in spec.vary or getattr(spec, grasp) is None,
            f"vary.{key}",
            f"conflicts with {grasp}, which sets it.",
        )


def _CheckStrings(spec: SweepSpec, base: Scenario, where: str) -> None:
    """Checks the string values of ``vary`` with the scenario's own checks
    (ValidateScenario), all of them set on the base scenario at once: they
    are fixed (a string is not drawn), so every task has all of them, and
    one may need another (``controller.jacobian: model`` goes with
    ``controller.feature: centerline`` only). A refused set names the
    string without which the rest is accepted, or else all of them."""
    strings = {k: v for k, v in spec.vary.items() if isinstance(v, str)}
    error = _StringsRefusal(base, strings) if strings else None
    if error is None:
        return
    reason = " ".join(str(error).split())
    for key, value in strings.items():
        others = {k: v for k, v in strings.items() if k != key}
        if _StringsRefusal(base, others) is None:
            with_others = " (with the other strings of vary)" if others else ""
            raise SweepSpecError(
                f"{where}: vary.{key}: {value!r} is refused by the "
                f"scenario{with_others}: {reason}"
            ) from error
    given = ", ".join(f"vary.{k}: {v!r}" for k, v in strings.items())
    raise SweepSpecError(
        f"{where}: the strings {given} are refused together by the "
        f"scenario: {reason} Change them."
    ) from error


def _WithStrings(base: Scenario, strings: dict) -> Scenario:
    """A copy of base with the fields ``strings`` names set."""
    scenario = copy.deepcopy(base)
    for key, value in strings.items():
        *parents, leaf = key.split(".")
        owner = scenario
        for part in parents:
            owner = getattr(owner, part)
        setattr(owner, leaf, value)
    return scenario


def _StringsRefusal(base: Scenario, strings: dict) -> ShapeServoError | None:
    """ValidateScenario's refusal of base with ``strings`` set, or None."""
    try:
        ValidateScenario(_WithStrings(base, strings))
    except ShapeServoError as e:
        return e
    return None


def _CheckRodLimits(spec: SweepSpec, need) -> None:
    """Checks ``rod_limits`` (see CheckSweepSpec)."""
    limits = spec.rod_limits
    if limits is None:
        return
    for field in ("damping_time_constant", "max_bending_moment"):
        value = getattr(limits, field)
        need(
            value is None or (np.isfinite(value) and value > 0),
            f"rod_limits.{field}",
            f"{value} must be a finite number > 0 (or unset).",
        )
    need(
        limits.damping_time_constant is None
        or "rod.joint_damping" not in spec.vary,
        "vary.rod.joint_damping",
        "conflicts with rod_limits.damping_time_constant, which sets it.",
    )


def _CheckPlacements(spec: SweepSpec, need) -> None:
    """Checks ``clamp`` and ``camera_cap`` (see CheckSweepSpec)."""
    if spec.clamp is not None:
        need(
            "X_WF" not in spec.poses,
            "clamp",
            "conflicts with poses.X_WF, which it sets.",
        )
        for field in ("offset_per_length", "rpy_deg"):
            value = getattr(spec.clamp, field)
            need(
                _VectorSize(value) == 3,
                f"clamp.{field}",
                f"needs 3 elements; got {_VectorSize(value)}.",
            )
    cap = spec.camera_cap
    if cap is None:
        return
    for key in ("camera.look_from", "camera.look_at"):
        need(
            key not in spec.vary,
            f"vary.{key}",
            "conflicts with camera_cap, which sets it.",
        )
    need(
        "camera.X_WC" not in spec.poses,
        "poses.camera.X_WC",
        "conflicts with camera_cap, which places the camera.",
    )
    need(
        len(cap.axis) == 3 and np.linalg.norm(cap.axis) > 0,
        "camera_cap.axis",
        f"needs 3 numbers, not all zero; got {cap.axis}.",
    )
    need(
        0.0 <= cap.max_angle_deg < 90.0,
        "camera_cap.max_angle_deg",
        f"{cap.max_angle_deg} must lie in [0, 90) deg.",
    )


def ResolveFieldPath(base: Scenario, key: str, *, where: str) -> FieldPath:
    """Finds a dotted key in the Scenario schema and says what it holds.

    Raises:
      SweepSpecError: the key names no field, or a field of a type that
        cannot be sampled (strings, whole sections).
    """
    value, hint = base, Scenario
    parts = key.split(".")
    for i, part in enumerate(parts):
        hints = _FieldTypes(hint)
        if hints is None or part not in hints:
            known = ", ".join(sorted(hints or {}))
            raise SweepSpecError(
                f"{where}: '{key}': '{'.'.join(parts[: i + 1])}' is not a "
                f"scenario field (fields there: {known or 'none'})."
            )
        hint = hints[part]
        value = getattr(value, part)
    hint = _StripOptional(hint)
    if hint is Transform:
        return FieldPath(key, "transform")
    if hint is str:
        return FieldPath(key, "str")
    if hint is bool:
        return FieldPath(key, "bool")
    if hint is int:
        return FieldPath(key, "int")
    if hint is float:
        return FieldPath(key, "float")
    if typing.get_origin(hint) is list and typing.get_args(hint) == (float,):
        size = len(value) if value else None
        return FieldPath(key, "vector", size)
    raise SweepSpecError(
        f"{where}: '{key}' is a field of type {hint}; only numbers, bools, "
        "strings, lists of numbers and poses can be sampled."
    )


def _FieldTypes(schema) -> dict | None:
    if dc.is_dataclass(schema):
        return typing.get_type_hints(schema)
    # Drake's bound configs (MultibodyPlantConfig) list their fields here.
    fields = getattr(schema, "__fields__", None)
    if fields is None:
        return None
    return {f.name: f.type for f in fields}


def _StripOptional(hint):
    args = typing.get_args(hint)
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    if union and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return hint


def _CheckDistributionKind(field: FieldPath, value, where: str) -> None:
    if (field.kind == "str") != isinstance(value, str):
        raise SweepSpecError(
            f"{where}: the field is a {field.kind} and takes "
            + (
                "a plain string (the same in every task), not a number or "
                "a distribution."
                if field.kind == "str"
                else "a number or a distribution, not a string."
            )
        )
    if field.kind == "str":
        return
    scalar = isinstance(value, _SCALAR_TYPES)
    if field.kind == "vector":
        if scalar:
            raise SweepSpecError(
                f"{where}: the field is a list of numbers; give a vector "
                "distribution (!UniformVector, !GaussianVector or "
                "!DeterministicVector)."
            )
        size = _VectorSize(value)
        empty = size == 0 and isinstance(value, DeterministicVectorX)
        if field.size is not None and size != field.size and not empty:
            raise SweepSpecError(
                f"{where}: the distribution has {size} elements but the "
                f"field holds {field.size}."
            )
        return
    if not scalar:
        raise SweepSpecError(
            f"{where}: the field is a single {field.kind}; give a number or "
            "a scalar distribution (!Uniform, !Gaussian, !UniformDiscrete, "
            "!Deterministic)."
        )
    if field.kind in ("int", "bool"):
        values = _DiscreteValues(value)
        if values is None or not all(v == round(v) for v in values):
            raise SweepSpecError(
                f"{where}: an {field.kind} field needs an integer or "
                "!UniformDiscrete over integers, not "
                f"{type(value).__name__}."
            )
        if field.kind == "bool" and not set(values) <= {0.0, 1.0}:
            raise SweepSpecError(
                f"{where}: a bool field takes 0 (false) or 1 (true); got "
                f"{sorted(set(values))}."
            )


def _DiscreteValues(value) -> list[float] | None:
    if isinstance(value, float):
        return [value]
    if isinstance(value, Deterministic):
        return [value.value]
    if isinstance(value, UniformDiscrete):
        return list(value.values)
    return None


def _VectorSize(value) -> int:
    if isinstance(value, list):
        return len(value)
    if isinstance(value, DeterministicVectorX):
        return int(np.size(value.value))
    if isinstance(value, GaussianVectorX):
        return int(np.size(value.mean))
    return int(np.size(value.min))
