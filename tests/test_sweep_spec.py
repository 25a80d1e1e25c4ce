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
    assert far.refusal_type == "Ur3IkError"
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
        ("vary: {name: 0.5}", "only numbers, bools"),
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
        ("seeds: 3", "not a valid sweep spec"),
    ],
)
def test_spec_errors_name_the_key(tmp_path, text, message):
    with pytest.raises(SweepSpecError) as info:
        _Spec(tmp_path, text)
    assert message in str(info.value)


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
