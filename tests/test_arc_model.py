"""Tests for drake_shapeservo.control.jacobian.arc_model."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.control.jacobian.arc_model import (
    ArcShapeModel,
    BodyRotation,
    InfeasibleShapeError,
    ShapeFeatureError,
    SingularBranchError,
)
from drake_shapeservo.control.jacobian.branch import (
    BranchDetectionError,
    WrapToPi,
)
from drake_shapeservo.control.jacobian.implicit import (
    EulerSingularityError,
    EvalWithGradients,
    ImplicitModelError,
    ZyzFromRotationMatrix,
    ZyzRateMatrix,
)


def _Setup(seed, sweep, s):
    """A feasible shape y, its model and an admissible shape velocity."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.05, 0.5)
    p_C = rng.normal(size=3) * 0.3
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    q = rng.normal(size=4)
    R_BE = RotationMatrix(Quaternion(q / np.linalg.norm(q)))
    dut = ArcShapeModel(
        p_WF=p_C + r * u, arc_length=r * sweep, direction=s, R_BE=R_BE
    )
    y = np.concatenate([[r], p_C, n])
    ydot = dut.AdmissibleProjector(y) @ rng.normal(size=7)
    return dut, y, ydot


def _Log(R):
    aa = RotationMatrix(R).ToAngleAxis()
    return aa.axis() * aa.angle()


def _FiniteDifference(dut, y, ydot, h=1e-6):
    """[w_WE; v_WE] of PoseFromShape along ydot, central differences."""
    Xp, Xm = dut.PoseFromShape(y + h * ydot), dut.PoseFromShape(y - h * ydot)
    w = _Log(Xp.rotation().matrix() @ Xm.rotation().matrix().T) / (2 * h)
    v = (Xp.translation() - Xm.translation()) / (2 * h)
    return np.concatenate([w, v])


_sweeps = st.floats(0.1, 2 * np.pi - 0.1)
_dirs = st.sampled_from([1, -1])


@given(seed=st.integers(0, 2**31), sweep=_sweeps, s=_dirs)
@example(seed=0, sweep=np.pi, s=1)
@example(seed=1, sweep=np.pi, s=-1)
@example(seed=2, sweep=np.pi / 2, s=-1)
@example(seed=3, sweep=3 * np.pi / 2, s=1)
@settings(max_examples=300, deadline=None)
def test_jacobian_equals_explicit_derivative(seed, sweep, s):
    dut, y, ydot = _Setup(seed, sweep, s)
    X_WE = dut.PoseFromShape(y)
    np.testing.assert_allclose(dut.CalcResidual(y, X_WE), 0.0, atol=1e-12)
    J_S = dut.PoseShapeJacobian(y, X_WE)
    assert J_S.shape == (6, 7)
    expected = _FiniteDifference(dut, y, ydot)
    err = np.linalg.norm(J_S @ ydot - expected) / np.linalg.norm(expected)
    assert err < 1e-6


@given(seed=st.integers(0, 2**31), sweep=_sweeps, s=_dirs)
@example(seed=0, sweep=np.pi, s=1)
@settings(max_examples=100, deadline=None)
def test_zyz_rows(seed, sweep, s):
    dut, y, ydot = _Setup(seed, sweep, s)
    X_WE = dut.PoseFromShape(y)
    x = ZyzFromRotationMatrix(X_WE.rotation())
    if np.sin(x[1]) < 0.2:
        return  # Near the documented singularity; see the next test.
    J_zyz = dut.PoseShapeJacobian(y, X_WE, parametrization="zyz")
    J_w = dut.PoseShapeJacobian(y, X_WE)
    h = 1e-6
    xp = ZyzFromRotationMatrix(dut.PoseFromShape(y + h * ydot).rotation())
    xm = ZyzFromRotationMatrix(dut.PoseFromShape(y - h * ydot).rotation())
    rates = WrapToPi(xp - xm) / (2 * h)
    np.testing.assert_allclose(
        J_zyz[:3] @ ydot, rates, rtol=1e-5, atol=1e-6 * np.abs(rates).max()
    )
    np.testing.assert_allclose(J_zyz[3:], J_w[3:], atol=1e-10)
    np.testing.assert_allclose(
        ZyzRateMatrix(x) @ J_zyz[:3], J_w[:3], atol=1e-8 * np.abs(J_w).max()
    )


def test_zyz_singular_for_downward_gripper():
    dut, y, _ = _Setup(7, 2.0, 1)
    X = dut.PoseFromShape(y)
    down = RigidTransform(RotationMatrix.MakeXRotation(np.pi), X.translation())
    with pytest.raises(EulerSingularityError):
        dut.PoseShapeJacobian(y, down, parametrization="zyz")


def test_paper_coupling_differs_as_design_states():
    """docs/design.md 2.3: paper orientation rows ~100% off, position exact."""
    rng = np.random.default_rng(11)
    orient_err, sign_agree, pos_err = [], [], []
    while len(orient_err) < 200:
        sweep = rng.uniform(0.2, 2 * np.pi - 0.2)
        if abs(sweep - np.pi) < 0.05:
            continue
        dut, y, ydot = _Setup(
            int(rng.integers(2**31)), sweep, rng.choice([1, -1])
        )
        X_WE = dut.PoseFromShape(y)
        expected = _FiniteDifference(dut, y, ydot)
        paper = dut.PoseShapeJacobian(y, X_WE, coupling="paper") @ ydot
        orient_err.append(
            np.linalg.norm(paper[:3] - expected[:3])
            / np.linalg.norm(expected[:3])
        )
        sign_agree.extend(np.sign(paper[:3]) == np.sign(expected[:3]))
        pos_err.append(
            np.linalg.norm(paper[3:] - expected[3:])
            / np.linalg.norm(expected[3:])
        )
    assert 0.6 < np.median(orient_err) < 2.0
    assert 0.3 < np.mean(sign_agree) < 0.7
    assert np.max(pos_err) < 1e-6


def test_paper_coupling_singular_at_half_circle():
    dut, y, _ = _Setup(8, np.pi, 1)
    X_WE = dut.PoseFromShape(y)
    with pytest.raises(SingularBranchError, match="half circle"):
        dut.PoseShapeJacobian(y, X_WE, coupling="paper")
    # The signed formulation is smooth there.
    assert np.all(np.isfinite(dut.PoseShapeJacobian(y, X_WE)))


@given(seed=st.integers(0, 2**31), sweep=_sweeps, s=_dirs)
@settings(max_examples=50, deadline=None)
def test_closed_form_position_jacobians(seed, sweep, s):
    """Hand-written J1, J2 of h_P (with the 1/r^2 factors) vs autodiff."""
    dut, y, _ = _Setup(seed, sweep, s)
    X_WE = dut.PoseFromShape(y)
    _, J1, J2 = EvalWithGradients(dut.h_position, y, X_WE)
    J1_cf, J2_cf = dut.CalcPositionJacobiansClosedForm(y, X_WE.translation())
    np.testing.assert_allclose(J1_cf, J1, atol=1e-9 * np.abs(J1).max())
    np.testing.assert_allclose(J2_cf, J2[:, 3:], atol=1e-9 * np.abs(J2).max())
    np.testing.assert_allclose(J2[:, :3], 0.0)
    if abs(np.cos(sweep)) > 0.99:
        return  # arccos form near its singularity
    h_paper = dut._PaperPositionResidual(dut._PaperCase(y[0]))
    np.testing.assert_allclose(
        h_paper(y, None, X_WE.translation()), 0, atol=1e-9
    )
    _, J1p, J2p = EvalWithGradients(h_paper, y, X_WE)
    J1p_cf, J2p_cf = dut.CalcPositionJacobiansClosedForm(
        y, X_WE.translation(), form="paper"
    )
    np.testing.assert_allclose(J1p_cf, J1p, atol=1e-8 * np.abs(J1p).max())
    np.testing.assert_allclose(
        J2p_cf, J2p[:, 3:], atol=1e-8 * np.abs(J2p).max()
    )
    # As printed (gamma CF, no 1/r^2) the p_G entry is off by exactly r^2.
    f = dut.p_WF() - y[1:4]
    eta = f @ (X_WE.translation() - y[1:4]) / y[0] ** 2
    printed = -f / np.sqrt(1.0 - eta**2)
    np.testing.assert_allclose(printed, y[0] ** 2 * J2p[0, 3:], rtol=1e-8)
    assert not np.allclose(printed, J2p[0, 3:], rtol=1e-3)


def test_damping():
    dut, y, ydot = _Setup(9, 2.5, -1)
    X_WE = dut.PoseFromShape(y)
    J1, J2 = dut.CalcJacobians(y, X_WE)
    J_S0 = dut.PoseShapeJacobian(y, X_WE)
    np.testing.assert_allclose(J_S0, -np.linalg.pinv(J2) @ J1, atol=1e-12)
    norms = []
    for lam in (1e-9, 0.05, 0.5):
        J_S = dut.PoseShapeJacobian(y, X_WE, damping=lam)
        expected = -np.linalg.solve(J2.T @ J2 + lam**2 * np.eye(6), J2.T @ J1)
        np.testing.assert_allclose(J_S, expected, atol=1e-10)
        norms.append(np.linalg.norm(J_S @ ydot))
    np.testing.assert_allclose(norms[0], np.linalg.norm(J_S0 @ ydot), rtol=1e-8)
    assert norms[0] > norms[1] > norms[2]
    with pytest.raises(ImplicitModelError, match="damping"):
        dut.PoseShapeJacobian(y, X_WE, damping=-0.1)


@given(seed=st.integers(0, 2**31), sweep=_sweeps, s=_dirs)
@settings(max_examples=50, deadline=None)
def test_constraints_and_projector(seed, sweep, s):
    dut, y, ydot = _Setup(seed, sweep, s)
    np.testing.assert_allclose(dut.ShapeConstraintResidual(y), 0, atol=1e-12)
    C = dut.ShapeConstraintJacobian(y)
    eps = 1e-7
    for i in range(7):
        e = np.zeros(7)
        e[i] = eps
        fd = (
            dut.ShapeConstraintResidual(y + e)
            - dut.ShapeConstraintResidual(y - e)
        ) / (2 * eps)
        np.testing.assert_allclose(C[:, i], fd, atol=1e-7)
    P = dut.AdmissibleProjector(y)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    np.testing.assert_allclose(C @ P, 0.0, atol=1e-12)
    assert np.linalg.matrix_rank(P, tol=1e-9) == 4
    dut.CheckTargetFeasible(y)


def test_target_feasibility():
    dut, y, _ = _Setup(10, 2.0, 1)
    bad = y.copy()
    bad[1] += 0.05
    with pytest.raises(InfeasibleShapeError, match="from the target circle"):
        dut.CheckTargetFeasible(bad)
    bad = y.copy()
    bad[4:7] *= 1.1
    with pytest.raises(InfeasibleShapeError, match=r"\|n\|"):
        dut.CheckTargetFeasible(bad)
    # Shrink the circle about F so L / r exceeds 2 pi.
    small = y.copy()
    f = dut.p_WF() - y[1:4]
    small[0] = 0.9 * dut.arc_length() / (2 * np.pi)
    small[1:4] = dut.p_WF() - f / np.linalg.norm(f) * small[0]
    with pytest.raises(InfeasibleShapeError, match="does not fit"):
        dut.CheckTargetFeasible(small)


def test_from_initial_state():
    rng = np.random.default_rng(12)
    for s, sweep in ((1, 2.0), (-1, 4.0), (1, np.pi), (-1, np.pi)):
        truth, y0, _ = _Setup(int(rng.integers(2**31)), sweep, s)
        X_WE0 = truth.PoseFromShape(y0)
        r, p_C, n = y0[0], y0[1:4], y0[4:7]
        u = (truth.p_WF() - p_C) / r
        phis = s * np.linspace(0.0, sweep, 102)[1:-1]
        points = p_C + r * (
            np.cos(phis)[:, None] * u + np.sin(phis)[:, None] * np.cross(n, u)
        )
        dut = ArcShapeModel.FromInitialState(points, y0, X_WE0, truth.p_WF())
        assert dut.direction() == s
        np.testing.assert_allclose(dut.arc_length(), r * sweep, rtol=1e-9)
        np.testing.assert_allclose(
            dut.R_BE().matrix(), truth.R_BE().matrix(), atol=1e-9
        )
        X = dut.PoseFromShape(y0)
        assert X.IsNearlyEqualTo(X_WE0, 1e-9)
        np.testing.assert_allclose(
            BodyRotation(y0, X_WE0.translation()).matrix()
            @ dut.R_BE().matrix(),
            X_WE0.rotation().matrix(),
            atol=1e-9,
        )
    far = RigidTransform(X_WE0.rotation(), X_WE0.translation() + [0, 0, 0.1])
    with pytest.raises(InfeasibleShapeError, match="G is"):
        ArcShapeModel.FromInitialState(points, y0, far, truth.p_WF())
    with pytest.raises(BranchDetectionError):
        ArcShapeModel.FromInitialState(
            np.vstack([points, points - 2 * (points - p_C)]),
            y0,
            X_WE0,
            truth.p_WF(),
        )


def test_input_errors():
    dut, y, _ = _Setup(13, 2.0, 1)
    X = dut.PoseFromShape(y)
    for bad in (
        y[:6],
        np.full(7, np.nan),
        np.r_[-1.0, y[1:]],
        np.r_[y[:4], 0, 0, 0],
    ):
        with pytest.raises(ShapeFeatureError):
            dut.PoseShapeJacobian(bad, X)
    with pytest.raises(ImplicitModelError, match="coupling"):
        dut.PoseShapeJacobian(y, X, coupling="decoupled")
    with pytest.raises(ImplicitModelError, match="direction"):
        ArcShapeModel(
            p_WF=np.zeros(3), arc_length=1.0, direction=0, R_BE=np.eye(3)
        )
    with pytest.raises(ImplicitModelError, match="arc_length"):
        ArcShapeModel(
            p_WF=np.zeros(3), arc_length=0.0, direction=1, R_BE=np.eye(3)
        )
    with pytest.raises(ImplicitModelError, match="rotation"):
        ArcShapeModel(
            p_WF=np.zeros(3), arc_length=1.0, direction=1, R_BE=2 * np.eye(3)
        )
