"""The closed loop in one Diagram: station + perception + controller.

.. code-block:: text

    station ─ camera0.depth_image ─> DepthCloudProcessor ─> ArcEstimator ─>
      ShapeServoController ─> PoseIntegrator ─> DiffIK ─> station ur3.position
    station ─ ur3.position_measured ─> GripperPoseFromJoints (X_WE) ─> ...

The controller side reads only the station's controller-facing ports
(``ur3.position_measured``, ``camera0.depth_image``, ``camera0.X_WC``), so
the same graph runs against the simulated station and against hardware.
Kinematics use their own arm-only controller plant.
"""

import dataclasses as dc

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.control.kinematics import GripperPoseFromJoints
from drake_shapeservo.control.pose_integrator import (
    AddGripperPoseController,
    PoseIntegrator,
)
from drake_shapeservo.hardware.station import MakeHardwareStation
from drake_shapeservo.perception.arc_estimator import ArcEstimator
from drake_shapeservo.perception.depth_cloud_processor import (
    DepthCloudProcessor,
)
from drake_shapeservo.robot.ur3 import MakeUr3ControllerPlant
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig
from drake_shapeservo.sim.faults import WithImageFaults
from drake_shapeservo.sim.station import MakeSimulatedStation


@dc.dataclass(frozen=True)
class ShapeServoSystems:
    """Handles to the loop's systems inside the Diagram.

    Attributes:
      station: the station (simulated or hardware).
      processor: the DepthCloudProcessor.
      estimator: the ArcEstimator.
      controller: the ShapeServoController.
      integrator: the PoseIntegrator.
      gripper_pose: GripperPoseFromJoints (X_WE from measured joints).
      controller_plant: the arm-only plant used for kinematics.
    """

    station: Diagram
    processor: DepthCloudProcessor
    estimator: ArcEstimator
    controller: ShapeServoController
    integrator: PoseIntegrator
    gripper_pose: GripperPoseFromJoints
    controller_plant: object


@dc.dataclass(frozen=True)
class PerceptionSystems:
    """The measuring half of the loop, as added by AddPerception.

    Attributes:
      gripper_pose: X_WE from the measured joints (controller plant).
      processor: depth image -> rod points in W.
      estimator: rod points -> shape feature and fit status.
      controller_plant: the arm-only plant the kinematics use.
    """

    gripper_pose: GripperPoseFromJoints
    processor: DepthCloudProcessor
    estimator: ArcEstimator
    controller_plant: object


def MakeShapeServoStation(
    scenario: Scenario,
    *,
    hardware: bool = False,
    meshcat: Meshcat | None = None,
) -> Diagram:
    """Builds the station Diagram for a scenario.

    Args:
      scenario: the set-up (validated).
      hardware: False for the simulated station, True for the LCM interface
        to a real UR3 and depth camera (same controller-facing ports).
      meshcat: if given (simulation), the scene is drawn there.

    Returns:
      The Diagram named ``station``; in simulation, its images go through
      sim.faults.WithImageFaults when ``scenario.faults`` has latency or
      dropped frames (the hardware station ignores the faults).

    Raises:
      StationBuildError: the scenario cannot work (reach, grasp, camera).
    """
    if hardware:
        return MakeHardwareStation(scenario)
    station, _ = MakeSimulatedStation(scenario, meshcat=meshcat)
    if scenario.faults.HasImageFaults():
        station = WithImageFaults(
            station,
            scenario.faults,
            camera=scenario.camera.config,
            seed=scenario.seed,
        )
    return station


def AddPerception(
    builder: DiagramBuilder, scenario: Scenario, station: Diagram
) -> PerceptionSystems:
    """Adds FK, the DepthCloudProcessor and the ArcEstimator for a station.

    Reads only the station's controller-facing outputs
    (``ur3.position_measured``, ``camera0.depth_image``, ``camera0.X_WC``).
    """
    X_WBase = scenario.robot.X_WBase.GetDeterministicValue()
    controller_plant = MakeUr3ControllerPlant(X_WBase=X_WBase)
    gripper_pose = builder.AddNamedSystem(
        "gripper_pose", GripperPoseFromJoints(controller_plant=controller_plant)
    )
    builder.Connect(
        station.GetOutputPort("ur3.position_measured"),
        gripper_pose.get_input_port(),
    )
    perception = scenario.perception
    processor = builder.AddNamedSystem(
        "depth_cloud_processor",
        DepthCloudProcessor(
            CameraIntrinsicsFromConfig(scenario.camera.config),
            perception,
            p_WF=scenario.X_WF.GetDeterministicValue().translation(),
            rod_length=scenario.rod.length,
            rod_radius=scenario.rod.radius,
            X_WBase=X_WBase,
        ),
    )
    builder.Connect(
        station.GetOutputPort("camera0.depth_image"),
        processor.GetInputPort("depth_image"),
    )
    builder.Connect(
        station.GetOutputPort("camera0.X_WC"), processor.GetInputPort("X_WC")
    )
    builder.Connect(
        gripper_pose.get_output_port(), processor.GetInputPort("X_WE")
    )
    # The self filter's joints: the same measured port on both stations
    # (the hardware station's comes from the UR status).
    builder.Connect(
        station.GetOutputPort("ur3.position_measured"),
        processor.get_position_measured_input_port(),
    )
    camera = scenario.camera.config
    estimator = builder.AddNamedSystem(
        "arc_estimator",
        ArcEstimator(
            perception,
            tube_radius=scenario.rod.radius,
            period=1.0 / camera.fps,
            seed=scenario.seed,
            # Fit each frame 1 ms after it is captured (processing latency).
            offset=camera.capture_offset + 1e-3,
        ),
    )
    builder.Connect(
        processor.GetOutputPort("rod_points"),
        estimator.GetInputPort("rod_points"),
    )
    return PerceptionSystems(
        gripper_pose=gripper_pose,
        processor=processor,
        estimator=estimator,
        controller_plant=controller_plant,
    )


def BuildShapeServoDiagram(
    scenario: Scenario,
    y_desired: np.ndarray | None = None,
    *,
    hardware: bool = False,
    meshcat: Meshcat | None = None,
    station: Diagram | None = None,
) -> tuple[Diagram, ShapeServoSystems]:
    """Wires the closed loop for a scenario.

    The Diagram has no inputs; it exports the signals a run is measured by
    (closed_loop logs them): ``shape_feature``, ``fit_status``,
    ``controller_status``, ``V_WE_commanded``, ``X_WE_measured``,
    ``ur3.position_measured``, ``ur3.position_commanded`` and, when the
    station has it (simulation), the true ``rod.centerline``, which nothing
    inside the loop reads.

    Args:
      scenario: the set-up.
      y_desired: the desired feature y_d (7,) in W; None resolves the
        scenario's target in simulation (targets.ResolveTarget). Over
        hardware pass it (closed_loop.RunClosedLoop measures it over LCM).
      hardware: build the LCM hardware station instead of the simulation.
      meshcat: Meshcat for the simulated scene.
      station: a prebuilt station to use instead (same ports).

    Returns:
      The Diagram (named ``shape_servo``) and handles to its systems.
    """
    if y_desired is None:
        if hardware:
            raise ValueError(
                "BuildShapeServoDiagram(hardware=True) needs y_desired: the "
                "target cannot be measured in simulation for a real rod; "
                "use closed_loop.RunClosedLoop(hardware=True), which measures "
                "it over LCM, or pass y_desired."
            )
        from drake_shapeservo.targets.shapes import ResolveTarget

        y_desired = ResolveTarget(scenario)
    y_desired = np.asarray(y_desired, dtype=float)
    if y_desired.shape != (7,) or not np.all(np.isfinite(y_desired)):
        raise ValueError(
            f"y_desired must be 7 finite numbers [r, p_C, n]; got {y_desired}."
        )
    builder = DiagramBuilder()
    if station is None:
        station = MakeShapeServoStation(
            scenario, hardware=hardware, meshcat=meshcat
        )
    builder.AddNamedSystem("station", station)

    perception = AddPerception(builder, scenario, station)
    gripper_pose = perception.gripper_pose
    processor = perception.processor
    estimator = perception.estimator
    controller_plant = perception.controller_plant
    X_WE_port = gripper_pose.get_output_port()
    p_WF = scenario.X_WF.GetDeterministicValue().translation()

    controller = builder.AddNamedSystem(
        "shape_servo_controller",
        ShapeServoController(scenario.controller, p_WF=p_WF),
    )
    y_d_source = builder.AddNamedSystem(
        "shape_feature_desired", ConstantVectorSource(y_desired)
    )
    ydot_d_source = builder.AddNamedSystem(
        "shape_feature_rate_desired", ConstantVectorSource(np.zeros(7))
    )
    for name, port in [
        ("shape_feature", estimator.GetOutputPort("shape_feature")),
        ("fit_status", estimator.GetOutputPort("fit_status")),
        ("rod_points", processor.GetOutputPort("rod_points")),
        ("shape_feature_desired", y_d_source.get_output_port()),
        ("shape_feature_rate_desired", ydot_d_source.get_output_port()),
        ("X_WE_measured", X_WE_port),
    ]:
        builder.Connect(port, controller.GetInputPort(name))

    integrator = builder.AddNamedSystem(
        "pose_integrator", PoseIntegrator(scenario.controller)
    )
    builder.Connect(
        controller.GetOutputPort("V_WE_commanded"),
        integrator.GetInputPort("V_WE_commanded"),
    )
    builder.Connect(X_WE_port, integrator.GetInputPort("X_WE_measured"))

    diff_ik = AddGripperPoseController(
        builder,
        controller_plant=controller_plant,
        robot=scenario.robot,
        controller=scenario.controller,
    )
    builder.Connect(
        integrator.GetOutputPort("X_WE_desired"), diff_ik.X_WE_desired
    )
    builder.Connect(
        station.GetOutputPort("ur3.position_measured"),
        diff_ik.position_measured,
    )
    builder.Connect(
        diff_ik.position_commanded, station.GetInputPort("ur3.position")
    )

    for name, port in [
        ("shape_feature", estimator.GetOutputPort("shape_feature")),
        ("fit_status", estimator.GetOutputPort("fit_status")),
        ("controller_status", controller.GetOutputPort("controller_status")),
        ("V_WE_commanded", controller.GetOutputPort("V_WE_commanded")),
        ("X_WE_measured", X_WE_port),
        (
            "ur3.position_measured",
            station.GetOutputPort("ur3.position_measured"),
        ),
        ("ur3.position_commanded", diff_ik.position_commanded),
    ]:
        builder.ExportOutput(port, name)
    if station.HasOutputPort("rod.centerline"):
        builder.ExportOutput(
            station.GetOutputPort("rod.centerline"), "rod.centerline"
        )

    diagram = builder.Build()
    diagram.set_name("shape_servo")
    return diagram, ShapeServoSystems(
        station=station,
        processor=processor,
        estimator=estimator,
        controller=controller,
        integrator=integrator,
        gripper_pose=gripper_pose,
        controller_plant=controller_plant,
    )
