"""A sweep samples what a UR3 can hold (spec.HoldingLimits) and empties a
list field with ``!DeterministicVector {value: []}`` (random-100's
automatic perception crop)."""

import dataclasses as dc
import textwrap
from pathlib import Path

import numpy as np
import pytest

from drake_shapeservo.scenario import LoadScenarioFromString
from drake_shapeservo.sim.holding_torque import CalcTrueHoldingTorques
from drake_shapeservo.sweep import LoadSweepSpec, TaskSampler
from drake_shapeservo.sweep.spec import SweepSpecError

RANDOM_100 = (
    Path(__file__).resolve().parents[1] / "benchmarks" / "random-100.yaml"
)

# paper_bend's rod (L 0.5 m, radius 1 cm) holds its start with 0.35 of
# wrist 2's rating per 100 MPa: E above about 290 MPa cannot be held.
_STIFF_SPEC = """
base_scenario: paper_bend
num_tasks: 4
seed: 7
draws: {draws}
vary:
  rod.youngs_modulus: !Uniform {{min: {e_min}, max: {e_max}}}
  faults.clamp_position_error: !DeterministicVector {{value: [0, 0, 0.005]}}
{holding}"""


def _Sampler(tmp_path, text: str) -> TaskSampler:
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent(text))
    return TaskSampler(*LoadSweepSpec(path))


def _StiffSampler(tmp_path, *, draws, holding, e_min=1.0e8, e_max=6.0e8):
    text = _STIFF_SPEC.format(
        draws=draws,
        e_min=e_min,
        e_max=e_max,
        holding=f"holding: {{max_torque_ratio: {holding}}}" if holding else "",
    )
    return _Sampler(tmp_path, text)


def _Scenario(task):
    return LoadScenarioFromString(task.scenario_yaml, task.name)


def _WorstRatio(scenario) -> float:
    poses = (scenario.robot.q0, scenario.target.q_taught)
    return max(
        CalcTrueHoldingTorques(scenario, np.asarray(q)).max_ratio()
        for q in poses
    )


def test_tasks_the_ur3_cannot_hold_are_drawn_again(tmp_path):
    free = _StiffSampler(tmp_path, draws=1, holding=None)
    dut = _StiffSampler(tmp_path, draws=8, holding=1.0)
    redrawn = 0
    for k in range(4):
        first, task = free.Sample(k), dut.Sample(k)
        assert "holding_torque" not in first.parameters
        assert task.refusal is None, task.refusal
        scenario = _Scenario(task)
        held = task.parameters["holding_torque"]
        # The recorded ratios are the station's (the true clamp, 5 mm above
        # the model's), at the start and at the taught target.
        for where, q in (
            ("start", scenario.robot.q0),
            ("target", scenario.target.q_taught),
        ):
            torques = CalcTrueHoldingTorques(scenario, np.asarray(q))
            assert held[f"{where}_ratio"] == pytest.approx(torques.max_ratio())
            assert held[f"{where}_joint"] == torques.worst_joint()
            assert held[f"{where}_ratio"] <= 1.0
        first_ratio = _WorstRatio(_Scenario(first))
        E = "rod.youngs_modulus"
        if held["draws"] == 1:
            # A task the UR3 holds at once is the task drawn without the
            # limit.
            assert first_ratio <= 1.0
            assert task.scenario_yaml == first.scenario_yaml
        else:
            redrawn += 1
            assert first_ratio > 1.0
            assert task.parameters[E] != first.parameters[E]
            # The clamp's fault, not a rod key, is drawn once.
            assert (
                task.parameters["faults.clamp_position_error"]
                == first.parameters["faults.clamp_position_error"]
            )
    assert 1 <= redrawn <= 3


def test_a_task_no_draw_can_hold_is_refused_naming_the_joint(tmp_path):
    dut = _StiffSampler(
        tmp_path, draws=2, holding=1.0, e_min=1.5e9, e_max=2.0e9
    )
    task = dut.Sample(0)
    assert task.scenario_yaml is None
    assert task.refusal_type == "HoldingTorqueError"
    assert "the UR3 cannot hold the task at its start" in task.refusal
    assert "at wrist_2_joint" in task.refusal
    assert "in all 2 draws" in task.refusal
    assert task.parameters["holding_torque"]["start_ratio"] > 1.0
    # A lower limit refuses what the rating alone would keep.
    strict = _StiffSampler(
        tmp_path, draws=1, holding=0.1, e_min=1.0e8, e_max=1.1e8
    ).Sample(0)
    assert strict.refusal_type == "HoldingTorqueError"
    assert "above holding.max_torque_ratio 0.1" in strict.refusal


@pytest.mark.parametrize("ratio", ["0.0", "1.5", ".nan"])
def test_the_holding_limit_is_a_share_of_the_rating(tmp_path, ratio):
    path = tmp_path / "spec.yaml"
    path.write_text(
        f"base_scenario: paper_bend\nholding: {{max_torque_ratio: {ratio}}}\n"
    )
    with pytest.raises(SweepSpecError, match="holding.max_torque_ratio"):
        LoadSweepSpec(path)


def test_an_empty_deterministic_vector_empties_a_list_field(tmp_path):
    text = """
    base_scenario: paper_bend
    num_tasks: 1
    vary:
      perception.box_min: !DeterministicVector {value: []}
      perception.box_max: !DeterministicVector {value: []}
    """
    task = _Sampler(tmp_path, text).Sample(0)
    assert task.refusal is None, task.refusal
    assert task.parameters["perception.box_min"] == []
    perception = _Scenario(task).perception
    assert perception.box_min == [] and perception.box_max == []
    # Emptying one corner alone is the scenario's error, named.
    lines = text.splitlines(keepends=True)
    one = _Sampler(tmp_path, "".join(lines[:-2])).Sample(0)
    assert one.scenario_yaml is None
    assert "box" in one.refusal
    # A vector of another length is still refused when the spec loads.
    path = tmp_path / "bad.yaml"
    path.write_text(
        textwrap.dedent(text).replace("value: []", "value: [0.1, 0.2]", 1)
    )
    with pytest.raises(SweepSpecError, match="has 2 elements"):
        LoadSweepSpec(path)


# random-100's task 81 target, from paper_bend's start: 7 cm outwards and up,
# tilted 25 deg. The IK reaches it only with the shoulder and elbow flipped
# (every joint but the wrists more than 1.9 rad from the start); on the
# start's configuration the elbow stops straight, 1 cm and 9 deg short.
_FLIPPED_SPEC = """
base_scenario: paper_bend
num_tasks: 1
seed: 1
{move}
target_grasp:
  translation: [-0.04555, 0.04166, 0.0392]
  rotation: !Rpy {{deg: [-23.87, 7.2, 1.6]}}
"""


def test_max_joint_move_keeps_a_target_on_the_starts_arm_configuration(
    tmp_path,
):
    free = _Sampler(tmp_path, _FLIPPED_SPEC.format(move="")).Sample(0)
    assert free.refusal is None, free.refusal
    scenario = _Scenario(free)
    move = np.abs(np.subtract(scenario.target.q_taught, scenario.robot.q0))
    assert np.max(move[:4]) > 1.9
    dut = _Sampler(
        tmp_path, _FLIPPED_SPEC.format(move="max_joint_move: 1.5708")
    ).Sample(0)
    assert dut.refusal_type == "GraspUnreachableError"
    assert (
        "target_grasp: unreachable within max_joint_move 1.5708 rad of "
        "every joint of the start (its arm configuration)" in dut.refusal
    )
    # A target near the start is solved as without the window.
    near = _FLIPPED_SPEC.replace("[-0.04555, 0.04166, 0.0392]", "[0.02, 0, 0]")
    kept = [
        _Sampler(tmp_path, near.format(move=move)).Sample(0)
        for move in ("", "max_joint_move: 1.5708")
    ]
    assert kept[1].refusal is None
    np.testing.assert_allclose(
        _Scenario(kept[1]).target.q_taught,
        _Scenario(kept[0]).target.q_taught,
        atol=1e-9,
    )


@pytest.mark.parametrize("move", ["0.0", "-1.0", ".inf"])
def test_max_joint_move_is_a_positive_angle(tmp_path, move):
    path = tmp_path / "spec.yaml"
    path.write_text(f"base_scenario: paper_bend\nmax_joint_move: {move}\n")
    with pytest.raises(SweepSpecError, match="max_joint_move"):
        LoadSweepSpec(path)


def _ElbowFromStraightDeg(task) -> float:
    # The angle to the nearest multiple of pi (straight or folded).
    elbow = abs(_Scenario(task).target.q_taught[2]) % np.pi
    return float(np.rad2deg(min(elbow, np.pi - elbow)))


def test_min_elbow_bend_redraws_a_target_at_the_straight_elbow():
    # random-100 without its bound: task 17's target puts the elbow 5.6 deg
    # from straight, the arm's singularity, where the closed loop stood on
    # 93% of its frames (d131958); task 93's 10.4 deg. With the bound of
    # 15 deg both are drawn again, and no other task changes (checked over
    # all 100 when the bound was added; here task 16 stands for them).
    spec, base = LoadSweepSpec(RANDOM_100)
    assert spec.min_elbow_bend_deg == 15.0
    free = TaskSampler(dc.replace(spec, min_elbow_bend_deg=None), base)
    dut = TaskSampler(spec, base)
    for k, away in ((17, 5.6), (93, 10.4)):
        before, after = free.Sample(k), dut.Sample(k)
        assert before.refusal is None and after.refusal is None
        assert _ElbowFromStraightDeg(before) == pytest.approx(away, abs=0.1)
        assert _ElbowFromStraightDeg(after) >= 15.0
        assert before.parameters["target_grasp"].get("draws", 1) == 1
        assert after.parameters["target_grasp"]["draws"] == 2
    assert free.Sample(16).scenario_yaml == dut.Sample(16).scenario_yaml


def test_min_elbow_bend_refuses_a_task_whose_every_draw_is_straight(
    tmp_path,
):
    # A fixed target (the same on every draw), at the start grasp, with the
    # bound 1 deg past its elbow's bend: every draw is refused, named.
    text = """
    base_scenario: paper_bend
    num_tasks: 1
    seed: 1
    draws: 3
    min_elbow_bend_deg: {bend}
    target_grasp:
      translation: [0.0, 0.0, 0.0]
      rotation: !Rpy {{deg: [0.0, 0.0, 0.0]}}
    """
    bend = _ElbowFromStraightDeg(
        _Sampler(tmp_path, text.format(bend=1.0)).Sample(0)
    )
    dut = _Sampler(tmp_path, text.format(bend=bend + 1.0)).Sample(0)
    assert dut.refusal_type == "GraspUnreachableError"
    assert "target_grasp: none of 3 draws was reachable" in dut.refusal
    assert (
        f"the elbow would be {bend:.1f} deg from straight or folded"
        in dut.refusal
    )
    assert f"nearer than min_elbow_bend_deg {bend + 1.0:g}" in dut.refusal


@pytest.mark.parametrize("bend", ["0.0", "-5", "90", ".nan"])
def test_min_elbow_bend_is_an_angle_below_90_deg(tmp_path, bend):
    path = tmp_path / "spec.yaml"
    path.write_text(f"base_scenario: paper_bend\nmin_elbow_bend_deg: {bend}\n")
    with pytest.raises(SweepSpecError, match="min_elbow_bend_deg"):
        LoadSweepSpec(path)
