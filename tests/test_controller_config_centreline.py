"""Tests of the controller section's centreline fields (feature, Jacobian
and their options) and of the faults section's model mismatch."""

import dataclasses as dc
import typing

import pytest

from drake_shapeservo.common.choices import (
    JACOBIANS_OF_FEATURE,
    SHAPE_FEATURES,
    SHAPE_JACOBIANS,
    ShapeFeature,
    ShapeJacobian,
)
from drake_shapeservo.scenario import LoadScenarioFromString, ScenarioError
from drake_shapeservo.scenario.controller import (
    ControllerConfig,
    ControllerConfigError,
)
from drake_shapeservo.scenario.faults import CellFaultsConfig
from drake_shapeservo.scenario.rod import RodConfig


def test_option_sets():
    assert (
        SHAPE_FEATURES == ("arc", "centerline") == typing.get_args(ShapeFeature)
    )
    assert SHAPE_JACOBIANS == typing.get_args(ShapeJacobian)
    assert SHAPE_JACOBIANS == (
        "arc_exact",
        "model",
        "model_adaptive",
        "broyden",
    )
    assert set(JACOBIANS_OF_FEATURE) == set(SHAPE_FEATURES)
    paired = [j for js in JACOBIANS_OF_FEATURE.values() for j in js]
    assert sorted(paired) == sorted(SHAPE_JACOBIANS)


def test_defaults_are_the_arc_path():
    dut = ControllerConfig()
    assert (dut.feature, dut.jacobian) == ("arc", "arc_exact")
    assert dut.num_points == 10
    dut.Validate()


@pytest.mark.parametrize("jacobian", JACOBIANS_OF_FEATURE["centerline"])
def test_centerline_goes_with_its_three_jacobians(jacobian):
    ControllerConfig(feature="centerline", jacobian=jacobian).Validate()
    with pytest.raises(ControllerConfigError, match="does not go with") as e:
        ControllerConfig(feature="arc", jacobian=jacobian).Validate()
    assert e.value.field == "jacobian"


def test_arc_exact_does_not_go_with_the_centreline():
    with pytest.raises(ControllerConfigError, match="'model' or") as e:
        ControllerConfig(feature="centerline").Validate()
    assert e.value.field == "jacobian"


@pytest.mark.parametrize(
    "field, value",
    [
        ("feature", "curve"),
        ("jacobian", "exact"),
        ("centreline_gain", 0.0),
        ("centreline_gain", float("inf")),
        ("centreline_damping", -1e-3),
        ("num_points", 1),
        ("num_points", 10.0),
        ("num_points", True),
        ("jacobian_period", 0.0),
        ("broyden_forgetting", 0.0),
        ("broyden_forgetting", 1.5),
        ("broyden_min_motion", 0.0),
        ("exploration_linear_step", -0.01),
        ("exploration_angular_step", float("nan")),
        ("exploration_settle", -0.1),
    ],
)
def test_bad_centreline_fields_are_named(field, value):
    config = ControllerConfig(feature="centerline", jacobian="model")
    config = dc.replace(config, **{field: value})
    with pytest.raises(ControllerConfigError) as e:
        config.Validate()
    assert e.value.field == field


def test_centreline_gain_is_held_to_the_period():
    config = ControllerConfig(
        feature="centerline", jacobian="model", centreline_gain=60.0
    )
    with pytest.raises(ControllerConfigError, match="1 / period") as e:
        config.Validate()
    assert e.value.field == "centreline_gain"
    dc.replace(config, allow_beyond_ur3_limits=True).Validate()
    # The arc path does not read it.
    ControllerConfig(centreline_gain=60.0).Validate()


def test_scenario_loads_the_centreline_fields():
    dut = LoadScenarioFromString(
        "s: {controller: {feature: centerline, jacobian: broyden, "
        "num_points: 8}, faults: {model_youngs_modulus_scale: 1.5, "
        "model_length_scale: 1.02}}",
        "s",
    )
    assert dut.controller.feature == "centerline"
    assert dut.controller.jacobian == "broyden"
    assert dut.controller.num_points == 8
    assert dut.faults.HasModelMismatch()
    model = dut.faults.ModelRod(dut.rod)
    assert model.youngs_modulus == pytest.approx(1.5 * dut.rod.youngs_modulus)
    assert model.length == pytest.approx(1.02 * dut.rod.length)
    assert model.radius == dut.rod.radius
    with pytest.raises(ScenarioError, match="controller.jacobian"):
        LoadScenarioFromString("s: {controller: {feature: centerline}}", "s")


@pytest.mark.parametrize(
    "field, value",
    [
        ("model_youngs_modulus_scale", 0.4),
        ("model_youngs_modulus_scale", 2.1),
        ("model_length_scale", 0.96),
        ("model_length_scale", 1.04),
    ],
)
def test_model_mismatch_out_of_range_is_refused(field, value):
    with pytest.raises(ScenarioError, match=f"faults.{field}"):
        LoadScenarioFromString(f"s: {{faults: {{{field}: {value}}}}}", "s")


def test_no_mismatch_by_default():
    dut = CellFaultsConfig()
    assert not dut.HasModelMismatch()
    rod = RodConfig(length=0.42, youngs_modulus=6e7)
    assert dut.ModelRod(rod) == rod
