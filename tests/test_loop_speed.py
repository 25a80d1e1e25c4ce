"""What makes the closed loop fast must keep it the same (issue 10).

- The camera renders a SceneGraph of its own (sim.camera.
  AddPerceptionSceneGraph): the plant's SceneGraph holds no render engine,
  and the image is the plant's scene (same valid pixels; depth ties at the
  rod's joints aside, the same depths).
- The loop's Python memories are shared, not deep-copied, by the copies
  Drake makes of a State.
- The depth noise is written straight into the output image.
"""

import copy

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    MakeRenderEngineVtk,
    RenderEngineVtkParams,
    Role,
)
from pydrake.systems.sensors import ImageDepth32F

import drake_shapeservo.control.controller as controller_module
import drake_shapeservo.perception.arc_estimator as estimator_module
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.control.controller import ShapeServoControllerStatus
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.camera import MakeDepthRenderCamera
from drake_shapeservo.sim.depth_noise import (
    ApplyDepthNoise,
    DepthNoiseError,
    FrameRng,
)
from drake_shapeservo.sim.faults import TrueCameraPose
from drake_shapeservo.sim.station import MakeSimulatedStation


@pytest.fixture(scope="module")
def station():
    scenario = LoadScenario("paper_bend")
    station, parts = MakeSimulatedStation(scenario)
    return scenario, station, parts


def test_plant_scene_graph_holds_no_render_engine(station):
    _, diagram, parts = station
    plant_scene = diagram.GetSubsystemByName("scene_graph")
    camera_scene = diagram.GetSubsystemByName("camera0_scene_graph")
    assert plant_scene.RendererCount() == 0
    assert camera_scene.RendererCount() == 1
    # Every perception geometry of the plant is in the camera's scene.
    plant_inspector = plant_scene.model_inspector()
    camera_inspector = camera_scene.model_inspector()
    names = sorted(
        plant_inspector.GetName(g)
        for g in plant_inspector.GetAllGeometryIds(Role.kPerception)
    )
    assert len(names) > 20  # The rod's segments and the arm.
    assert names == sorted(
        camera_inspector.GetName(g)
        for g in camera_inspector.GetAllGeometryIds(Role.kPerception)
    )
    assert camera_inspector.NumGeometriesWithRole(Role.kProximity) == 0


def test_camera_renders_the_plant_scene(station):
    scenario, diagram, parts = station
    context = diagram.CreateDefaultContext()
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sensor = diagram.GetSubsystemByName("camera0_sensor")
    plant_scene = diagram.GetSubsystemByName("scene_graph")
    plant_scene_context = plant_scene.GetMyMutableContextFromRoot(context)
    # The reference: the plant's own SceneGraph rendered (a render engine
    # added to this context only).
    plant_scene.AddRenderer(
        plant_scene_context,
        "reference",
        MakeRenderEngineVtk(RenderEngineVtkParams()),
    )
    camera = MakeDepthRenderCamera(scenario.camera.config, "reference")
    q = plant.GetPositions(plant_context)
    for k in range(3):
        # Arm and rod moved: the camera's scene must follow the plant.
        plant.SetPositions(plant_context, q + 0.03 * k * np.sin(1.0 + k))
        image = sensor.depth_image_32F_output_port().Eval(
            sensor.GetMyContextFromRoot(context)
        )
        reference = (
            plant_scene.get_query_output_port()
            .Eval(plant_scene_context)
            .RenderDepthImage(
                camera,
                plant_scene.model_inspector().world_frame_id(),
                TrueCameraPose(scenario),
            )
        )
        a, b = image.data[:, :, 0], reference.data[:, :, 0]
        valid = np.isfinite(a) & (a > 0)
        np.testing.assert_array_equal(valid, np.isfinite(b) & (b > 0))
        assert valid.sum() > 10_000
        # Depth ties where two rod segments overlap are drawn in another
        # order: a few pixels, microns apart.
        differ = valid & (a != b)
        assert differ.sum() < 0.005 * valid.sum()
        np.testing.assert_allclose(a[valid], b[valid], rtol=0, atol=1e-5)


@pytest.mark.parametrize(
    "memory",
    [
        estimator_module._Memory(
            last_fit=None, y=np.full(7, np.nan), status=FitStatus()
        ),
        controller_module._Memory(
            model=None, status=ShapeServoControllerStatus()
        ),
    ],
    ids=["estimator", "controller"],
)
def test_memories_are_shared_by_state_copies(memory):
    # Drake clones a Python value with copy.deepcopy, twice per update.
    assert copy.deepcopy(memory) is memory
    assert AbstractValue.Make(memory).Clone().get_value() is memory


def test_depth_noise_writes_into_a_drake_image():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 1.2, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.5] = np.inf  # Nothing hit.
    depth[0, :3] = [0.0, np.nan, -1.0]  # Too close, invalid, invalid.
    params = dict(
        focal_px=60.0,
        subpixel=0.08,
        baseline=0.055,
        dropout_probability=0.1,
        z_min=0.2,
        z_max=1.5,
    )
    expected = ApplyDepthNoise(depth, rng=FrameRng(3, 5), **params)
    image = ImageDepth32F(64, 48, 7.0)  # Stale values must go.
    view = image.mutable_data[:, :, 0]
    returned = ApplyDepthNoise(depth, rng=FrameRng(3, 5), out=view, **params)
    assert returned is view
    np.testing.assert_array_equal(image.data[:, :, 0], expected)
    assert np.all(expected[0, :3] == 0) and np.all(
        expected[depth == np.inf] == 0
    )
    kept = expected > 0
    assert 0.3 < kept.mean() < 0.5  # About half hit, 10% dropped.
    with pytest.raises(DepthNoiseError, match="out must be"):
        ApplyDepthNoise(
            depth, rng=FrameRng(3, 5), out=np.zeros((48, 64)), **params
        )
