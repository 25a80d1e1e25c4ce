"""Tests of control.centreline.law: the centreline servo law (DLS over the
twists without a turn about the grasp tangent, caps, holds)."""

import math
import warnings

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_shapeservo.control.centreline.law import (
    NUM_COMMANDED_TWIST,
    ComputeCentrelineVelocity,
    DampedLeastSquares,
    PointErrors,
    TwistHoldBasis,
)
from drake_shapeservo.control.law import ServoInputError, ServoLimits

LIMITS = ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5)
WIDE = ServoLimits(max_linear_speed=1e3, max_angular_speed=1e3)
M = 10


def _Problem(seed=0, M=M):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(3 * M, 6)) * 0.3
    s_d = rng.normal(size=3 * M)
    s = s_d + 0.01 * rng.normal(size=3 * M)
    t = rng.normal(size=3)
    return s, s_d, J, t / np.linalg.norm(t)


def _Law(s, s_d, J, t, *, gain=2.0, damping=0.0, limits=WIDE, valid=True):
    return ComputeCentrelineVelocity(
        points=s,
        points_desired=s_d,
        J=J,
        tangent_W=t,
        gain=gain,
        damping=damping,
        limits=limits,
        valid=valid,
    )


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_hold_basis_is_orthonormal_and_excludes_the_tangent_turn(seed):
    t = np.random.default_rng(seed).normal(size=3)
    N = TwistHoldBasis(3.0 * t)
    assert N.shape == (6, NUM_COMMANDED_TWIST)
    np.testing.assert_allclose(N.T @ N, np.eye(5), atol=1e-12)
    np.testing.assert_allclose(t @ N[:3], 0.0, atol=1e-12)
    # It spans everything else: with the tangent turn, all of R^6.
    full = np.column_stack([N, np.concatenate([t, np.zeros(3)])])
    assert np.linalg.matrix_rank(full) == 6


def test_command_is_the_constrained_least_squares_solution():
    s, s_d, J, t = _Problem()
    command = _Law(s, s_d, J, t)
    # Independent: minimise |J V + K e|^2 over V with t . w = 0, by
    # scipy's SLSQP.
    K_e = 2.0 * (s - s_d)
    result = scipy.optimize.minimize(
        lambda V: np.sum((J @ V + K_e) ** 2),
        np.zeros(6),
        jac=lambda V: 2 * J.T @ (J @ V + K_e),
        constraints=[{"type": "eq", "fun": lambda V: t @ V[:3]}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    np.testing.assert_allclose(command.V_WE, result.x, atol=1e-7)
    assert abs(t @ command.V_WE[:3]) < 1e-12
    assert not command.held and command.reason == "ok"
    sigma = np.linalg.svd(J @ TwistHoldBasis(t), compute_uv=False)
    np.testing.assert_allclose(command.singular_values, sigma)


def test_an_error_the_jacobian_can_remove_decays_at_the_gain():
    s, s_d, J, t = _Problem(seed=3)
    N = TwistHoldBasis(t)
    V = N @ np.array([0.1, -0.2, 0.01, 0.02, -0.03])
    s = s_d - J @ V  # error e = -J V, reachable without the tangent turn
    command = _Law(s, s_d, J, t, gain=1.5)
    # J V_cmd = -K e exactly: the linearised error decays as exp(-K t).
    np.testing.assert_allclose(J @ command.V_WE, -1.5 * (s - s_d), atol=1e-12)


def test_damped_least_squares_matches_the_regularised_normal_equations():
    rng = np.random.default_rng(5)
    A, b = rng.normal(size=(12, 5)), rng.normal(size=12)
    x, sigma = DampedLeastSquares(A, b, 0.3)
    expected = np.linalg.solve(A.T @ A + 0.09 * np.eye(5), A.T @ b)
    np.testing.assert_allclose(x, expected, atol=1e-12)
    np.testing.assert_allclose(sigma, np.linalg.svd(A, compute_uv=False))
    # A rank-deficient A with no damping: the minimum-norm solution.
    A[:, 4] = 0.0
    x, _ = DampedLeastSquares(A, b, 0.0)
    np.testing.assert_allclose(x, np.linalg.pinv(A) @ b, atol=1e-12)


def test_speed_caps_scale_the_whole_twist():
    s, s_d, J, t = _Problem()
    free = _Law(s, s_d + 1.0, J, t)
    capped = _Law(s, s_d + 1.0, J, t, limits=LIMITS)
    assert capped.saturated and 0 < capped.scale < 1
    np.testing.assert_allclose(capped.V_WE, capped.scale * free.V_WE)
    assert np.linalg.norm(capped.V_WE[3:]) <= 0.05 + 1e-12
    assert np.linalg.norm(capped.V_WE[:3]) <= 0.5 + 1e-12
    assert math.isclose(
        max(
            np.linalg.norm(capped.V_WE[3:]) / 0.05,
            np.linalg.norm(capped.V_WE[:3]) / 0.5,
        ),
        1.0,
    )


def test_holds_on_invalid_or_non_finite_input():
    s, s_d, J, t = _Problem()
    command = _Law(s, s_d, J, t, valid=False)
    assert command.held and command.reason == "invalid_estimate"
    assert np.all(command.V_WE == 0) and command.scale == 0
    # Errors are still reported while holding.
    assert command.max_point_error == PointErrors(s, s_d)[0] > 0
    for bad in ("s", "J", "t"):
        args = dict(s=s.copy(), s_d=s_d, J=J.copy(), t=t.copy())
        args[bad].flat[0] = np.nan
        command = _Law(args["s"], args["s_d"], args["J"], args["t"])
        assert command.held and command.reason == "non_finite_input"
        assert np.all(command.V_WE == 0)
    # Finite inputs whose error overflows.
    s_big = np.full_like(s, 1e308)
    command = _Law(s_big, -s_big, J, t)
    assert command.held and command.reason == "non_finite_output"


def test_point_errors():
    a = np.zeros(6)
    b = np.array([0.003, 0.004, 0.0, 0.0, 0.0, 0.001])
    assert PointErrors(a, b) == pytest.approx((0.005, math.sqrt(13e-6)))
    assert all(math.isnan(v) for v in PointErrors(a, b * np.nan))


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(s=np.zeros(29)), "points"),
        (dict(J=np.zeros((30, 5))), "J must"),
        (dict(t=np.zeros(2)), "tangent_W"),
        (dict(gain=0.0), "gain"),
        (dict(damping=-1.0), "damping"),
        (dict(limits=None), "limits"),
    ],
)
def test_malformed_inputs_raise_even_when_holding(change, match):
    s, s_d, J, t = _Problem()
    args = dict(s=s, s_d=s_d, J=J, t=t, gain=2.0, damping=0.0, limits=WIDE)
    args.update(change)
    with pytest.raises(ServoInputError, match=match):
        _Law(
            args["s"],
            args["s_d"],
            args["J"],
            args["t"],
            gain=args["gain"],
            damping=args["damping"],
            limits=args["limits"],
            valid=False,
        )


def test_command_fields_when_commanding_and_when_holding():
    s, s_d, J, t = _Problem()
    command = _Law(s, s_d, J, t)
    assert command.held is False and command.saturated is False
    assert command.scale == 1.0
    assert (command.max_point_error, command.rms_point_error) == PointErrors(
        s, s_d
    )
    held = _Law(s, s_d, J, t, valid=False)
    assert held.held is True and held.saturated is False
    assert (held.max_point_error, held.rms_point_error) == PointErrors(s, s_d)
    assert held.singular_values.shape == (NUM_COMMANDED_TWIST,)
    assert np.all(np.isnan(held.singular_values))
    # The arrays of a command are read-only float copies.
    for c in (command, held):
        for array in (c.V_WE, c.singular_values):
            assert array.dtype == float and not array.flags.writeable


def test_the_command_is_linear_in_the_gain():
    # Undamped and uncapped, V = c N a with a linear in K e: a gain below
    # 1 / s is as valid as any other.
    s, s_d, J, t = _Problem(seed=2)
    reference = _Law(s, s_d, J, t, gain=2.0)
    for gain in (0.5, 0.01):
        np.testing.assert_allclose(
            _Law(s, s_d, J, t, gain=gain).V_WE,
            gain / 2.0 * reference.V_WE,
            rtol=1e-12,
        )


def test_a_zero_tangent_holds():
    s, s_d, J, _ = _Problem()
    command = _Law(s, s_d, J, np.zeros(3))
    assert command.held and command.reason == "non_finite_input"
    np.testing.assert_array_equal(command.V_WE, 0.0)


def test_overflow_holds_without_a_warning():
    s, s_d, J, _ = _Problem()
    t = np.array([0.2, -0.3, 0.9]) / np.linalg.norm([0.2, -0.3, 0.9])
    # A finite J whose product with N overflows: J N's first column sums
    # the products 1.7e308 n_i^2 / max|n_i| to 1.7e308 / 0.92.
    N = TwistHoldBasis(t)
    n = N[:3, 0]
    J_big = np.zeros_like(J)
    J_big[:, :3] = 1.7e308 * n / np.abs(n).max()
    with np.errstate(over="ignore"):
        assert not np.all(np.isfinite(J_big @ N))
    s_big = np.full_like(s, 1e308)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for points, desired, jacobian in ((s, s_d, J_big), (s_big, -s_big, J)):
            command = _Law(points, desired, jacobian, t)
            assert command.held and command.reason == "non_finite_output"
            np.testing.assert_array_equal(command.V_WE, 0.0)


def test_point_errors_of_non_finite_points_warn_nothing():
    a = np.full(6, 1e308)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for b in (-a, np.full(6, np.inf)):
            assert all(
                math.isnan(v) for v in PointErrors(np.r_[a[:3], b[:3]], b)
            )
        inf = np.full(3, np.inf)
        assert all(math.isnan(v) for v in PointErrors(inf, inf))


def test_damped_least_squares_of_a_zero_or_underflowing_singular_value():
    # With damping 0, a singular value whose square is 0 (exactly 0, or
    # 1e-170 underflowing) gets gain 0, silently.
    b = np.array([1.0, 2.0, 3.0])
    for tiny in (0.0, 1e-170):
        A = np.diag([2.0, tiny, 0.5])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            x, sigma = DampedLeastSquares(A, b, 0.0)
        np.testing.assert_allclose(x, [0.5, 0.0, 6.0], rtol=1e-15)
        np.testing.assert_array_equal(sigma, [2.0, 0.5, tiny])


def test_hold_basis_refusals():
    for bad in (
        np.zeros(3),
        np.array([np.inf, 0.0, 1.0]),
        np.array([np.nan, 0.0, 1.0]),
        np.ones(2),
        np.ones(4),
    ):
        with pytest.raises(ServoInputError, match="finite non-zero 3-vector"):
            TwistHoldBasis(bad)


def test_object_and_column_inputs_are_their_flat_float_arrays():
    s, s_d, J, t = _Problem()
    expected = _Law(s, s_d, J, t, limits=LIMITS)
    command = _Law(
        s.astype(object).reshape(-1, 3),
        s_d.astype(object).reshape(-1, 3),
        J.astype(object),
        t.astype(object).reshape(3, 1),
        limits=LIMITS,
    )
    np.testing.assert_array_equal(command.V_WE, expected.V_WE)
    assert command.scale == expected.scale
    np.testing.assert_array_equal(
        TwistHoldBasis(t.astype(object).reshape(3, 1)), TwistHoldBasis(t)
    )
    assert PointErrors(s.astype(object), s_d.astype(object)) == PointErrors(
        s, s_d
    )


def test_point_vectors_must_be_a_non_empty_multiple_of_three():
    for n in (0, 29):
        with pytest.raises(ServoInputError, match="points and points_desired"):
            _Law(np.zeros(n), np.zeros(n), np.zeros((n, 6)), [0, 0, 1.0])


def test_refusal_messages_name_the_value():
    s, s_d, J, t = _Problem()
    with pytest.raises(
        ServoInputError, match=r"^gain must be finite and > 0, got 0\.0\.$"
    ):
        _Law(s, s_d, J, t, gain=0.0)
    with pytest.raises(
        ServoInputError,
        match=r"^damping must be finite and >= 0, got -1\.0\.$",
    ):
        _Law(s, s_d, J, t, damping=-1.0)
    with pytest.raises(
        ServoInputError, match=r"^limits must be a ServoLimits, got str\.$"
    ):
        _Law(s, s_d, J, t, limits="caps")
