"""A task's swept angles: recorded, in records.csv and in the figures
(sweep.task.SweptAnglesDeg, sweep.summary.DerivedQuantities)."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump_typed

from drake_shapeservo.common.arc_feature import RADIUS
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sweep import RunScenarioTask
from drake_shapeservo.sweep import summary as sweep_summary
from drake_shapeservo.sweep.summary import RecordRow
from drake_shapeservo.sweep.task import SweptAnglesDeg
from drake_shapeservo.targets.shapes import MeasureShape


def _Start(scenario):
    return MeasureShape(scenario, np.asarray(scenario.robot.q0))


def test_the_swept_angle_is_the_models_arc_length_over_the_radius():
    scenario = LoadScenario("paper_bend")
    start = _Start(scenario)
    model = ArcShapeModel.FromInitialState(
        start.points,
        start.y,
        start.X_WE,
        scenario.X_WF.GetDeterministicValue().translation(),
    )
    y_desired = start.y.copy()
    y_desired[RADIUS] *= 2.0
    angles = SweptAnglesDeg(scenario, start, y_desired)
    expected = math.degrees(model.arc_length() / start.y[RADIUS])
    assert angles["start"] == pytest.approx(expected, rel=1e-12)
    assert angles["target"] == pytest.approx(expected / 2.0, rel=1e-12)
    # The model's arc runs from F projected onto the circle: not the rod's
    # length, within a few degrees of it on paper_bend's half circle.
    nominal = math.degrees(scenario.rod.length / start.y[RADIUS])
    assert angles["start"] != nominal
    assert abs(angles["start"] - nominal) < 10.0


def test_no_swept_angle_without_a_model():
    scenario = LoadScenario("paper_bend")
    start = _Start(scenario)
    # A clamp believed 0.3 m out of the plane lies far off the circle.
    far = dc.replace(
        scenario,
        X_WF=Transform(
            translation=scenario.X_WF.GetDeterministicValue().translation()
            + [0.0, 0.3, 0.0]
        ),
    )
    assert SweptAnglesDeg(far, start, start.y) == {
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
    expected = SweptAnglesDeg(scenario, _Start(scenario), _Start(scenario).y)
    swept = record["swept_angle_deg"]
    # paper_bend starts near a half circle; an initial target is the start.
    assert swept["start"] == pytest.approx(expected["start"], abs=1e-9)
    assert swept["target"] == pytest.approx(swept["start"], abs=1e-9)
    assert 150.0 < swept["start"] < 200.0
