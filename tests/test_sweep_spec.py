"""Sweep specs and sampling: the spec schema, task k, the written scenario."""

import textwrap

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

import drake_shapeservo.sweep
from drake_shapeservo.robot.ik import (
    IK_ORIENTATION_TOLERANCE,
    IK_POSITION_TOLERANCE,
    Ur3GraspIk,
    Ur3IkError,
)
from drake_shapeservo.scenario import LoadScenario, ScenarioError
from drake_shapeservo.sweep import (
    LoadSweepSpec,
    SweepSpecError,
    TaskHash,
    TaskSampler,
    TaskSeed,
)

SPEC = """
base_scenario: paper_bend
num_tasks: 8
seed: 3
vary:
  rod.length: !Uniform {min: 0.35, max: 0.7}
  rod.youngs_modulus: !Gaussian {mean: 1.0e8, stddev: 1.0e7}
  rod.num_segments: !UniformDiscrete {values: [16, 20, 24]}
  camera.config.noise_enabled: !UniformDiscrete {values: [0, 1]}
  camera.look_from: !UniformVector
    {min: [-0.3, 0.9, 0.0], max: [-0.1, 1.0, 0.1]}
  plant_config.time_step: 0.001
poses:
  X_WF:
    translation: !UniformVector
      min: [-0.378, 0.29, -0.01]
      max: [-0.358, 0.31, 0.01]
    rotation: !Rpy {deg: [0.0, 180.0, 0.0]}
"""


def _Spec(tmp_path, text=SPEC, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return LoadSweepSpec(path)


def _Sampler(tmp_path, text=SPEC):
    return TaskSampler(*_Spec(tmp_path, text))


def test_task_seed_is_a_fixed_32_bit_function_of_seed_task_and_key():
    dut = TaskSeed(3, 7, "rod.length")
    assert dut == TaskSeed(3, 7, "rod.length")
    assert 0 <= dut < 2**32
    others = {
        TaskSeed(3, 8, "rod.length"),
        TaskSeed(4, 7, "rod.length"),
        TaskSeed(3, 7, "rod.radius"),
    }
    assert dut not in others and len(others) == 3
    # "seed/task/key", not a product that collides (3, 70) with (30, 7).
    assert TaskSeed(3, 70, "k") != TaskSeed(30, 7, "k")


def test_sampling_is_deterministic_per_task_and_differs_across_tasks(
    tmp_path,
):
    first = _Sampler(tmp_path)
    again = _Sampler(tmp_path)
    # Task 5 alone, before any other: the same as task 5 after 0..4.
    lone = again.Sample(5)
    tasks = [first.Sample(k) for k in range(8)]
    assert lone.scenario_yaml == tasks[5].scenario_yaml
    assert lone.parameters == tasks[5].parameters
    lengths = [t.parameters["rod.length"] for t in tasks]
    assert len(set(lengths)) == 8
    assert len({t.scenario_yaml for t in tasks}) == 8
    assert len({t.parameters["X_WF"]["translation"][0] for t in tasks}) == 8
    assert tasks[5].name == "paper_bend_task_0005"


def test_sampled_values_follow_their_distributions(tmp_path):
    sampler = _Sampler(tmp_path)
    tasks = [sampler.Sample(k) for k in range(60)]
    assert all(t.refusal is None for t in tasks)
    lengths = np.array([t.parameters["rod.length"] for t in tasks])
    assert lengths.min() >= 0.35 and lengths.max() <= 0.7
    # Uniform on [0.35, 0.7]: mean 0.525, sd 0.101; the mean of 60 has
    # sd 0.013. The bounds below are 3 to 4 of their standard deviations.
    assert abs(lengths.mean() - 0.525) < 0.05
    moduli = np.array([t.parameters["rod.youngs_modulus"] for t in tasks])
    assert abs(moduli.mean() - 1e8) < 5e6
    assert abs(moduli.std() - 1e7) < 4e6
    segments = {t.parameters["rod.num_segments"] for t in tasks}
    assert segments == {16, 20, 24}
    noise = [t.parameters["camera.config.noise_enabled"] for t in tasks]
    assert set(noise) == {True, False}
    eyes = np.array([t.parameters["camera.look_from"] for t in tasks])
    assert np.all(eyes >= [-0.3, 0.9, 0.0]) and np.all(eyes <= [-0.1, 1, 0.1])


def test_adding_a_key_leaves_the_other_keys_values_unchanged(tmp_path):
    more = SPEC.replace(
        "vary:\n", "vary:\n  rod.radius: !Uniform {min: 0.004, max: 0.012}\n"
    )
    before = _Sampler(tmp_path).Sample(2)
    after = _Sampler(tmp_path, more).Sample(2)
    assert "rod.radius" in after.parameters
    for key, value in before.parameters.items():
        assert after.parameters[key] == value


def test_written_scenario_loads_and_equals_the_sampled_one(tmp_path):
    task = _Sampler(tmp_path).Sample(4)
    path = tmp_path / "scenario.yaml"
    path.write_text(task.scenario_yaml)
    loaded = LoadScenario(filename=path)
    assert loaded.name == task.name
    assert yaml_dump_typed(loaded, child_name=loaded.name) == (
        task.scenario_yaml
    )
    p = task.parameters
    assert loaded.rod.length == p["rod.length"]
    assert loaded.rod.youngs_modulus == p["rod.youngs_modulus"]
    assert loaded.rod.num_segments == p["rod.num_segments"]
    assert isinstance(loaded.rod.num_segments, int)
    assert (
        loaded.camera.config.noise_enabled is (p["camera.config.noise_enabled"])
    )
    assert loaded.camera.look_from == p["camera.look_from"]
    assert loaded.plant_config.time_step == 0.001
    np.testing.assert_allclose(
        loaded.X_WF.GetDeterministicValue().translation(),
        p["X_WF"]["translation"],
        rtol=0,
        atol=1e-15,
    )
    base = LoadScenario("paper_bend")
    assert loaded.seed != base.seed  # each task has its own noise seed
    assert loaded.controller.gains == base.controller.gains


def _GraspSpec(start_frame="", target_frame="", target="[0.03, -0.04, 0.02]"):
    start = f"  base_frame: {start_frame}\n" if start_frame else ""
    goal = f"  base_frame: {target_frame}\n" if target_frame else ""
    return f"""
base_scenario: paper_bend
num_tasks: 4
seed: 5
start_grasp:
{start}  translation: !UniformVector {{min: [-0.01, -0.01, -0.01],
                               max: [0.01, 0.01, 0.01]}}
target_grasp:
{goal}  translation: !UniformVector {{min: {target}, max: {target}}}
  rotation: !Rpy
    deg: !UniformVector {{min: [-20, -20, -20], max: [20, 20, 20]}}
"""


def _Ik(scenario):
    lo, hi = scenario.robot.JointLimits()
    return Ur3GraspIk(
        X_WBase=scenario.robot.X_WBase.GetDeterministicValue(),
        q_lower=lo,
        q_upper=hi,
    )


def _Pose(parameters):
    return RigidTransform(
        RollPitchYaw(np.deg2rad(parameters["rpy_deg"])),
        parameters["translation"],
    )


def _AssertSamePose(X_actual, X_expected):
    X_err = X_actual.InvertAndCompose(X_expected)
    assert np.linalg.norm(X_err.translation()) <= 2 * IK_POSITION_TOLERANCE
    assert (
        X_err.rotation().ToAngleAxis().angle() <= 2 * IK_ORIENTATION_TOLERANCE
    )


def test_grasp_offsets_are_solved_to_start_and_taught_target(tmp_path):
    base = LoadScenario("paper_bend")
    ik = _Ik(base)
    X_WG0 = ik.CalcX_WG(base.robot.q0)
    task = _Sampler(tmp_path, _GraspSpec()).Sample(1)
    assert task.refusal is None
    path = tmp_path / "task.yaml"
    path.write_text(task.scenario_yaml)
    scenario = LoadScenario(filename=path)
    start, target = (
        task.parameters[k] for k in ("start_grasp", "target_grasp")
    )
    X_WGs = X_WG0.multiply(_Pose(start))
    _AssertSamePose(ik.CalcX_WG(scenario.robot.q0), X_WGs)
    assert scenario.target.kind == "taught"
    X_WGt = X_WGs.multiply(_Pose(target))
    _AssertSamePose(ik.CalcX_WG(scenario.target.q_taught), X_WGt)
    np.testing.assert_allclose(target["translation"], [0.03, -0.04, 0.02])
    assert target["distance_m"] == pytest.approx(np.sqrt(0.0029))
    angle = X_WGs.InvertAndCompose(X_WGt).rotation().ToAngleAxis().angle()
    assert target["angle_deg"] == pytest.approx(np.rad2deg(angle))
    assert 0 < target["angle_deg"] < 35
    # Near the base's configuration: the same arm branch.
    assert np.max(np.abs(np.subtract(scenario.robot.q0, base.robot.q0))) < 0.2


def _WorldPose(X):
    rpy = np.rad2deg(X.rotation().ToRollPitchYaw().vector())
    return (
        f"  base_frame: world\n  translation: {X.translation().tolist()}\n"
        f"  rotation: !Rpy {{deg: {rpy.tolist()}}}\n"
    )


def test_grasp_poses_in_the_world_frame(tmp_path):
    base = LoadScenario("paper_bend")
    ik = _Ik(base)
    X_WGs = ik.CalcX_WG(base.robot.q0).multiply(
        RigidTransform([0.0, 0.01, 0.0])
    )
    X_WGt = ik.CalcX_WG(base.target.q_taught)
    spec = (
        "start_grasp:\n"
        + _WorldPose(X_WGs)
        + "target_grasp:\n"
        + _WorldPose(X_WGt)
    )
    task = _Sampler(tmp_path, spec).Sample(0)
    assert task.refusal is None
    path = tmp_path / "task.yaml"
    path.write_text(task.scenario_yaml)
    scenario = LoadScenario(filename=path)
    _AssertSamePose(ik.CalcX_WG(scenario.robot.q0), X_WGs)
    _AssertSamePose(ik.CalcX_WG(scenario.target.q_taught), X_WGt)
    # Reported relative to the reference grasps, whatever the frame given.
    assert task.parameters["start_grasp"]["distance_m"] == pytest.approx(0.01)
    np.testing.assert_allclose(
        scenario.target.q_taught, base.target.q_taught, atol=1e-3
    )


def test_grasp_ik_refuses_a_pose_out_of_reach():
    base = LoadScenario("paper_bend")
    dut = _Ik(base)
    with pytest.raises(Ur3IkError, match=r"p_WG = \[2.0, 0.0"):
        dut.Solve(RigidTransform([2.0, 0.0, 0.0]), q_seed=base.robot.q0)


def test_unreachable_or_invalid_samples_are_refused_at_sampling(tmp_path):
    far = _Sampler(tmp_path, _GraspSpec(target="[2.0, 0.0, 0.0]")).Sample(0)
    assert far.scenario_yaml is None
    assert far.refusal_type == "GraspUnreachableError"
    assert "target_grasp" in far.parameters
    fat = _Sampler(
        tmp_path,
        "vary:\n  rod.radius: !Uniform {min: 0.3, max: 0.4}\n",
    ).Sample(0)
    assert fat.scenario_yaml is None
    assert fat.refusal_type == "ScenarioError"
    assert "radius" in fat.refusal
    assert 0.3 <= fat.parameters["rod.radius"] <= 0.4


@pytest.mark.parametrize(
    "text, message",
    [
        ("vary: {rod.lenght: 0.5}", "'rod.lenght' is not a scenario field"),
        ("vary: {rods.length: 0.5}", "'rods' is not a scenario field"),
        ("vary: {name: x}", "vary.name: is set per task"),
        ("vary: {scenario_kind: 0.5}", "'scenario_kind' is not a scenario"),
        ("vary: {plant_config: 0.5}", "only numbers, bools, strings"),
        (
            "vary: {controller.coupling: 0.5}",
            "vary.controller.coupling: the field is a str and takes a "
            "plain string",
        ),
        (
            "vary: {rod.length: '0.5'}",
            "vary.rod.length: the field is a float and takes a number",
        ),
        (
            "vary: {controller.coupling: papr}",
            "vary.controller.coupling: 'papr' is refused by the scenario",
        ),
        (
            "vary: {controller.feature: arc, controller.jacobian: model}",
            "vary.controller.jacobian: 'model' is refused by the scenario "
            "(with the other strings of vary): scenario 'paper_bend': "
            "controller.jacobian: 'model' does not go with feature 'arc'",
        ),
        (
            "vary: {controller.coupling: papr, controller.jacobian: modle}",
            "the strings vary.controller.coupling: 'papr', "
            "vary.controller.jacobian: 'modle' are refused together",
        ),
        (
            "vary: {rod.length: !UniformVector {min: [0], max: [1]}}",
            "vary.rod.length: the field is a single float",
        ),
        (
            "vary: {camera.look_at: !Uniform {min: 0, max: 1}}",
            "vary.camera.look_at: the field is a list",
        ),
        (
            "vary: {camera.look_at: !UniformVector {min: [0, 0], max: [1, 1]}}",
            "has 2 elements but the field holds 3",
        ),
        (
            "vary: {rod.num_segments: !Uniform {min: 10, max: 20}}",
            "an int field needs an integer",
        ),
        ("vary: {rod.num_segments: 20.5}", "an int field needs an integer"),
        (
            "vary: {gravity: !UniformDiscrete {values: [0, 2]}}",
            "a bool field takes 0 (false) or 1 (true)",
        ),
        ("vary: {X_WF: 0.5}", "under 'poses' instead"),
        ("poses: {rod.length: {}}", "give it under 'vary'"),
        (
            "poses: {X_WF: {base_frame: grasp}}",
            "poses.X_WF.base_frame: 'grasp'",
        ),
        ("poses: {camera.X_WC: {}}", "look_from/look_at, which override"),
        ("start_grasp: {base_frame: clamp}", "start_grasp.base_frame"),
        ("target_grasp: {base_frame: clamp}", "target_grasp.base_frame"),
        (
            "vary: {robot.q0: !UniformVector {min: [0, 0, 0, 0, 0, 0], "
            "max: [1, 1, 1, 1, 1, 1]}}\nstart_grasp: {}",
            "conflicts with start_grasp",
        ),
        ("num_tasks: 0", "num_tasks: must be >= 1"),
        ("draws: 0", "draws: must be >= 1"),
        (
            "rod_limits: {max_bending_moment: -1.0}",
            "rod_limits.max_bending_moment: -1.0 must be a finite number > 0",
        ),
        (
            "vary: {rod.joint_damping: 0.1}\n"
            "rod_limits: {damping_time_constant: 0.005}",
            "vary.rod.joint_damping: conflicts with rod_limits",
        ),
        (
            "poses: {X_WF: {}}\nclamp: {}",
            "clamp: conflicts with poses.X_WF",
        ),
        ("clamp: {rpy_deg: [0, 180]}", "clamp.rpy_deg: needs 3 elements"),
        (
            "clamp: {offset_per_length: !UniformVector {min: [0], max: [1]}}",
            "clamp.offset_per_length: needs 3 elements",
        ),
        (
            "vary: {camera.look_at: !UniformVector {min: [0, 0, 0], "
            "max: [1, 1, 1]}}\ncamera_cap: {}",
            "vary.camera.look_at: conflicts with camera_cap",
        ),
        ("camera_cap: {axis: [0, 0, 0]}", "camera_cap.axis: needs 3 numbers"),
        ("camera_cap: {max_angle_deg: 90}", "camera_cap.max_angle_deg"),
        ("seeds: 3", "not a valid sweep spec"),
        (
            "stop_when_converged_for: 0.5",
            "stop_when_converged_for: 0.5 must be a settle window of at "
            "least 1 s",
        ),
    ],
)
def test_spec_errors_name_the_key(tmp_path, text, message):
    with pytest.raises(SweepSpecError) as info:
        _Spec(tmp_path, text)
    assert message in str(info.value)


def test_a_string_field_is_set_in_every_task(tmp_path):
    text = SPEC.replace("vary:\n", "vary:\n  controller.coupling: paper\n")
    sampler = _Sampler(tmp_path, text)
    for k in range(3):
        task = sampler.Sample(k)
        assert task.parameters["controller.coupling"] == "paper"
        assert task.coupling == "paper"
        scenario = LoadScenario(task.name, filename=_Written(tmp_path, task))
        assert scenario.controller.coupling == "paper"
    assert _Sampler(tmp_path).Sample(0).coupling == "full"


def test_strings_are_checked_together(tmp_path):
    # controller.jacobian 'model' alone is refused on paper_bend (feature
    # arc); with controller.feature varied to centerline it is accepted,
    # and every task has both.
    model = "vary: {controller.jacobian: model}"
    with pytest.raises(SweepSpecError, match="does not go with feature"):
        _Spec(tmp_path, model)
    text = SPEC.replace(
        "vary:\n",
        "vary:\n  controller.feature: centerline\n"
        "  controller.jacobian: model\n",
    )
    task = _Sampler(tmp_path, text).Sample(0)
    assert task.parameters["controller.feature"] == "centerline"
    scenario = LoadScenario(task.name, filename=_Written(tmp_path, task))
    assert scenario.controller.feature == "centerline"
    assert scenario.controller.jacobian == "model"


def _Written(tmp_path, task):
    path = tmp_path / f"{task.name}.yaml"
    path.write_text(task.scenario_yaml)
    return path


def test_unknown_base_scenario_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match="no scenario named 'no_such'"):
        _Spec(tmp_path, "base_scenario: no_such")


def test_missing_spec_file_is_an_error(tmp_path):
    with pytest.raises(SweepSpecError, match="no such sweep spec file"):
        LoadSweepSpec(tmp_path / "missing.yaml")


def test_scenarios_file_is_relative_to_the_spec(tmp_path):
    (tmp_path / "cells").mkdir()
    (tmp_path / "cells" / "my.yaml").write_text(
        "my_cell: {seed: 1, rod: {length: 0.42}}\n"
    )
    spec, base = _Spec(
        tmp_path / "cells",
        "base_scenario: my_cell\nscenarios_file: my.yaml\n",
    )
    assert base.name == "my_cell" and base.rod.length == 0.42
    assert TaskSampler(spec, base).Sample(0).name == "my_cell_task_0000"


def test_task_hash_covers_scenario_code_version_and_task_function(tmp_path):
    sampler = _Sampler(tmp_path)
    task, other = sampler.Sample(0), sampler.Sample(1)
    dut = TaskHash(task, code_version="v1", task_fn_id="f")
    assert dut == TaskHash(task, code_version="v1", task_fn_id="f")
    assert len(dut) == 64
    assert dut != TaskHash(other, code_version="v1", task_fn_id="f")
    assert dut != TaskHash(task, code_version="v2", task_fn_id="f")
    assert dut != TaskHash(task, code_version="v1", task_fn_id="g")


def test_the_package_docstrings_example_spec_loads_and_samples(tmp_path):
    doc = drake_shapeservo.sweep.__doc__
    example = doc.split("::\n\n", 1)[1].split("\n\n``vary``", 1)[0]
    spec, base = _Spec(tmp_path, example)
    assert spec.num_tasks == 20 and base.name == "paper_bend"
    task = TaskSampler(spec, base).Sample(0)
    assert task.refusal is None
    assert set(task.parameters) == {
        "duration",
        "rod.length",
        "rod.radius",
        "rod.youngs_modulus",
        "camera.config.noise_enabled",
        "camera.look_from",
        "X_WF",
        "start_grasp",
        "target_grasp",
    }


_PLACEMENT_SPEC = """
base_scenario: paper_bend
num_tasks: 40
seed: 9
vary:
  rod.length: !Uniform {min: 0.35, max: 0.7}
start_grasp:
  translation: !UniformVector {min: [-0.01, -0.01, -0.01],
                               max: [0.01, 0.01, 0.01]}
clamp:
  offset_per_length: !UniformVector
    {min: [-0.68, -0.01, -0.05], max: [-0.58, 0.01, 0.05]}
  rpy_deg: !UniformVector {min: [-2, 178, -2], max: [2, 182, 2]}
camera_cap:
  axis: [0.0, 2.0, 1.0]
  max_angle_deg: 25.0
  distance_per_length: !Uniform {min: 1.2, max: 1.4}
  depth_per_length: 0.2
"""


@pytest.fixture(scope="module")
def placed(tmp_path_factory):
    """The tasks of _PLACEMENT_SPEC, their scenarios and grasp poses."""
    sampler = _Sampler(tmp_path_factory.mktemp("placed"), _PLACEMENT_SPEC)
    base = LoadScenario("paper_bend")
    ik = _Ik(base)
    tasks = [sampler.Sample(k) for k in range(40)]
    assert all(t.refusal is None for t in tasks)
    scenarios = []
    for task in tasks:
        path = tmp_path_factory.mktemp("task") / "task.yaml"
        path.write_text(task.scenario_yaml)
        scenarios.append(LoadScenario(filename=path))
    grasps = [ik.CalcX_WG(s.robot.q0) for s in scenarios]
    return tasks, scenarios, grasps


def test_clamp_is_placed_from_the_start_grasp_in_rod_lengths(placed):
    tasks, scenarios, grasps = placed
    for task, scenario, X_WGs in zip(tasks, scenarios, grasps, strict=True):
        p = task.parameters["clamp"]
        L = scenario.rod.length
        assert L == task.parameters["rod.length"]
        X_WF = scenario.X_WF.GetDeterministicValue()
        p_GsF_W = X_WF.translation() - X_WGs.translation()
        np.testing.assert_allclose(
            p_GsF_W, L * np.asarray(p["offset_per_length"]), atol=5e-6
        )
        assert p["distance_m"] == pytest.approx(np.linalg.norm(p_GsF_W), 1e-4)
        # The chord is between 0.58 L and 0.68 L (2 L / pi = 0.64 L: a half
        # circle), whatever L.
        assert 0.58 <= np.linalg.norm(p_GsF_W) / L <= 0.69
        np.testing.assert_allclose(
            X_WF.rotation().matrix(),
            RollPitchYaw(np.deg2rad(p["rpy_deg"])).ToRotationMatrix().matrix(),
            atol=1e-12,
        )
        assert abs(p["rpy_deg"][1] - 180.0) <= 2.0
    # The clamp follows the length: long rods have their clamp farther away.
    lengths = [s.rod.length for s in scenarios]
    chords = [t.parameters["clamp"]["distance_m"] for t in tasks]
    assert np.corrcoef(lengths, chords)[0, 1] > 0.9


def test_camera_cap_looks_at_the_rods_middle_from_around_it(placed):
    tasks, scenarios, grasps = placed
    axis = np.array([0.0, 2.0, 1.0]) / np.sqrt(5.0)
    cosines = []
    for task, scenario, X_WGs in zip(tasks, scenarios, grasps, strict=True):
        p = task.parameters["camera_cap"]
        L = scenario.rod.length
        p_WF = scenario.X_WF.GetDeterministicValue().translation()
        p_WM = 0.5 * (p_WF + X_WGs.translation()) - [0.0, 0.0, 0.2 * L]
        np.testing.assert_allclose(scenario.camera.look_at, p_WM, atol=5e-6)
        sight = np.subtract(scenario.camera.look_from, p_WM)
        distance = np.linalg.norm(sight)
        assert 1.2 * L - 1e-6 <= distance <= 1.4 * L + 1e-6
        assert distance == pytest.approx(p["distance_m"], abs=1e-5)
        cosine = sight @ axis / distance
        assert np.rad2deg(np.arccos(min(1.0, cosine))) == pytest.approx(
            p["angle_deg"], abs=1e-3
        )
        assert p["angle_deg"] <= 25.0
        cosines.append(cosine)
        # The camera looks at the middle: it is on the optical axis.
        X_WC = scenario.camera.CalcX_WC()
        p_CM = X_WC.inverse().multiply(p_WM)
        np.testing.assert_allclose(p_CM[:2], 0.0, atol=5e-6)
    # Uniform over the cap's area: cos(angle) uniform in [cos 25 deg, 1].
    cos_max = np.cos(np.deg2rad(25.0))
    assert np.mean(cosines) == pytest.approx((1 + cos_max) / 2, abs=0.015)
    azimuths = [t.parameters["camera_cap"]["azimuth_deg"] for t in tasks]
    assert np.histogram(azimuths, bins=4, range=(0, 360))[0].min() >= 4


def _FarTargetSpec(y_min: float, y_max: float, draws: int) -> str:
    # Targets up to y_max out of the rod's plane: the UR3 reaches about
    # 0.15 m of it (G0 is 0.34 m from its shoulder, its reach 0.5 m).
    return f"""
base_scenario: paper_bend
num_tasks: 12
seed: 5
draws: {draws}
target_grasp:
  translation: !UniformVector {{min: [0, {y_min}, 0], max: [0, {y_max}, 0]}}
"""


def test_unreachable_grasps_are_drawn_again(tmp_path):
    once = _Sampler(tmp_path, _FarTargetSpec(0.0, 0.4, 1))
    again = _Sampler(tmp_path, _FarTargetSpec(0.0, 0.4, 20))
    refused = 0
    for k in range(12):
        first, redrawn = once.Sample(k), again.Sample(k)
        assert redrawn.refusal is None, redrawn.refusal
        draws = redrawn.parameters["target_grasp"].pop("draws")
        assert "draws" not in first.parameters["target_grasp"]
        if first.refusal is None:
            # A reachable first draw is kept: the same task as without.
            assert draws == 1
            assert redrawn.scenario_yaml == first.scenario_yaml
            assert redrawn.parameters == first.parameters
        else:
            refused += 1
            assert first.refusal_type == "GraspUnreachableError"
            assert draws > 1
            # The kept draw is one the IK reaches: it differs from the
            # refused first draw, which is out of the UR3's reach.
            assert (
                redrawn.parameters["target_grasp"]["distance_m"]
                != first.parameters["target_grasp"]["distance_m"]
            )
    assert 2 <= refused < 12
    never = _Sampler(tmp_path, _FarTargetSpec(0.4, 0.5, 3)).Sample(0)
    assert never.refusal_type == "GraspUnreachableError"
    assert "target_grasp: none of 3 draws was reachable" in never.refusal


_ROD_SPEC = """
base_scenario: paper_bend
num_tasks: 30
seed: 2
draws: {draws}
vary:
  rod.length: !Uniform {{min: 0.35, max: 0.7}}
  rod.radius: !Uniform {{min: 0.004, max: 0.012}}
  rod.youngs_modulus: !Uniform {{min: 3.0e+7, max: 5.0e+8}}
  duration: 3.0
{limits}"""


def test_rod_limits_draw_stiff_rods_again_and_damp_every_rod(tmp_path):
    limits = (
        "rod_limits: {max_bending_moment: 5.0, damping_time_constant: 0.004}"
    )
    free = _Sampler(tmp_path, _ROD_SPEC.format(draws=1, limits=""))
    dut = _Sampler(tmp_path, _ROD_SPEC.format(draws=12, limits=limits))
    redrawn = 0
    for k in range(30):
        first, task = free.Sample(k), dut.Sample(k)
        assert task.refusal is None, task.refusal
        path = tmp_path / "task.yaml"
        path.write_text(task.scenario_yaml)
        rod = LoadScenario(filename=path).rod
        moment = np.pi * rod.youngs_modulus * rod.SecondMomentOfArea()
        moment /= rod.length
        limited = task.parameters["rod_limits"]
        assert limited["bending_moment_Nm"] == pytest.approx(moment)
        assert moment <= 5.0
        # Every rod has the same damping time constant.
        assert rod.DampingTimeConstant() == pytest.approx(0.004)
        assert task.parameters["rod.joint_damping"] == rod.joint_damping
        keys = ("rod.length", "rod.radius", "rod.youngs_modulus")
        L, radius, E = (first.parameters[k] for k in keys)
        first_moment = np.pi * E * (np.pi * radius**4 / 4) / L
        if limited["draws"] == 1:
            # A rod within the limit at once is the rod drawn without one.
            assert all(task.parameters[k] == first.parameters[k] for k in keys)
            assert first_moment <= 5
        else:
            redrawn += 1
            assert first_moment > 5
            # Only the rod is drawn again.
            assert task.parameters["duration"] == 3.0
    # About 40% of this box needs more than 5 N m.
    assert 5 <= redrawn <= 20
    refused = [
        t
        for t in (
            _Sampler(
                tmp_path,
                _ROD_SPEC.format(
                    draws=1, limits="rod_limits: {max_bending_moment: 0.5}"
                ),
            ).Sample(k)
            for k in range(5)
        )
        if t.refusal is not None
    ]
    assert refused
    assert {t.refusal_type for t in refused} == {"RodBeyondLimitsError"}
    assert "rod_limits.max_bending_moment 0.5 N m" in refused[0].refusal
