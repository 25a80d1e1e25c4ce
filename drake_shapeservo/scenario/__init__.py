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

Each section's dataclass is the one source of its defaults: the systems take
these dataclasses (``ArcEstimator(config=PerceptionConfig(...))``), never a
copy of their fields. This package sits low in the layering (it imports only
``common`` and ``robot``) so that every layer above may read it.

Modules: ``robot``, ``rod``, ``camera``, ``perception``, ``controller``,
``target``, ``hardware`` (one section each), ``schema`` (the whole
``Scenario``) and ``loading`` (files, names, validation).
"""

from drake_shapeservo.scenario.camera import (
    CameraPoseLookingAt,
    CameraSection,
    DepthCameraConfig,
    DepthCameraConfigError,
)
from drake_shapeservo.scenario.controller import ControllerConfig
from drake_shapeservo.scenario.hardware import HardwareConfig, LcmConfig
from drake_shapeservo.scenario.loading import (
    DEFAULT_SCENARIO_NAME,
    DefaultScenariosFile,
    ListScenarios,
    LoadScenario,
    LoadScenarioFromString,
    ValidateScenario,
)
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
    PerceptionConfig,
)
from drake_shapeservo.scenario.robot import RobotConfig
from drake_shapeservo.scenario.rod import RodConfig, RodConfigError
from drake_shapeservo.scenario.schema import Scenario, ScenarioError
from drake_shapeservo.scenario.target import TargetConfig

__all__ = [
    "DEFAULT_SCENARIO_NAME",
    "CameraPoseLookingAt",
    "CameraSection",
    "CloudFilterParams",
    "CloudProcessingError",
    "ControllerConfig",
    "DefaultScenariosFile",
    "DepthCameraConfig",
    "DepthCameraConfigError",
    "HardwareConfig",
    "LcmConfig",
    "ListScenarios",
    "LoadScenario",
    "LoadScenarioFromString",
    "PerceptionConfig",
    "RobotConfig",
    "RodConfig",
    "RodConfigError",
    "Scenario",
    "ScenarioError",
    "TargetConfig",
    "ValidateScenario",
]
