"""A run that stood at the UR3's straight elbow says so (sweep.task)."""

import numpy as np
import pytest

from drake_shapeservo.sweep import task as sweep_task
from drake_shapeservo.sweep.summary import RecordRow
from drake_shapeservo.sweep.task import (
    STRAIGHT_ELBOW_DEG,
    ReachLimitNote,
    StraightElbowFraction,
)


def _Joints(elbows):
    q = np.tile([2.1, -2.5, -1.2, -4.2, -1.6, 3.7], (len(elbows), 1))
    q[:, 2] = elbows
    return q


def test_straight_elbow_fraction_counts_frames_near_either_straight_pose():
    limit = np.deg2rad(STRAIGHT_ELBOW_DEG)
    elbows = [-1.2, -0.5 * limit, 0.0, 0.99 * limit, 1.01 * limit, np.pi, 1.0]
    # 0, +-pi (and 2 pi apart) are straight; the rest bent.
    assert StraightElbowFraction(_Joints(elbows)) == pytest.approx(4 / 7)
    assert StraightElbowFraction(_Joints([-1.2, -2.0])) == 0.0
    assert StraightElbowFraction(np.zeros((0, 6))) is None


def test_the_note_names_the_reach_limit_only_when_it_was_met():
    assert ReachLimitNote(None) == ReachLimitNote(0.0) == ""
    note = ReachLimitNote(0.9)
    assert "a reach limit" in note and "on 90% of frames" in note


def _Run(outcome, q):
    metrics = {
        "outcome": outcome,
        "outcome_description": f"{outcome} after 25.0 s",
        "final_error": {"radius_m": 0.01, "center_m": 0.02, "normal_deg": 3},
    }
    return {
        "metrics": metrics,
        "setup_wall_s": 1.0,
        "simulation_wall_s": 2.0,
        "true_shape_error_m": None,
        "initial_true_shape_error_m": None,
        "simulated_s": 25.0,
        "stopped_early": False,
        "straight_elbow_fraction": StraightElbowFraction(q),
        "swept_angle_deg": {"start": 181.0, "target": 150.0},
    }


def test_a_record_gives_the_fraction_and_the_reason_the_note():
    stuck = _Joints([-1.2] * 2 + [0.001] * 8)
    record = {"wall_time_s": {}}
    sweep_task._AddRun(record, _Run("not_converged", stuck), duration=25.0)
    assert record["straight_elbow_fraction"] == pytest.approx(0.8)
    assert record["reason"].startswith("not_converged after 25.0 s; a reach")
    assert "on 80% of frames" in record["reason"]
    assert RecordRow(record)["straight_elbow_fraction"] == pytest.approx(0.8)
    # A run that converged keeps no reason; one that never met the elbow
    # keeps its own.
    done = {"wall_time_s": {}}
    sweep_task._AddRun(done, _Run("converged", stuck), duration=25.0)
    assert done["reason"] is None
    bent = {"wall_time_s": {}}
    sweep_task._AddRun(bent, _Run("not_converged", stuck[:2]), duration=25.0)
    assert bent["reason"] == "not_converged after 25.0 s"
    assert bent["straight_elbow_fraction"] == 0.0


def test_the_record_keeps_every_scalar_metric_and_flat_dicts_of_them():
    record = {"wall_time_s": {}}
    run = _Run("converged", _Joints([-1.2]))
    run["metrics"].update(
        num_frames=30,
        estimate_error_m={"median": 3e-4, "p95": 7e-4, "final": None},
        final_point_errors_m=[1e-3, 2e-3],
        nested={"a": {"b": 1.0}},
    )
    sweep_task._AddRun(record, run, duration=25.0)
    kept = record["metrics"]
    assert kept["num_frames"] == 30 and kept["outcome"] == "converged"
    assert kept["estimate_error_m.median"] == 3e-4
    assert kept["estimate_error_m.p95"] == 7e-4
    assert kept["estimate_error_m.final"] is None
    # Lists, deeper dicts and the record's own final_error are not copied.
    assert not any(
        k.startswith(("final_point", "nested", "final_error")) for k in kept
    )
    assert record["final_error"]["radius_m"] == 0.01
    row = RecordRow({**record, "task": 0, "parameters": {}})
    assert row["metrics.estimate_error_m.p95"] == 7e-4
