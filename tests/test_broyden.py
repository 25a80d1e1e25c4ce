"""Tests of control.centreline.broyden: the Broyden update, its model-
anchored variant and the finite-difference start."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.control.centreline.broyden import (
    AdaptiveUpdate,
    BroydenInputError,
    BroydenUpdate,
    ExplorationDisplacements,
    FiniteDifferenceJacobian,
    InterpolatePose,
    MotionNorm,
    TwistDisplacement,
)
from drake_shapeservo.control.pose_integrator import IntegratePose

L = 0.5


def _TrueMap(seed=0, rows=30):
    return np.random.default_rng(seed).normal(size=(rows, 6))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_update_is_the_smallest_weighted_change_meeting_the_secant(seed):
    rng = np.random.default_rng(seed)
    J, dx, ds = rng.normal(size=(9, 6)), rng.normal(size=6), rng.normal(size=9)
    dut = BroydenUpdate(J, dx, ds, length_scale=L)
    np.testing.assert_allclose(dut @ dx, ds, atol=1e-10)
    # Independent: min |(J' - J) W^-1|_F subject to J' dx = ds, as an
    # equality-constrained least squares solved by its KKT system.
    W = np.diag([L] * 3 + [1.0] * 3)
    n = J.size
    C = np.kron(np.eye(9), dx[None, :])  # row-major vec(J') -> J' dx
    H = np.kron(np.eye(9), np.linalg.inv(W @ W))
    kkt = np.block([[2 * H, C.T], [C, np.zeros((9, 9))]])
    rhs = np.concatenate([2 * H @ J.reshape(-1), ds])
    expected = np.linalg.solve(kkt, rhs)[:n].reshape(9, 6)
    np.testing.assert_allclose(dut, expected, atol=1e-9)


def test_orthogonal_motions_reproduce_a_constant_linear_map_exactly():
    A = _TrueMap()
    J = np.zeros_like(A)
    # W-orthogonal displacements: the six exploratory axes.
    for dx in ExplorationDisplacements(linear_step=0.005, angular_step=0.05):
        J = BroydenUpdate(J, dx, A @ dx, length_scale=L)
    np.testing.assert_allclose(J, A, atol=1e-12)


def test_random_motions_converge_to_a_constant_linear_map():
    A = _TrueMap(1)
    J = A + np.random.default_rng(2).normal(size=A.shape)
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(200):
        dx = rng.normal(size=6) * ([0.02] * 3 + [0.005] * 3)
        J = BroydenUpdate(J, dx, A @ dx, length_scale=L)
        errors.append(np.abs(J - A).max())
    assert errors[-1] < 1e-6 * errors[0]


def test_finite_differences_recover_a_linear_map():
    A = _TrueMap(4)
    DX = ExplorationDisplacements(linear_step=0.004, angular_step=0.03)
    np.testing.assert_allclose(
        FiniteDifferenceJacobian(DX, DX @ A.T), A, atol=1e-10
    )
    # More motions than unknowns, with noise: the least-squares answer.
    rng = np.random.default_rng(5)
    DX = rng.normal(size=(12, 6)) * 0.01
    DS = DX @ A.T + 1e-6 * rng.normal(size=(12, 30))
    expected = np.linalg.lstsq(DX, DS, rcond=None)[0].T
    np.testing.assert_allclose(FiniteDifferenceJacobian(DX, DS), expected)
    with pytest.raises(BroydenInputError, match="span"):
        FiniteDifferenceJacobian(np.tile(DX[:1], (6, 1)), DS[:6])
    with pytest.raises(BroydenInputError, match=">= 6"):
        FiniteDifferenceJacobian(DX[:5], DS[:5])


def test_exploration_without_the_tangent_turn():
    t = np.array([0.2, -0.3, 0.9])
    DX = ExplorationDisplacements(
        linear_step=0.004, angular_step=0.03, tangent_W=t
    )
    assert DX.shape == (5, 6)
    np.testing.assert_allclose(DX[:, :3] @ t, 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(DX[:2, :3], axis=1), 0.03)
    np.testing.assert_allclose(DX[2:, 3:], 0.004 * np.eye(3))
    A = _TrueMap(7)
    J = FiniteDifferenceJacobian(DX, DX @ A.T, rank=5)
    # Right on the five explored twists, zero on the turn about t.
    np.testing.assert_allclose(J @ DX.T, A @ DX.T, atol=1e-12)
    turn = np.concatenate([t, np.zeros(3)])
    np.testing.assert_allclose(J @ turn, 0.0, atol=1e-12)
    with pytest.raises(BroydenInputError, match=">= 6"):
        FiniteDifferenceJacobian(DX, DX @ A.T)
    with pytest.raises(BroydenInputError, match="span 6"):
        FiniteDifferenceJacobian(
            np.vstack([DX, DX[:1]]), np.vstack([DX, DX[:1]]) @ A.T
        )


def test_adaptive_update_meets_the_secant_and_forgets_towards_the_model():
    rng = np.random.default_rng(6)
    J_model, D = rng.normal(size=(30, 6)), rng.normal(size=(30, 6))
    dx, ds = rng.normal(size=6), rng.normal(size=30)
    kept = AdaptiveUpdate(J_model, D, dx, ds, length_scale=L, forgetting=1.0)
    np.testing.assert_allclose((J_model + kept) @ dx, ds, atol=1e-10)
    half = AdaptiveUpdate(J_model, D, dx, ds, length_scale=L, forgetting=0.5)
    np.testing.assert_allclose(half, 0.5 * kept)
    # Motions that the model explains leave no correction behind.
    none = AdaptiveUpdate(
        J_model,
        np.zeros_like(D),
        dx,
        J_model @ dx,
        length_scale=L,
        forgetting=0.9,
    )
    np.testing.assert_allclose(none, 0.0, atol=1e-12)
    with pytest.raises(BroydenInputError, match="forgetting"):
        AdaptiveUpdate(J_model, D, dx, ds, length_scale=L, forgetting=0.0)


def test_twist_displacement_and_motion_norm():
    R = RotationMatrix.MakeXRotation(0.1) @ RotationMatrix.MakeZRotation(0.2)
    X_old = RigidTransform(R, [0.1, 0.2, 0.3])
    w = np.array([0.01, -0.02, 0.03])
    turn = RotationMatrix(AngleAxis(np.linalg.norm(w), w / np.linalg.norm(w)))
    X_new = RigidTransform(turn @ R, [0.1, 0.25, 0.3])
    dx = TwistDisplacement(X_old, X_new)
    np.testing.assert_allclose(
        dx, np.concatenate([w, [0, 0.05, 0]]), atol=1e-12
    )
    assert MotionNorm(dx, length_scale=L) == pytest.approx(
        np.sqrt(L**2 * w @ w + 0.05**2)
    )


def test_interpolated_pose_lies_on_the_constant_twist():
    X_a = RigidTransform(RotationMatrix.MakeYRotation(0.4), [0.1, 0.2, 0.3])
    V = np.array([0.3, -0.2, 0.5, 0.02, -0.01, 0.04])
    X_b = IntegratePose(X_a, V, 1.0)
    for fraction in (0.0, 0.25, 0.7, 1.0):
        np.testing.assert_allclose(
            InterpolatePose(X_a, X_b, fraction).GetAsMatrix4(),
            IntegratePose(X_a, V, fraction).GetAsMatrix4(),
            atol=1e-12,
        )


def test_shapes_are_checked():
    with pytest.raises(BroydenInputError, match="ds must"):
        BroydenUpdate(
            np.zeros((30, 6)), np.ones(6), np.ones(29), length_scale=L
        )
    with pytest.raises(BroydenInputError, match="dx"):
        BroydenUpdate(
            np.zeros((30, 6)), np.ones(5), np.ones(30), length_scale=L
        )
    with pytest.raises(BroydenInputError, match="length_scale"):
        BroydenUpdate(np.zeros((3, 6)), np.ones(6), np.ones(3), length_scale=0)
    J = np.ones((3, 6))
    np.testing.assert_array_equal(
        BroydenUpdate(J, np.zeros(6), np.ones(3), length_scale=L), J
    )
