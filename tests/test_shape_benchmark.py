"""Issue 11's benchmark specs (benchmarks/shape-30*.yaml): the four
variants sample the same 30 tasks and differ only in the controller."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load

from drake_shapeservo.sweep.sampling import TaskSampler
from drake_shapeservo.sweep.spec import LoadSweepSpec

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
VARIANTS = {
    "arc": ("arc", "arc_exact"),
    "model": ("centerline", "model"),
    "model-adaptive": ("centerline", "model_adaptive"),
    "broyden": ("centerline", "broyden"),
}
NUM_TASKS = 30
# Sampling solves IK per task (about 0.25 s): the variants are compared on
# the first tasks (each parameter draws from its own seeded generator, so
# agreement there is agreement everywhere), the set's ranges on all 30.
NUM_COMPARED = 8
NUM_SCENARIOS_COMPARED = 2


@pytest.fixture(scope="module")
def tasks():
    out = {}
    for label in VARIANTS:
        spec, base = LoadSweepSpec(BENCHMARKS / f"shape-30-{label}.yaml")
        assert spec.num_tasks == NUM_TASKS
        sampler = TaskSampler(spec, base)
        count = NUM_TASKS if label == "model" else NUM_COMPARED
        out[label] = [sampler.Sample(i) for i in range(count)]
    return out


def _Scenario(task) -> dict:
    (scenario,) = yaml_load(data=task.scenario_yaml).values()
    return scenario


def test_every_variant_samples_the_same_tasks(tasks):
    reference = tasks["arc"]
    for label, (feature, jacobian) in VARIANTS.items():
        mine = tasks[label]
        pairs = zip(mine[:NUM_COMPARED], reference, strict=True)
        for ours, theirs in pairs:
            assert ours.refusal is None, (label, ours.index, ours.refusal)
            mine = dict(ours.parameters)
            other = dict(theirs.parameters)
            assert mine.pop("controller.jacobian") == jacobian
            assert mine.pop("controller.feature") == feature
            other.pop("controller.jacobian")
            other.pop("controller.feature")
            assert mine == other, (label, ours.index)
            if ours.index >= NUM_SCENARIOS_COMPARED:
                continue
            scenario, base = _Scenario(ours), _Scenario(theirs)
            assert scenario["controller"]["feature"] == feature
            assert scenario["controller"]["jacobian"] == jacobian
            for key in scenario:
                if key not in ("controller", "name"):
                    assert scenario[key] == base[key], (label, key)


def test_the_tasks_hold_mismatch_noise_and_wide_targets(tasks):
    params = [t.parameters for t in tasks["model"]]
    scales = [p["faults.model_youngs_modulus_scale"] for p in params]
    lengths = [p["faults.model_length_scale"] for p in params]
    assert 0.5 <= min(scales) < 0.8 and 1.6 < max(scales) <= 2.0
    assert 0.97 <= min(lengths) and max(lengths) <= 1.03
    clamps = [
        sum(v * v for v in p["faults.clamp_position_error"]) ** 0.5
        for p in params
    ]
    assert max(clamps) <= 0.01
    assert all(p["camera.config.noise_enabled"] for p in params)
    assert all(p["duration"] == 20.0 for p in params)
    pitch = [abs(p["target_grasp"]["rpy_deg"][1]) for p in params]
    roll = [abs(p["target_grasp"]["rpy_deg"][0]) for p in params]
    forward = [p["target_grasp"]["translation"][0] for p in params]
    # Pitched well past paper_bend's 30 deg (inflected), tilted out of the
    # plane, and pulled towards straight (+x) in several tasks each.
    assert sum(a > 40.0 for a in pitch) >= 5
    assert sum(a > 30.0 for a in roll) >= 5
    assert sum(x > 0.08 for x in forward) >= 5


def test_every_target_is_on_the_start_arm_configuration(tasks):
    # The closed loop moves the arm continuously from q0: a taught target
    # the IK reaches only with the elbow flipped stalls at the straight
    # elbow (6 of the first run's 30 tasks), so none may be drawn.
    spec, _ = LoadSweepSpec(BENCHMARKS / "shape-30-model.yaml")
    assert spec.max_joint_move == pytest.approx(np.pi / 2, abs=1e-4)
    for task in tasks["model"]:
        assert task.refusal is None, (task.index, task.refusal)
        scenario = _Scenario(task)
        q0 = np.array(scenario["robot"]["q0"])
        q_taught = np.array(scenario["target"]["q_taught"])
        assert np.abs(q_taught - q0).max() <= spec.max_joint_move, task.index
        assert np.sign(q_taught[2]) == np.sign(q0[2]), task.index
        held = task.parameters["holding_torque"]["target_ratio"]
        assert held <= spec.holding.max_torque_ratio
