"""What makes the closed loop fast must keep it the same (issue 10).

- The camera renders a SceneGraph of its own (sim.camera.
  AddPerceptionSceneGraph): the plant's SceneGraph holds no render engine,
  and the images are those the plant's SceneGraph gave, bit for bit.
- The loop's Python memories are shared, not deep-copied, by the copies
  Drake makes of a State.
- The depth noise is written straight into the output image.
"""

import copy

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role
from pydrake.systems.sensors import ImageDepth32F

import drake_shapeservo.control.controller as controller_module
import drake_shapeservo.perception.arc_estimator as estimator_module
import drake_shapeservo.sim.station as station_module
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.control.controller import ShapeServoControllerStatus
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.depth_noise import (
    ApplyDepthNoise,
    DepthNoiseError,
    FrameRng,
)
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


def _Images(station, parts, q_offsets):
    """Depth images of the station's camera with the plant moved by each
    offset (arm and rod joints)."""
    context = station.CreateDefaultContext()
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sensor = station.GetSubsystemByName("camera0_sensor")
    q = plant.GetPositions(plant_context)
    images = []
    for dq in q_offsets:
        plant.SetPositions(plant_context, q + dq)
        image = sensor.depth_image_32F_output_port().Eval(
            sensor.GetMyContextFromRoot(context)
        )
        images.append(image.data[:, :, 0].copy())
    return images


def test_camera_renders_the_plant_scene_bit_for_bit(station, monkeypatch):
    scenario, diagram, parts = station
    n = parts.plant.num_positions()
    offsets = [0.03 * k * np.sin(np.arange(n) + k) for k in range(4)]
    images = _Images(diagram, parts, offsets)
    # The reference: the camera on the plant's own SceneGraph, as before.
    monkeypatch.setattr(
        station_module,
        "AddPerceptionSceneGraph",
        lambda builder, plant, scene_graph, name: scene_graph,
    )
    reference_station, reference_parts = MakeSimulatedStation(scenario)
    plant_scene = reference_station.GetSubsystemByName("scene_graph")
    assert plant_scene.RendererCount() == 1
    references = _Images(reference_station, reference_parts, offsets)
    for image, reference in zip(images, references, strict=True):
        assert (np.isfinite(image) & (image > 0)).sum() > 10_000
        # Depth ties (rod segments overlapping at joints) included.
        np.testing.assert_array_equal(image, reference)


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
