"""The shape-servo station: the plant side of the closed loop.

``MakeShapeServoStation(scenario)`` builds, from a scenario, a Diagram named
``station`` that holds a discrete (SAP) MultibodyPlant with the UR3 (joint PD
position servos inside the plant), the elastic rod clamped at F and welded to
the gripper's grasp frame at G, and a depth camera. Its ports are the same
for simulation and hardware (``hardware=True``, see hardware_station.py):

.. pydrake_system::
    name: station
    input_ports:
    - ur3.position
    output_ports:
    - ur3.position_measured
    - ur3.velocity_estimated
    - camera0.depth_image
    - camera0.X_WC
    - rod.centerline (simulation only, for analysis)

``ur3.position`` is the commanded joint position (6, rad); the servo's
desired velocity is zero. ``rod.centerline`` is the ground-truth rod
centreline (3 (N+1), node positions in W stacked [x0, y0, z0, x1, ...]); it
is for analysis and must never be used by a controller. With a camera pose
fault (``scenario.faults``) the camera renders from its true pose and
``camera0.X_WC`` is still the calibrated one; with a clamp fault the rod is
clamped at the true clamp pose (sim.faults.TrueCameraPose, TrueClampPose).

The initial state (the station's default context) has the UR3 at
``scenario.robot.q0`` and the rod at rest: its static equilibrium for the
clamp pose X_WF and the grasp pose X_WE(q0), so simulations start quiet.
The build refuses a q0 at which a UR3 joint would need more than its rated
torque to stand still, holding the arm's weight and the rod's push
(sim/holding_torque.py), before anything is simulated.
"""

import dataclasses as dc
import re

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import (
    LoadModelDirectives,
    ProcessModelDirectives,
)
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.systems.framework import (
    BasicVector,
    Diagram,
    DiagramBuilder,
    LeafSystem,
)
from pydrake.systems.primitives import (
    ConstantValueSource,
    Demultiplexer,
    MatrixGain,
)

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.models import MakeParser
from drake_shapeservo.robot.ur3 import (
    BASE_FRAME_NAME,
    GRASP_FRAME_NAME,
    UR3_GRASP_REACH,
    UR3_JOINT_POSITION_LIMITS,
    UR3_NUM_JOINTS,
    UR3_SHOULDER_POSITION,
    MakeUr3ControllerPlant,
    SetUr3PositionControlGains,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.camera import (
    AddDepthCamera,
    AddPerceptionSceneGraph,
    CameraIntrinsicsFromConfig,
)
from drake_shapeservo.sim.faults import TrueCameraPose, TrueClampPose
from drake_shapeservo.sim.holding_torque import CheckHoldingTorques
from drake_shapeservo.sim.rod import (
    AddRod,
    AddRodGraspWeld,
    RodEquilibriumError,
    RodEquilibriumSolution,
    RodModel,
    SolveRodEquilibrium,
)

# Share of the rod's centreline nodes the camera must see at the start.
_MIN_VISIBLE_FRACTION = 0.9


class StationBuildError(ShapeServoError, ValueError):
    """A scenario describes a station that cannot work; says why."""


@dc.dataclass(frozen=True)
class StationParts:
    """Handles into a simulated station, for tests and analysis.

    Attributes:
      plant: the simulation plant (never give it to a controller).
      ur3: the UR3's model instance.
      rod: handles to the rod's bodies and joints.
      initial_rod_positions: the rod's joint angles at the start (rest).
      X_WE0: the grasp frame's initial pose in W.
      holding_torque_ratio: the largest ratio, over the UR3's joints, of
        the torque that holds the arm at q0 (its weight and the rod's push)
        to the joint's rated torque (sim/holding_torque.py); at most 1.
    """

    plant: MultibodyPlant
    ur3: object
    rod: RodModel
    initial_rod_positions: np.ndarray
    X_WE0: RigidTransform
    holding_torque_ratio: float


class RodCenterlineOutput(LeafSystem):
    """Reads the rod's node positions off the plant's body poses.

    .. pydrake_system::
        name: RodCenterlineOutput
        input_ports:
        - body_poses
        output_ports:
        - centerline

    ``centerline`` is 3 (N+1) numbers, node positions p_WNi in W (m),
    stacked node after node, F first. Stateless: the output is a function
    of the input alone (the node bodies' indices are the model's structure,
    fixed at construction like a port's size).
    """

    def __init__(self, rod: RodModel):
        super().__init__()
        self._indices = tuple(
            int(b.index()) for b in (*rod.segments, rod.end_body)
        )
        self._body_poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self.DeclareVectorOutputPort(
            "centerline", 3 * len(self._indices), self._CalcCenterline
        )

    def get_body_poses_input_port(self):
        return self._body_poses_port

    def _CalcCenterline(self, context, output: BasicVector):
        poses = self._body_poses_port.Eval(context)
        output.SetFromVector(
            np.concatenate([poses[i].translation() for i in self._indices])
        )


def GraspPoseAt(scenario: Scenario, q: np.ndarray) -> RigidTransform:
    """X_WE: the grasp frame's pose for UR3 joint positions q (6, rad)."""
    plant = MakeUr3ControllerPlant(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue()
    )
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q, dtype=float))
    return plant.CalcRelativeTransform(
        context, plant.world_frame(), plant.GetFrameByName(GRASP_FRAME_NAME)
    )


def RestRodPositions(
    scenario: Scenario, q_ur3: np.ndarray
) -> tuple[np.ndarray, RigidTransform]:
    """The rod's joint angles at rest with the UR3 at q_ur3.

    Returns:
      (rod joint angles, X_WE) where X_WE is the grasp pose.

    Raises:
      StationBuildError: the rod cannot reach the grasp, or the rod has no
        verified rest shape there.
    """
    solution, X_WE = _RestRod(scenario, q_ur3)
    return solution.q, X_WE


def _RestRod(
    scenario: Scenario, q_ur3: np.ndarray
) -> tuple[RodEquilibriumSolution, RigidTransform]:
    """The rod's rest shape with the UR3 at q_ur3, and the grasp pose X_WE;
    raises as RestRodPositions."""
    X_WF = TrueClampPose(scenario)
    X_WE = GraspPoseAt(scenario, q_ur3)
    _CheckReach(scenario, X_WF, X_WE)
    try:
        # The grasp weld puts the rod end frame G on the grasp frame E
        # (AddRodGraspWeld's X_GraspRodEnd is the identity): X_WG = X_WE.
        solution = SolveRodEquilibrium(
            scenario.rod, X_WF, X_WE, gravity=scenario.gravity
        )
    except RodEquilibriumError as e:
        raise StationBuildError(
            f"scenario '{scenario.name}': the grasped end is not at the "
            f"gripper's grasp pose: the rod has no rest shape that meets it "
            f"({e}). Change robot.q0 or X_WF."
        ) from e
    return solution, X_WE


def _CheckReach(scenario: Scenario, X_WF, X_WE) -> None:
    p_WF = X_WF.translation()
    L = scenario.rod.length
    gap = np.linalg.norm(X_WE.translation() - p_WF)
    if gap >= 0.98 * L:
        raise StationBuildError(
            f"scenario '{scenario.name}': the grasp is {gap:.3f} m from the "
            f"clamp F but the rod is only {L} m long (it would be pulled "
            "straight): move robot.q0 closer to X_WF or lengthen the rod."
        )
    X_WBase = scenario.robot.X_WBase.GetDeterministicValue()
    p_WShoulder = X_WBase.multiply(UR3_SHOULDER_POSITION)
    if np.linalg.norm(p_WF - p_WShoulder) - L > UR3_GRASP_REACH:
        raise StationBuildError(
            f"scenario '{scenario.name}': the clamp F is "
            f"{np.linalg.norm(p_WF - p_WShoulder):.3f} m from the UR3's "
            f"shoulder; with a {L} m rod the grasped end can lie up to "
            f"{np.linalg.norm(p_WF - p_WShoulder) - L:.3f} m beyond the "
            f"robot's {UR3_GRASP_REACH} m reach everywhere: the rod is out "
            "of reach. Move X_WF towards the robot."
        )


def CheckCameraSeesRod(scenario: Scenario, centerline_W: np.ndarray) -> float:
    """Checks the rod projects into the image at the initial state.

    Args:
      centerline_W: rod node positions (K, 3) in W.

    Returns:
      The fraction of nodes inside the image and the depth range [z_near,
      z_far].

    Raises:
      StationBuildError: fewer than 90% of the nodes are visible.
    """
    info = CameraIntrinsicsFromConfig(scenario.camera.config)
    X_CW = TrueCameraPose(scenario).inverse()
    p_C = (X_CW.rotation().matrix() @ centerline_W.T).T + X_CW.translation()
    z = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = info.focal_x() * p_C[:, 0] / z + info.center_x()
        v = info.focal_y() * p_C[:, 1] / z + info.center_y()
    cfg = scenario.camera.config
    visible = (
        (z > cfg.z_near)
        & (z < cfg.z_far)
        & (u >= 0)
        & (u < info.width())
        & (v >= 0)
        & (v < info.height())
    )
    fraction = float(np.mean(visible))
    if fraction < _MIN_VISIBLE_FRACTION:
        raise StationBuildError(
            f"scenario '{scenario.name}': the camera sees only "
            f"{100 * fraction:.0f}% of the rod at the start (need "
            f"{100 * _MIN_VISIBLE_FRACTION:.0f}%): aim camera.X_WC at the "
            f"rod (its nodes span {centerline_W.min(axis=0).round(3)} to "
            f"{centerline_W.max(axis=0).round(3)} m in W)."
        )
    return fraction


def MakeSimulatedStation(
    scenario: Scenario, *, meshcat: Meshcat | None = None
) -> tuple[Diagram, StationParts]:
    """Builds the simulated station Diagram, named ``station``, and handles.

    The controller-facing ports are those of the hardware station
    (``drake_shapeservo.hardware.station``); ``diagram.MakeShapeServoStation``
    picks one of the two.

    Raises:
      StationBuildError: the scenario cannot work (reach, grasp, camera).
      HoldingTorqueError: a UR3 joint would need more than its rated
        torque to hold the arm at q0 (its weight and the rod's push).
    """
    q0 = _CheckedInitialJoints(scenario)
    rest, X_WE0 = _RestRod(scenario, q0)
    rod_q0 = rest.q
    holding_torque_ratio = CheckHoldingTorques(
        scenario, q0, end_wrench=rest.end_wrench, where="robot.q0"
    )

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    plant.set_name("plant")
    ur3, rod = _AddUr3AndRod(plant, scenario)
    plant.SetDefaultPositions(ur3, q0)
    plant.SetDefaultPositions(rod.model_instance, rod_q0)
    _ExportUr3Ports(builder, plant, ur3)
    _ExportCameraPorts(builder, plant, scene_graph, scenario)
    _ExportRodCenterline(builder, plant, rod)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    station = builder.Build()
    station.set_name("station")

    # The camera must see the rod at the start.
    context = station.CreateDefaultContext()
    nodes = station.GetOutputPort("rod.centerline").Eval(context).reshape(-1, 3)
    CheckCameraSeesRod(scenario, nodes)
    parts = StationParts(
        plant=plant,
        ur3=ur3,
        rod=rod,
        initial_rod_positions=rod_q0,
        X_WE0=X_WE0,
        holding_torque_ratio=holding_torque_ratio,
    )
    return station, parts


def _CheckedInitialJoints(scenario: Scenario) -> np.ndarray:
    """robot.q0 as an array, checked against the UR3's joint limits."""
    q0 = np.asarray(scenario.robot.q0, dtype=float)
    lo, hi = UR3_JOINT_POSITION_LIMITS
    if np.any(q0 < lo) or np.any(q0 > hi):
        raise StationBuildError(
            f"scenario '{scenario.name}': robot.q0 = {q0} is outside the "
            f"joint limits [{lo}, {hi}] rad."
        )
    return q0


def _AddUr3AndRod(
    plant: MultibodyPlant, scenario: Scenario
) -> tuple[object, RodModel]:
    """Adds the scene, the UR3's servos and the grasped rod; finalizes.

    Returns:
      (the UR3's model instance, the rod's handles).
    """
    ur3, frame_F = _AddScene(plant, scenario)
    SetUr3PositionControlGains(
        plant, ur3, kp=scenario.robot.kp, kd=scenario.robot.kd
    )
    rod = AddRod(
        plant, scenario.rod, X_PF=RigidTransform(), parent_frame=frame_F
    )
    AddRodGraspWeld(plant, rod, plant.GetFrameByName(GRASP_FRAME_NAME, ur3))
    if not scenario.gravity:
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    return ur3, rod


def _ExportUr3Ports(
    builder: DiagramBuilder, plant: MultibodyPlant, ur3
) -> None:
    """Exports ``ur3.position`` (in) and the measured joint state (out)."""
    n = UR3_NUM_JOINTS
    # Joint position command -> the servo's desired state [q_d; v_d = 0].
    to_state = builder.AddNamedSystem(
        "ur3.position_to_desired_state",
        MatrixGain(np.vstack([np.eye(n), np.zeros((n, n))])),
    )
    builder.Connect(
        to_state.get_output_port(), plant.get_desired_state_input_port(ur3)
    )
    builder.ExportInput(to_state.get_input_port(), "ur3.position")

    demux = builder.AddNamedSystem("ur3.state_demux", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(ur3), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), "ur3.position_measured")
    builder.ExportOutput(demux.get_output_port(1), "ur3.velocity_estimated")


def _ExportCameraPorts(
    builder: DiagramBuilder, plant: MultibodyPlant, scene_graph, scenario
) -> None:
    """Adds camera0 and exports ``camera0.depth_image`` and ``.X_WC``.

    The camera renders a SceneGraph of its own holding the plant's
    perception geometry (sim.camera.AddPerceptionSceneGraph): the plant's
    SceneGraph, updated on every time step, then holds no render engine.
    """
    camera_scene = AddPerceptionSceneGraph(
        builder, plant, scene_graph, name="camera0_scene_graph"
    )
    camera = AddDepthCamera(
        builder,
        camera_scene,
        config=scenario.camera.config,
        X_PC=TrueCameraPose(scenario),
        seed=scenario.seed,
        name="camera0",
    )
    builder.ExportOutput(camera.depth_image, "camera0.depth_image")
    builder.ExportOutput(
        _CalibratedX_WC(builder, scenario, camera), "camera0.X_WC"
    )


def _CalibratedX_WC(builder: DiagramBuilder, scenario: Scenario, camera):
    """The X_WC the controller reads: the calibration, not the true pose.

    Without a camera pose fault (scenario.faults) the two agree and this is
    the sensor's own pose output.
    """
    if not scenario.faults.HasCameraPoseError():
        return camera.X_WC
    calibration = builder.AddNamedSystem(
        "camera0.X_WC_calibrated",
        ConstantValueSource(AbstractValue.Make(scenario.camera.CalcX_WC())),
    )
    return calibration.get_output_port()


def _ExportRodCenterline(
    builder: DiagramBuilder, plant: MultibodyPlant, rod: RodModel
) -> None:
    """Exports the ground-truth ``rod.centerline`` (analysis only)."""
    centerline = builder.AddNamedSystem(
        "rod.centerline_output", RodCenterlineOutput(rod)
    )
    builder.Connect(
        plant.get_body_poses_output_port(),
        centerline.get_body_poses_input_port(),
    )
    builder.ExportOutput(centerline.get_output_port(), "rod.centerline")


def _AddScene(plant: MultibodyPlant, scenario: Scenario):
    """Adds the scene's models (scenario.scene) and welds them in place.

    The directives say what is in the scene (the UR3 with its gripper, the
    rod clamp, the camera housing); the scenario says where: ur3::base_link
    at robot.X_WBase, rod_clamp::F at X_WF, camera0_mount::C at the camera
    pose.

    Returns:
      (the UR3's model instance, the clamp frame F).

    Raises:
      StationBuildError: the directives lack one of the three models.
    """
    parser = MakeParser(plant)
    try:
        directives = LoadModelDirectives(
            parser.package_map().ResolveUrl(scenario.scene)
            if scenario.scene.startswith("package://")
            else scenario.scene
        )
        models = SdfModelTexts(directives, parser.package_map())
        if models is None:
            ProcessModelDirectives(directives, plant, parser)
        else:
            for text in models:
                parser.AddModelsFromString(text, "sdf")
    except RuntimeError as e:
        raise StationBuildError(
            f"scenario '{scenario.name}': scene '{scenario.scene}': {e}"
        ) from e
    placements = [
        (
            "ur3",
            BASE_FRAME_NAME,
            scenario.robot.X_WBase.GetDeterministicValue(),
        ),
        ("rod_clamp", "F", TrueClampPose(scenario)),
        ("camera0_mount", "C", TrueCameraPose(scenario)),
    ]
    frames = {}
    for model, frame, X_WP in placements:
        if not plant.HasModelInstanceNamed(model):
            raise StationBuildError(
                f"scenario '{scenario.name}': scene '{scenario.scene}' has no "
                f"model named '{model}'; the station needs 'ur3', "
                "'rod_clamp' and 'camera0_mount' (see "
                "models/scene/shape_servo.dmd.yaml)."
            )
        instance = plant.GetModelInstanceByName(model)
        frames[model] = plant.GetFrameByName(frame, instance)
        plant.WeldFrames(plant.world_frame(), frames[model], X_WP)
    return plant.GetModelInstanceByName("ur3"), frames["rod_clamp"]


# The first <model name="..."> of an SDF text, and every <uri>.
_SDF_MODEL_NAME = re.compile(r"""<model\s+name\s*=\s*(["'])([^"']*)\1""")
_SDF_URI = re.compile(r"<uri>\s*([^<]*?)\s*</uri>")
_XML_COMMENT = re.compile(r"<!--.*?-->", re.DOTALL)
_PLAIN_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def SdfModelTexts(directives, package_map) -> list[str] | None:
    """The scene's models as SDF texts to parse, or None to process the
    directives as they are (ProcessModelDirectives).

    Drake's parser spends about 0.1 s in libsdformat on every SDF *file*
    it loads, and about 1 ms on the same model given as a string (its
    package:// includes resolved the same way), so a station build parses
    the scene's SDF models from their texts. That is the same model
    exactly when the directives only add models (no welds, frames, filter
    groups, nested directives, default positions), from package:// SDF
    files whose every ``<uri>`` is a package:// URL (a relative one would
    be relative to the file): each text is then the file's with its model
    renamed as the directive names it, as ProcessModelDirectives names it.
    Anything else returns None. tests/test_station.py checks both paths
    build the same plant and render the same images.

    Args:
        directives: LoadModelDirectives' result.
        package_map: the parser's PackageMap (resolves package:// URLs).
    """
    texts = []
    for directive in directives.directives:
        add = directive.add_model
        if (
            add is None
            or directive.add_weld is not None
            or directive.add_frame is not None
            or directive.add_directives is not None
            or directive.add_model_instance is not None
            or directive.add_collision_filter_group is not None
            or add.default_joint_positions
            or add.default_free_body_pose
            or not add.file.startswith("package://")
            or not add.file.endswith(".sdf")
            or not _PLAIN_NAME.fullmatch(add.name)
        ):
            return None
        with open(package_map.ResolveUrl(add.file), encoding="utf-8") as f:
            text = f.read()
        # Blank the comments (same length) so that none is searched.
        bare = _XML_COMMENT.sub(lambda m: " " * len(m.group()), text)
        if any(
            not uri.startswith("package://") for uri in _SDF_URI.findall(bare)
        ):
            return None
        name = _SDF_MODEL_NAME.search(bare)
        if name is None:
            return None
        texts.append(text[: name.start(2)] + add.name + text[name.end(2) :])
    return texts
