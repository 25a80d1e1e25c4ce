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


def test_adaptive_update_is_the_formula_of_its_docstring():
    # D <- rho (D + (ds - (J_model + D) dx) (W^2 dx)^T / (dx^T W^2 dx)),
    # written out here independently of BroydenUpdate.
    rng = np.random.default_rng(8)
    J_model, D = rng.normal(size=(9, 6)), rng.normal(size=(9, 6))
    dx, ds = rng.normal(size=6), rng.normal(size=9)
    w2dx = np.array([L**2] * 3 + [1.0] * 3) * dx
    expected = 0.8 * (D + np.outer(ds - (J_model + D) @ dx, w2dx) / (dx @ w2dx))
    np.testing.assert_allclose(
        AdaptiveUpdate(J_model, D, dx, ds, length_scale=L, forgetting=0.8),
        expected,
        rtol=1e-12,
    )


def test_forgetting_bounds():
    rng = np.random.default_rng(9)
    J_model, dx, ds = rng.normal(size=(3, 6)), rng.normal(size=6), np.ones(3)
    for rho in (-0.5, 0.0, 1.0 + 1e-12, 1.5):
        with pytest.raises(BroydenInputError, match=r"\(0, 1\], got"):
            AdaptiveUpdate(
                J_model, 0 * J_model, dx, ds, length_scale=L, forgetting=rho
            )


def test_object_and_column_inputs_are_their_flat_float_arrays():
    rng = np.random.default_rng(10)
    J_model, D = rng.normal(size=(9, 6)), rng.normal(size=(9, 6))
    dx, ds = rng.normal(size=6), rng.normal(size=9)
    DX, DS = rng.normal(size=(6, 6)), rng.normal(size=(6, 9))
    obj = {k: v.astype(object) for k, v in dict(J=J_model, D=D, DX=DX).items()}
    results = [
        (
            BroydenUpdate(J_model, dx, ds, length_scale=L),
            BroydenUpdate(
                obj["J"],
                dx.astype(object).reshape(6, 1),
                ds.astype(object).reshape(9, 1),
                length_scale=L,
            ),
        ),
        (
            AdaptiveUpdate(J_model, D, dx, ds, length_scale=L, forgetting=0.9),
            AdaptiveUpdate(
                obj["J"], obj["D"], dx, ds, length_scale=L, forgetting=0.9
            ),
        ),
        (
            FiniteDifferenceJacobian(DX, DS),
            FiniteDifferenceJacobian(obj["DX"], DS.astype(object)),
        ),
    ]
    for expected, dut in results:
        assert dut.dtype == np.float64
        np.testing.assert_allclose(dut, expected, rtol=1e-14, atol=1e-15)


def test_shapes_are_checked_with_their_messages():
    with pytest.raises(
        BroydenInputError,
        match=r"^ds must have 30 entries \(J's rows\), got \(29,\)\.$",
    ):
        BroydenUpdate(
            np.zeros((30, 6)), np.ones(6), np.ones(29), length_scale=L
        )
    for J in (np.zeros((30, 5)), np.zeros(6)):
        with pytest.raises(BroydenInputError, match=r"^J must be \(3 M, 6\)"):
            BroydenUpdate(J, np.ones(6), np.ones(30), length_scale=L)
    for DX, DS in (
        (np.eye(6)[:, :5], np.zeros((6, 3))),
        (np.ones(6), np.zeros((6, 3))),
        (np.eye(6), np.zeros(6)),
    ):
        with pytest.raises(
            BroydenInputError, match=r"^displacements must be \(k, 6\)"
        ):
            FiniteDifferenceJacobian(DX, DS)
