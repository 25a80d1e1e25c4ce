"""The station parses its scene's SDF models from their texts (issue 10).

sim.station.SdfModelTexts: Drake's parser spends ~0.1 s in libsdformat on
every SDF file and ~1 ms on the same text; the station must be the same
either way (same plant, same geometry, same images, same simulation).
"""

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.multibody.parsing import (
    LoadModelDirectives,
    LoadModelDirectivesFromString,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    BodyIndex,
    FrameIndex,
    JointActuatorIndex,
    JointIndex,
    ModelInstanceIndex,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

import drake_shapeservo.sim.station as station_module
from drake_shapeservo.common.models import MakeParser
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.station import MakeSimulatedStation, SdfModelTexts

SCENE = "package://drake_shapeservo/scene/shape_servo.dmd.yaml"


def _Directives(text: str):
    return LoadModelDirectivesFromString(text)


def _PackageMap():
    return MakeParser(MultibodyPlant(0.0)).package_map()


def test_shipped_scene_is_parsed_from_texts_renamed_as_directed():
    package_map = _PackageMap()
    directives = LoadModelDirectives(package_map.ResolveUrl(SCENE))
    texts = SdfModelTexts(directives, package_map)
    assert texts is not None and len(texts) == 3
    # camera_mount.sdf's model is named camera0_mount by the directive.
    assert '<model name="camera0_mount">' in texts[2]
    assert "camera_mount" not in texts[2].replace("camera0_mount", "")


@pytest.mark.parametrize(
    "extra",
    [
        # A weld, a file that is not SDF, default positions: as they are.
        "- add_weld: {parent: world, child: ur3::base_link}",
        "- add_model: {name: arm, file: package://drake_shapeservo/ur3/"
        "ur3.urdf}",
        "- add_model:\n    name: clamp2\n    file: package://drake_shapeservo/"
        "scene/rod_clamp.sdf\n    default_free_body_pose: {clamp: {}}",
    ],
)
def test_other_directives_are_processed_as_they_are(extra):
    text = (
        "directives:\n- add_model: {name: ur3, file: package://"
        "drake_shapeservo/ur3/ur3_with_gripper.sdf}\n" + extra + "\n"
    )
    assert SdfModelTexts(_Directives(text), _PackageMap()) is None


def test_relative_uri_is_parsed_from_its_file(tmp_path):
    # A relative <uri> is relative to the file: only a file load resolves
    # it, so the directives are processed as they are.
    model = tmp_path / "m.sdf"
    model.write_text(
        '<sdf version="1.9"><model name="m"><include><uri>other.sdf</uri>'
        "</include></model></sdf>"
    )
    package_map = _PackageMap()
    package_map.Add("tmp_models", str(tmp_path))
    text = (
        "directives:\n- add_model: {name: m, file: package://tmp_models/"
        "m.sdf}\n"
    )
    assert SdfModelTexts(_Directives(text), package_map) is None


def _PropertyValue(props, group: str, name: str) -> str:
    try:
        value = props.GetProperty(group, name)
    except RuntimeError:  # A value type pydrake does not bind (a set).
        return "unbound"
    if hasattr(value, "static_friction"):  # CoulombFriction: no repr.
        return repr((value.static_friction(), value.dynamic_friction()))
    return repr(value)


def _Describe(plant: MultibodyPlant, scene_graph) -> list:
    """Everything a parsed scene puts in a plant and its SceneGraph."""
    out = []
    for m in range(plant.num_model_instances()):
        out.append(("model", plant.GetModelInstanceName(ModelInstanceIndex(m))))
    for b in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(b))
        out.append(
            (
                "body",
                body.scoped_name().get_full(),
                repr(body.default_mass()),
                body.default_spatial_inertia().CopyToFullMatrix6().tobytes(),
            )
        )
    for f in range(plant.num_frames()):
        frame = plant.get_frame(FrameIndex(f))
        out.append(
            (
                "frame",
                frame.scoped_name().get_full(),
                frame.body().scoped_name().get_full(),
                frame.GetFixedPoseInBodyFrame().GetAsMatrix34().tobytes(),
            )
        )
    for j in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(j))
        out.append(
            (
                "joint",
                plant.GetModelInstanceName(joint.model_instance()),
                joint.name(),
                joint.type_name(),
                joint.parent_body().scoped_name().get_full(),
                joint.child_body().scoped_name().get_full(),
                joint.position_lower_limits().tobytes(),
                joint.position_upper_limits().tobytes(),
                joint.velocity_upper_limits().tobytes(),
                joint.default_positions().tobytes(),
            )
        )
    for a in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(a))
        out.append(("actuator", actuator.name(), actuator.effort_limit()))
    inspector = scene_graph.model_inspector()
    ids = inspector.GetAllGeometryIds()
    for g in ids:
        roles = []
        for role in (Role.kProximity, Role.kIllustration, Role.kPerception):
            props = inspector.GetProperties(g, role)
            if props is None:
                continue
            roles.append(
                (
                    str(role),
                    sorted(
                        (group, name, _PropertyValue(props, group, name))
                        for group in props.GetGroupNames()
                        for name in props.GetPropertiesInGroup(group)
                    ),
                )
            )
        out.append(
            (
                "geometry",
                inspector.GetName(g),
                inspector.GetName(inspector.GetFrameId(g)),
                repr(inspector.GetShape(g)),
                inspector.GetPoseInFrame(g).GetAsMatrix34().tobytes(),
                roles,
            )
        )
    proximity = [g for g in ids if inspector.GetProperties(g, Role.kProximity)]
    out.append(
        (
            "filtered",
            [
                inspector.CollisionFiltered(a, b)
                for i, a in enumerate(proximity)
                for b in proximity[i + 1 :]
            ],
        )
    )
    return out


def _Stations(monkeypatch, scenario):
    """The station built from the texts, then from the files."""
    fast = MakeSimulatedStation(scenario)
    monkeypatch.setattr(station_module, "SdfModelTexts", lambda *a: None)
    slow = MakeSimulatedStation(scenario)
    monkeypatch.undo()
    return fast, slow


def _Run(station, q0, duration: float):
    """The station holding q0: final plant state and the last depth image."""
    builder = DiagramBuilder()
    builder.AddSystem(station)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(q0)))
    builder.Connect(
        source.get_output_port(), station.GetInputPort("ur3.position")
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    root = simulator.get_context()
    image = station.GetOutputPort("camera0.depth_image").Eval(
        station.GetMyContextFromRoot(root)
    )
    plant = station.GetSubsystemByName("plant")
    state = plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(root))
    return state, np.array(image.data, copy=True)


def test_station_from_texts_is_the_station_from_files(monkeypatch):
    scenario = LoadScenario("paper_bend")
    (fast, fast_parts), (slow, slow_parts) = _Stations(monkeypatch, scenario)
    assert _Describe(
        fast_parts.plant, fast.GetSubsystemByName("scene_graph")
    ) == _Describe(slow_parts.plant, slow.GetSubsystemByName("scene_graph"))
    assert _Describe(
        fast_parts.plant, fast.GetSubsystemByName("camera0_scene_graph")
    ) == _Describe(
        slow_parts.plant, slow.GetSubsystemByName("camera0_scene_graph")
    )
    # And so the same simulation, bit for bit: the arm moving to another
    # pose, the camera rendering the rod and the arm.
    q = np.asarray(scenario.robot.q0) + 0.05
    fast_state, fast_image = _Run(fast, q, 0.1)
    slow_state, slow_image = _Run(slow, q, 0.1)
    np.testing.assert_array_equal(fast_state, slow_state)
    assert np.count_nonzero(fast_image) > 10_000
    np.testing.assert_array_equal(fast_image, slow_image)
