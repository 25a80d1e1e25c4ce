"""Tests of scenario loading and validation."""

import numpy as np
import pytest

from drake_shapeservo.scenario import (
    DEFAULT_SCENARIO_NAME,
    ListScenarios,
    LoadScenario,
    LoadScenarioFromString,
    Scenario,
    ScenarioError,
    ValidateScenario,
)


def test_every_project_scenario_loads_and_validates():
    names = ListScenarios()
    assert DEFAULT_SCENARIO_NAME in names
    assert len(names) >= 4
    for name in names:
        dut = LoadScenario(name)
        assert isinstance(dut, Scenario)
        assert dut.name == name


def test_default_is_paper_bend():
    dut = LoadScenario()
    assert dut.name == "paper_bend"
    assert dut.plant_config.discrete_contact_approximation == "sap"
    assert dut.target.kind in ("taught", "explicit")


def test_anchors_make_variants_that_override_one_section():
    data = """
base: &base
  seed: 3
  rod: {length: 0.45}
variant:
  <<: *base
  controller: {coupling: paper}
"""
    dut = LoadScenarioFromString(data, "variant")
    assert dut.seed == 3
    assert dut.rod.length == 0.45
    assert dut.controller.coupling == "paper"
    # Keys not given keep their defaults (merged field by field).
    assert dut.plant_config.time_step == 0.002


@pytest.mark.parametrize(
    "body, key",
    [
        ("rod: {lenght: 0.4}", "rod.lenght"),
        ("rod: {length: abc}", "rod.length"),
        ("bogus: 1", "bogus"),
        ("camera: {config: {width: x}}", "camera.config.width"),
        ("robot: {q0: 3}", "robot.q0"),
    ],
)
def test_unknown_keys_and_wrong_types_name_the_key(body, key):
    with pytest.raises(ScenarioError, match=f"key '{key}'"):
        LoadScenarioFromString(f"s: {{{body}}}", "s")


@pytest.mark.parametrize(
    "body, field",
    [
        ("controller: {gains: [1, 2]}", "controller.gains"),
        ("controller: {gains: [1, 1, 1, 0, 1, 1, 1]}", "controller.gains"),
        ("controller: {parametrization: euler}", "controller.parametrization"),
        ("controller: {coupling: half}", "controller.coupling"),
        ("target: {kind: explicit, y_desired: [1, 2]}", "target.y_desired"),
        ("target: {kind: taught, q_taught: []}", "target.q_taught"),
        ("target: {kind: guessed}", "target.kind"),
        ("plant_config: {time_step: 0.0}", "plant_config.time_step"),
        (
            "plant_config: {discrete_contact_approximation: tamsi}",
            "plant_config.discrete_contact_approximation",
        ),
        ("perception: {box_min: [0, 0, 0], box_max: [1, -1, 1]}", "box_min"),
        ("perception: {loss: l1}", "perception.loss"),
        ("camera: {look_at: [0, 0, 0]}", "camera.look_at"),
        ("rod: {num_segments: 1}", "rod"),
        ("robot: {q0: [7.0, 0, 0, 0, 0, 0]}", "robot.q0"),
        ("robot: {q_lower: [0, 0]}", "robot.q_lower"),
        (
            "robot: {q0: [0, 0, 0, 0, 0, 0], q_lower: [0.1, 0, 0, 0, 0, 0]}",
            "robot.q0",
        ),
    ],
)
def test_invalid_values_name_the_field(body, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        LoadScenarioFromString(f"s: {{{body}}}", "s")


@pytest.mark.parametrize(
    "field", ["length", "radius", "youngs_modulus", "density", "joint_damping"]
)
@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf", "0.0", "-1.0"])
def test_rod_positive_fields_name_the_field(field, value):
    with pytest.raises(
        ScenarioError,
        match=rf"scenario 's': rod: RodConfig\.{field} must be a finite number",
    ):
        LoadScenarioFromString(f"s: {{rod: {{{field}: {value}}}}}", "s")


@pytest.mark.parametrize(
    "field, value",
    [
        ("width", "0"),
        ("height", "-480"),
        ("fov_y_degrees", ".nan"),
        ("focal_px", "0.0"),
        ("fps", ".inf"),
        ("capture_offset", ".nan"),
        ("z_near", "-0.1"),
        ("z_far", ".inf"),
    ],
)
def test_camera_config_fields_name_the_field(field, value):
    with pytest.raises(
        ScenarioError,
        match=rf"scenario 's': camera\.config: DepthCameraConfig\.{field} must",
    ):
        LoadScenarioFromString(
            f"s: {{camera: {{config: {{{field}: {value}}}}}}}", "s"
        )


@pytest.mark.parametrize("field", ["q0", "kp", "kd", "q_lower", "q_upper"])
def test_robot_vectors_need_one_number_per_ur3_joint(field):
    with pytest.raises(
        ScenarioError, match=rf"robot\.{field}: needs 6 (joint angles|gains)"
    ):
        LoadScenarioFromString(
            f"s: {{robot: {{{field}: [0, 0, 0, 0, 0, 0, 0]}}}}", "s"
        )


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ScenarioError, match="available: .*paper_bend"):
        LoadScenario("no_such_scenario")


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        LoadScenario(filename=tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        LoadScenario(filename=bad)


def test_user_file_with_one_scenario_needs_no_name(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("mine:\n  seed: 42\n")
    dut = LoadScenario(filename=path)
    assert dut.name == "mine"
    assert dut.seed == 42


def test_camera_look_at_points_the_optical_axis_at_the_target():
    dut = LoadScenarioFromString(
        "s: {camera: {look_from: [0, 1, 0], look_at: [0, 0, 0]}}", "s"
    )
    X_WC = dut.camera.CalcX_WC()
    np.testing.assert_allclose(X_WC.translation(), [0, 1, 0])
    # Drake's camera looks along +z of C.
    np.testing.assert_allclose(
        X_WC.rotation().matrix()[:, 2], [0, -1, 0], atol=1e-12
    )


def test_software_joint_limits_tighten_the_ur3s():
    dut = LoadScenarioFromString(
        "s: {robot: {q0: [0, 0, 0, 0, 0, 0],"
        " q_lower: [-0.5, -7, -7, -7, -7, -7], q_upper: [0.5, 7, 7, 7, 7, 7]}}",
        "s",
    )
    lo, hi = dut.robot.JointLimits()
    np.testing.assert_allclose(lo, [-0.5] + [-2 * np.pi] * 5)
    np.testing.assert_allclose(hi, [0.5] + [2 * np.pi] * 5)


@pytest.mark.parametrize(
    "field", ["status_timeout", "startup_timeout", "max_joint_step"]
)
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_hardware_timeouts_and_step_name_the_field(field, value):
    scenario = LoadScenario("paper_bend")
    setattr(scenario.hardware, field, value)
    with pytest.raises(ScenarioError, match=rf"hardware\.{field}: "):
        ValidateScenario(scenario)
