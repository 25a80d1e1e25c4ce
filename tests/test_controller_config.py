"""Tests of the controller section of a scenario: option sets, validation."""

import dataclasses as dc
import math
import typing

import numpy as np
import pytest

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import LoadScenarioFromString, ScenarioError
from drake_shapeservo.scenario.controller import (
    COUPLINGS,
    PARAMETRIZATIONS,
    ControllerConfig,
    ControllerConfigError,
    Coupling,
    Parametrization,
)


def test_option_sets_are_the_literals():
    assert COUPLINGS == ("full", "paper")
    assert PARAMETRIZATIONS == ("angular_velocity", "zyz")
    assert COUPLINGS == typing.get_args(Coupling)
    assert PARAMETRIZATIONS == typing.get_args(Parametrization)
    # The defaults are members of their sets.
    dut = ControllerConfig()
    assert dut.coupling in COUPLINGS
    assert dut.parametrization in PARAMETRIZATIONS


def test_the_jacobian_uses_the_same_option_sets():
    from drake_shapeservo.control.jacobian import arc_model, implicit

    assert arc_model.COUPLINGS is COUPLINGS
    assert implicit.PARAMETRIZATIONS is PARAMETRIZATIONS


def test_defaults_validate():
    ControllerConfig().Validate()
    for coupling in COUPLINGS:
        for parametrization in PARAMETRIZATIONS:
            ControllerConfig(
                coupling=coupling, parametrization=parametrization
            ).Validate()
    # Boundaries that are allowed: no damping, numpy scalars.
    ControllerConfig(damping=0.0).Validate()
    ControllerConfig(
        gains=list(np.full(7, 1.5)), period=np.float64(0.01)
    ).Validate()


@pytest.mark.parametrize(
    "field, value",
    [
        ("gains", [1.0] * 6),
        ("gains", [1.0] * 8),
        ("gains", [1.0] * 6 + [0.0]),
        ("gains", [-1.0] + [1.0] * 6),
        ("gains", [1.0] * 6 + [math.nan]),
        ("gains", [1.0] * 6 + [math.inf]),
        ("gains", [1.0] * 6 + [True]),
        ("max_linear_speed", 0.0),
        ("max_linear_speed", math.inf),
        ("max_angular_speed", -0.5),
        ("max_angular_speed", math.nan),
        ("stale_timeout", 0.0),
        ("stale_timeout", math.nan),
        ("period", 0.0),
        ("period", -0.02),
        ("period", math.inf),
        ("damping", -1e-9),
        ("damping", math.inf),
        ("damping", math.nan),
        ("damping", "1e-3"),
        ("parametrization", "euler"),
        ("parametrization", "ZYZ"),
        ("coupling", "half"),
        ("coupling", ""),
    ],
)
def test_invalid_fields_are_named(field, value):
    dut = dc.replace(ControllerConfig(), **{field: value})
    with pytest.raises(
        ControllerConfigError, match=rf"ControllerConfig\.{field}:"
    ):
        dut.Validate()
    try:
        dut.Validate()
    except ControllerConfigError as e:
        assert e.field == field
        assert isinstance(e, ShapeServoError) and isinstance(e, ValueError)
        assert str(e) == f"ControllerConfig.{field}: {e.problem}"


def test_option_errors_list_the_options():
    with pytest.raises(ControllerConfigError, match="'full', 'paper'"):
        ControllerConfig(coupling="half").Validate()
    with pytest.raises(
        ControllerConfigError, match="'angular_velocity', 'zyz'"
    ):
        ControllerConfig(parametrization="euler").Validate()


@pytest.mark.parametrize(
    "body, field",
    [
        ("controller: {period: 0}", "controller.period"),
        ("controller: {stale_timeout: -1}", "controller.stale_timeout"),
        ("controller: {damping: -0.1}", "controller.damping"),
        ("controller: {max_linear_speed: 0}", "controller.max_linear_speed"),
        ("controller: {max_angular_speed: 0}", "controller.max_angular_speed"),
    ],
)
def test_scenario_errors_name_the_key(body, field):
    with pytest.raises(
        ScenarioError, match=rf"'s': {field.replace('.', '[.]')}:"
    ):
        LoadScenarioFromString(f"s: {{{body}}}", "s")


def test_scenario_loads_the_option_strings():
    dut = LoadScenarioFromString(
        "s: {controller: {coupling: paper, parametrization: zyz}}", "s"
    )
    assert (dut.controller.coupling, dut.controller.parametrization) == (
        "paper",
        "zyz",
    )


# --- The UR3's limits -------------------------------------------------------


def test_the_limits_are_the_ur3s():
    from drake_shapeservo.robot.ur3 import (
        UR3_JOINT_VELOCITY_LIMITS,
        UR3_MAX_TOOL_ANGULAR_SPEED,
        UR3_MAX_TOOL_SPEED,
    )

    assert UR3_MAX_TOOL_SPEED == 1.0
    assert UR3_MAX_TOOL_ANGULAR_SPEED == pytest.approx(2 * np.pi)
    np.testing.assert_allclose(
        np.rad2deg(UR3_JOINT_VELOCITY_LIMITS), [180, 180, 180, 360, 360, 360]
    )
    assert ControllerConfig().allow_beyond_ur3_limits is False


@pytest.mark.parametrize(
    "field, value, limit",
    [
        ("max_linear_speed", 50.0, r"tool speed .*, 1 m/s"),
        ("max_linear_speed", 1.0 + 1e-9, r"tool speed .*, 1 m/s"),
        ("max_angular_speed", 7.0, r"tool angular speed .*, 6\.283 rad/s"),
        ("max_angular_speed", 2 * np.pi + 1e-9, r"6\.283 rad/s"),
        ("gains", [2.0] * 6 + [51.0], r"\[51\.0\] 1/s exceed 1 / period = 50"),
        ("gains", [60.0] * 7, r"exceed 1 / period = 50 1/s"),
    ],
)
def test_values_beyond_the_ur3s_limits_are_refused_naming_the_limit(
    field, value, limit
):
    dut = dc.replace(ControllerConfig(), **{field: value})
    with pytest.raises(ControllerConfigError, match=limit) as info:
        dut.Validate()
    assert info.value.field == field
    assert "allow_beyond_ur3_limits: true" in str(info.value)
    # The override accepts them, and only them.
    dc.replace(dut, allow_beyond_ur3_limits=True).Validate()
    with pytest.raises(ControllerConfigError, match="period"):
        dc.replace(dut, allow_beyond_ur3_limits=True, period=0.0).Validate()


@pytest.mark.parametrize(
    "fields",
    [
        dict(max_linear_speed=1.0),
        dict(max_angular_speed=2 * np.pi),
        dict(gains=[50.0] * 7),
        # The gain's limit follows the period.
        dict(gains=[90.0] * 7, period=0.01),
    ],
)
def test_values_at_the_ur3s_limits_are_accepted(fields):
    dc.replace(ControllerConfig(), **fields).Validate()


def test_a_gain_within_limit_at_one_period_is_refused_at_a_longer_one():
    with pytest.raises(ControllerConfigError, match="1 / period = 10 1/s"):
        ControllerConfig(gains=[20.0] * 7, period=0.1).Validate()


def test_the_override_must_be_a_boolean():
    with pytest.raises(ControllerConfigError, match="allow_beyond_ur3_limits"):
        ControllerConfig(allow_beyond_ur3_limits="yes").Validate()


def test_a_scenario_beyond_the_limits_is_refused_unless_overridden():
    with pytest.raises(
        ScenarioError,
        match=r"'s': controller\.max_linear_speed: 50 m/s is beyond the "
        r"UR3's tool speed",
    ):
        LoadScenarioFromString("s: {controller: {max_linear_speed: 50}}", "s")
    dut = LoadScenarioFromString(
        "s: {controller: {max_linear_speed: 50,"
        " allow_beyond_ur3_limits: true}}",
        "s",
    )
    assert dut.controller.max_linear_speed == 50.0


def test_shipped_scenarios_keep_their_controllers_within_the_limits():
    from drake_shapeservo.scenario import ListScenarios, LoadScenario

    for name in ListScenarios():
        scenario = LoadScenario(name)
        assert scenario.controller.allow_beyond_ur3_limits is False, name
