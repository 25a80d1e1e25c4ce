"""Tests of control.centreline.law: the centreline servo law (DLS over the
twists without a turn about the grasp tangent, caps, holds)."""

import math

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
