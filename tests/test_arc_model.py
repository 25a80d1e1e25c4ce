"""Tests for drake_shapeservo.control.jacobian.arc_model."""

import numpy as np
import pytest
from arc_states import RandomArcModel
from hypothesis import example, given, settings
from hypothesis import strategies as st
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
    dut, y, rng = RandomArcModel(seed, sweep, s)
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


def _Skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def _PaperOrientationBlock(y, X_WE, R_left, damping):
    """The paper's orientation rows from its formula, independently.

    h_O = [R_left X_B - R_WE e_x; R_left n - R_WE e_z], X_B = (p_G - p_C)/r,
    p_G held fixed; dh_O/dw = [[R_WE e_x]x; [R_WE e_z]x]; dh_O/dy by
    central differences.
    """
    R = X_WE.rotation().matrix()
    p_G = X_WE.translation()

    def h_O(y):
        X_B = (p_G - y[1:4]) / y[0]
        return np.concatenate(
            [R_left @ X_B - R[:, 0], R_left @ y[4:7] - R[:, 2]]
        )

    J1 = np.zeros((6, 7))
    for i in range(7):
        e = np.zeros(7)
        e[i] = 1e-7
        J1[:, i] = (h_O(y + e) - h_O(y - e)) / 2e-7
    J2 = np.vstack([_Skew(R[:, 0]), _Skew(R[:, 2])])
    return -np.linalg.solve(J2.T @ J2 + damping**2 * np.eye(3), J2.T @ J1)


@pytest.mark.parametrize("damping", [0.0, 0.3])
def test_paper_coupling_follows_its_formula(damping):
    truth, y0, _ = _Setup(14, 2.2, -1)
    X_WE0 = truth.PoseFromShape(y0)
    R_WB0 = BodyRotation(y0, X_WE0.translation()).matrix()
    with_offset = ArcShapeModel(
        p_WF=truth.p_WF(),
        arc_length=truth.arc_length(),
        direction=-1,
        R_BE=truth.R_BE(),
        R_WB0=R_WB0,
    )
    # A later state: another feasible shape and its pose.
    y1 = y0 + truth.AdmissibleProjector(y0) @ (
        0.02 * np.random.default_rng(15).normal(size=7)
    )
    y1[4:7] /= np.linalg.norm(y1[4:7])
    X_WE1 = truth.PoseFromShape(y1)
    R_WE1 = X_WE1.rotation().matrix()
    for dut, R_left in (
        (with_offset, R_WB0 @ truth.R_BE().matrix() @ R_WB0.T),
        (truth, R_WE1 @ BodyRotation(y1, X_WE1.translation()).matrix().T),
    ):
        J = dut.PoseShapeJacobian(y1, X_WE1, coupling="paper", damping=damping)
        np.testing.assert_allclose(
            J[:3],
            _PaperOrientationBlock(y1, X_WE1, R_left, damping),
            rtol=1e-6,
            atol=1e-8,
        )
    # The offset matters away from the initial state, and damping matters.
    J_offset = with_offset.PoseShapeJacobian(y1, X_WE1, coupling="paper")
    J_here = truth.PoseShapeJacobian(y1, X_WE1, coupling="paper")
    assert not np.allclose(J_offset[:3], J_here[:3], atol=1e-3)
    J_damped = truth.PoseShapeJacobian(y1, X_WE1, coupling="paper", damping=0.3)
    assert not np.allclose(J_damped[3:], J_here[3:], rtol=1e-3)
    # Z-Y-Z rows are the same block in Euler rates.
    x = ZyzFromRotationMatrix(X_WE1.rotation())
    J_zyz = truth.PoseShapeJacobian(
        y1, X_WE1, coupling="paper", parametrization="zyz"
    )
    np.testing.assert_allclose(
        ZyzRateMatrix(x) @ J_zyz[:3], J_here[:3], rtol=1e-8, atol=1e-10
    )
    np.testing.assert_allclose(J_zyz[3:], J_here[3:], rtol=1e-10)


def test_initial_state_model_keeps_its_initial_body_rotation():
    truth, y0, _ = _Setup(16, 2.0, 1)
    X_WE0 = truth.PoseFromShape(y0)
    r, p_C, n = y0[0], y0[1:4], y0[4:7]
    u = (truth.p_WF() - p_C) / r
    phis = np.linspace(0.0, 2.0, 52)[1:-1]
    points = p_C + r * (
        np.cos(phis)[:, None] * u + np.sin(phis)[:, None] * np.cross(n, u)
    )
    dut = ArcShapeModel.FromInitialState(points, y0, X_WE0, truth.p_WF())
    explicit = ArcShapeModel(
        p_WF=truth.p_WF(),
        arc_length=truth.arc_length(),
        direction=1,
        R_BE=truth.R_BE(),
        R_WB0=BodyRotation(y0, X_WE0.translation()),
    )
    y1 = y0 + truth.AdmissibleProjector(y0) @ (
        0.03 * np.random.default_rng(17).normal(size=7)
    )
    X_WE1 = truth.PoseFromShape(y1)
    np.testing.assert_allclose(
        dut.PoseShapeJacobian(y1, X_WE1, coupling="paper"),
        explicit.PoseShapeJacobian(y1, X_WE1, coupling="paper"),
        rtol=1e-7,
        atol=1e-9,
    )
    # min_fraction reaches the direction test: 48 of 50 points is 96%.
    extra = p_C + r * (np.cos(4.0) * u + np.sin(4.0) * np.cross(n, u))
    few_off = np.vstack([points[:48], [extra, extra]])
    ArcShapeModel.FromInitialState(
        few_off, y0, X_WE0, truth.p_WF(), min_fraction=0.96
    )
    with pytest.raises(BranchDetectionError, match="need 97%"):
        ArcShapeModel.FromInitialState(
            few_off, y0, X_WE0, truth.p_WF(), min_fraction=0.97
        )


def _PlanarModel(**kwargs):
    """Unit circle about z through F = (1, 0, 0); G at 2 rad ccw."""
    kwargs.setdefault("p_WF", [1.0, 0.0, 0.0])
    kwargs.setdefault("arc_length", 2.0)
    kwargs.setdefault("direction", 1)
    kwargs.setdefault("R_BE", np.eye(3))
    return ArcShapeModel(**kwargs)


_Y_UNIT = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def test_initial_state_tolerance_boundaries():
    # F off the circle along n by exactly tol is accepted (and projected
    # onto the circle); by more it is refused and named.
    truth = _PlanarModel()
    X_WE0 = truth.PoseFromShape(_Y_UNIT)
    phis = np.linspace(0.0, 2.0, 52)[1:-1]
    points = np.column_stack([np.cos(phis), np.sin(phis), np.zeros(50)])
    p_WF = np.array([1.0, 0.0, 0.5])
    dut = ArcShapeModel.FromInitialState(points, _Y_UNIT, X_WE0, p_WF, tol=0.5)
    np.testing.assert_allclose(dut.p_WF(), [1.0, 0.0, 0.0], atol=1e-15)
    with pytest.raises(
        InfeasibleShapeError,
        match=r"^F is 0\.5000 m from the fitted circle \(tol 0\.4999 m\): "
        r"the initial fit does not match the rod ends\.$",
    ):
        ArcShapeModel.FromInitialState(points, _Y_UNIT, X_WE0, p_WF, tol=0.4999)
    # Off the plane and off the radius: the distance is their hypotenuse.
    p_WF = np.array([1.3, 0.0, 0.4])
    ArcShapeModel.FromInitialState(points, _Y_UNIT, X_WE0, p_WF, tol=0.5001)
    with pytest.raises(InfeasibleShapeError, match="F is 0.5000 m"):
        ArcShapeModel.FromInitialState(points, _Y_UNIT, X_WE0, p_WF, tol=0.4999)


def test_a_non_unit_normal_is_normalised():
    dut, y, _ = _Setup(18, 2.4, -1)
    long_n = y.copy()
    long_n[4:7] *= 3.0
    X = dut.PoseFromShape(y)
    assert dut.PoseFromShape(long_n).IsNearlyEqualTo(X, 1e-12)
    np.testing.assert_allclose(
        BodyRotation(long_n, X.translation()).matrix(),
        BodyRotation(y, X.translation()).matrix(),
        atol=1e-12,
    )
    # The constraint Jacobian is exact off |n| = 1 too.
    C = dut.ShapeConstraintJacobian(long_n)
    for i in range(7):
        e = np.zeros(7)
        e[i] = 1e-7
        fd = (
            dut.ShapeConstraintResidual(long_n + e)
            - dut.ShapeConstraintResidual(long_n - e)
        ) / 2e-7
        np.testing.assert_allclose(C[:, i], fd, atol=1e-7)
    # FromInitialState reads the same circle.
    r, p_C, n = y[0], y[1:4], y[4:7]
    u = (dut.p_WF() - p_C) / r
    phis = -np.linspace(0.0, 2.4, 52)[1:-1]
    points = p_C + r * (
        np.cos(phis)[:, None] * u + np.sin(phis)[:, None] * np.cross(n, u)
    )
    model = ArcShapeModel.FromInitialState(points, long_n, X, dut.p_WF())
    assert model.direction() == -1
    np.testing.assert_allclose(model.arc_length(), dut.arc_length(), rtol=1e-9)
    np.testing.assert_allclose(model.p_WF(), dut.p_WF(), atol=1e-12)


def test_points_off_the_plane_are_projected():
    # G above the plane: X_B is its in-plane direction.
    X_B = BodyRotation(_Y_UNIT, [0.0, 2.0, 0.7]).matrix()
    np.testing.assert_allclose(
        X_B, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15
    )
    # F above the plane: the pose is that of F projected onto the circle.
    lifted = _PlanarModel(p_WF=[2.0, 0.0, -0.6])
    assert lifted.PoseFromShape(_Y_UNIT).IsNearlyEqualTo(
        _PlanarModel().PoseFromShape(_Y_UNIT), 1e-15
    )


def test_target_feasibility_boundaries():
    dut = _PlanarModel()
    # |n| - 1 and the distance of F exactly at tol are feasible.
    dut.CheckTargetFeasible(np.r_[_Y_UNIT[:4], 0.0, 0.0, 1.5], tol=0.5)
    dut.CheckTargetFeasible(np.r_[_Y_UNIT[:3], -0.5, 0.0, 0.0, 1.0], tol=0.5)
    with pytest.raises(
        InfeasibleShapeError,
        match=r"^Target normal has \|n\| = 0\.400000, not 1 \(tol 0\.5\); "
        r"normalise n\.$",
    ):
        dut.CheckTargetFeasible(np.r_[_Y_UNIT[:4], 0.0, 0.0, 0.4], tol=0.5)
    with pytest.raises(
        InfeasibleShapeError,
        match=r"^The clamped end F is 0\.5000 m from the target circle \(tol "
        r"0\.4 m\): choose a target arc through F\.$",
    ):
        dut.CheckTargetFeasible(
            np.r_[_Y_UNIT[:3], -0.5, 0.0, 0.0, 1.0], tol=0.4
        )
    # L / r just below 2 pi fits; exactly 2 pi does not.
    full = _PlanarModel(arc_length=2.0 * np.pi)
    _PlanarModel(arc_length=6.2).CheckTargetFeasible(_Y_UNIT)
    with pytest.raises(
        InfeasibleShapeError,
        match=r"^A rod of length L = 6\.2832 m does not fit on a circle of "
        r"radius 1\.0000 m \(L/r = 6\.283 >= 2 pi\): use r > 1\.0000 m\.$",
    ):
        full.CheckTargetFeasible(_Y_UNIT)
    with pytest.raises(InfeasibleShapeError, match=r"use r > 0\.5000 m\.$"):
        _PlanarModel(arc_length=np.pi).CheckTargetFeasible(
            np.r_[0.45, 0.55, 0.0, 0.0, 0.0, 0.0, 1.0]
        )


@pytest.mark.parametrize(
    "y, message",
    [
        (
            np.zeros(6),
            r"^y must be \[r, p_C \(3\), n \(3\)\] with 7 entries, "
            r"got 6\.$",
        ),
        (np.r_[np.nan, _Y_UNIT[1:]], r"^y has non-finite entries: "),
        (np.r_[0.0, _Y_UNIT[1:]], r"^The arc radius must be > 0, got 0\.0\.$"),
        (np.r_[_Y_UNIT[:4], 0.0, 0.0, 0.0], r"^The arc normal n is zero\.$"),
    ],
)
def test_feature_errors_say_what_is_wrong(y, message):
    dut = _PlanarModel()
    with pytest.raises(ShapeFeatureError, match=message):
        dut.PoseShapeJacobian(y, RigidTransform())
    # A column is a feature too.
    dut.PoseShapeJacobian(_Y_UNIT.reshape(7, 1), dut.PoseFromShape(_Y_UNIT))


def test_model_errors_say_what_is_wrong():
    with pytest.raises(
        ImplicitModelError, match=r"^p_WF must be a finite 3-vector: "
    ):
        _PlanarModel(p_WF=[np.nan, 0.0, 0.0])
    with pytest.raises(ImplicitModelError, match="3-vector"):
        _PlanarModel(p_WF=[1.0, 0.0])
    assert _PlanarModel(p_WF=[[1.0], [0.0], [0.0]]).p_WF().shape == (3,)
    shear = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(
        ImplicitModelError, match=r"^R_BE must be a 3x3 rotation matrix\.$"
    ):
        _PlanarModel(R_BE=shear)
    # Nearly orthonormal (5e-9 off) is still refused.
    almost = np.eye(3)
    almost[0, 1] = 5e-9
    with pytest.raises(ImplicitModelError, match="R_BE must be"):
        _PlanarModel(R_BE=almost)
    with pytest.raises(
        ImplicitModelError,
        match=r"^R_WB0 must be a proper rotation \(det 1\)\.$",
    ):
        _PlanarModel(R_WB0=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(
        ShapeFeatureError, match=r"^G lies on the arc axis: X_B is undefined\.$"
    ):
        BodyRotation(_Y_UNIT, [0.0, 0.0, 0.3])
    with pytest.raises(
        ShapeFeatureError, match=r"^F lies on the arc axis: no arc to follow\.$"
    ):
        _PlanarModel(p_WF=[0.0, 0.0, 0.2]).PoseFromShape(_Y_UNIT)
    with pytest.raises(
        ImplicitModelError, match=r"^form must be 'signed' or 'paper': arccos$"
    ):
        _PlanarModel().CalcPositionJacobiansClosedForm(
            _Y_UNIT, [0.0, 1.0, 0.0], form="arccos"
        )
    half = _PlanarModel(arc_length=np.pi)
    with pytest.raises(
        SingularBranchError,
        match=r"\(f\.d_C/r\^2 = -1\.000000000, theta = 0 or pi, e\.g\. a half "
        r"circle\)\. Use coupling='full'\.$",
    ):
        half.PoseShapeJacobian(
            _Y_UNIT, half.PoseFromShape(_Y_UNIT), coupling="paper"
        )


def test_normal_and_axis_tolerances_are_strict():
    dut = _PlanarModel()
    # |n| exactly 1e-12 is not zero (the feature is checked, then read).
    tiny_n = np.r_[_Y_UNIT[:6], 1e-12]
    np.testing.assert_allclose(
        dut.ShapeConstraintResidual(tiny_n), [1e-12 - 1.0, 0.0, 0.0]
    )
    # G exactly 1e-12 m from the axis still defines X_B.
    np.testing.assert_allclose(
        BodyRotation(_Y_UNIT, [1e-12, 0.0, 0.3]).matrix(), np.eye(3)
    )


def test_f_on_the_axis_is_relative_to_the_radius():
    # F is "on the axis" below 1e-12 r from it: exactly 1e-12 r is not, and
    # the bound scales with r both ways.
    for r, off, on_axis in (
        (1.0, 1e-12, False),
        (1e3, 1e-10, True),
        (1e-3, 1e-14, False),
    ):
        y = np.r_[r, _Y_UNIT[1:]]
        dut = _PlanarModel(p_WF=[off, 0.0, 0.2])
        if on_axis:
            with pytest.raises(ShapeFeatureError, match="F lies on the arc"):
                dut.PoseFromShape(y)
        else:
            X = dut.PoseFromShape(y)
            np.testing.assert_allclose(
                X.translation(), [r * np.cos(2.0 / r), r * np.sin(2.0 / r), 0]
            )


def test_paper_coupling_is_defined_up_to_its_eta_bound():
    # |f . d_C| / r^2 exactly 1 - 1e-8 is still regular (the bound is
    # strict): unit circle, F = (1, 0, 0), G with d_C[0] = 1 - 1e-8.
    eta = 1.0 - 1e-8
    alpha = np.arccos(eta)
    dut = _PlanarModel(arc_length=alpha)
    X = dut.PoseFromShape(_Y_UNIT)
    X_WE = RigidTransform(X.rotation(), [eta, np.sqrt(1.0 - eta * eta), 0.0])
    J_S = dut.PoseShapeJacobian(_Y_UNIT, X_WE, coupling="paper")
    assert J_S.shape == (6, 7) and np.all(np.isfinite(J_S))
    X_WE = RigidTransform(X.rotation(), [1.0 - 5e-9, 1e-4, 0.0])
    with pytest.raises(SingularBranchError, match="singular"):
        dut.PoseShapeJacobian(_Y_UNIT, X_WE, coupling="paper")


def test_initial_state_reads_f_with_a_non_unit_normal():
    # F 0.5 m above the plane of a circle given with |n| = 3: its distance
    # and its projection are those of the unit normal.
    truth = _PlanarModel()
    X_WE0 = truth.PoseFromShape(_Y_UNIT)
    phis = np.linspace(0.0, 2.0, 52)[1:-1]
    points = np.column_stack([np.cos(phis), np.sin(phis), np.zeros(50)])
    long_n = np.r_[_Y_UNIT[:6], 3.0]
    p_WF = np.array([1.0, 0.0, 0.5])
    dut = ArcShapeModel.FromInitialState(points, long_n, X_WE0, p_WF, tol=0.5)
    np.testing.assert_allclose(dut.p_WF(), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(dut.arc_length(), 2.0, rtol=1e-12)
    with pytest.raises(InfeasibleShapeError, match=r"^F is 0\.5000 m"):
        ArcShapeModel.FromInitialState(points, long_n, X_WE0, p_WF, tol=0.4999)


def test_inputs_may_be_object_arrays():
    # Object arrays of floats (the dtype of mixed float / AutoDiffXd code)
    # give the float results.
    def Obj(a):
        return np.asarray(a, dtype=float).astype(object)

    float_model = _PlanarModel()
    dut = _PlanarModel(p_WF=Obj([1.0, 0.0, 0.0]), R_BE=Obj(np.eye(3)))
    X = float_model.PoseFromShape(_Y_UNIT)
    assert dut.PoseFromShape(Obj(_Y_UNIT)).IsNearlyEqualTo(X, 1e-15)
    np.testing.assert_allclose(
        BodyRotation(Obj(_Y_UNIT), Obj(X.translation())).matrix(),
        BodyRotation(_Y_UNIT, X.translation()).matrix(),
    )
    phis = np.linspace(0.0, 2.0, 52)[1:-1]
    points = np.column_stack([np.cos(phis), np.sin(phis), np.zeros(50)])
    model = ArcShapeModel.FromInitialState(
        Obj(points), Obj(_Y_UNIT), X, Obj([1.0, 0.0, 0.0])
    )
    assert model.direction() == 1
    np.testing.assert_allclose(model.arc_length(), 2.0, rtol=1e-12)


def test_the_default_initial_tolerance_grows_with_the_fitted_radius():
    from drake_shapeservo.control.jacobian.arc_model import (
        InitialStateTolerance,
    )

    def Y(r):
        return np.r_[r, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]

    assert InitialStateTolerance(Y(0.08)) == pytest.approx(0.03)
    assert InitialStateTolerance(Y(0.12)) == pytest.approx(0.03)
    assert InitialStateTolerance(Y(0.205)) == pytest.approx(0.05125)
    # random-100's task 13: F 4.2 cm off a 0.205 m circle is an elastica's
    # clamp, accepted by default; 5.2 cm is refused, with the tolerance.
    r = 0.205
    truth = _PlanarModel(p_WF=[r, 0.0, 0.0], arc_length=2.0 * r)
    y = np.r_[r, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    X_WE0 = truth.PoseFromShape(y)
    phis = np.linspace(0.0, 2.0, 52)[1:-1]
    points = r * np.column_stack([np.cos(phis), np.sin(phis), np.zeros(50)])
    ArcShapeModel.FromInitialState(points, y, X_WE0, [r, 0.0, 0.042])
    with pytest.raises(
        InfeasibleShapeError, match=r"F is 0\.0520 m .*\(tol 0\.05125 m\)"
    ):
        ArcShapeModel.FromInitialState(points, y, X_WE0, [r, 0.0, 0.052])
    with pytest.raises(InfeasibleShapeError, match=r"\(tol 0\.04 m\)"):
        ArcShapeModel.FromInitialState(
            points, y, X_WE0, [r, 0.0, 0.042], tol=0.04
        )


def test_the_initial_tolerance_is_capped_for_a_nearly_straight_rod():
    from drake_shapeservo.control.jacobian.arc_model import (
        InitialStateTolerance,
    )

    # A fitted radius has no bound (a rod near straight): the tolerance
    # stops at 6 cm, so a fit 20 cm off the rod's clamp is still refused.
    r = 2.0
    y = np.r_[r, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    assert InitialStateTolerance(y) == pytest.approx(0.06)
    truth = _PlanarModel(p_WF=[r, 0.0, 0.0], arc_length=0.25 * r)
    X_WE0 = truth.PoseFromShape(y)
    phis = np.linspace(0.0, 0.25, 52)[1:-1]
    points = r * np.column_stack([np.cos(phis), np.sin(phis), np.zeros(50)])
    ArcShapeModel.FromInitialState(points, y, X_WE0, [r, 0.0, 0.059])
    with pytest.raises(InfeasibleShapeError, match=r"\(tol 0\.06 m\)"):
        ArcShapeModel.FromInitialState(points, y, X_WE0, [r, 0.0, 0.2])
