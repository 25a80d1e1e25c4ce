import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from drake_shapeservo.control.law import (
    ComputeServoVelocity,
    ServoCommand,
    ServoGains,
    ServoInputError,
    ServoLimits,
    SpeedLimitScale,
)
from drake_shapeservo.scenario.controller import ControllerConfig

# Relative slack for "the cap holds": one scaled norm may exceed the cap by
# rounding only.
_CAP_RTOL = 1e-12


def _RandomInputs(seed, *, scale=1.0):
    rng = np.random.default_rng(seed)
    return dict(
        y=rng.normal(size=7),
        y_desired=rng.normal(size=7),
        ydot_desired=scale * rng.normal(size=7),
        J_S=rng.normal(size=(6, 7)),
    )


def _Reference(y, y_desired, ydot_desired, J_S, K, P=None):
    """The law written out element by element, independent of the dut."""
    u = [ydot_desired[i] - K[i] * (y[i] - y_desired[i]) for i in range(7)]
    if P is not None:
        u = [sum(P[i][j] * u[j] for j in range(7)) for i in range(7)]
    V = [sum(J_S[i][j] * u[j] for j in range(7)) for i in range(6)]
    return np.array(u), np.array(V)


_BIG_LIMITS = ServoLimits(max_linear_speed=1e6, max_angular_speed=1e6)
_GAINS = ServoGains.Uniform(0.5)
_LIMITS = ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5)


def test_gains_validation():
    dut = ServoGains(K=[1, 2, 3, 4, 5, 6, 7])
    assert dut.K == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    np.testing.assert_array_equal(dut.diagonal(), np.arange(1.0, 8.0))
    assert ServoGains.Uniform(0.3).K == (0.3,) * 7
    with pytest.raises(ServoInputError, match="exactly 7"):
        ServoGains(K=(1.0,) * 6)
    with pytest.raises(ServoInputError, match=r"K\[2\].*positive"):
        ServoGains(K=(1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(ServoInputError, match=r"K\[6\].*positive"):
        ServoGains(K=(1.0,) * 6 + (-1.0,))
    with pytest.raises(ServoInputError, match="positive and finite"):
        ServoGains(K=(1.0,) * 6 + (np.inf,))
    with pytest.raises(ServoInputError, match="positive and finite"):
        ServoGains.Uniform(np.nan)
    with pytest.raises(ServoInputError, match="^k must be positive"):
        ServoGains.Uniform(0.0)
    with pytest.raises(ServoInputError, match="real numbers"):
        ServoGains(K=("a",) * 7)
    with pytest.raises(dataclasses.FrozenInstanceError):
        dut.K = (1.0,) * 7


def test_limits_validation():
    dut = ServoLimits(max_linear_speed=0.03, max_angular_speed=0.4)
    assert (dut.max_linear_speed, dut.max_angular_speed) == (0.03, 0.4)
    for kwargs in (
        dict(max_linear_speed=0.0),
        dict(max_linear_speed=-0.1),
        dict(max_linear_speed=np.inf),
        dict(max_angular_speed=np.nan),
        dict(max_angular_speed=0.0),
    ):
        (field,) = kwargs
        with pytest.raises(ServoInputError, match=field):
            ServoLimits(
                **{"max_linear_speed": 0.05, "max_angular_speed": 0.5, **kwargs}
            )
    with pytest.raises(ServoInputError, match="real number"):
        ServoLimits(max_linear_speed="fast", max_angular_speed=0.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        dut.max_linear_speed = 1.0


@pytest.mark.parametrize("use_projector", [False, True])
def test_plain_law_unsaturated(use_projector):
    inputs = _RandomInputs(0)
    rng = np.random.default_rng(1)
    K = rng.uniform(0.1, 2.0, size=7)
    P = None
    if use_projector:
        A = rng.normal(size=(7, 4))
        P = A @ np.linalg.pinv(A)
    dut = ComputeServoVelocity(
        **inputs,
        projector=P,
        gains=ServoGains(K=K),
        limits=_BIG_LIMITS,
    )
    u_ref, V_ref = _Reference(**inputs, K=K, P=P)
    assert isinstance(dut, ServoCommand)
    assert dut.held is False and dut.saturated is False
    assert dut.reason == "ok"
    assert dut.scale == 1.0
    np.testing.assert_allclose(dut.shape_velocity_command, u_ref, rtol=1e-12)
    np.testing.assert_allclose(dut.V_WE, V_ref, rtol=1e-12, atol=1e-14)
    assert dut.V_WE.shape == (6,)
    assert dut.shape_velocity_command.shape == (7,)


def test_projector_is_applied_before_jacobian():
    # J_S sees only the projected command: a projector onto feature 0 makes
    # V_WE depend on column 0 of J_S only.
    inputs = _RandomInputs(2)
    P = np.zeros((7, 7))
    P[0, 0] = 1.0
    gains = ServoGains.Uniform(1.0)
    dut = ComputeServoVelocity(
        **inputs, projector=P, gains=gains, limits=_BIG_LIMITS
    )
    u0 = inputs["ydot_desired"][0] - (inputs["y"][0] - inputs["y_desired"][0])
    np.testing.assert_allclose(dut.V_WE, inputs["J_S"][:, 0] * u0, rtol=1e-12)
    np.testing.assert_array_equal(dut.shape_velocity_command[1:], 0.0)


def test_at_goal_with_zero_feedforward_is_zero_motion():
    y = np.array([0.2, 0.1, -0.2, 0.4, 0.0, 0.0, 1.0])
    dut = ComputeServoVelocity(
        y=y,
        y_desired=y,
        ydot_desired=np.zeros(7),
        J_S=np.ones((6, 7)),
        gains=_GAINS,
        limits=_LIMITS,
    )
    assert not dut.held
    np.testing.assert_array_equal(dut.V_WE, np.zeros(6))


def test_linear_limit():
    J_S = np.zeros((6, 7))
    J_S[3:, 1:4] = np.eye(3)  # v_WE = u[1:4] (centre rate), w_WE = 0
    limits = ServoLimits(max_linear_speed=0.05, max_angular_speed=1.0)
    y = np.zeros(7)
    y_desired = np.zeros(7)
    y_desired[1:4] = [0.3, -0.4, 0.0]  # K = 1: |v| = 0.5 m/s before the cap
    dut = ComputeServoVelocity(
        y=y,
        y_desired=y_desired,
        ydot_desired=np.zeros(7),
        J_S=J_S,
        gains=ServoGains.Uniform(1.0),
        limits=limits,
    )
    assert dut.saturated and not dut.held
    np.testing.assert_allclose(dut.scale, 0.1, rtol=1e-12)
    np.testing.assert_allclose(dut.V_WE[3:], [0.03, -0.04, 0.0], rtol=1e-12)
    np.testing.assert_array_equal(dut.V_WE[:3], 0.0)
    np.testing.assert_allclose(np.linalg.norm(dut.V_WE[3:]), 0.05, rtol=1e-12)
    # The shape-velocity command is reported before scaling.
    np.testing.assert_allclose(
        dut.shape_velocity_command[1:4], [0.3, -0.4, 0.0], rtol=1e-12
    )


def test_angular_limit():
    J_S = np.zeros((6, 7))
    J_S[:3, 4:7] = np.eye(3)  # w_WE = u[4:7] (normal rate)
    J_S[3:, 1:4] = np.eye(3)
    limits = ServoLimits(max_linear_speed=10.0, max_angular_speed=0.2)
    ydot_desired = np.array([0, 0.01, 0, 0, 0, 0.8, 0.6])  # |w| = 1 rad/s
    dut = ComputeServoVelocity(
        y=np.zeros(7),
        y_desired=np.zeros(7),
        ydot_desired=ydot_desired,
        J_S=J_S,
        gains=_GAINS,
        limits=limits,
    )
    assert dut.saturated
    np.testing.assert_allclose(dut.V_WE[:3], [0, 0.16, 0.12], rtol=1e-12)
    # The linear part is scaled too (direction preserved).
    np.testing.assert_allclose(dut.V_WE[3:], [0.002, 0, 0], rtol=1e-12)


def test_both_limits_the_tighter_one_wins():
    J_S = np.zeros((6, 7))
    J_S[0, 4] = 1.0  # w_x = u[4]
    J_S[3, 1] = 1.0  # v_x = u[1]
    limits = ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5)
    # |v| = 1 (needs scale 0.05), |w| = 2 (needs scale 0.25).
    ydot_desired = np.array([0, 1.0, 0, 0, 2.0, 0, 0])
    dut = ComputeServoVelocity(
        y=np.zeros(7),
        y_desired=np.zeros(7),
        ydot_desired=ydot_desired,
        J_S=J_S,
        gains=_GAINS,
        limits=limits,
    )
    np.testing.assert_allclose(dut.scale, 0.05, rtol=1e-12)
    np.testing.assert_allclose(dut.V_WE[3], 0.05, rtol=1e-12)
    np.testing.assert_allclose(dut.V_WE[0], 0.1, rtol=1e-12)
    # Now make the angular cap the binding one.
    dut = ComputeServoVelocity(
        y=np.zeros(7),
        y_desired=np.zeros(7),
        ydot_desired=ydot_desired,
        J_S=J_S,
        gains=_GAINS,
        limits=ServoLimits(max_linear_speed=0.9, max_angular_speed=0.2),
    )
    np.testing.assert_allclose(dut.scale, 0.1, rtol=1e-12)
    np.testing.assert_allclose(dut.V_WE[[0, 3]], [0.2, 0.1], rtol=1e-12)


def test_hold_when_invalid():
    inputs = _RandomInputs(3)
    dut = ComputeServoVelocity(
        **inputs, gains=_GAINS, limits=_LIMITS, valid=False
    )
    assert dut.held is True and dut.saturated is False
    assert dut.reason == "invalid_estimate"
    assert dut.scale == 0.0
    np.testing.assert_array_equal(dut.V_WE, np.zeros(6))
    np.testing.assert_array_equal(dut.shape_velocity_command, np.zeros(7))


@pytest.mark.parametrize("name", ["y", "y_desired", "ydot_desired", "J_S", "P"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_hold_when_non_finite(name, bad):
    inputs = _RandomInputs(4)
    inputs["projector"] = np.eye(7)
    key = "projector" if name == "P" else name
    inputs[key] = np.array(inputs[key], dtype=float)
    inputs[key].flat[3] = bad
    dut = ComputeServoVelocity(**inputs, gains=_GAINS, limits=_LIMITS)
    assert dut.held
    assert dut.reason == "non_finite_input"
    np.testing.assert_array_equal(dut.V_WE, np.zeros(6))
    assert np.all(np.isfinite(dut.shape_velocity_command))


def test_hold_when_product_overflows():
    inputs = _RandomInputs(5)
    inputs["J_S"] = np.full((6, 7), 1e300)
    inputs["ydot_desired"] = np.full(7, 1e300)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # The overflow is expected: silent.
        dut = ComputeServoVelocity(**inputs, gains=_GAINS, limits=_LIMITS)
    assert dut.held is True and dut.saturated is False
    assert dut.reason == "non_finite_output"
    np.testing.assert_array_equal(dut.V_WE, np.zeros(6))


def test_hold_reason_invalid_takes_precedence_over_nan():
    inputs = _RandomInputs(6)
    inputs["y"][0] = np.nan
    dut = ComputeServoVelocity(
        **inputs, gains=_GAINS, limits=_LIMITS, valid=False
    )
    assert dut.reason == "invalid_estimate"


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("y", np.zeros(6), r"y must have shape \(7,\), got \(6,\)"),
        ("y_desired", np.zeros((7, 1)), r"y_desired must have shape \(7,\)"),
        ("ydot_desired", np.zeros(8), r"ydot_desired must have shape"),
        ("J_S", np.zeros((7, 6)), r"J_S must have shape \(6, 7\)"),
        ("projector", np.eye(6), r"projector must have shape \(7, 7\)"),
        ("y", ["a"] * 7, "y must be a numeric array"),
    ],
)
def test_wrong_shapes_raise(key, value, match):
    inputs = _RandomInputs(7)
    inputs[key] = value
    with pytest.raises(ServoInputError, match=match):
        ComputeServoVelocity(**inputs, gains=_GAINS, limits=_LIMITS)
    # Shapes are checked even when the estimate is invalid.
    with pytest.raises(ServoInputError, match=match):
        ComputeServoVelocity(
            **inputs, gains=_GAINS, limits=_LIMITS, valid=False
        )


def test_wrong_config_types_raise():
    inputs = _RandomInputs(8)
    with pytest.raises(
        ServoInputError, match="gains must be a ServoGains, got ndarray"
    ):
        ComputeServoVelocity(**inputs, gains=np.ones(7), limits=_LIMITS)
    with pytest.raises(
        ServoInputError, match="limits must be a ServoLimits, got tuple"
    ):
        ComputeServoVelocity(**inputs, gains=_GAINS, limits=(0.1, 0.1))
    assert issubclass(ServoInputError, ValueError)


def test_command_arrays_are_read_only():
    dut = ComputeServoVelocity(**_RandomInputs(9), gains=_GAINS, limits=_LIMITS)
    with pytest.raises(ValueError):
        dut.V_WE[0] = 1.0
    with pytest.raises(ValueError):
        dut.shape_velocity_command[0] = 1.0


def test_inputs_are_not_modified():
    inputs = _RandomInputs(10, scale=100.0)
    before = {k: np.copy(v) for k, v in inputs.items()}
    ComputeServoVelocity(**inputs, gains=_GAINS, limits=_LIMITS)
    for key, value in inputs.items():
        np.testing.assert_array_equal(value, before[key])


_finite = st.floats(-10.0, 10.0, allow_nan=False)
_vec7 = arrays(np.float64, 7, elements=_finite)
_mat = arrays(np.float64, (6, 7), elements=_finite)
_gain = st.lists(st.floats(0.01, 10.0), min_size=7, max_size=7)
_cap = st.floats(1e-3, 5.0)


@settings(max_examples=200, deadline=None)
@given(
    y=_vec7,
    y_desired=_vec7,
    ydot_desired=_vec7,
    J_S=_mat,
    K=_gain,
    v_max=_cap,
    w_max=_cap,
)
def test_property_caps_direction_and_scale(
    y, y_desired, ydot_desired, J_S, K, v_max, w_max
):
    limits = ServoLimits(max_linear_speed=v_max, max_angular_speed=w_max)
    dut = ComputeServoVelocity(
        y=y,
        y_desired=y_desired,
        ydot_desired=ydot_desired,
        J_S=J_S,
        gains=ServoGains(K=K),
        limits=limits,
    )
    _, V_ref = _Reference(y, y_desired, ydot_desired, J_S, K)
    assert not dut.held
    # Both caps hold.
    assert np.linalg.norm(dut.V_WE[:3]) <= w_max * (1 + _CAP_RTOL)
    assert np.linalg.norm(dut.V_WE[3:]) <= v_max * (1 + _CAP_RTOL)
    # The command is a non-negative multiple of the unlimited twist (same
    # direction), with the largest scale that meets both caps.
    assert 0.0 < dut.scale <= 1.0
    np.testing.assert_allclose(
        dut.V_WE, dut.scale * V_ref, rtol=1e-9, atol=1e-12
    )
    expected_scale = min(
        1.0,
        w_max / max(np.linalg.norm(V_ref[:3]), 1e-300),
        v_max / max(np.linalg.norm(V_ref[3:]), 1e-300),
    )
    np.testing.assert_allclose(dut.scale, expected_scale, rtol=1e-9)
    assert dut.saturated == (dut.scale < 1.0)
    if dut.saturated:
        # At least one cap is active.
        assert np.isclose(
            np.linalg.norm(dut.V_WE[:3]), w_max, rtol=1e-9
        ) or np.isclose(np.linalg.norm(dut.V_WE[3:]), v_max, rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(y=_vec7, y_desired=_vec7, J_S=_mat, k=st.floats(0.01, 10.0))
def test_property_feedback_opposes_error(y, y_desired, J_S, k):
    # With zero feed-forward and no projector, u = -K e, so u . e <= 0.
    dut = ComputeServoVelocity(
        y=y,
        y_desired=y_desired,
        ydot_desired=np.zeros(7),
        J_S=J_S,
        gains=ServoGains.Uniform(k),
        limits=_LIMITS,
    )
    e = y - y_desired
    np.testing.assert_allclose(dut.shape_velocity_command, -k * e, rtol=1e-12)
    assert float(dut.shape_velocity_command @ e) <= 0.0


def test_gains_and_limits_come_from_the_config_only():
    # No second copy of the loop's defaults: both need their values.
    with pytest.raises(TypeError):
        ServoGains()
    with pytest.raises(TypeError):
        ServoLimits()
    config = ControllerConfig(
        gains=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
        max_linear_speed=0.03,
        max_angular_speed=0.4,
    )
    assert ServoGains.FromConfig(config).K == (
        1.0,
        2.0,
        3.0,
        4.0,
        5.0,
        6.0,
        7.0,
    )
    limits = ServoLimits.FromConfig(config)
    assert limits.max_linear_speed == 0.03
    assert limits.max_angular_speed == 0.4
    default = ServoLimits.FromConfig(ControllerConfig())
    assert (default.max_linear_speed, default.max_angular_speed) == (0.05, 0.5)
    assert ServoGains.FromConfig(ControllerConfig()).K == (2.0,) * 7


@pytest.mark.parametrize("axis", range(6))
def test_each_axis_counts_towards_its_cap(axis):
    # A cap on |w| or |v| must see all three components of its part.
    limits = ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5)
    cap = limits.max_angular_speed if axis < 3 else limits.max_linear_speed
    V = np.zeros(6)
    V[axis] = -4.0 * cap
    assert SpeedLimitScale(V, limits) == pytest.approx(0.25, rel=1e-15)
    # The other part's cap does not apply to this axis.
    other = ServoLimits(
        max_linear_speed=1e-6 if axis < 3 else 10.0,
        max_angular_speed=10.0 if axis < 3 else 1e-6,
    )
    V[axis] = 0.5
    assert SpeedLimitScale(V, other) == 1.0


def test_speed_limit_boundaries():
    limits = ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5)
    assert SpeedLimitScale(np.zeros(6), limits) == 1.0
    # Exactly at both caps: no scaling, not saturated.
    V = np.array([0.3, 0.4, 0.0, 0.0, 0.03, -0.04])
    assert SpeedLimitScale(V, limits) == 1.0
    J_S = np.zeros((6, 7))
    J_S[:, 1:7] = np.eye(6)
    dut = ComputeServoVelocity(
        y=np.zeros(7),
        y_desired=np.zeros(7),
        ydot_desired=np.r_[0.0, V],
        J_S=J_S,
        gains=_GAINS,
        limits=limits,
    )
    assert not dut.saturated and dut.scale == 1.0
    np.testing.assert_array_equal(dut.V_WE, V)
    # Just above one cap: saturated, by the ratio.
    dut = ComputeServoVelocity(
        y=np.zeros(7),
        y_desired=np.zeros(7),
        ydot_desired=np.r_[0.0, 1.25 * V[:3], V[3:]],
        J_S=J_S,
        gains=_GAINS,
        limits=limits,
    )
    assert dut.saturated and dut.scale == pytest.approx(0.8, rel=1e-15)
    np.testing.assert_allclose(np.linalg.norm(dut.V_WE[:3]), 0.5, rtol=1e-15)


def _CommandFor(V_WE, limits=_LIMITS):
    """ComputeServoVelocity whose twist before the caps is exactly V_WE."""
    J_S = np.zeros((6, 7))
    J_S[:, 1:7] = np.eye(6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Overflow is handled, not warned.
        return ComputeServoVelocity(
            y=np.zeros(7),
            y_desired=np.zeros(7),
            ydot_desired=np.r_[0.0, V_WE],
            J_S=J_S,
            gains=_GAINS,
            limits=limits,
        )


@pytest.mark.parametrize("axis", range(6))
def test_hold_when_a_norm_overflows(axis):
    # A finite entry whose norm overflows: no cap can scale that safely.
    V = np.zeros(6)
    V[axis] = 1e200
    dut = _CommandFor(V)
    assert dut.held and dut.reason == "non_finite_output"
    np.testing.assert_array_equal(dut.V_WE, 0.0)
    assert dut.scale == 0.0


def test_huge_but_finite_parts_are_scaled_not_held():
    # |w| and |v| of 1e154 each are finite: the caps scale them down (a
    # norm over w and v_x together would overflow and wrongly hold).
    dut = _CommandFor(np.array([1e154, 0.0, 0.0, 1e154, 0.0, 0.0]))
    assert not dut.held and dut.saturated
    np.testing.assert_allclose(dut.V_WE, [5e-2, 0, 0, 5e-2, 0, 0], rtol=1e-12)


def test_hold_when_the_error_overflows():
    # y - y_d overflows to -inf; J_S's zeros then make NaN (inf * 0): the
    # law holds, quietly.
    y = np.zeros(7)
    y_desired = np.zeros(7)
    y[1], y_desired[1] = -1e308, 1e308
    J_S = np.zeros((6, 7))
    J_S[3, 1] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dut = ComputeServoVelocity(
            y=y,
            y_desired=y_desired,
            ydot_desired=np.zeros(7),
            J_S=J_S,
            gains=_GAINS,
            limits=_LIMITS,
        )
    assert dut.held and dut.reason == "non_finite_output"


def test_command_arrays_are_float_copies():
    V = [0, 1, 0, 0, 0, 2]
    dut = ServoCommand(
        V_WE=V,
        held=False,
        reason="ok",
        saturated=False,
        shape_velocity_command=[1] * 7,
    )
    assert dut.V_WE.dtype == np.float64
    assert dut.shape_velocity_command.dtype == np.float64
    V[1] = 5
    assert dut.V_WE[1] == 1.0


def _SpeedLimitScaleBefore(V_WE, limits):
    """SpeedLimitScale as it was, with np.linalg.norm (the reference)."""
    scale = 1.0
    for part, cap in (
        (V_WE[:3], limits.max_angular_speed),
        (V_WE[3:], limits.max_linear_speed),
    ):
        norm = float(np.linalg.norm(part))
        if norm > 0.0:
            scale = min(scale, cap / norm)
    return scale


# Extreme entries: numpy warns (overflow, inf - inf) as it always did.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@given(
    V=arrays(
        np.float64,
        6,
        elements=st.one_of(
            st.floats(-1e3, 1e3), st.floats(-1e-150, 1e-150), st.just(1e200)
        ),
    ),
    w_cap=st.floats(1e-3, 10.0),
    v_cap=st.floats(1e-3, 10.0),
)
@settings(max_examples=300, deadline=None)
def test_speed_limit_scale_is_bit_identical_to_np_linalg_norm(V, w_cap, v_cap):
    """The norms by sqrt(v . v) keep np.linalg.norm's bits, and the law
    scales with the same factor."""
    limits = ServoLimits(max_linear_speed=v_cap, max_angular_speed=w_cap)
    expected = _SpeedLimitScaleBefore(V, limits)
    assert SpeedLimitScale(V, limits) == expected
    assert SpeedLimitScale(list(V), limits) == expected
