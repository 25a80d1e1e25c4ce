"""Tests for drake_shapeservo.scenario.poses: gripper poses in scenarios.

A user gives ``robot.X_WG0`` and ``target.X_WG`` (poses of the grasp frame
G in W) instead of joint angles; loading resolves them to q0 and q_taught.
"""

import dataclasses as dc
import json

import numpy as np
import pytest
from cli_testing import AssertOneLineError, RunMain
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_shapeservo.closed_loop import RunClosedLoop
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ur3 import (
    UR3_GRASP_REACH,
    UR3_HOME_Q,
    UR3_SHOULDER_POSITION,
    Ur3DhForwardKinematics,
    X_Tool0Grasp,
)
from drake_shapeservo.scenario import (
    DefaultScenariosFile,
    LoadScenario,
    LoadScenarioFromString,
    RobotConfig,
    ScenarioError,
    TargetConfig,
)
from drake_shapeservo.scenario.poses import ResolveGripperPoses

_PAPER = LoadScenario("paper_bend")


def _X_WG(q, X_WBase=None) -> RigidTransform:
    # Forward kinematics by the DH product, independent of the IK's plant.
    X_WBase = RigidTransform() if X_WBase is None else X_WBase
    return X_WBase @ Ur3DhForwardKinematics(q) @ X_Tool0Grasp()


def _PoseYaml(X: RigidTransform) -> str:
    """A flow-style Drake Transform, as a user would write it."""
    p = ", ".join(repr(float(v)) for v in X.translation())
    rpy = RollPitchYaw(X.rotation()).vector()
    deg = ", ".join(repr(float(v)) for v in np.rad2deg(rpy))
    return f"{{translation: [{p}], rotation: !Rpy {{deg: [{deg}]}}}}"


def _AssertSamePose(X_a: RigidTransform, X_b: RigidTransform):
    # The task's 0.1 mm and 0.01 deg; the solutions are far closer.
    np.testing.assert_allclose(X_a.translation(), X_b.translation(), atol=1e-6)
    angle = RotationMatrix(X_a.rotation().inverse() @ X_b.rotation())
    assert angle.ToAngleAxis().angle() < 1e-6


def _PoseOnlyPaperBendFile(tmp_path):
    """The project's scenarios plus paper_bend with poses instead of joints.

    The variant replaces paper_bend's whole robot and target sections
    (YAML merges are shallow), so they hold only the poses.
    """
    X_WG0 = _X_WG(_PAPER.robot.q0)
    X_WG = _X_WG(_PAPER.target.q_taught)
    text = (
        DefaultScenariosFile().read_text()
        + f"""
paper_bend_poses:
  <<: *paper_bend
  robot:
    X_WG0: {_PoseYaml(X_WG0)}
  target:
    kind: taught
    X_WG: {_PoseYaml(X_WG)}
"""
    )
    path = tmp_path / "poses.yaml"
    path.write_text(text)
    return path, X_WG0, X_WG


@pytest.fixture(scope="module")
def pose_only(tmp_path_factory):
    path, X_WG0, X_WG = _PoseOnlyPaperBendFile(tmp_path_factory.mktemp("poses"))
    return path, LoadScenario("paper_bend_poses", filename=path), X_WG0, X_WG


def test_pose_only_scenario_resolves_to_joints_at_those_poses(pose_only):
    _, dut, X_WG0, X_WG = pose_only
    assert dut.name == "paper_bend_poses"
    assert dut.robot.X_WG0 is None and dut.target.X_WG is None
    assert len(dut.robot.q0) == 6 and len(dut.target.q_taught) == 6
    _AssertSamePose(_X_WG(dut.robot.q0), X_WG0)
    _AssertSamePose(_X_WG(dut.target.q_taught), X_WG)
    # Nearest home is paper_bend's own (elbow-up) start, and nearest that
    # start its own taught joints: the same set-up as paper_bend.
    np.testing.assert_allclose(dut.robot.q0, _PAPER.robot.q0, atol=1e-6)
    np.testing.assert_allclose(
        dut.target.q_taught, _PAPER.target.q_taught, atol=1e-6
    )
    assert dut.rod == _PAPER.rod
    assert dut.controller == _PAPER.controller


def test_pose_only_scenario_runs_the_closed_loop(pose_only):
    _, dut, _, _ = pose_only
    result = RunClosedLoop(dut, duration=0.5, output_dir=None, progress=False)
    assert result.metrics["scenario"] == "paper_bend_poses"
    assert result.metrics["valid_fraction"] == 1.0
    normalised = result.metrics["normalised_error"]
    assert normalised["final"] < normalised["initial"]


def test_simulate_accepts_a_pose_only_file(pose_only, capsys, tmp_path):
    path = pose_only[0]
    argv = ["simulate", "--scenario-file", path, "--name", "paper_bend_poses"]
    rc, out, err = RunMain(
        capsys,
        [*argv, "--duration", 0.5, "--quiet", "--output", tmp_path],
    )
    # Not the exit code of a refused scenario (2); a 0.5 s run does not
    # converge, so the code the outcome gives is not checked here.
    assert rc != 2, err
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["scenario"] == "paper_bend_poses"
    assert "paper_bend_poses" in out


def test_simulate_refuses_an_unreachable_pose_in_one_line(capsys, tmp_path):
    path = tmp_path / "far.yaml"
    far = RigidTransform(UR3_SHOULDER_POSITION + [1.0, 0.0, 0.0])
    path.write_text(f"far:\n  robot:\n    X_WG0: {_PoseYaml(far)}\n")
    AssertOneLineError(
        capsys,
        ["simulate", "--scenario-file", path, "--quiet"],
        "robot.X_WG0",
        "1.000 m from the shoulder",
    )


def _Inline(body: str):
    return LoadScenarioFromString(f"s:\n{body}", "s")


def test_joints_keep_working_and_are_left_alone():
    assert ResolveGripperPoses(_PAPER) is _PAPER
    assert _PAPER.robot.X_WG0 is None and _PAPER.target.X_WG is None
    assert RobotConfig().X_WG0 is None
    assert TargetConfig().X_WG is None
    dut = _Inline("  robot: {q0: [0.1, -1.5, -1.6, -3.0, -2.1, 0.2]}\n")
    assert dut.robot.q0 == [0.1, -1.5, -1.6, -3.0, -2.1, 0.2]


def test_resolving_twice_changes_nothing(pose_only):
    dut = pose_only[1]
    assert ResolveGripperPoses(dut) is dut


def test_a_taught_pose_is_solved_nearest_the_start_joints():
    X_WG = _X_WG(_PAPER.target.q_taught)
    dut = _Inline(
        f"  robot: {{q0: {list(_PAPER.robot.q0)}}}\n"
        f"  target: {{kind: taught, X_WG: {_PoseYaml(X_WG)}}}\n"
    )
    np.testing.assert_allclose(dut.robot.q0, _PAPER.robot.q0)
    np.testing.assert_allclose(
        dut.target.q_taught, _PAPER.target.q_taught, atol=1e-6
    )


def test_a_start_pose_with_a_moved_base():
    X_WBase = RigidTransform(RollPitchYaw(0.0, 0.0, 0.5), [0.1, 0.2, 0.3])
    X_WG0 = _X_WG(UR3_HOME_Q + 0.2, X_WBase)
    dut = _Inline(
        f"  robot:\n    X_WBase: {_PoseYaml(X_WBase)}\n"
        f"    X_WG0: {_PoseYaml(X_WG0)}\n"
    )
    _AssertSamePose(_X_WG(dut.robot.q0, X_WBase), X_WG0)


_HOME = [float(v) for v in UR3_HOME_Q]
_START = _PoseYaml(_X_WG(_PAPER.robot.q0))
_TAUGHT = _PoseYaml(_X_WG(_PAPER.target.q_taught))


@pytest.mark.parametrize(
    "body, keys",
    [
        (
            f"  robot: {{q0: {list(_PAPER.robot.q0)}, X_WG0: {_START}}}\n",
            ("robot.X_WG0", "robot.q0"),
        ),
        (
            f"  target: {{kind: taught, q_taught: {_HOME}, X_WG: {_TAUGHT}}}\n",
            ("target.X_WG", "target.q_taught"),
        ),
        (
            f"  target: {{X_WG: {_TAUGHT}}}\n",
            ("target.X_WG", "target.kind", "'initial'"),
        ),
        (
            f"  robot: {{X_WG0: {_START}, q_lower: [0, 0]}}\n",
            ("robot.q_lower",),
        ),
        (
            "  robot: {X_WG0: {base_frame: camera, translation: [0, 0, 0]}}\n",
            ("robot.X_WG0", "base_frame 'camera'"),
        ),
        (
            "  robot: {X_WG0: {translation: !UniformVector "
            "{min: [0, 0, 0], max: [0.1, 0.1, 0.1]}}}\n",
            ("robot.X_WG0", "fixed pose"),
        ),
    ],
    ids=["start", "target", "kind", "limits", "base_frame", "random"],
)
def test_conflicting_or_malformed_poses_name_the_keys(body, keys):
    with pytest.raises(ScenarioError) as info:
        _Inline(body)
    for key in keys:
        assert key in str(info.value)


@pytest.mark.parametrize("key", ["robot.X_WG0", "target.X_WG"])
def test_an_unreachable_pose_says_how_far_off_it_is(key):
    far = _PoseYaml(RigidTransform(UR3_SHOULDER_POSITION + [1.0, 0.0, 0.0]))
    if key == "robot.X_WG0":
        body = f"  robot: {{X_WG0: {far}}}\n"
    else:
        body = f"  target: {{kind: taught, X_WG: {far}}}\n"
    with pytest.raises(ScenarioError) as info:
        _Inline(body)
    error = info.value
    assert isinstance(error, ShapeServoError)
    message = str(error)
    assert message.startswith(f"scenario 's': {key}: ")
    best = error.__cause__.best
    assert best.position_error > 0.3
    assert f"stays {best.position_error:.4f} m and " in message
    assert f"{np.rad2deg(best.orientation_error):.2f} deg away" in message
    assert f"{UR3_GRASP_REACH:.2f} m to G" in message


def test_a_malformed_pose_names_its_key():
    with pytest.raises(ScenarioError, match="robot.X_WG0"):
        _Inline("  robot: {X_WG0: {translation: [1, 2]}}\n")


def test_resolve_returns_a_copy():
    original = dc.replace(
        _PAPER,
        robot=dc.replace(
            _PAPER.robot,
            q0=list(UR3_HOME_Q),
            X_WG0=Transform(_X_WG(_PAPER.robot.q0)),
        ),
    )
    dut = ResolveGripperPoses(original)
    assert dut is not original
    assert original.robot.X_WG0 is not None
    np.testing.assert_array_equal(original.robot.q0, UR3_HOME_Q)
    np.testing.assert_allclose(dut.robot.q0, _PAPER.robot.q0, atol=1e-6)
