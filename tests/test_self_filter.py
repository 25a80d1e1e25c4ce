"""The self filter (perception.known_geometry.Ur3BodyModel): the robot's
own shapes at the measured joints, checked against the parsed model and
against depth images of the arm rendered by RenderEngineVtk."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from scipy.spatial import cKDTree

from drake_shapeservo.perception.cloud_processing import (
    DeprojectPixels,
    PinholeIntrinsics,
    RodCloudExtractor,
)
from drake_shapeservo.perception.known_geometry import (
    ROD_KEEP_TOLERANCE,
    TOOL_FRAME_INDEX,
    Ur3BodyModel,
)
from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    UR3_HOME_Q,
    AddUr3,
    MakeUr3ControllerPlant,
)
from drake_shapeservo.scenario import LoadScenario, PerceptionConfig
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
)
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig
from drake_shapeservo.sim.station import MakeSimulatedStation

X_WBASE = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.2, -0.1, 0.05])
RNG_QS = np.random.default_rng(3).uniform(-3.0, 3.0, (4, 6))


@pytest.fixture(scope="module")
def model():
    return Ur3BodyModel(X_WBase=X_WBASE, margin=0.0)


def test_the_model_holds_every_visual_shape_of_the_ur3_and_gripper(model):
    bodies = {s.body for s in model.shapes}
    assert {"base_link", "wrist_3_link", "gripper_palm"} <= bodies
    assert {"gripper_left_finger", "gripper_right_finger"} <= bodies
    assert len(model.shapes) == 14
    tool = {s.body for s in model.shapes if s.frame == TOOL_FRAME_INDEX}
    assert tool == {
        "wrist_3_link",
        "gripper_palm",
        "gripper_left_finger",
        "gripper_right_finger",
    }


@pytest.mark.parametrize("q", [UR3_HOME_Q, *RNG_QS])
def test_shape_poses_match_scene_graph(model, q):
    # The DH chain of the model places every shape where SceneGraph does.
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    AddUr3(plant, X_WBase=X_WBASE)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q)
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(context)
    )
    inspector = query.inspector()
    expected = []
    for body in plant.GetBodyIndices(plant.GetModelInstanceByName("ur3")):
        for g in plant.GetVisualGeometriesForBody(plant.get_body(body)):
            if inspector.GetPerceptionProperties(g) is not None:
                expected.append(query.GetPoseInWorld(g).GetAsMatrix4())
    np.testing.assert_allclose(
        model.ShapePosesInWorld(q), np.array(expected), atol=1e-12
    )
    plant_context = plant.GetMyContextFromRoot(context)
    X_WE = plant.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(plant_context)
    np.testing.assert_allclose(model.X_WE(q), X_WE.GetAsMatrix4(), atol=1e-12)


def _Surface(model, q, k, n=400, seed=0):
    """Points on shape k's surface in W, and just outside it (1 mm)."""
    shape = model.shapes[k]
    X_WS = model.ShapePosesInWorld(q)[k]
    rng = np.random.default_rng(seed)
    h = shape.half_extents
    if shape.kind == "cylinder":
        phi = rng.uniform(0, 2 * np.pi, n)
        z = rng.uniform(-h[2], h[2], n)
        on = np.column_stack([h[0] * np.cos(phi), h[0] * np.sin(phi), z])
        out = on * [1 + 1e-3 / h[0], 1 + 1e-3 / h[0], 1]
    else:
        on = rng.uniform(-h, h, (n, 3))
        axis = rng.integers(0, 3, n)
        sign = rng.choice([-1.0, 1.0], n)
        on[np.arange(n), axis] = sign * h[axis]
        out = on.copy()
        out[np.arange(n), axis] += sign * 1e-3
    to_W = lambda p: p @ X_WS[:3, :3].T + X_WS[:3, 3]  # noqa: E731
    return to_W(on), to_W(out)


@pytest.mark.parametrize("q", [UR3_HOME_Q, RNG_QS[0]])
def test_the_mask_is_the_shapes_grown_by_the_margin(q):
    tight = Ur3BodyModel(X_WBase=X_WBASE, margin=0.0)
    grown = Ur3BodyModel(X_WBase=X_WBASE, margin=0.002)
    outside = []
    for k, shape in enumerate(tight.shapes):
        on, out = _Surface(tight, q, k)
        # Just inside the surface (towards the shape's centre).
        inner = on + 1e-6 * (tight.ShapePosesInWorld(q)[k, :3, 3] - on)
        assert np.all(tight.InsideRobot(inner, q)), shape.body
        # 1 mm outside: inside the 2 mm margin.
        assert np.all(grown.InsideRobot(out, q)), shape.body
        outside.append(tight.InsideRobot(out, q))
    # Without a margin most of those are outside the robot (some lie in a
    # neighbouring shape).
    assert np.concatenate(outside).mean() < 0.3


def test_tool_shapes_spare_the_rod_past_the_grasp_plane():
    radius = 0.01
    model = Ur3BodyModel(
        X_WBase=RigidTransform(), margin=0.015, rod_radius=radius
    )
    X_WE = RigidTransform(model.X_WE(UR3_HOME_Q))
    rng = np.random.default_rng(1)
    # The rod's surface along -z of E (its tangent at G), between the finger
    # tips and beyond, and its end face at G; and the same tube on the
    # palm side.
    z = rng.uniform(0.0005, 0.05, 500)
    z[:50] = 0.0
    phi = rng.uniform(0, 2 * np.pi, 500)
    tube = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), z])
    rod = np.array([X_WE.multiply(p * [1, 1, -1]) for p in tube])
    palm = np.array(
        [X_WE.multiply(p * [1, 1, 0.2] + [0, 0, 0.08]) for p in tube]
    )
    assert not np.any(model.InsideRobot(rod, UR3_HOME_Q))
    assert np.all(model.InsideRobot(palm, UR3_HOME_Q))
    # The finger tips past G are robot: their inner faces are 12.5 mm off
    # the axis.
    tips = np.array([X_WE.multiply([s, 0.0, -0.005]) for s in (-0.015, 0.015)])
    assert np.all(model.InsideRobot(tips, UR3_HOME_Q))
    thick = Ur3BodyModel(
        X_WBase=RigidTransform(), margin=0.015, rod_radius=0.014
    )
    assert not np.any(thick.InsideRobot(tips, UR3_HOME_Q))


def test_the_tool_reaches_to_the_finger_tips():
    # models/ur3/gripper.sdf: the finger tips reach 1 cm past G. Checked on
    # the shapes themselves (margin 0): a point in a finger just short of
    # the reach is robot, just past it is not.
    model = Ur3BodyModel(X_WBase=RigidTransform(), margin=0.0)
    assert model.tool_reach == pytest.approx(0.01, abs=1e-9)
    X_WE = RigidTransform(model.X_WE(UR3_HOME_Q))
    for dz, inside in ((-1e-4, True), (1e-4, False)):
        z = -(model.tool_reach + dz)
        fingers = np.array(
            [X_WE.multiply([s, 0.0, z]) for s in (-0.015, 0.015)]
        )
        assert np.all(model.InsideRobot(fingers, UR3_HOME_Q) == inside)


def test_past_the_finger_tips_the_rod_is_spared_by_the_margin():
    # Past the tool's reach the tool is there only by the margin; a rod
    # point offset from E's z axis (the camera's calibration error, a rod
    # bent hard at G: task 57 and 59 of random-100) within that margin is
    # kept. Inside the fingers the tight tube stays, and past the tips a
    # point farther than the margin is still robot.
    radius, margin = 0.005, 0.015
    model = Ur3BodyModel(
        X_WBase=RigidTransform(), margin=margin, rod_radius=radius
    )
    X_WE = RigidTransform(model.X_WE(UR3_HOME_Q))
    keep = radius + ROD_KEEP_TOLERANCE
    past = -(model.tool_reach + 0.005)

    def At(z, radial):
        # Along E's x: where the fingers are (they open along x).
        return np.array([X_WE.multiply([s * radial, 0.0, z]) for s in (-1, 1)])

    offset_rod = At(past, keep + 0.8 * margin)
    assert not np.any(model.InsideRobot(offset_rod, UR3_HOME_Q))
    # The same points are inside the grown finger shapes: without the rod
    # they are robot.
    bare = Ur3BodyModel(X_WBase=RigidTransform(), margin=margin)
    assert np.all(bare.InsideRobot(offset_rod, UR3_HOME_Q))
    assert np.all(model.InsideRobot(At(past, keep + 1.2 * margin), UR3_HOME_Q))
    inside_fingers = At(-0.5 * model.tool_reach, keep + 0.003)
    assert np.all(model.InsideRobot(inside_fingers, UR3_HOME_Q))


def test_far_points_and_empty_clouds_are_kept(model):
    assert model.InsideRobot(np.zeros((0, 3)), UR3_HOME_Q).shape == (0,)
    far = np.full((5, 3), 5.0)
    assert not np.any(model.InsideRobot(far, UR3_HOME_Q))


@pytest.mark.parametrize("q", [np.zeros(5), np.full(6, np.nan)])
def test_bad_joints_are_refused(model, q):
    with pytest.raises(CloudProcessingError, match="ur3.position_measured"):
        model.InsideRobot(np.zeros((3, 3)), q)


def test_negative_margin_is_refused():
    with pytest.raises(CloudProcessingError, match="margin"):
        Ur3BodyModel(X_WBase=RigidTransform(), margin=-0.01)


# --- Against rendered depth images (RenderEngineVtk, no noise). -----------


def _RenderedFrame(scenario, q, *, look_from=None, look_at=None):
    camera = dc.replace(
        scenario.camera,
        config=dc.replace(scenario.camera.config, noise_enabled=False),
    )
    if look_from is not None:
        camera = dc.replace(camera, look_from=look_from, look_at=look_at)
    at_q = dc.replace(
        scenario,
        robot=dc.replace(scenario.robot, q0=list(map(float, q))),
        camera=camera,
    )
    station, parts = MakeSimulatedStation(at_q)
    context = station.CreateDefaultContext()
    noise = station.GetSubsystemByName("camera0_noise")
    image = noise.get_output_port().Eval(noise.GetMyContextFromRoot(context))
    K = PinholeIntrinsics.FromCameraInfo(
        CameraIntrinsicsFromConfig(camera.config)
    )
    X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
    depth = np.asarray(image.data).squeeze()
    points = DeprojectPixels(depth, K, X_WC, z_range=(0.0, 10.0))
    nodes = station.GetOutputPort("rod.centerline").Eval(context)
    return at_q, K, X_WC, depth, points, nodes.reshape(-1, 3), parts.X_WE0


def _Label(scenario, points, nodes):
    """rod / clamp / robot, from the true centreline (no label image)."""
    pairs = zip(nodes[:-1], nodes[1:], strict=True)
    line = np.concatenate([np.linspace(a, b, 50) for a, b in pairs])
    d_rod, _ = cKDTree(line).query(points)
    p_WF = scenario.X_WF.GetDeterministicValue().translation()
    d_F = np.linalg.norm(points - p_WF, axis=1)
    rod = d_rod <= scenario.rod.radius + 0.0015
    clamp = ~rod & (d_F < 0.05)
    return rod, clamp, ~rod & ~clamp


VIEWS = {
    # The scenario's own camera, and a wide view of the whole arm.
    "scenario": (None, None),
    "wide": ([0.45, 0.85, 0.55], [-0.05, 0.1, 0.0]),
}


@pytest.mark.parametrize("view", sorted(VIEWS))
@pytest.mark.parametrize("which", ["q0", "q_taught"])
def test_rendered_arm_is_removed_and_the_rod_near_the_grasp_kept(view, which):
    base = LoadScenario("paper_bend")
    q = base.robot.q0 if which == "q0" else base.target.q_taught
    scenario, _, _, _, points, nodes, X_WE = _RenderedFrame(
        base, q, look_from=VIEWS[view][0], look_at=VIEWS[view][1]
    )
    rod, _, robot = _Label(scenario, points, nodes)
    assert robot.sum() > 2000 and rod.sum() > 500
    model = Ur3BodyModel(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
        margin=CloudFilterParams().self_filter_margin,
        rod_radius=scenario.rod.radius,
    )
    inside = model.InsideRobot(points, q)
    assert inside[robot].mean() >= 0.99
    near_G = rod & (np.linalg.norm(points - X_WE.translation(), axis=1) < 0.1)
    assert near_G.sum() > 50
    assert inside[near_G].mean() < 0.01


def test_a_miscalibrated_camera_keeps_the_rod_near_the_grasp():
    # random-100's camera is up to 1 cm and 2 deg off its calibration; the
    # cloud is then offset from the robot model. Task 57's error (1 cm at
    # G): the tight tube alone dropped 17 % of the rod within 5 cm of G at
    # paper_bend's q0 (its last 2.5 cm); past the finger tips the margin
    # spares it. The arm is still removed.
    base = LoadScenario("paper_bend")
    q = base.robot.q0
    scenario, _, X_WC, _, points, nodes, X_WE = _RenderedFrame(base, q)
    rod, _, robot = _Label(scenario, points, nodes)
    X_CCbelieved = RigidTransform(
        RollPitchYaw(np.radians([-1.05, 0.36, 0.9])),
        [0.0019, -0.0055, 0.0039],
    )
    X_WWbelieved = X_WC.multiply(X_CCbelieved).multiply(X_WC.inverse())
    seen = points @ X_WWbelieved.rotation().matrix().T
    seen += X_WWbelieved.translation()
    p_WG = X_WE.translation()
    assert np.linalg.norm(X_WWbelieved.multiply(p_WG) - p_WG) > 0.009
    model = Ur3BodyModel(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
        margin=CloudFilterParams().self_filter_margin,
        rod_radius=scenario.rod.radius,
    )
    inside = model.InsideRobot(seen, q)
    near_G = rod & (np.linalg.norm(points - p_WG, axis=1) < 0.05)
    assert near_G.sum() > 500
    assert inside[near_G].mean() < 0.08
    assert inside[robot].mean() >= 0.98


def test_the_automatic_pipeline_keeps_only_the_rod():
    # paper_bend without its perception block: the automatic crop and the
    # self filter leave the rod (and at most the clamp's back face).
    base = LoadScenario("paper_bend")
    auto = dc.replace(base, perception=PerceptionConfig())
    scenario, K, X_WC, depth, _, nodes, X_WE = _RenderedFrame(
        auto, base.target.q_taught
    )
    extractor = RodCloudExtractor(
        K,
        scenario.perception,
        p_WF=scenario.X_WF.GetDeterministicValue().translation(),
        rod_length=scenario.rod.length,
        rod_radius=scenario.rod.radius,
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
    )
    assert extractor.robot is not None
    points = extractor.Extract(depth, X_WC, X_WE, base.target.q_taught)
    rod, _, robot = _Label(scenario, points, nodes)
    assert len(points) > 1000
    assert robot.sum() == 0
    assert rod.mean() > 0.98
    with pytest.raises(CloudProcessingError, match="ur3.position_measured"):
        extractor.Extract(depth, X_WC, X_WE)


def test_the_controller_plant_and_the_model_agree_on_the_grasp():
    plant = MakeUr3ControllerPlant(X_WBase=X_WBASE)
    context = plant.CreateDefaultContext()
    model = Ur3BodyModel(X_WBase=X_WBASE, margin=0.0)
    for q in RNG_QS:
        plant.SetPositions(context, q)
        X_WE = plant.GetFrameByName(GRASP_FRAME_NAME).CalcPoseInWorld(context)
        np.testing.assert_allclose(
            model.X_WE(q), X_WE.GetAsMatrix4(), atol=1e-12
        )
