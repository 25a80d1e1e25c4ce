"""Loading and validating scenarios: named, from a file or from a string.

Files key scenarios by name (the YAML format is described in the package
docstring, :mod:`drake_shapeservo.scenario`). Unknown keys and values of the
wrong type are ScenarioErrors that name the key; ValidateScenario checks what
the schema cannot (sizes, ranges, choices, the robot's limits).
"""

import dataclasses as dc
import math
import typing
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed

from drake_shapeservo.common.models import ModelsDir
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS
from drake_shapeservo.scenario.camera import (
    DepthCameraConfigError,
    ValidateDepthCameraConfig,
)
from drake_shapeservo.scenario.controller import ControllerConfigError
from drake_shapeservo.scenario.faults import (
    MAX_DROPPED_FRAME_FRACTION,
    MAX_IMAGE_LATENCY,
    MODEL_LENGTH_SCALE_RANGE,
    MODEL_MODULUS_SCALE_RANGE,
    CellFaultsConfig,
)
from drake_shapeservo.scenario.poses import ResolveGripperPoses
from drake_shapeservo.scenario.robot import RobotConfig
from drake_shapeservo.scenario.schema import Scenario, ScenarioError
from drake_shapeservo.scenario.target import (
    TARGET_KINDS,
    NormalizedExplicitTarget,
    TargetConfigError,
)

DEFAULT_SCENARIO_NAME = "paper_bend"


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
    scenario = ResolveGripperPoses(scenario)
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
    scenario = ResolveGripperPoses(scenario)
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
    _ValidateRobot(scenario.robot, need)
    need(scenario.duration > 0, "duration", "must be > 0 s.")
    try:
        scenario.controller.Validate()
    except ControllerConfigError as e:
        raise ScenarioError(
            f"scenario '{scenario.name}': controller.{e.field}: {e.problem}"
        ) from e
    t = scenario.target
    need(
        t.kind in TARGET_KINDS,
        "target.kind",
        f"'{t.kind}' is not one of {', '.join(map(repr, TARGET_KINDS))}.",
    )
    try:
        t.ValidateCentrelineFields()
    except TargetConfigError as e:
        raise ScenarioError(
            f"scenario '{scenario.name}': target.{e.field}: {e.problem}"
        ) from e
    need(
        t.kind not in ("centreline_file", "sequence")
        or scenario.controller.feature == "centerline",
        "target.kind",
        f"'{t.kind}' is a target of centreline points, which only the "
        "centreline feature servoes: set controller.feature: centerline "
        "(with controller.jacobian model, model_adaptive or broyden), or "
        "give the arc feature a taught, explicit or initial target.",
    )
    if t.kind == "explicit":
        need(
            len(t.y_desired) == 7,
            "target.y_desired",
            "an explicit target needs 7 numbers [r, p_C (3), n (3)].",
        )
        try:
            NormalizedExplicitTarget(t.y_desired)
        except TargetConfigError as e:
            raise ScenarioError(
                f"scenario '{scenario.name}': target.{e.field}: {e.problem}"
            ) from e
    elif t.kind == "taught":
        need(
            len(t.q_taught) == 6,
            "target.q_taught",
            "a taught target needs 6 joint angles.",
        )
    cam = scenario.camera
    _ValidateCamera(scenario, need)
    _ValidateFaults(scenario.faults, need)
    try:
        scenario.perception.Validate()
    except ValueError as e:
        raise ScenarioError(f"scenario '{scenario.name}': {e}") from e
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
    for field in ("status_timeout", "startup_timeout", "max_joint_step"):
        value = getattr(hw, field)
        need(
            math.isfinite(value) and value > 0,
            f"hardware.{field}",
            f"{value} must be a finite number > 0 "
            f"({'rad' if field == 'max_joint_step' else 's'}).",
        )
    try:
        scenario.rod.Validate()
    except ValueError as e:
        raise ScenarioError(f"scenario '{scenario.name}': rod: {e}") from e


def _ValidateRobot(robot: RobotConfig, need) -> None:
    n = UR3_NUM_JOINTS
    need(len(robot.q0) == n, "robot.q0", f"needs {n} joint angles.")
    need(len(robot.kp) == n, "robot.kp", f"needs {n} gains.")
    need(len(robot.kd) == n, "robot.kd", f"needs {n} gains.")
    for field in ("q_lower", "q_upper"):
        need(
            len(getattr(robot, field)) in (0, n),
            f"robot.{field}",
            f"needs {n} joint angles (or none for the UR3's own limits).",
        )
    lo, hi = robot.JointLimits()
    need(
        bool(np.all(lo < hi)),
        "robot.q_lower",
        "every lower limit must be below the upper one.",
    )
    need(
        bool(
            np.all(np.asarray(robot.q0) >= lo)
            and np.all(np.asarray(robot.q0) <= hi)
        ),
        "robot.q0",
        f"lies outside the joint limits [{lo.round(3)}, {hi.round(3)}].",
    )


def _ValidateCamera(scenario: Scenario, need) -> None:
    cam = scenario.camera
    try:
        ValidateDepthCameraConfig(cam.config)
    except DepthCameraConfigError as e:
        raise ScenarioError(
            f"scenario '{scenario.name}': camera.config: {e}"
        ) from e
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


def _ValidateFaults(faults: CellFaultsConfig, need) -> None:
    for field in (
        "camera_translation_error",
        "camera_rpy_error_deg",
        "clamp_position_error",
    ):
        value = getattr(faults, field)
        need(
            len(value) == 3 and all(math.isfinite(v) for v in value),
            f"faults.{field}",
            f"needs 3 finite numbers; got {value}.",
        )
    for field, top, unit in (
        ("image_latency", MAX_IMAGE_LATENCY, " s"),
        ("dropped_frame_fraction", MAX_DROPPED_FRAME_FRACTION, ""),
    ):
        value = getattr(faults, field)
        need(
            0.0 <= value <= top,
            f"faults.{field}",
            f"{value} must lie in [0, {top}]{unit} (0: no fault).",
        )
    for field, (low, high) in (
        ("model_youngs_modulus_scale", MODEL_MODULUS_SCALE_RANGE),
        ("model_length_scale", MODEL_LENGTH_SCALE_RANGE),
    ):
        value = getattr(faults, field)
        need(
            low <= value <= high,
            f"faults.{field}",
            f"{value} must lie in [{low}, {high}] (1: no mismatch).",
        )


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
