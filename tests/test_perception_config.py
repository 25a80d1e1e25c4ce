"""Tests of drake_shapeservo.scenario.perception.PerceptionConfig: one
source for the perception options and their checks."""

import math
import typing

import numpy as np
import pytest

from drake_shapeservo.common.choices import ARC_FIT_LOSSES, ArcFitLoss
from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
from drake_shapeservo.scenario import LoadScenarioFromString, ScenarioError
from drake_shapeservo.scenario.perception import (
    MIN_ROD_POINTS,
    CloudFilterParams,
    PerceptionConfig,
    PerceptionConfigError,
)


def _Arc():
    th = np.linspace(0.0, 2.0, 50)
    return np.column_stack([0.2 * np.cos(th), 0.2 * np.sin(th), 0 * th])


def test_loss_choices_are_defined_once():
    assert ARC_FIT_LOSSES == ("linear", "huber", "cauchy")
    assert typing.get_args(ArcFitLoss) == ARC_FIT_LOSSES
    for loss in ARC_FIT_LOSSES:
        FitArc(_Arc(), loss=loss)
        PerceptionConfig(loss=loss).Validate()
        LoadScenarioFromString(f"s: {{perception: {{loss: {loss}}}}}", "s")
    # Each check rejects a value outside the set and lists the set.
    listed = "linear, huber, cauchy"
    with pytest.raises(ArcFitError, match=listed):
        FitArc(_Arc(), loss="l1")
    with pytest.raises(PerceptionConfigError, match=listed):
        PerceptionConfig(loss="l1").Validate()
    with pytest.raises(ScenarioError, match=f"perception.loss.*{listed}"):
        LoadScenarioFromString("s: {perception: {loss: l1}}", "s")


@pytest.mark.parametrize(
    "fields, name",
    [
        (dict(box_min=[0.0, 0.0]), "box_min"),
        (dict(box_max=[1.0, 1.0, math.nan]), "box_max"),
        (dict(box_min=[0.0, 0.0, 2.0]), "box_min"),
        (dict(normal_hint=[0.0, 0.0, 0.0]), "normal_hint"),
        (dict(max_jump=0.0), "max_jump"),
        (dict(max_jump=math.nan), "max_jump"),
        (dict(min_points=MIN_ROD_POINTS - 1), "min_points"),
        (dict(filters=CloudFilterParams(z_near=-1.0)), "filters.*z_near"),
    ],
)
def test_validate_names_the_field(fields, name):
    with pytest.raises(PerceptionConfigError, match=f"perception.{name}"):
        PerceptionConfig(**fields).Validate()


def test_boundary_values_are_valid():
    PerceptionConfig(min_points=MIN_ROD_POINTS, max_jump=math.inf).Validate()
    PerceptionConfig().Validate()


def test_scenario_validation_uses_the_same_checks():
    # ValidateScenario reports PerceptionConfig.Validate's message, with
    # the scenario's name in front.
    with pytest.raises(ScenarioError, match="scenario 's': perception.min_"):
        LoadScenarioFromString("s: {perception: {min_points: 5}}", "s")
    with pytest.raises(ScenarioError, match="perception.filters: Cloud"):
        LoadScenarioFromString(
            "s: {perception: {filters: {pixel_stride: 0}}}", "s"
        )
    scenario = LoadScenarioFromString(
        "s: {perception: {max_jump: .inf, min_points: 6}}", "s"
    )
    assert math.isinf(scenario.perception.max_jump)
