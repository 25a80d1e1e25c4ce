"""Scenarios: everything that describes one shape-servoing set-up.

A scenario is a tree of dataclasses loaded from YAML with Drake's
``yaml_load_typed``. Files key scenarios by name; YAML anchors make
variants::

    paper_bend: &paper_bend
      seed: 7
      robot: {q0: [...]}
    paper_bend_soft:
      <<: *paper_bend
      rod: {youngs_modulus: 2.0e7}

Unknown keys and values of the wrong type are errors that name the key
(``ScenarioError``). Frames: W is the world frame, which is the UR3 base frame
unless ``robot.X_WBase`` says otherwise.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc
import typing
from pathlib import Path

import numpy as np
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed
from pydrake.lcm import DrakeLcmParams
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlantConfig

from drake_shapeservo.camera import CameraPoseLookingAt, DepthCameraConfig
from drake_shapeservo.cloud_processing import CloudFilterParams
from drake_shapeservo.models import ModelsDir
from drake_shapeservo.rod import RodConfig
from drake_shapeservo.ur3 import (
    UR3_HOME_Q,
    UR3_JOINT_POSITION_LIMITS,
    UR3_POSITION_KD,
    UR3_POSITION_KP,
)

DEFAULT_SCENARIO_NAME = "paper_bend"


class ScenarioError(ValueError):
    """A scenario file or a scenario's values are invalid."""


def _DefaultPlantConfig() -> MultibodyPlantConfig:
    # Weld constraints (the grasp) need a discrete plant with SAP.
    return MultibodyPlantConfig(
        time_step=0.002, discrete_contact_approximation="sap"
    )


@dc.dataclass
class RobotConfig:
    """The UR3 and its joint-level position servo.

    Attributes:
      X_WBase: pose of the UR3 base in the world.
      q0: initial joint positions (6,), rad.
      kp: proportional gain of the joint PD servo per joint, N m/rad.
      kd: derivative gain of the joint PD servo per joint, N m s/rad.
      q_lower: software joint limits (6,) the differential IK respects,
        rad; empty means the UR3's own (+-2 pi). Set tighter ones to keep
        the arm in a known safe region.
      q_upper: the upper software joint limits (6,), rad.
    """

    X_WBase: Transform = dc.field(default_factory=Transform)
    q0: list[float] = dc.field(default_factory=lambda: list(UR3_HOME_Q))
    kp: list[float] = dc.field(default_factory=lambda: list(UR3_POSITION_KP))
    kd: list[float] = dc.field(default_factory=lambda: list(UR3_POSITION_KD))
    q_lower: list[float] = dc.field(default_factory=list)
    q_upper: list[float] = dc.field(default_factory=list)

    def JointLimits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint limits for the differential IK, rad."""
        lo, hi = (np.array(v, dtype=float) for v in UR3_JOINT_POSITION_LIMITS)
        if self.q_lower:
            lo = np.maximum(lo, self.q_lower)
        if self.q_upper:
            hi = np.minimum(hi, self.q_upper)
        return lo, hi


@dc.dataclass
class CameraSection:
    """The depth camera and where it is (its calibration, on hardware).

    Give the pose either as ``X_WC`` or, more readably, as an eye point and
    a target point (``look_from``, ``look_at``, optional ``up``), which
    override ``X_WC`` when given.

    Attributes:
      config: intrinsics, rate and noise model.
      X_WC: pose of the camera frame C in W (Drake's convention: +z along
        the optical axis, +x right, +y down in the image).
      look_from: camera position in W (3,), m.
      look_at: point in W the optical axis goes through (3,), m.
      up: direction in W that appears up in the image.
    """

    config: DepthCameraConfig = dc.field(default_factory=DepthCameraConfig)
    X_WC: Transform = dc.field(default_factory=Transform)
    look_from: list[float] = dc.field(default_factory=list)
    look_at: list[float] = dc.field(default_factory=list)
    up: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])

    def CalcX_WC(self) -> RigidTransform:
        """The camera pose X_WC in W."""
        if self.look_at:
            return CameraPoseLookingAt(
                np.asarray(self.look_from, dtype=float),
                np.asarray(self.look_at, dtype=float),
                np.asarray(self.up, dtype=float),
            )
        return self.X_WC.GetDeterministicValue()


@dc.dataclass
class PerceptionConfig:
    """Depth-cloud processing and arc estimation.

    Attributes:
      box_min: lower corner of the workspace crop box in W (3,), m; the rod
        must stay inside the box.
      box_max: upper corner of the crop box in W (3,), m.
      filters: the cloud pipeline's exclusions, outlier removal and
        downsampling.
      loss: the arc fit's loss, "linear", "huber" or "cauchy".
      ransac: start every fit from RANSAC (cluttered scenes).
      normal_hint: reference normal (3,) in W that fixes the sign of n.
      max_jump: largest change of any feature per frame before a fit is
        rejected as a jump (m or unit-normal components).
      min_points: fewer rod points than this make the estimate invalid.
    """

    box_min: list[float] = dc.field(default_factory=lambda: [-1.0, -1.0, -1.0])
    box_max: list[float] = dc.field(default_factory=lambda: [1.0, 1.0, 1.0])
    filters: CloudFilterParams = dc.field(default_factory=CloudFilterParams)
    loss: str = "huber"
    ransac: bool = False
    normal_hint: list[float] = dc.field(default_factory=lambda: [0.0, 1.0, 0.0])
    max_jump: float = 0.05
    min_points: int = 30


@dc.dataclass
class ControllerConfig:
    """The shape-servo controller (DESIGN.md 2.4).

    Attributes:
      gains: diagonal of K (7,), 1/s, one per feature [r, p_C, n].
      max_linear_speed: cap on the commanded tool speed, m/s.
      max_angular_speed: cap on the commanded tool angular speed, rad/s.
      damping: damped-least-squares factor of the Jacobian's pseudo-inverse.
      parametrization: "angular_velocity" (default) or "zyz" (the paper's).
      coupling: "full" (exact) or "paper" (the paper's decoupled form).
      project_admissible: project the commanded shape velocity onto the
        admissible directions (|n| = 1, F on the arc) before J_S. Off by
        default: a clamped rod is an elastica, not an arc, so its reachable
        shapes differ from the arc model's and the projected loop stalls
        where the projected error vanishes (measured on paper_bend: 3.5 mm
        radius and centre error left, gripper 30 mm from the taught pose);
        the least-squares J_S on the full error reaches the taught shape.
      stale_timeout: an estimate older than this (s) makes the controller
        hold.
      period: update period of the controller, the pose integrator and the
        differential IK, s (50 Hz: the estimate changes at the camera's
        30 Hz, so faster updates only cost time).
    """

    gains: list[float] = dc.field(
        default_factory=lambda: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    )
    max_linear_speed: float = 0.05
    max_angular_speed: float = 0.5
    damping: float = 1e-3
    parametrization: str = "angular_velocity"
    coupling: str = "full"
    project_admissible: bool = False
    stale_timeout: float = 0.2
    period: float = 0.02


@dc.dataclass
class TargetConfig:
    """The desired shape.

    Exactly one way of giving it:

    - ``kind: initial`` (default): the shape measured at the start, held
      (regulation; useful to test disturbance rejection).
    - ``kind: explicit`` with ``y_desired`` (7 numbers [r, p_C, n] in W);
      checked for feasibility (F on the arc, arc length realisable).
    - ``kind: taught`` with ``q_taught`` (6 joint positions, rad): the robot
      is moved there, the rod's arc measured, and that becomes y_d, so the
      target is known to be reachable.
    """

    kind: str = "initial"
    y_desired: list[float] = dc.field(default_factory=list)
    q_taught: list[float] = dc.field(default_factory=list)
    feasibility_tolerance: float = 0.005


@dc.dataclass
class HardwareConfig:
    """LCM channels and URL of the hardware interface (drake-ur-driver).

    Attributes:
      lcm: the LCM URL (and suffix) shared by the driver and the camera.
      command_channel, status_channel: drake-ur-driver's channels.
      image_channel: the depth camera's ``lcmt_image_array`` channel.
      status_timeout: a robot status older than this (wall clock) makes the
        station hold (publish no command), s.
      startup_timeout: how long to wait for the first status (and, when
        measuring the initial shape, for each image), s.
      max_joint_step: largest commanded |q - q_measured| per joint, rad.
      image_timeout: no new depth image for longer than this (wall clock)
        makes the station's ``camera0.depth_image`` an all-zero (no data)
        image, so the estimator goes invalid and the controller holds, s
        (> the camera's frame period; the default is 3 periods at 15 Hz).
      link_lost_timeout: a robot status older than this ends a hardware run
        (HardwareLinkLostError), s (> 0; RunClosedLoop also needs it above
        status_timeout, checked there since ``--link-timeout`` overrides it).
    """

    lcm: DrakeLcmParams = dc.field(
        default_factory=lambda: DrakeLcmParams(
            lcm_url="udpm://239.255.76.67:7667?ttl=0"
        )
    )
    command_channel: str = "UR_ROBOT_COMMAND"
    status_channel: str = "UR_ROBOT_STATUS"
    image_channel: str = "DRAKE_RGBD_CAMERA_IMAGES"
    status_timeout: float = 0.1
    startup_timeout: float = 5.0
    max_joint_step: float = 0.05
    image_timeout: float = 0.2
    link_lost_timeout: float = 0.3


@dc.dataclass
class Scenario:
    """One shape-servoing set-up: plant, rod, camera, controller, target.

    Attributes:
      name: the scenario's name (set from the YAML key when loaded by name).
      scene: model directives (.dmd.yaml, a path or package:// URL) that
        say what is in the scene: models named ur3, rod_clamp and
        camera0_mount; the poses below say where they are.
      seed: seeds every random process (camera noise).
      duration: default simulated time of a closed-loop run, s.
      plant_config: Drake's MultibodyPlantConfig (discrete SAP required).
      robot: the UR3.
      rod: the elastic rod's material and discretisation.
      X_WF: pose of the rod's clamped end F (origin on the centreline, +z the
        tangent into the rod).
      gravity: whether gravity acts (on the rod and the arm).
      camera: the depth camera.
      perception: cloud processing and arc estimation.
      controller: the shape-servo controller.
      target: the desired shape.
      hardware: the LCM interface used when running against hardware.
    """

    name: str = ""
    scene: str = "package://drake_shapeservo/scene/shape_servo.dmd.yaml"
    seed: int = 0
    duration: float = 15.0
    plant_config: MultibodyPlantConfig = dc.field(
        default_factory=_DefaultPlantConfig
    )
    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    rod: RodConfig = dc.field(default_factory=RodConfig)
    X_WF: Transform = dc.field(default_factory=Transform)
    gravity: bool = True
    camera: CameraSection = dc.field(default_factory=CameraSection)
    perception: PerceptionConfig = dc.field(default_factory=PerceptionConfig)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    target: TargetConfig = dc.field(default_factory=TargetConfig)
    hardware: HardwareConfig = dc.field(default_factory=HardwareConfig)


def DefaultScenariosFile() -> Path:
    """The project's scenario file, ``models/scenarios.yaml``."""
    return ModelsDir() / "scenarios.yaml"


def ListScenarios(filename: str | Path | None = None) -> list[str]:
    """Names of the scenarios in a file (default: the project's)."""
    path = Path(filename) if filename else DefaultScenariosFile()
    data = _LoadRaw(path)
    return sorted(k for k, v in data.items() if isinstance(v, dict))


def LoadScenario(
    name: str | None = None, *, filename: str | Path | None = None
) -> Scenario:
    """Loads a scenario by name from a YAML file.

    Args:
      name: key of the scenario in the file; default ``paper_bend`` for the
        project's file, or the only scenario of a user file that holds one.
      filename: a YAML file; default the project's ``models/scenarios.yaml``.

    Raises:
      ScenarioError: the file is missing or malformed, the name is unknown,
        or a key is unknown or has a value of the wrong type (the message
        names the key).
    """
    path = Path(filename) if filename else DefaultScenariosFile()
    data = _LoadRaw(path)
    names = sorted(k for k, v in data.items() if isinstance(v, dict))
    if name is None:
        if filename is None or DEFAULT_SCENARIO_NAME in names:
            name = DEFAULT_SCENARIO_NAME
        elif len(names) == 1:
            name = names[0]
        else:
            raise ScenarioError(
                f"{path}: holds several scenarios ({', '.join(names)}); "
                "name one."
            )
    if name not in names:
        raise ScenarioError(
            f"{path}: no scenario named '{name}'; available: "
            f"{', '.join(names) or '(none)'}."
        )
    scenario = _LoadTyped(path, name, data[name])
    scenario.name = name
    ValidateScenario(scenario)
    return scenario


def LoadScenarioFromString(data: str, name: str) -> Scenario:
    """Like LoadScenario, for inline YAML text (handy in tests)."""
    try:
        raw = yaml_load(data=data)
    except Exception as e:  # noqa: BLE001 (yaml's own error types vary)
        raise ScenarioError(f"inline scenario: not valid YAML: {e}") from e
    if name not in raw:
        raise ScenarioError(f"inline scenario: no scenario named '{name}'.")
    scenario = _LoadTyped("inline scenario", name, raw[name], text=data)
    scenario.name = name
    ValidateScenario(scenario)
    return scenario


def ValidateScenario(scenario: Scenario) -> None:
    """Checks what the schema cannot: sizes, ranges and choices.

    Checks that need the models (reach, camera visibility) happen when the
    station is built.

    Raises:
      ScenarioError: naming the field and what is wrong.
    """

    def need(cond: bool, field: str, msg: str) -> None:
        if not cond:
            raise ScenarioError(f"scenario '{scenario.name}': {field}: {msg}")

    need(
        scenario.plant_config.time_step > 0,
        "plant_config.time_step",
        "must be > 0 (the grasp's weld constraint needs a discrete plant).",
    )
    need(
        scenario.plant_config.discrete_contact_approximation == "sap",
        "plant_config.discrete_contact_approximation",
        "must be 'sap' (weld constraints are only supported by SAP).",
    )
    need(len(scenario.robot.q0) == 6, "robot.q0", "needs 6 joint angles.")
    need(len(scenario.robot.kp) == 6, "robot.kp", "needs 6 gains.")
    need(len(scenario.robot.kd) == 6, "robot.kd", "needs 6 gains.")
    for field in ("q_lower", "q_upper"):
        need(
            len(getattr(scenario.robot, field)) in (0, 6),
            f"robot.{field}",
            "needs 6 joint angles (or none for the UR3's own limits).",
        )
    lo, hi = scenario.robot.JointLimits()
    need(
        bool(np.all(lo < hi)),
        "robot.q_lower",
        "every lower limit must be below the upper one.",
    )
    need(
        bool(
            np.all(np.asarray(scenario.robot.q0) >= lo)
            and np.all(np.asarray(scenario.robot.q0) <= hi)
        ),
        "robot.q0",
        f"lies outside the joint limits [{lo.round(3)}, {hi.round(3)}].",
    )
    need(scenario.duration > 0, "duration", "must be > 0 s.")
    c = scenario.controller
    need(len(c.gains) == 7, "controller.gains", "needs 7 gains.")
    need(
        all(g > 0 for g in c.gains),
        "controller.gains",
        "must all be > 0 (K is positive definite).",
    )
    need(c.max_linear_speed > 0, "controller.max_linear_speed", "must be > 0.")
    need(
        c.max_angular_speed > 0, "controller.max_angular_speed", "must be > 0."
    )
    need(c.damping >= 0, "controller.damping", "must be >= 0.")
    need(
        c.parametrization in ("angular_velocity", "zyz"),
        "controller.parametrization",
        f"'{c.parametrization}' is not 'angular_velocity' or 'zyz'.",
    )
    need(
        c.coupling in ("full", "paper"),
        "controller.coupling",
        f"'{c.coupling}' is not 'full' or 'paper'.",
    )
    need(c.stale_timeout > 0, "controller.stale_timeout", "must be > 0 s.")
    need(c.period > 0, "controller.period", "must be > 0 s.")
    t = scenario.target
    need(
        t.kind in ("initial", "explicit", "taught"),
        "target.kind",
        f"'{t.kind}' is not 'initial', 'explicit' or 'taught'.",
    )
    if t.kind == "explicit":
        need(
            len(t.y_desired) == 7,
            "target.y_desired",
            "an explicit target needs 7 numbers [r, p_C (3), n (3)].",
        )
    elif t.kind == "taught":
        need(
            len(t.q_taught) == 6,
            "target.q_taught",
            "a taught target needs 6 joint angles.",
        )
    cam = scenario.camera
    if cam.look_at or cam.look_from:
        need(
            len(cam.look_at) == 3 and len(cam.look_from) == 3,
            "camera.look_at",
            "look_from and look_at need 3 numbers each.",
        )
        need(len(cam.up) == 3, "camera.up", "needs 3 numbers (a direction).")
        try:
            cam.CalcX_WC()
        except ValueError as e:
            raise ScenarioError(
                f"scenario '{scenario.name}': camera: {e}"
            ) from e
    pc = scenario.perception
    need(len(pc.box_min) == 3, "perception.box_min", "needs 3 numbers.")
    need(len(pc.box_max) == 3, "perception.box_max", "needs 3 numbers.")
    need(
        all(lo < hi for lo, hi in zip(pc.box_min, pc.box_max, strict=True)),
        "perception.box_min",
        "every coordinate must be below box_max's.",
    )
    need(
        len(pc.normal_hint) == 3 and any(v != 0 for v in pc.normal_hint),
        "perception.normal_hint",
        "needs 3 numbers, not all zero.",
    )
    need(
        pc.loss in ("linear", "huber", "cauchy"),
        "perception.loss",
        f"'{pc.loss}' is not 'linear', 'huber' or 'cauchy'.",
    )
    hw = scenario.hardware
    need(hw.image_timeout > 0, "hardware.image_timeout", "must be > 0 s.")
    frame_period = 1.0 / cam.config.fps if cam.config.fps > 0 else 0.0
    need(
        hw.image_timeout > frame_period,
        "hardware.image_timeout",
        f"{hw.image_timeout} s must exceed the camera's frame period "
        f"({frame_period:.4f} s at camera.config.fps {cam.config.fps}), or "
        "every frame would read as stale.",
    )
    need(
        hw.link_lost_timeout > 0, "hardware.link_lost_timeout", "must be > 0 s."
    )
    try:
        pc.filters.Validate()
    except ValueError as e:
        raise ScenarioError(
            f"scenario '{scenario.name}': perception.filters: {e}"
        ) from e
    try:
        scenario.rod.Validate()
    except ValueError as e:
        raise ScenarioError(f"scenario '{scenario.name}': rod: {e}") from e


def _LoadRaw(path: Path) -> dict:
    if not path.is_file():
        raise ScenarioError(f"{path}: no such scenario file.")
    try:
        data = yaml_load(filename=str(path))
    except Exception as e:  # noqa: BLE001
        raise ScenarioError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: expected a mapping of named scenarios.")
    return data


def _LoadTyped(where, name: str, raw: dict, *, text: str | None = None):
    try:
        if text is not None:
            return yaml_load_typed(schema=Scenario, data=text, child_name=name)
        return yaml_load_typed(
            schema=Scenario, filename=str(where), child_name=name
        )
    except Exception as e:  # noqa: BLE001
        key = _FindBadKey(Scenario, raw)
        at = f" at key '{key}'" if key else ""
        raise ScenarioError(
            f"{where}: scenario '{name}'{at}: {e}".replace("\n", " ")
        ) from e


def _FindBadKey(schema, raw, prefix: str = "") -> str | None:
    """The dotted key of the first sub-tree of ``raw`` that fails to load.

    yaml_load_typed's own messages ("could not convert string to float")
    do not say where; this loads one key at a time to find out.
    """
    if not isinstance(raw, dict) or not dc.is_dataclass(schema):
        return None
    hints = typing.get_type_hints(schema)
    for key, value in raw.items():
        path = f"{prefix}{key}"
        if key not in hints:
            return path
        deeper = _FindBadKey(hints[key], value, path + ".")
        if deeper:
            return deeper
        try:
            yaml_load_typed(schema=schema, data=yaml_dump({key: value}))
        except Exception:  # noqa: BLE001 (any failure pins the key)
            return path
    return None
