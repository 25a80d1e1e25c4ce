"""A task's swept angles: recorded, in records.csv and in the figures
(sweep.task.SweptAnglesDeg, sweep.summary.DerivedQuantities)."""

import dataclasses as dc
import math
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sweep import RunScenarioTask
from drake_shapeservo.sweep import summary as sweep_summary
from drake_shapeservo.sweep.summary import RecordRow
from drake_shapeservo.sweep.task import SweptAnglesDeg
from drake_shapeservo.targets.shapes import MeasureShape


def _Loop(feature, length, r_start, r_target):
    y = np.array([r_start, 0.4, 0.0, 0.3, 0.0, 1.0, 0.0])
    y_d = y.copy()
    y_d[0] = r_target
    return SimpleNamespace(
        scenario=SimpleNamespace(
            controller=SimpleNamespace(feature=feature),
            rod=SimpleNamespace(length=length),
        ),
        initial=SimpleNamespace(y=y),
        y_desired=y_d,
    )


def test_the_swept_angle_is_the_rod_length_over_the_radius():
    angles = SweptAnglesDeg(_Loop("arc", 0.5, 0.5 / math.pi, 0.25))
    assert angles["start"] == pytest.approx(180.0)
    assert angles["target"] == pytest.approx(math.degrees(2.0))
    assert SweptAnglesDeg(_Loop("centerline", 0.5, 0.1, 0.2)) == {
        "start": None,
        "target": None,
    }


def _Record(task, start, outcome="converged"):
    return {
        "task": task,
        "outcome": outcome,
        "parameters": {"rod.length": 0.5},
        "swept_angle_deg": {"start": start, "target": 120.0},
        "wall_time_s": {},
    }


def test_records_csv_and_the_figure_have_the_swept_angles():
    row = RecordRow(_Record(0, 178.5))
    assert row["d:start_swept_angle_deg"] == 178.5
    assert row["d:target_swept_angle_deg"] == 120.0
    # A record from before the field (or a centreline task): empty cells.
    old = RecordRow({"task": 1, "outcome": "held", "wall_time_s": {}})
    assert old["d:start_swept_angle_deg"] is None
    rows = [RecordRow(_Record(k, 90.0 + 10 * k)) for k in range(4)]
    # The start's angle varies, so the success figure has its panel; the
    # target's and the rod length do not.
    assert sweep_summary._VaryingParameters(rows) == ["d:start_swept_angle_deg"]
    columns = sweep_summary._Columns(rows)
    assert columns.index("p:rod.length") < columns.index(
        "d:start_swept_angle_deg"
    )


def test_a_task_records_the_swept_angles_of_its_start_and_target():
    base = LoadScenario("paper_bend")
    scenario = dc.replace(
        base,
        duration=0.1,
        target=dc.replace(base.target, kind="initial"),
    )
    record = RunScenarioTask(
        yaml_dump_typed(scenario, child_name=scenario.name)
    )
    assert record["outcome"] != "crashed", record.get("traceback")
    start = MeasureShape(scenario, np.asarray(scenario.robot.q0))
    expected = math.degrees(scenario.rod.length / start.y[0])
    swept = record["swept_angle_deg"]
    # paper_bend starts near a half circle; an initial target is the start.
    assert swept["start"] == pytest.approx(expected, abs=0.05)
    assert swept["target"] == pytest.approx(swept["start"], abs=1e-9)
    assert 150.0 < swept["start"] < 200.0
