"""Tests for drake_shapeservo.control.jacobian.implicit."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.control.jacobian.implicit import (
    DampedPseudoInverse,
    EulerSingularityError,
    EulerSingularityWarning,
    EvalWithGradients,
    ImplicitModelError,
    ImplicitShapeModel,
    RotationMatrixFromZyz,
    SingularJacobianError,
    SolvePoseShapeJacobian,
    ZyzFromRotationMatrix,
    ZyzRateMatrix,
)


def _RandomRotation(rng) -> RotationMatrix:
    q = rng.normal(size=4)
    return RotationMatrix(Quaternion(q / np.linalg.norm(q)))


def _Exp(w) -> np.ndarray:
    angle = np.linalg.norm(w)
    if angle == 0.0:
        return np.eye(3)
    from pydrake.common.eigen_geometry import AngleAxis

    return RotationMatrix(AngleAxis(angle, w / angle)).matrix()


def _Log(R) -> np.ndarray:
    aa = RotationMatrix(R).ToAngleAxis()
    return aa.axis() * aa.angle()


class _FrameFeature(ImplicitShapeModel):
    """y = [p (3), z (3), x (3)]: a feature that is the gripper frame."""

    def h(self, y, R_WE, p_WE):
        R = np.asarray(R_WE)
        return np.concatenate(
            [np.asarray(y[0:3]) - p_WE, y[3:6] - R[:, 2], y[6:9] - R[:, 0]]
        )


class _PointAxisFeature(ImplicitShapeModel):
    """y = [p (3), z (3)]: rotation about z is not determined."""

    def h(self, y, R_WE, p_WE):
        return np.concatenate(
            [np.asarray(y[0:3]) - p_WE, y[3:6] - np.asarray(R_WE)[:, 2]]
        )


@given(seed=st.integers(0, 2**31))
@settings(max_examples=50, deadline=None)
def test_custom_model_plugs_in(seed):
    """A new feature only writes h; J_S is the known frame velocity."""
    rng = np.random.default_rng(seed)
    R = _RandomRotation(rng).matrix()
    p = rng.normal(size=3)
    X_WE = RigidTransform(RotationMatrix(R), p)
    y = np.concatenate([p, R[:, 2], R[:, 0]])
    w, v = rng.normal(size=3), rng.normal(size=3)
    ydot = np.concatenate([v, np.cross(w, R[:, 2]), np.cross(w, R[:, 0])])
    dut = _FrameFeature()
    np.testing.assert_allclose(dut.CalcResidual(y, X_WE), 0.0, atol=1e-15)
    J_S = dut.PoseShapeJacobian(y, X_WE)
    assert J_S.shape == (6, 9)
    np.testing.assert_allclose(J_S @ ydot, np.concatenate([w, v]), atol=1e-12)


@given(seed=st.integers(0, 2**31))
@settings(max_examples=30, deadline=None)
def test_J2_matches_finite_differences(seed):
    """Autodiff J2 vs central differences of exp([d]x) R and of Euler angles."""
    rng = np.random.default_rng(seed)
    dut = _FrameFeature()
    X_WE = RigidTransform(_RandomRotation(rng), rng.normal(size=3))
    y = rng.normal(size=9)
    R, p = X_WE.rotation().matrix(), X_WE.translation()
    _, J1, J2 = EvalWithGradients(dut.h, y, X_WE)
    eps = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        fd = (dut.h(y, _Exp(e) @ R, p) - dut.h(y, _Exp(-e) @ R, p)) / (2 * eps)
        np.testing.assert_allclose(J2[:, i], fd, atol=1e-8)
        fd = (dut.h(y, R, p + e) - dut.h(y, R, p - e)) / (2 * eps)
        np.testing.assert_allclose(J2[:, 3 + i], fd, atol=1e-8)
    np.testing.assert_allclose(J1, np.eye(9), atol=1e-15)
    x = ZyzFromRotationMatrix(R)
    if np.sin(x[1]) > 0.1:
        _, _, J2z = EvalWithGradients(dut.h, y, X_WE, parametrization="zyz")
        for i in range(3):
            e = np.zeros(3)
            e[i] = eps
            fd = (
                dut.h(y, RotationMatrixFromZyz(x + e), p)
                - dut.h(y, RotationMatrixFromZyz(x - e), p)
            ) / (2 * eps)
            np.testing.assert_allclose(J2z[:, i], fd, atol=1e-8)


@given(x=st.tuples(*[st.floats(-3.1, 3.1)] * 3))
@settings(max_examples=50, deadline=None)
def test_zyz_conventions(x):
    x = np.array(x)
    R = (
        RotationMatrix.MakeZRotation(x[0])
        @ RotationMatrix.MakeYRotation(x[1])
        @ RotationMatrix.MakeZRotation(x[2])
    ).matrix()
    np.testing.assert_allclose(RotationMatrixFromZyz(x), R, atol=1e-14)
    x_back = ZyzFromRotationMatrix(R)
    assert 0.0 <= x_back[1] <= np.pi
    # Exact away from the singularity, O(sin(x2)) within 1e-6 of it.
    atol = 1e-9 if np.sin(x_back[1]) > 1e-6 else 2e-6
    np.testing.assert_allclose(RotationMatrixFromZyz(x_back), R, atol=atol)
    # w_WE = E(x) xdot, from the log map of R(x + h xdot) R(x - h xdot)^T.
    xdot = np.array([0.3, -0.7, 1.1])
    h = 1e-6
    w = _Log(
        RotationMatrixFromZyz(x + h * xdot)
        @ RotationMatrixFromZyz(x - h * xdot).T
    ) / (2 * h)
    np.testing.assert_allclose(ZyzRateMatrix(x) @ xdot, w, atol=1e-8)
    np.testing.assert_allclose(np.linalg.det(ZyzRateMatrix(x)), -np.sin(x[1]))


def test_zyz_singularity_raises_and_warns():
    dut = _FrameFeature()
    y = np.zeros(9)
    down = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0, 0, 0.3])
    with pytest.raises(EulerSingularityError, match="pointing straight down"):
        dut.PoseShapeJacobian(y, down, parametrization="zyz")
    # The default parametrisation has no problem there.
    assert np.all(np.isfinite(dut.PoseShapeJacobian(y, down)))
    near = RigidTransform(RotationMatrix.MakeYRotation(0.01), [0, 0, 0.3])
    with pytest.warns(EulerSingularityWarning, match="singularity"):
        dut.PoseShapeJacobian(y, near, parametrization="zyz")
    far = RigidTransform(RotationMatrix.MakeYRotation(1.0), [0, 0, 0.3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dut.PoseShapeJacobian(y, far, parametrization="zyz")


def test_unknown_parametrization():
    with pytest.raises(ImplicitModelError, match="parametrization"):
        _FrameFeature().PoseShapeJacobian(
            np.zeros(9), RigidTransform(), parametrization="rpy"
        )


def test_damped_pseudo_inverse():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(9, 6))
    np.testing.assert_allclose(
        DampedPseudoInverse(A), np.linalg.pinv(A), atol=1e-12
    )
    norms = []
    for lam in (1e-8, 0.1, 1.0, 10.0):
        dut = DampedPseudoInverse(A, damping=lam)
        expected = np.linalg.solve(A.T @ A + lam**2 * np.eye(6), A.T)
        np.testing.assert_allclose(dut, expected, atol=1e-12)
        norms.append(np.linalg.norm(dut, 2))
    assert np.all(np.diff(norms) < 0.0)
    np.testing.assert_allclose(
        DampedPseudoInverse(A, damping=1e-8), np.linalg.pinv(A), atol=1e-7
    )
    for bad in (-1.0, np.nan):
        with pytest.raises(ImplicitModelError, match="damping"):
            DampedPseudoInverse(A, damping=bad)


def test_rank_deficient_J2():
    """Undamped solve refuses a pose that h does not determine."""
    dut = _PointAxisFeature()
    y = np.array([0.1, 0.2, 0.3, 0.0, 0.0, 1.0])
    with pytest.raises(SingularJacobianError, match="rank deficient"):
        dut.PoseShapeJacobian(y, RigidTransform([0.1, 0.2, 0.3]))
    J_S = dut.PoseShapeJacobian(
        y, RigidTransform([0.1, 0.2, 0.3]), damping=1e-3
    )
    # Damped: the free rotation about z gets no velocity.
    ydot = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(
        J_S @ ydot, [0, 0.5, 0, 0, 0, 0], rtol=1e-5, atol=1e-9
    )
    J1, J2 = dut.CalcJacobians(y, RigidTransform([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(
        SolvePoseShapeJacobian(J1, J2, damping=1e-3), J_S, atol=1e-15
    )


class _ConstantRowFeature(ImplicitShapeModel):
    """h = [y0 - p_x, 2]: the second row does not depend on y or the pose."""

    def h(self, y, R_WE, p_WE):
        return [y[0] - p_WE[0], 2.0]


def test_constant_rows_get_zero_gradients():
    y = np.array([0.4])
    X_WE = RigidTransform([0.1, 0.2, 0.3])
    value, J1, J2 = EvalWithGradients(_ConstantRowFeature().h, y, X_WE)
    np.testing.assert_allclose(value, [0.3, 2.0])
    np.testing.assert_array_equal(J1, [[1.0], [0.0]])
    np.testing.assert_array_equal(J2, [[0, 0, 0, -1, 0, 0], [0, 0, 0, 0, 0, 0]])


def test_value_and_array_like_features():
    # The value is h itself; y may be a list or a column.
    rng = np.random.default_rng(4)
    dut = _FrameFeature()
    X_WE = RigidTransform(_RandomRotation(rng), rng.normal(size=3))
    y = rng.normal(size=9)
    value, J1, J2 = EvalWithGradients(dut.h, y, X_WE)
    np.testing.assert_allclose(value, dut.CalcResidual(y, X_WE), atol=1e-15)
    for like in (list(y), y.reshape(9, 1)):
        got = EvalWithGradients(dut.h, like, X_WE)
        for a, b in zip(got, (value, J1, J2), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(dut.CalcResidual(like, X_WE), value)
    assert dut.CalcResidual(y, X_WE).dtype == np.float64


def test_solve_is_undamped_by_default_and_relative():
    rng = np.random.default_rng(5)
    J1 = rng.normal(size=(9, 7))
    U, _, Vt = np.linalg.svd(rng.normal(size=(9, 6)), full_matrices=False)
    # A well-conditioned J2 at a tiny scale is not singular: the rank test
    # is relative to the largest singular value.
    J2 = 1e-12 * rng.normal(size=(9, 6))
    np.testing.assert_allclose(
        SolvePoseShapeJacobian(J1, J2), -np.linalg.pinv(J2) @ J1, rtol=1e-9
    )
    # Condition number 1e11 (1e6 down to 1e-5): rank deficient.
    J2 = (U * np.array([1e6, 1.0, 1.0, 1.0, 1.0, 1e-5])) @ Vt
    with pytest.raises(
        SingularJacobianError,
        match=r"^dh/dx is rank deficient \(singular values \[1\.e\+06 .*\]\): "
        r"the pose is not determined by the implicit model here\. Check the "
        r"shape feature or pass damping > 0\.$",
    ):
        SolvePoseShapeJacobian(J1, J2)
    # Condition number 1e9: solved.
    J2 = (U * np.array([1e6, 1.0, 1.0, 1.0, 1.0, 1e-3])) @ Vt
    np.testing.assert_allclose(
        SolvePoseShapeJacobian(J1, J2),
        -np.linalg.pinv(J2) @ J1,
        rtol=1e-6,
    )


def test_zyz_messages():
    dut = _FrameFeature()
    y = np.zeros(9)
    down = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0, 0, 0.3])
    with pytest.raises(
        EulerSingularityError,
        match=r"^Z-Y-Z Euler angles are singular here \(sin\(x2\) = .*\): the "
        r"tool z-axis is parallel to the world z-axis \(e\.g\. a gripper "
        r"pointing straight down\)\. Use parametrization='angular_velocity'\.$",
    ):
        dut.PoseShapeJacobian(y, down, parametrization="zyz")
    near = RigidTransform(RotationMatrix.MakeYRotation(0.04), [0, 0, 0.3])
    with pytest.warns(
        EulerSingularityWarning,
        match=r"^Z-Y-Z Euler rates near their singularity \(sin\(x2\) = "
        r"0\.040\): rates amplified by ~25x\. Prefer "
        r"parametrization='angular_velocity'\.$",
    ):
        dut.PoseShapeJacobian(y, near, parametrization="zyz")


class _ObjectArrayFeature(ImplicitShapeModel):
    """h returns an object array (as models mixing AutoDiffXd do)."""

    def h(self, y, R_WE, p_WE):
        return np.array([y[0] - p_WE[0], 0.0], dtype=object)


def test_calc_residual_returns_floats():
    dut = _ObjectArrayFeature()
    X_WE = RigidTransform([0.25, 0.0, 0.0])
    got = dut.CalcResidual([1.0], X_WE)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [0.75, 0.0])


def _YzRotation(sin_y, angle_z):
    """R_Y(b) R_Z(c) with sin(b) = sin_y exactly, as a 3x3 array."""
    cos_y = np.sqrt(1.0 - sin_y * sin_y)
    R_Y = np.array([[cos_y, 0.0, sin_y], [0.0, 1.0, 0.0], [-sin_y, 0.0, cos_y]])
    return R_Y @ RotationMatrix.MakeZRotation(angle_z).matrix()


def test_zyz_angles_at_the_singular_tolerance_are_the_regular_ones():
    # sin(x2) exactly ZYZ_SINGULAR_SIN (1e-6) is not singular: x1 and x3
    # are read separately (x1 = 0, x3 = 1), not folded into x1 with x3 = 0.
    R = _YzRotation(1e-6, 1.0)
    np.testing.assert_allclose(
        ZyzFromRotationMatrix(R), [0.0, np.arcsin(1e-6), 1.0], atol=1e-12
    )


def test_zyz_singularity_and_warning_tolerances_are_strict():
    dut = _FrameFeature()
    y = np.zeros(9)
    at_singular = RigidTransform(
        RotationMatrix(_YzRotation(1e-6, 0.3)), [0, 0, 1]
    )
    with pytest.warns(EulerSingularityWarning, match="singularity"):
        EvalWithGradients(dut.h, y, at_singular, parametrization="zyz")
    at_warn = RigidTransform(RotationMatrix(_YzRotation(0.05, 0.3)), [0, 0, 1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        EvalWithGradients(dut.h, y, at_warn, parametrization="zyz")


class _ConstantFeature(ImplicitShapeModel):
    """h = [2, 3]: no row depends on y or the pose."""

    def h(self, y, R_WE, p_WE):
        return [2.0, 3.0]


def test_a_constant_model_has_zero_jacobians_of_full_shape():
    value, J1, J2 = EvalWithGradients(
        _ConstantFeature().h, np.array([0.4, 0.5]), RigidTransform()
    )
    np.testing.assert_array_equal(value, [2.0, 3.0])
    np.testing.assert_array_equal(J1, np.zeros((2, 2)))
    np.testing.assert_array_equal(J2, np.zeros((2, 6)))


class _ColumnFeature(ImplicitShapeModel):
    """h = y - p_WE returned as a column (3, 1)."""

    def h(self, y, R_WE, p_WE):
        return (np.asarray(y) - p_WE).reshape(3, 1)


def test_a_model_may_return_a_column():
    X_WE = RigidTransform([0.1, 0.2, 0.3])
    value, J1, J2 = EvalWithGradients(
        _ColumnFeature().h, np.array([1.0, 2.0, 3.0]), X_WE
    )
    np.testing.assert_allclose(value, [0.9, 1.8, 2.7])
    np.testing.assert_array_equal(J1, np.eye(3))
    np.testing.assert_array_equal(J2, np.hstack([np.zeros((3, 3)), -np.eye(3)]))


def test_rank_test_at_exactly_the_relative_tolerance():
    # sigma_min = 1e-10 sigma_max exactly is rank deficient (the bound is
    # inclusive); the message prints the singular values to 3 decimals.
    J1 = np.ones((6, 7))
    with pytest.raises(SingularJacobianError, match="rank deficient"):
        SolvePoseShapeJacobian(J1, np.diag([1.0, 1, 1, 1, 1, 1e-10]))
    with pytest.raises(SingularJacobianError, match=r"\[1\.235 1\. "):
        SolvePoseShapeJacobian(J1, np.diag([1.23456, 1, 1, 1, 1, 0.0]))
