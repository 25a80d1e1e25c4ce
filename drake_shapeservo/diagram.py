"""The closed loop in one Diagram: station + perception + controller.

.. code-block:: text

    station ─ camera0.depth_image ─> DepthCloudProcessor ─> ArcEstimator ─>
      ShapeServoController ─> PoseIntegrator ─> DiffIK ─> station ur3.position
    station ─ ur3.position_measured ─> GripperPoseFromJoints (X_WE) ─> ...

With ``controller.feature: centerline`` (docs/design.md 2.5) the arc's two
boxes are replaced, the rest is the same:

    DepthCloudProcessor ─> CentrelineEstimator ─> CentrelineServoController
      (─< ModelShapeJacobian for the model Jacobians) ─> PoseIntegrator ...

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

from drake_shapeservo.control.centreline.controller import (
    MODEL_JACOBIANS,
    CentrelineServoController,
)
from drake_shapeservo.control.centreline.model_jacobian import (
    ModelShapeJacobian,
)
from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.control.kinematics import GripperPoseFromJoints
from drake_shapeservo.control.pose_integrator import (
    AddGripperPoseController,
    PoseIntegrator,
)
from drake_shapeservo.hardware.station import MakeHardwareStation
from drake_shapeservo.perception.arc_estimator import ArcEstimator
from drake_shapeservo.perception.centreline_estimator import (
    CentrelineEstimator,
)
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
      estimator: the ArcEstimator (feature arc) or the CentrelineEstimator
        (feature centerline).
      controller: the ShapeServoController or the
        CentrelineServoController.
      integrator: the PoseIntegrator.
      gripper_pose: GripperPoseFromJoints (X_WE from measured joints).
      controller_plant: the arm-only plant used for kinematics.
      shape_jacobian: the ModelShapeJacobian (centreline with a model
        Jacobian), else None.
    """

    station: Diagram
    processor: DepthCloudProcessor
    estimator: ArcEstimator | CentrelineEstimator
    controller: ShapeServoController | CentrelineServoController
    integrator: PoseIntegrator
    gripper_pose: GripperPoseFromJoints
    controller_plant: object
    shape_jacobian: ModelShapeJacobian | None = None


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
    return WithScenarioFaults(scenario, station)


def WithScenarioFaults(scenario: Scenario, station: Diagram) -> Diagram:
    """The simulated station as the loop sees it: its images through
    sim.faults.WithImageFaults when ``scenario.faults`` has latency or
    dropped frames, else the station itself.

    For a station built beforehand (MakeSimulatedStation), e.g. one the
    start was measured on, before it is handed to BuildShapeServoDiagram.
    """
    if not scenario.faults.HasImageFaults():
        return station
    return WithImageFaults(
        station,
        scenario.faults,
        camera=scenario.camera.config,
        seed=scenario.seed,
    )


def _AddMeasurement(
    builder: DiagramBuilder, scenario: Scenario, station: Diagram
):
    """FK (X_WE) and the DepthCloudProcessor, as both features use them;
    returns (gripper_pose, processor, controller_plant)."""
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
    return gripper_pose, processor, controller_plant


def _EstimatorOffset(scenario: Scenario) -> float:
    # Estimate each frame 1 ms after it is captured (processing latency).
    return scenario.camera.config.capture_offset + 1e-3


def AddPerception(
    builder: DiagramBuilder, scenario: Scenario, station: Diagram
) -> PerceptionSystems:
    """Adds FK, the DepthCloudProcessor and the ArcEstimator for a station.

    Reads only the station's controller-facing outputs
    (``ur3.position_measured``, ``camera0.depth_image``, ``camera0.X_WC``).
    """
    gripper_pose, processor, controller_plant = _AddMeasurement(
        builder, scenario, station
    )
    camera = scenario.camera.config
    estimator = builder.AddNamedSystem(
        "arc_estimator",
        ArcEstimator(
            scenario.perception,
            tube_radius=scenario.rod.radius,
            period=1.0 / camera.fps,
            seed=scenario.seed,
            offset=_EstimatorOffset(scenario),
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


def AddCentrelinePerception(
    builder: DiagramBuilder, scenario: Scenario, station: Diagram
) -> PerceptionSystems:
    """Adds FK, the DepthCloudProcessor and the CentrelineEstimator (with
    the rod the controller believes, targets.centreline.
    CentrelineEstimatorArgs) for a station; its ``estimator`` is the
    CentrelineEstimator. Reads the same station ports as AddPerception."""
    from drake_shapeservo.targets.centreline import CentrelineEstimatorArgs

    gripper_pose, processor, controller_plant = _AddMeasurement(
        builder, scenario, station
    )
    estimator = builder.AddNamedSystem(
        "centreline_estimator",
        CentrelineEstimator(
            **CentrelineEstimatorArgs(scenario),
            period=1.0 / scenario.camera.config.fps,
            offset=_EstimatorOffset(scenario),
        ),
    )
    for source, name in (
        (processor.GetOutputPort("rod_points"), "rod_points"),
        (gripper_pose.get_output_port(), "X_WG_measured"),
        (station.GetOutputPort("camera0.X_WC"), "X_WC"),
    ):
        builder.Connect(source, estimator.GetInputPort(name))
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
    centreline_desired: np.ndarray | None = None,
) -> tuple[Diagram, ShapeServoSystems]:
    """Wires the closed loop for a scenario.

    The Diagram has no inputs; it exports the signals a run is measured by
    (closed_loop logs them): ``shape_feature``, ``fit_status``,
    ``controller_status``, ``V_WE_commanded``, ``X_WE_measured``,
    ``ur3.position_measured``, ``ur3.position_commanded`` and, when the
    station has it (simulation), the true ``rod.centerline``, which nothing
    inside the loop reads. With ``controller.feature: centerline``,
    ``centreline``, ``centreline_status`` and ``centreline_desired`` (the
    (3 M,) point-major points in W [m] and the estimate's FitStatus)
    replace ``shape_feature`` and ``fit_status``.

    Args:
      scenario: the set-up.
      y_desired: the desired feature y_d (7,) in W (feature arc); None
        resolves the scenario's target in simulation
        (targets.ResolveTarget). Over hardware pass it
        (closed_loop.RunClosedLoop measures it over LCM).
      hardware: build the LCM hardware station instead of the simulation.
      meshcat: Meshcat for the simulated scene.
      station: a prebuilt station to use instead (same ports).
      centreline_desired: feature centerline: the desired points (3 M,)
        point-major in W [m], or for ``target.kind: sequence`` the shapes
        (S, 3 M) a CentrelineTargetSequence steps through (it then also
        exports ``centreline_target_index`` and
        ``centreline_target_count``); None resolves the scenario's target
        in simulation (targets.centreline.ResolveCentrelineTargets).

    Returns:
      The Diagram (named ``shape_servo``) and handles to its systems.
    """
    if scenario.controller.feature == "centerline":
        return _BuildCentrelineDiagram(
            scenario,
            y_desired=y_desired,
            hardware=hardware,
            meshcat=meshcat,
            station=station,
            centreline_desired=centreline_desired,
        )
    if centreline_desired is not None:
        raise ValueError(
            "centreline_desired is for controller.feature centerline; this "
            "scenario servos the arc (pass y_desired)."
        )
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
    builder, station = _NewBuilder(scenario, station, hardware, meshcat)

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

    integrator, diff_ik = _AddMotion(
        builder, scenario, station, controller, X_WE_port, controller_plant
    )
    _ExportSignals(
        builder,
        station,
        [
            ("shape_feature", estimator.GetOutputPort("shape_feature")),
            ("fit_status", estimator.GetOutputPort("fit_status")),
        ],
        controller,
        X_WE_port,
        diff_ik,
    )
    return _Built(
        builder,
        station=station,
        processor=processor,
        estimator=estimator,
        controller=controller,
        integrator=integrator,
        gripper_pose=gripper_pose,
        controller_plant=controller_plant,
    )


def _NewBuilder(scenario, station, hardware, meshcat):
    """(builder, station): a DiagramBuilder holding ``station`` (named
    "station"), made by MakeShapeServoStation when None."""
    builder = DiagramBuilder()
    if station is None:
        station = MakeShapeServoStation(
            scenario, hardware=hardware, meshcat=meshcat
        )
    builder.AddNamedSystem("station", station)
    return builder, station


def _Built(builder, **systems) -> tuple[Diagram, ShapeServoSystems]:
    """The built diagram, named "shape_servo" for either feature, and its
    ShapeServoSystems(**systems)."""
    diagram = builder.Build()
    diagram.set_name("shape_servo")
    return diagram, ShapeServoSystems(**systems)


def _AddMotion(
    builder, scenario, station, controller, X_WE_port, controller_plant
):
    """The command's way to the arm: PoseIntegrator and DiffIK, the same
    for both features; returns (integrator, diff_ik ports)."""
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
    return integrator, diff_ik


def _ExportSignals(builder, station, feature_ports, controller, X_WE, diff_ik):
    """Exports the feature's ports, then those both features share."""
    for name, port in [
        *feature_ports,
        ("controller_status", controller.GetOutputPort("controller_status")),
        ("V_WE_commanded", controller.GetOutputPort("V_WE_commanded")),
        ("X_WE_measured", X_WE),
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


def _CheckedCentrelineTarget(scenario, centreline_desired, hardware):
    """The desired shapes (S, 3 M): given ((3 M,) or, for a sequence
    target, (S, 3 M)), or resolved in simulation (S = 1 unless the target
    is a sequence)."""
    size = 3 * scenario.controller.num_points
    sequence = scenario.target.kind == "sequence"
    if centreline_desired is None:
        if hardware:
            raise ValueError(
                "BuildShapeServoDiagram(hardware=True) with feature "
                "centerline needs centreline_desired (3 M points in W): the "
                "target cannot be measured in simulation for a real rod."
            )
        from drake_shapeservo.targets.centreline import (
            ResolveCentrelineTargets,
        )

        centreline_desired = ResolveCentrelineTargets(scenario).shapes
    shapes = np.asarray(centreline_desired, dtype=float)
    if shapes.ndim == 1:
        shapes = shapes[None, :]
    if (
        shapes.ndim != 2
        or shapes.shape[1] != size
        or (shapes.shape[0] != 1 and not sequence)
        or shapes.shape[0] < 1
        or not np.all(np.isfinite(shapes))
    ):
        raise ValueError(
            f"centreline_desired must be {size} finite numbers (M = "
            f"{size // 3} points, point-major, in W), or (S, {size}) for a "
            f"target.kind sequence; got shape {np.shape(centreline_desired)}"
            f" with target.kind {scenario.target.kind!r}."
        )
    return shapes


def _AddCentrelineTarget(builder, scenario, shapes, estimator):
    """The desired centreline's source: constant, or for a sequence target
    a CentrelineTargetSequence fed by the estimate (docs/design.md 2.5).

    Returns:
      The source's ``centreline_desired`` port and the extra signals to
      export (a sequence's ``centreline_target_index`` and
      ``centreline_target_count``).
    """
    if scenario.target.kind != "sequence":
        desired = builder.AddNamedSystem(
            "centreline_desired", ConstantVectorSource(shapes[0])
        )
        return desired.get_output_port(), []
    from drake_shapeservo.targets.centreline_sequence import (
        CentrelineTargetSequence,
    )

    sequence = builder.AddNamedSystem(
        "centreline_target_sequence",
        CentrelineTargetSequence(
            shapes, scenario.target, period=1.0 / scenario.camera.config.fps
        ),
    )
    builder.Connect(
        estimator.GetOutputPort("centreline"),
        sequence.get_centreline_input_port(),
    )
    builder.Connect(
        estimator.GetOutputPort("centreline_status"),
        sequence.get_centreline_status_input_port(),
    )
    extra = [
        (name, sequence.GetOutputPort(name))
        for name in ("centreline_target_index", "centreline_target_count")
    ]
    return sequence.GetOutputPort("centreline_desired"), extra


def _BuildCentrelineDiagram(
    scenario, *, y_desired, hardware, meshcat, station, centreline_desired
):
    """BuildShapeServoDiagram for controller.feature centerline."""
    if y_desired is not None:
        raise ValueError(
            "y_desired is the arc's target; with controller.feature "
            "centerline pass centreline_desired (3 M points)."
        )
    centreline_desired = _CheckedCentrelineTarget(
        scenario, centreline_desired, hardware
    )
    builder, station = _NewBuilder(scenario, station, hardware, meshcat)
    perception = AddCentrelinePerception(builder, scenario, station)
    estimator = perception.estimator
    X_WE_port = perception.gripper_pose.get_output_port()
    config = scenario.controller
    model_rod = scenario.faults.ModelRod(scenario.rod)
    controller = builder.AddNamedSystem(
        "centreline_servo_controller",
        CentrelineServoController(config, length_scale=model_rod.length),
    )
    desired, target_signals = _AddCentrelineTarget(
        builder, scenario, centreline_desired, estimator
    )
    for name, port in [
        ("centreline", estimator.GetOutputPort("centreline")),
        ("centreline_status", estimator.GetOutputPort("centreline_status")),
        ("centreline_desired", desired),
        ("X_WE_measured", X_WE_port),
    ]:
        builder.Connect(port, controller.GetInputPort(name))
    shape_jacobian = None
    if config.jacobian in MODEL_JACOBIANS:
        # The controller's belief of the rod: the measured clamp X_WF (a
        # clamp fault moves only the simulated one) and faults.ModelRod.
        shape_jacobian = builder.AddNamedSystem(
            "model_shape_jacobian",
            ModelShapeJacobian(
                rod=model_rod,
                X_WF=scenario.X_WF.GetDeterministicValue(),
                gravity=scenario.gravity,
                num_points=config.num_points,
                period=config.jacobian_period,
            ),
        )
        builder.Connect(X_WE_port, shape_jacobian.GetInputPort("X_WG_measured"))
        builder.Connect(
            shape_jacobian.GetOutputPort("shape_jacobian"),
            controller.GetInputPort("shape_jacobian"),
        )
    integrator, diff_ik = _AddMotion(
        builder,
        scenario,
        station,
        controller,
        X_WE_port,
        perception.controller_plant,
    )
    _ExportSignals(
        builder,
        station,
        [
            ("centreline", estimator.GetOutputPort("centreline")),
            ("centreline_status", estimator.GetOutputPort("centreline_status")),
            ("centreline_desired", desired),
            *target_signals,
        ],
        controller,
        X_WE_port,
        diff_ik,
    )
    return _Built(
        builder,
        station=station,
        processor=perception.processor,
        estimator=estimator,
        controller=controller,
        integrator=integrator,
        gripper_pose=perception.gripper_pose,
        controller_plant=perception.controller_plant,
        shape_jacobian=shape_jacobian,
    )
