"""The shipped benchmark sweep, benchmarks/random-100.yaml.

It loads; every task samples to a valid scenario within the ranges the
benchmark promises (or is refused for a named reason, at most 10 of the
100); and two of its tasks, shortened to 1 s, run the real closed loop
with their sampled faults through RunSweep.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RollPitchYaw

from drake_shapeservo.robot.ik import Ur3GraspIk
from drake_shapeservo.scenario import LoadScenarioFromString
from drake_shapeservo.sim.faults import TrueCameraPose
from drake_shapeservo.sweep import (
    LoadSweepSpec,
    RunScenarioTask,
    RunSweep,
    TaskSampler,
)
from drake_shapeservo.sweep.records import SCENARIO_FILE, TaskDir
from drake_shapeservo.sweep.runner import CallableId, DefaultTaskFunction

SPEC = Path(__file__).resolve().parents[1] / "benchmarks" / "random-100.yaml"
PAPER_SPEC = SPEC.with_name("random-100-paper.yaml")

MAX_REFUSED = 10
"""At most 10% of random-100's tasks may be refused at sampling."""


@pytest.fixture(scope="module")
def sampled():
    spec, base = LoadSweepSpec(SPEC)
    sampler = TaskSampler(spec, base)
    tasks = [sampler.Sample(k) for k in range(spec.num_tasks)]
    scenarios = {
        t.index: LoadScenarioFromString(t.scenario_yaml, t.name)
        for t in tasks
        if t.scenario_yaml is not None
    }
    return spec, base, tasks, scenarios


def test_random_100_loads(sampled):
    spec, base, tasks, _ = sampled
    assert spec.num_tasks == 100 and len(tasks) == 100
    assert base.name == "paper_bend"


def test_random_100_stops_each_task_three_seconds_after_it_converged(sampled):
    spec, *_ = sampled
    assert spec.stop_when_converged_for == 3.0
    task_fn = DefaultTaskFunction(spec)
    assert task_fn.func is RunScenarioTask
    assert task_fn.keywords == {"stop_when_converged_for": 3.0}
    # The task hash names it: records of a sweep without it are not kept.
    assert "stop_when_converged_for" in CallableId(task_fn)


def _Settings(path: Path) -> list[str]:
    """A spec's lines without its comments."""
    lines = path.read_text().splitlines()
    return [line for line in lines if line and not line.startswith("#")]


def test_random_100_paper_is_random_100_with_the_papers_coupling(sampled):
    spec, base, tasks, scenarios = sampled
    coupling = "  controller.coupling: paper"
    paper = _Settings(PAPER_SPEC)
    assert paper.count(coupling) == 1
    paper.remove(coupling)
    assert paper == _Settings(SPEC)
    assert {t.coupling for t in tasks} == {"full"}
    assert {s.controller.coupling for s in scenarios.values()} == {"full"}
    paper_spec, paper_base = LoadSweepSpec(PAPER_SPEC)
    assert paper_spec.vary["controller.coupling"] == "paper"
    sampler = TaskSampler(paper_spec, paper_base)
    # The same tasks: the added key draws nothing and moves no other draw.
    for k in (0, 1, 2):
        task = sampler.Sample(k)
        assert task.coupling == "paper"
        params = dict(task.parameters)
        assert params.pop("controller.coupling") == "paper"
        assert params == tasks[k].parameters
        scenario = LoadScenarioFromString(task.scenario_yaml, task.name)
        assert scenario.controller.coupling == "paper"
        assert task.scenario_yaml.replace(
            "coupling: paper", "coupling: full"
        ) == (tasks[k].scenario_yaml)


def test_random_100_linearises_at_the_measured_grasp_offset(sampled):
    # docs/design.md 2.4, "The grasp offset": the start's rigid offset left
    # task 43 an undamped mode at its target. Every task (and the paper's
    # sweep, by the test above) tracks it; the default stays off.
    _, base, _, scenarios = sampled
    assert not base.controller.track_grasp_offset
    assert {s.controller.track_grasp_offset for s in scenarios.values()} == {
        True
    }


def test_every_task_is_valid_or_refused_for_a_named_reason(sampled):
    _, _, tasks, scenarios = sampled
    refused = [t for t in tasks if t.scenario_yaml is None]
    # The count the benchmark's README and report quote.
    print(f"\nrandom-100: {len(refused)} of 100 tasks refused at sampling")
    assert len(refused) <= MAX_REFUSED
    for task in refused:
        assert task.refusal_type and task.refusal
    # The rest loaded (and so validated) as plain scenarios.
    assert len(scenarios) == 100 - len(refused)


def _Angle(rpy_deg) -> float:
    """The rotation angle of a roll-pitch-yaw, deg."""
    R = RollPitchYaw(np.deg2rad(rpy_deg)).ToRotationMatrix()
    return math.degrees(R.ToAngleAxis().angle())


def test_rods_camera_and_duration_are_the_benchmarks(sampled):
    _, _, tasks, scenarios = sampled
    for task in tasks:
        if task.index not in scenarios:
            continue
        scenario = scenarios[task.index]
        rod = scenario.rod
        assert 0.35 <= rod.length <= 0.7
        assert 0.004 <= rod.radius <= 0.012
        assert 3e7 <= rod.youngs_modulus <= 5e8
        moment = math.pi * rod.youngs_modulus * rod.SecondMomentOfArea()
        assert moment / rod.length <= 5.0
        assert rod.DampingTimeConstant() == pytest.approx(0.0048)
        camera = scenario.camera.config
        assert camera.noise_enabled
        assert (camera.subpixel, camera.baseline) == (0.08, 0.055)
        assert camera.dropout_probability == 0.01
        assert (camera.width, camera.height, camera.fps) == (848, 480, 30.0)
        assert scenario.duration == 25.0
    lengths = [s.rod.length for s in scenarios.values()]
    assert min(lengths) < 0.4 and max(lengths) > 0.65


def test_clamp_and_start_grasp_let_the_rod_rest(sampled):
    _, base, tasks, scenarios = sampled
    lo, hi = base.robot.JointLimits()
    ik = Ur3GraspIk(
        X_WBase=base.robot.X_WBase.GetDeterministicValue(),
        q_lower=lo,
        q_upper=hi,
    )
    for task in tasks:
        if task.index not in scenarios:
            continue
        scenario = scenarios[task.index]
        start = task.parameters["start_grasp"]
        assert start["distance_m"] <= 0.02 and start["angle_deg"] <= 5.0
        L = scenario.rod.length
        p_WGs = ik.CalcX_WG(scenario.robot.q0).translation()
        p_WF = scenario.X_WF.GetDeterministicValue().translation()
        # The chord is well below L (0.58 L to 0.69 L; a half circle's is
        # 0.64 L), whatever the rod's length, and F stays near G_s's height.
        assert 0.58 <= np.linalg.norm(p_WF - p_WGs) / L <= 0.69
        assert abs(p_WF[2] - p_WGs[2]) <= 0.05 * L + 1e-6


def test_targets_span_the_reachable_region_around_the_start(sampled):
    _, _, tasks, scenarios = sampled
    targets = [
        t.parameters["target_grasp"] for t in tasks if t.index in scenarios
    ]
    for target in targets:
        assert target["distance_m"] <= 0.08 + 1e-9
        assert target["angle_deg"] <= 35.0
    for s in scenarios.values():
        assert s.target.kind == "taught" and len(s.target.q_taught) == 6
    # Across the region: far and tilted targets, out of the plane (y) too.
    assert max(t["distance_m"] for t in targets) > 0.06
    assert max(t["angle_deg"] for t in targets) > 28.0
    assert max(abs(t["translation"][1]) for t in targets) > 0.04
    assert max(abs(t["rpy_deg"][0]) for t in targets) > 20.0


def test_the_camera_sits_on_a_cap_in_front_of_the_rod(sampled):
    _, _, tasks, scenarios = sampled
    axis = np.array([0.0, 0.98, 0.196]) / np.linalg.norm([0.0, 0.98, 0.196])
    for task in tasks:
        if task.index not in scenarios:
            continue
        scenario = scenarios[task.index]
        cap = task.parameters["camera_cap"]
        p_WM = np.asarray(scenario.camera.look_at)
        sight = np.asarray(scenario.camera.look_from) - p_WM
        L = scenario.rod.length
        assert 1.2 * L - 1e-9 <= np.linalg.norm(sight) <= 1.45 * L + 1e-9
        cosine = sight @ axis / np.linalg.norm(sight)
        assert math.degrees(math.acos(min(1.0, cosine))) <= 20.0 + 1e-6
        assert cap["angle_deg"] <= 20.0
        # In front of the rod (the rod's plane is y = 0.30 m).
        assert scenario.camera.look_from[1] > 0.3 + 0.9 * L


def test_every_task_can_be_held_reached_and_seen_without_a_box(sampled):
    spec, _, tasks, scenarios = sampled
    assert spec.holding.max_torque_ratio == 1.0
    assert spec.max_joint_move == pytest.approx(np.pi / 2, abs=1e-4)
    redrawn = 0
    for task in tasks:
        if task.index not in scenarios:
            continue
        scenario = scenarios[task.index]
        held = task.parameters["holding_torque"]
        # The largest holding-torque ratio, and its joint, at both poses.
        assert 0.0 < held["start_ratio"] <= 1.0
        assert 0.0 < held["target_ratio"] <= 1.0
        assert held["target_joint"].endswith("_joint")
        redrawn += held["draws"] > 1
        # The target on the start's arm configuration.
        move = np.subtract(scenario.target.q_taught, scenario.robot.q0)
        assert np.max(np.abs(move)) <= spec.max_joint_move + 1e-9
        # The automatic crop and the self filter (docs/design.md 6).
        assert scenario.perception.box_min == []
        assert scenario.perception.box_max == []
    # Task 83's first rod and grasps asked 1.2 times wrist 2's rating.
    assert 1 <= redrawn <= 10
    assert tasks[83].parameters["holding_torque"]["draws"] > 1


def test_the_faults_are_sampled_per_task(sampled):
    _, _, tasks, scenarios = sampled
    faults = [s.faults for s in scenarios.values()]
    for f, scenario in zip(faults, scenarios.values(), strict=True):
        assert np.linalg.norm(f.camera_translation_error) <= 0.01
        assert _Angle(f.camera_rpy_error_deg) <= 2.0
        assert np.linalg.norm(f.clamp_position_error) <= 0.01
        assert 0.0 <= f.image_latency <= 0.1
        assert 0.0 <= f.dropped_frame_fraction <= 0.1
        # The station renders from the true pose, 1 cm at most away.
        X_err = TrueCameraPose(scenario).InvertAndCompose(
            scenario.camera.CalcX_WC()
        )
        assert np.linalg.norm(X_err.translation()) <= 0.01
    # Every task its own faults, across their ranges.
    latencies = [f.image_latency for f in faults]
    drops = [f.dropped_frame_fraction for f in faults]
    assert len(set(latencies)) == len(faults)
    assert min(latencies) < 0.01 and max(latencies) > 0.09
    assert min(drops) < 0.01 and max(drops) > 0.09
    clamp = [np.linalg.norm(f.clamp_position_error) for f in faults]
    assert max(clamp) > 0.006


def test_two_tasks_of_random_100_run_the_real_closed_loop(tmp_path):
    text = SPEC.read_text()
    short = text.replace("num_tasks: 100\n", "num_tasks: 2\n").replace(
        "  duration: 25.0\n", "  duration: 1.0\n"
    )
    assert short.count("num_tasks: 2\n") == 1
    assert short.count("  duration: 1.0\n") == 1
    spec = tmp_path / "random-2.yaml"
    spec.write_text(short)
    out = tmp_path / "out"
    result = RunSweep(spec, out, workers=2, progress=False)
    assert len(result.records) == 2
    for record in result.records:
        # 1 s is too short to converge; both tasks run to the end.
        assert record["outcome"] in ("not_converged", "held"), record
        assert set(record["final_error"]) >= {"radius_m", "normal_deg"}
        assert record["metrics"]["num_frames"] == 30
        # The early stop was on (3 s) but a 1 s run cannot settle.
        assert record["stopped_early"] is False
        assert record["simulated_s"] == 1.0
        text = (TaskDir(out, record["task"]) / SCENARIO_FILE).read_text()
        scenario = LoadScenarioFromString(text, record["name"])
        sampled = record["parameters"]
        assert scenario.faults.image_latency == sampled["faults.image_latency"]
        assert (
            scenario.faults.clamp_position_error
            == (sampled["faults.clamp_position_error"])
        )
        # The latency reached the loop: its first frames had no image yet
        # (the loop reads each frame 1 ms after its capture).
        latency = scenario.faults.image_latency
        blind = math.ceil((latency - 1e-3) * 30) if latency > 1e-3 else 0
        assert record["valid_fraction"] * 30 <= 30 - blind + 1e-9
    assert result.summary.stats["counts"]["crashed"] == 0
