"""The whole scenario: one shape-servoing set-up as a tree of dataclasses."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc

from pydrake.common.schema import Transform
from pydrake.multibody.plant import MultibodyPlantConfig

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario.camera import CameraSection
from drake_shapeservo.scenario.controller import ControllerConfig
from drake_shapeservo.scenario.faults import CellFaultsConfig
from drake_shapeservo.scenario.hardware import HardwareConfig
from drake_shapeservo.scenario.perception import PerceptionConfig
from drake_shapeservo.scenario.robot import RobotConfig
from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.scenario.target import TargetConfig


class ScenarioError(ShapeServoError, ValueError):
    """A scenario file or a scenario's values are invalid."""


def _DefaultPlantConfig() -> MultibodyPlantConfig:
    # Weld constraints (the grasp) need a discrete plant with SAP.
    return MultibodyPlantConfig(
        time_step=0.002, discrete_contact_approximation="sap"
    )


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
      faults: the faults of a real cell the simulation adds (camera and
        clamp pose errors, image latency, dropped frames); none by default.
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
    faults: CellFaultsConfig = dc.field(default_factory=CellFaultsConfig)
