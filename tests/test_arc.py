"""Tests of drake_shapeservo.perception.arc_fit."""

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2, norm

import drake_shapeservo.perception.arc_fit.fit as fit_module
from drake_shapeservo.perception.arc_fit import ArcFit, ArcFitError, FitArc
from drake_shapeservo.perception.arc_fit.circle import (
    Apply,
    CircleState,
    Distances,
    Evaluation,
    Residuals,
)
from drake_shapeservo.perception.arc_fit.ransac import (
    RansacStart,
    RefineOnInliers,
    _CircleDistances,
    _CircumCircles,
)
from drake_shapeservo.perception.arc_fit.refine import (
    NoiseCorrectedTube,
    Refine,
    Refinement,
    Solve,
)
from drake_shapeservo.perception.arc_fit.robust import (
    InlierCut,
    Inliers,
    RobustScale,
    Weights,
)
from drake_shapeservo.perception.arc_fit.start import (
    CentredScatter,
    ClosedFormStart,
    PlaneChecks,
    StartFromCircle,
)


def _Arc(n, sweep_deg, *, radius=0.2, R=None, C=None, sigma=0.0, seed=0):
    rng = np.random.default_rng(seed)
    R = np.eye(3) if R is None else R
    C = np.zeros(3) if C is None else C
    th = np.linspace(0.0, math.radians(sweep_deg), n)
    local = np.stack((radius * np.cos(th), radius * np.sin(th), 0 * th), 1)
    P = local @ R.T + C
    return P + sigma * rng.standard_normal(P.shape), R[:, 2]


def _ReferenceFit(P, x0):
    """Independent orthogonal-distance fit with scipy (test only)."""

    def F(x):
        C, n = x[1:4], x[4:7] / np.linalg.norm(x[4:7])
        W = P - C
        z = W @ n
        rho = np.sqrt(np.einsum("ij,ij->i", W, W) - z * z)
        return np.concatenate((z, rho - x[0]))

    sol = least_squares(F, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return sol.x[0], sol.x[1:4], sol.x[4:7] / np.linalg.norm(sol.x[4:7])


@pytest.mark.parametrize("sweep", [30, 90, 180, 300, 360])
def test_exact_recovery_clean(sweep):
    R = Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_matrix()
    C = np.array([0.1, -0.2, 0.4])
    P, n = _Arc(50, sweep, R=R, C=C)
    dut = FitArc(P, normal_hint=n)
    assert dut.radius == pytest.approx(0.2, abs=1e-10)
    np.testing.assert_allclose(dut.center, C, atol=1e-10)
    np.testing.assert_allclose(dut.normal, n, atol=1e-10)
    np.testing.assert_allclose(dut.y, [0.2, *C, *n], atol=1e-10)
    assert dut.curvature == pytest.approx(5.0, rel=1e-9)
    assert dut.rms_distance < 1e-11
    assert dut.inliers.all() and dut.num_points == 50
    expected_sweep = min(math.radians(sweep), 2 * math.pi * 49 / 50)
    if sweep < 360:
        assert dut.swept_angle == pytest.approx(math.radians(sweep), abs=1e-9)
    else:
        assert dut.swept_angle == pytest.approx(expected_sweep, abs=1e-2)


@settings(max_examples=30, deadline=None)
@given(
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
        lambda q: np.linalg.norm(q) > 0.1
    ),
    center=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    radius=st.floats(0.05, 2.0),
    sweep=st.floats(20.0, 359.0),
    n=st.integers(3, 200),
)
def test_random_poses_clean(quat, center, radius, sweep, n):
    R = Rotation.from_quat(quat).as_matrix()
    C = np.array(center)
    P, nrm = _Arc(n, sweep, radius=radius, R=R, C=C)
    dut = FitArc(P, normal_hint=nrm)
    assert dut.radius == pytest.approx(radius, rel=1e-7)
    np.testing.assert_allclose(dut.center, C, atol=1e-7 * (1 + radius))
    np.testing.assert_allclose(dut.normal, nrm, atol=1e-7)


@pytest.mark.parametrize("sweep", [60, 180])
def test_noisy_matches_reference_solver(sweep):
    R = Rotation.from_euler("zyx", [0.7, 0.2, -0.4]).as_matrix()
    P, n = _Arc(300, sweep, R=R, C=np.array([0.3, 0.1, 0.5]), sigma=0.002)
    dut = FitArc(P, normal_hint=n)
    r, C, nrm = _ReferenceFit(P, np.array([0.21, 0.3, 0.1, 0.5, *n]))
    assert dut.radius == pytest.approx(r, abs=1e-8)
    np.testing.assert_allclose(dut.center, C, atol=1e-8)
    # The plane tilt about the chord is the flattest direction of the cost.
    np.testing.assert_allclose(dut.normal, nrm * np.sign(nrm @ n), atol=1e-6)
    # Statistics reported as documented.
    S = P - dut.center
    f1 = S @ dut.normal
    f2 = np.sum(S * S, 1) - dut.radius**2
    e = f1**2 + f2**2
    assert dut.residual_mean == pytest.approx(e.mean(), rel=1e-9)
    assert dut.residual_variance == pytest.approx(e.var(), rel=1e-9)
    rho = np.sqrt(np.sum(S * S, 1) - f1**2)
    rms = math.sqrt(np.mean(f1**2 + (rho - dut.radius) ** 2))
    assert dut.rms_distance == pytest.approx(rms, rel=1e-9)


def test_noise_statistics():
    # Orthogonal residuals have 2 of 3 noise components: rms ~ sigma sqrt(2).
    sigma = 0.001
    errs, stds, rms = [], [], []
    for seed in range(40):
        P, n = _Arc(400, 120, sigma=sigma, seed=seed)
        dut = FitArc(P, normal_hint=n)
        errs.append(dut.curvature - 5.0)
        stds.append(dut.curvature_std)
        rms.append(dut.rms_distance)
    assert np.mean(rms) == pytest.approx(sigma * math.sqrt(2), rel=0.03)
    # The Gauss-Newton curvature std predicts the Monte-Carlo scatter.
    assert np.std(errs) == pytest.approx(np.mean(stds), rel=0.35)
    assert abs(np.mean(errs)) < 3 * np.mean(stds) / math.sqrt(40)


def test_errors():
    P, _ = _Arc(20, 90)
    with pytest.raises(ArcFitError, match="at least 3 finite points"):
        FitArc(P[:2])
    bad = P.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ArcFitError, match="non-finite"):
        FitArc(bad)
    with pytest.raises(ArcFitError, match="shape"):
        FitArc(P[:, :2])
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(ArcFitError, match="straight line"):
        FitArc(line)
    with pytest.raises(ArcFitError, match="coincide"):
        FitArc(np.ones((5, 3)))
    with pytest.raises(ArcFitError, match="tube fit needs at least 6"):
        FitArc(P[:5], tube_radius=0.01)
    with pytest.raises(ArcFitError, match="loss"):
        FitArc(P, loss="l1")
    # A tube fatter than the arc: a radius check, no convergence, or a
    # degenerate optimum (points on the inner equator of a wider torus).
    with pytest.raises(
        ArcFitError, match="tube radius|did not converge|degenerate"
    ):
        FitArc(P, tube_radius=0.5)


def test_too_straight():
    # 1 m of rod with radius 1 km: sagitta 0.125 mm, under 2 mm noise.
    rng = np.random.default_rng(1)

    def Rod(radius):
        th = np.linspace(-0.5, 0.5, 200) / radius
        P = radius * np.stack((np.sin(th), 1 - np.cos(th), 0 * th), 1)
        return P + 0.002 * rng.standard_normal(P.shape)

    with pytest.raises(ArcFitError, match="too straight"):
        FitArc(Rod(1000.0))
    # Bent to r = 1 m (sagitta 3 cm) it is fine.
    dut = FitArc(Rod(1.0))
    assert dut.radius == pytest.approx(1.0, rel=0.05)
    assert dut.curvature > 5 * dut.curvature_std


def _StraightishRod(radius, seed=1):
    """1 m of rod of the given radius, 200 points, 2 mm noise."""
    rng = np.random.default_rng(seed)
    th = np.linspace(-0.5, 0.5, 200) / radius
    P = radius * np.stack((np.sin(th), 1 - np.cos(th), 0 * th), 1)
    return P + 0.002 * rng.standard_normal(P.shape)


def _CurvatureSnr(P):
    """|k| / sigma_k of the fit, with the straightness test off."""
    fit = FitArc(P, min_curvature_snr=0.0)
    return abs(fit.curvature) / fit.curvature_std


# The default straightness threshold (FitArc's min_curvature_snr).
_SNR_THRESHOLD = 5.0


def test_straightness_threshold_boundary():
    # Clouds just on either side of the default threshold: a curvature
    # 0.6x and 1.6x its required multiple of sigma_k. Any change of the
    # threshold by a factor of 1.7 or more, either way, fails here.
    below = _StraightishRod(85.0)
    above = _StraightishRod(34.0)
    snr_below, snr_above = _CurvatureSnr(below), _CurvatureSnr(above)
    assert 0.55 * _SNR_THRESHOLD < snr_below < 0.65 * _SNR_THRESHOLD
    assert 1.55 * _SNR_THRESHOLD < snr_above < 1.65 * _SNR_THRESHOLD
    with pytest.raises(ArcFitError, match="too straight.*required 5 sigma"):
        FitArc(below)
    dut = FitArc(above)
    assert dut.curvature / dut.curvature_std == pytest.approx(snr_above)
    assert dut.radius == pytest.approx(34.0, rel=0.2)
    # An explicit threshold moves the boundary accordingly.
    FitArc(below, min_curvature_snr=0.5 * snr_below)
    with pytest.raises(ArcFitError, match="too straight"):
        FitArc(above, min_curvature_snr=1.2 * snr_above)


def test_frozen():
    P, _ = _Arc(20, 90)
    dut = FitArc(P)
    assert isinstance(dut, ArcFit)
    with pytest.raises(dataclasses.FrozenInstanceError):
        dut.radius = 1.0
    with pytest.raises(ValueError):
        dut.center[0] = 1.0


def _TubeSurface(rng, n, sweep_deg, rho, sigma, cam):
    out = []
    while sum(len(o) for o in out) < n:
        th = rng.uniform(0, math.radians(sweep_deg), 2 * n)
        ph = rng.uniform(0, 2 * math.pi, 2 * n)
        radial = np.stack((np.cos(th), np.sin(th), 0 * th), 1)
        nu = np.cos(ph)[:, None] * radial + np.sin(ph)[:, None] * [0, 0, 1.0]
        out.append((0.2 * radial + rho * nu)[nu @ cam > 0])
    P = np.concatenate(out)[:n]
    return P + sigma * rng.standard_normal(P.shape)


@pytest.mark.parametrize("cam", [[0.0, 0.0, 1.0], [0.3, 0.2, 1.0]])
def test_tube_correction_removes_bias(cam):
    cam = np.array(cam) / np.linalg.norm(cam)
    rng = np.random.default_rng(2)
    P = _TubeSurface(rng, 3000, 180, 0.01, 0.0002, cam)
    plain = FitArc(P)
    dut = FitArc(P, tube_radius=0.01, normal_hint=[0, 0, 1])
    # The plain fit sits on the visible surface, millimetres off.
    assert np.linalg.norm(plain.center) > 2e-3
    np.testing.assert_allclose(dut.center, 0.0, atol=2e-4)
    assert dut.radius == pytest.approx(0.2, abs=2e-4)
    np.testing.assert_allclose(dut.normal, [0, 0, 1], atol=2e-3)
    assert dut.rms_distance == pytest.approx(0.0002 * 1.0, rel=0.3)
    # Clean surface points: exact.
    P0 = _TubeSurface(rng, 500, 120, 0.01, 0.0, cam)
    dut0 = FitArc(P0, tube_radius=0.01)
    np.testing.assert_allclose(dut0.center, 0.0, atol=1e-9)
    assert dut0.radius == pytest.approx(0.2, abs=1e-9)


def test_tube_noise_correction():
    # One side of a 1 cm rod with 2 mm noise: the plain tube fit is biased
    # towards the camera by ~(4 / pi) sigma^2 / (2 rho) = 0.25 mm.
    rho, sigma = 0.01, 0.002
    cam = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    plain, dut = [], []
    for _ in range(40):
        P = _TubeSurface(rng, 2000, 180, rho, sigma, cam)
        plain.append(FitArc(P, tube_radius=rho).center)
        dut.append(FitArc(P, tube_radius=rho, noise_correction=True).center)
    plain, dut = np.array(plain), np.array(dut)
    se = np.std(plain @ cam) / math.sqrt(40)  # ~0.025 mm
    expected = 4 / math.pi * sigma**2 / (2 * rho)
    assert plain.mean(0) @ cam == pytest.approx(expected, abs=4 * se)
    assert abs(dut.mean(0) @ cam) < 3 * se
    # Without a tube the option does nothing.
    P, _ = _Arc(100, 90, sigma=0.001)
    np.testing.assert_array_equal(
        FitArc(P, noise_correction=True).center, FitArc(P).center
    )


def _WithOutliers(seed, frac=0.2, n=1000):
    rng = np.random.default_rng(seed)
    P, n_ = _Arc(int(n * (1 - frac)), 150, sigma=0.001, seed=seed)
    lo, hi = P.min(0) - 0.05, P.max(0) + 0.05
    Q = rng.uniform(lo, hi, (int(n * frac), 3))
    return np.concatenate((P, Q)), int(n * (1 - frac)), n_


def test_robust_options():
    P, n_in, n = _WithOutliers(3)
    plain = FitArc(P[:n_in], normal_hint=n)
    for kw in (dict(ransac=True, seed=4), dict(loss="cauchy")):
        dut = FitArc(P, normal_hint=n, **kw)
        assert dut.radius == pytest.approx(0.2, abs=1e-3), kw
        np.testing.assert_allclose(dut.center, 0.0, atol=1.5e-3)
        assert dut.inliers[:n_in].mean() > 0.97
        assert dut.inliers[n_in:].mean() < 0.1
    # RANSAC then least squares on the inliers equals the clean fit closely.
    dut = FitArc(P, ransac=True, seed=4, normal_hint=n)
    assert dut.radius == pytest.approx(plain.radius, abs=3e-4)
    # Seeded RANSAC is reproducible.
    again = FitArc(P, ransac=True, seed=4, normal_hint=n)
    np.testing.assert_array_equal(dut.center, again.center)
    # Huber: bounded influence, better than least squares here.
    ls = FitArc(P)
    hub = FitArc(P, loss="huber")
    assert abs(hub.radius - 0.2) < abs(ls.radius - 0.2)


def test_warm_start_and_normal_sign():
    P, n = _Arc(200, 120, sigma=0.001, seed=5)
    first = FitArc(P, normal_hint=-n)
    np.testing.assert_allclose(first.normal @ -n, 1.0, atol=1e-4)
    second = FitArc(P, normal_hint=n)
    np.testing.assert_allclose(second.normal, -first.normal, atol=1e-12)
    np.testing.assert_allclose(second.center, first.center, atol=1e-12)
    # Warm start from a slightly moved rod: same answer as a cold start,
    # normal continuous with the initial fit.
    R = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix()
    P2 = P @ R.T + [0.003, 0.0, -0.002]
    cold = FitArc(P2, normal_hint=first.normal)
    dut = FitArc(P2, initial=first)
    assert dut.normal @ first.normal > 0.99
    assert dut.radius == pytest.approx(cold.radius, rel=1e-9)
    np.testing.assert_allclose(dut.center, cold.center, atol=1e-9)
    assert dut.iterations <= cold.iterations + 1


def test_tube_fit_of_a_straight_rod_is_refused():
    # A straight tube admits a spurious huge circle running beside it at
    # distance rho; the sagitta test must reject it.
    rng = np.random.default_rng(0)
    s = np.linspace(0, 0.5, 400)[:, None]
    line = np.array([-0.4, 0.3, 0.0]) + s * [1.0, 0.0, 0.0]
    line = line + 1e-3 * rng.standard_normal(line.shape)
    with pytest.raises(ArcFitError, match="too straight"):
        FitArc(line, tube_radius=0.01)


# --- The pieces: RANSAC's circles and distances, the tube's noise radius ---


def _NearestOnCircle(p, center, radius, normal):
    """Nearest point of a circle to p, by projection (test only)."""
    u = p - center
    u = u - (u @ normal) * normal
    return center + radius * u / np.linalg.norm(u)


def test_circum_circles_pass_through_their_triples():
    rng = np.random.default_rng(7)
    A, B, C = (rng.uniform(-1.0, 1.0, (20, 3)) for _ in range(3))
    centers, radii, normals, valid = _CircumCircles(A, B, C)
    assert valid.all()
    for X in (A, B, C):
        np.testing.assert_allclose(
            np.linalg.norm(X - centers, axis=1), radii, rtol=1e-9
        )
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    for X in (B - A, C - A, centers - A):
        np.testing.assert_allclose(
            np.einsum("ij,ij->i", X, normals), 0.0, atol=1e-9
        )


def test_circum_circle_validity_is_scale_invariant():
    # Triples bent by sin(angle at A) ~ 1e-5 are valid and by ~ 1e-7
    # invalid (relative tolerance 1e-12 on sin^2), in metres, microns or
    # kilometres alike; coincident points are never a circle.
    A = np.zeros((2, 3))
    B = np.array([[1.0, 0.0, 0.0]] * 2)
    C = np.array([[2.0, 2e-5, 0.0], [2.0, 2e-7, 0.0]])
    for scale in (1.0, 1e-4, 1e3):
        *_, valid = _CircumCircles(scale * A, scale * B, scale * C)
        np.testing.assert_array_equal(valid, [True, False])
    *_, valid = _CircumCircles(
        np.ones((1, 3)), np.ones((1, 3)), np.ones((1, 3))
    )
    assert not valid[0]


def test_circle_distances_are_orthogonal_distances():
    rng = np.random.default_rng(8)
    centers = rng.uniform(-0.5, 0.5, (4, 3))
    radii = rng.uniform(0.1, 0.4, 4)
    normals = rng.standard_normal((4, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    P = rng.uniform(-1.0, 1.0, (30, 3))
    d = _CircleDistances(P, centers, radii, normals)
    expected = [
        [np.linalg.norm(p - _NearestOnCircle(p, c, r, n)) for p in P]
        for c, r, n in zip(centers, radii, normals, strict=True)
    ]
    np.testing.assert_allclose(d, expected, rtol=1e-9)


def test_ransac_start_recovers_a_clean_circle():
    R = Rotation.from_euler("xyz", [0.4, 0.3, -0.8]).as_matrix()
    C = np.array([0.2, -0.1, 0.3])
    P, n = _Arc(40, 100, radius=0.15, R=R, C=C)
    origin = P.mean(axis=0)
    state = RansacStart((P - origin).T, np.random.default_rng(1), 20, 0.0)
    np.testing.assert_allclose(state.Center() + origin, C, atol=1e-9)
    assert 1.0 / state.k == pytest.approx(0.15, rel=1e-9)
    assert abs(state.Normal() @ n) == pytest.approx(1.0, abs=1e-9)


def _Refinement(res, weights):
    return Refinement(
        state=None, iterations=1, H=np.eye(6), weights=weights, residuals=res
    )


def test_noise_corrected_tube_radius():
    # sqrt(rho^2 + s^2), s^2 = sum(w e^2) / (sum(w) - 6): the residual
    # variance with the 6 circle parameters removed.
    rng = np.random.default_rng(9)
    res = 0.002 * rng.standard_normal((1, 50))
    w = rng.uniform(0.2, 1.0, 50)
    s2 = float(np.sum(res**2)) / (50 - 6)
    s2_w = float(w @ res[0] ** 2) / (w.sum() - 6)
    got = NoiseCorrectedTube(_Refinement(res, None), 0.01)
    assert got == pytest.approx(math.sqrt(0.01**2 + s2), rel=1e-12)
    got_w = NoiseCorrectedTube(_Refinement(res, w), 0.01)
    assert got_w == pytest.approx(math.sqrt(0.01**2 + s2_w), rel=1e-12)
    # No redundancy (6 residuals for 6 parameters): no noise estimate.
    assert NoiseCorrectedTube(_Refinement(res[:, :6], None), 0.01) is None
    assert NoiseCorrectedTube(_Refinement(res[:, :7], None), 0.01) > 0.01


def test_noise_correction_counts_both_stages_iterations():
    rng = np.random.default_rng(4)
    P = _TubeSurface(rng, 500, 180, 0.01, 0.002, np.array([0.0, 0.0, 1.0]))
    plain = FitArc(P, tube_radius=0.01)
    dut = FitArc(P, tube_radius=0.01, noise_correction=True)
    # The corrected stage starts from the plain fit and takes >= 1 step.
    assert dut.iterations >= plain.iterations + 1


def _RandomCircleState(seed, k):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.uniform(-2.0, 2.0, 3)).as_matrix()
    return CircleState(p0=rng.uniform(-0.1, 0.1, 3), R=R, k=k)


@pytest.mark.parametrize("k", [4.0, -2.5, 0.0])
@pytest.mark.parametrize("tube", [0.0, 0.01])
def test_residual_jacobian_matches_finite_differences(k, tube):
    # Jacobian w.r.t. the increments of Apply, by central differences.
    state = _RandomCircleState(10, k)
    rng = np.random.default_rng(11)
    PT = state.p0[:, None] + state.R @ rng.uniform(-0.2, 0.2, (3, 15))
    res, J = Residuals(state, PT, tube, True)
    assert res.shape == ((1, 15) if tube > 0.0 else (2, 15))
    assert J.shape == (6, res.size)
    h = 1e-6
    for i in range(6):
        step = h * np.eye(6)[i]
        plus, _ = Residuals(Apply(state, step), PT, tube, False)
        minus, _ = Residuals(Apply(state, -step), PT, tube, False)
        np.testing.assert_allclose(
            J[i], (plus - minus).ravel() / (2 * h), atol=1e-7, err_msg=i
        )
    assert Residuals(state, PT, tube, False)[1] is None


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("tube", [0.0, 0.01])
def test_normal_equations_are_those_of_the_jacobian(tube, weighted):
    # Evaluation.NormalEquations builds J with rows rescaled by signs and
    # powers of two and undoes it on H: it must equal J^T W J and J^T W r
    # of the Jacobian checked against finite differences above.
    state = _RandomCircleState(14, 3.0)
    rng = np.random.default_rng(15)
    PT = state.p0[:, None] + state.R @ rng.uniform(-0.2, 0.2, (3, 40))
    w = rng.uniform(0.1, 1.0, 40) if weighted else None
    res, J = Residuals(state, PT, tube, True)
    Jw = J if w is None else J * np.tile(w, res.shape[0])
    H, grad = Evaluation(state, PT, tube).NormalEquations(w)
    np.testing.assert_allclose(H, Jw @ J.T, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(grad, Jw @ res.ravel(), rtol=1e-12, atol=1e-14)
    assert Evaluation(state, PT, tube).cost == pytest.approx(
        float(res.ravel() @ res.ravel()), rel=1e-14
    )


def test_apply_turns_the_frame_by_the_exact_rotation():
    # Large increments too: P0 moves along the old m and n, R turns by
    # exp([R w]x), k changes by dk.
    state = _RandomCircleState(16, 2.0)
    delta = np.array([0.03, -0.02, 0.7, -1.1, 0.4, 0.5])
    new = Apply(state, delta)
    R = state.R
    np.testing.assert_allclose(
        new.p0, state.p0 + 0.03 * R[:, 1] - 0.02 * R[:, 2], atol=1e-15
    )
    turn = Rotation.from_rotvec(R @ delta[2:5]).as_matrix()
    np.testing.assert_allclose(new.R, turn @ R, atol=1e-14)
    assert new.k == 2.5
    tiny = Apply(state, np.r_[0.0, 0.0, 1e-13, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(tiny.R, R, atol=1e-12)


def test_solve_is_numpys_and_raises_on_a_singular_matrix():
    rng = np.random.default_rng(17)
    J = rng.standard_normal((6, 30))
    H, g = J @ J.T, rng.standard_normal(6)
    np.testing.assert_array_equal(Solve(H, g), np.linalg.solve(H, g))
    with pytest.raises(np.linalg.LinAlgError):
        Solve(np.diag([1.0, 2.0, 0.0, 1.0, 1.0, 1.0]), g)


def test_refine_builds_each_iterates_jacobian_once(monkeypatch):
    # Each iterate's residuals come from the trial step that reached it and
    # its Jacobian is built once, for its normal equations: no rebuild
    # after an accepted or extrapolated step, none for rejected trials.
    P, _ = _Arc(200, 30, sigma=0.002, seed=1)
    PT, length_scale, start = _CentredProblem(P)
    built = []
    scaled = Evaluation._ScaledJacobian

    def Counting(self):
        built.append(self)
        return scaled(self)

    monkeypatch.setattr(Evaluation, "_ScaledJacobian", Counting)
    fit = Refine(start, PT, 0.0, "linear", length_scale, 100)
    assert fit.iterations >= 3
    assert len(built) == len({id(ev) for ev in built})
    assert len(built) <= fit.iterations + 1


def test_residuals_are_signed_distances():
    # Plain: (z, e) with e = +-(rho - r); tube: dist - rho.
    state = _RandomCircleState(12, 5.0)
    center, normal = state.Center(), state.Normal()
    rng = np.random.default_rng(13)
    PT = center[:, None] + rng.uniform(-0.4, 0.4, (3, 20))
    W = PT - center[:, None]
    z = normal @ W
    rho = np.sqrt(np.sum(W * W, axis=0) - z * z)
    res, _ = Residuals(state, PT, 0.0, False)
    np.testing.assert_allclose(np.abs(res[0]), np.abs(z), atol=1e-12)
    np.testing.assert_allclose(np.abs(res[1]), np.abs(rho - 0.2), atol=1e-12)
    dist = np.hypot(z, rho - 0.2)
    np.testing.assert_allclose(Distances(res), dist, atol=1e-12)
    tube, _ = Residuals(state, PT, 0.01, False)
    np.testing.assert_allclose(tube[0], dist - 0.01, atol=1e-12)
    np.testing.assert_allclose(Distances(tube), np.abs(dist - 0.01))


def test_distances_of_one_and_two_component_residuals():
    np.testing.assert_array_equal(Distances(np.array([[-3.0, 4.0]])), [3, 4])
    np.testing.assert_array_equal(Distances(np.array([[3.0], [-4.0]])), [5])


def test_robust_scale_is_sigma_for_gaussian_residuals():
    # Scalar residuals: 1.4826 median |e| (the normal MAD); two Gaussian
    # components: sqrt(median(d^2) / median(chi^2_2)).
    rng = np.random.default_rng(14)
    sigma = 0.003
    one = sigma * rng.standard_normal((1, 200_000))
    two = sigma * rng.standard_normal((2, 200_000))
    assert RobustScale(one) == pytest.approx(sigma, rel=0.01)
    assert RobustScale(two) == pytest.approx(sigma, rel=0.01)
    e = np.array([[-1.0, 3.0, 2.0]])
    assert RobustScale(e) == pytest.approx(2.0 / norm.ppf(0.75), rel=1e-4)
    pair = np.array([[3.0, 0.0, 1.0], [4.0, 1.0, 0.0]])  # d^2: 25, 1, 1
    assert RobustScale(pair) == pytest.approx(1.0 / math.sqrt(chi2(2).median()))


def test_inlier_cut_is_the_3_sigma_quantile():
    # 99.73 % of a scalar normal residual, of a 2-component one's norm.
    assert InlierCut(0.01) == pytest.approx(norm.ppf(1 - 0.0027 / 2), abs=1e-4)
    assert InlierCut(0.0) == pytest.approx(chi2(2).ppf(0.9973) ** 0.5)
    # On the cut-off itself a point is an inlier.
    res = np.array([[3.0, 3.0], [4.0, 4.1]])
    np.testing.assert_array_equal(Inliers(res, 0.0, 5.0), [True, False])
    res1 = np.array([[-2.0, 2.5, 0.5]])
    np.testing.assert_array_equal(Inliers(res1, 0.01, 2.0), [True, False, True])
    # Default: InlierCut robust scales.
    d = Inliers(res1, 0.01)
    np.testing.assert_array_equal(d, np.abs(res1[0]) <= 3.0 * RobustScale(res1))


def _CheckStartState(state, center, radius, normal):
    np.testing.assert_allclose(state.R.T @ state.R, np.eye(3), atol=1e-12)
    assert np.linalg.det(state.R) == pytest.approx(1.0)
    np.testing.assert_allclose(state.Normal(), normal, atol=1e-12)
    np.testing.assert_allclose(state.Center(), center, atol=1e-12)
    assert state.k == pytest.approx(1.0 / radius)


def test_start_from_circle_starts_nearest_the_centroid():
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    center = np.array([0.3, -0.1, 0.2])
    # Points (here: centroid at the origin, first point elsewhere).
    PT = np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]]).T
    # A non-unit normal is normalised.
    state = StartFromCircle(PT, center, 0.5, 3.0 * n)
    _CheckStartState(state, center, 0.5, n)
    v = -center - (-center @ n) * n
    np.testing.assert_allclose(
        state.p0, center + 0.5 * v / np.linalg.norm(v), atol=1e-12
    )


def test_start_from_circle_with_the_centroid_at_the_centre():
    # Within 1e-12 r of the centre (a full circle) the direction to the
    # centroid is noise: P0 is taken towards the first point instead.
    r, n = 100.0, np.array([0.0, 0.0, 1.0])
    PT = np.array([[0.0, 5.0, 0.0], [3.0, 0.0, 0.0], [7.0, 0.0, 0.0]]).T
    center = np.array([1e-12, 0.0, 0.0])
    state = StartFromCircle(PT, center, r, n)
    _CheckStartState(state, center, r, n)
    np.testing.assert_allclose(state.p0, center + [0.0, r, 0.0], atol=1e-9)
    # The first point on the axis too: any in-plane direction will do.
    for normal in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]):
        normal = np.array(normal)
        state = StartFromCircle(np.zeros((3, 2)), np.zeros(3), r, normal)
        _CheckStartState(state, np.zeros(3), r, normal)
        assert abs(state.p0 @ normal) < 1e-12
        assert np.linalg.norm(state.p0) == pytest.approx(r)


def test_irls_weights_of_each_loss():
    # Distances 0.5, 2 and 10 noise scales (scale 0.1 m).
    res = 0.1 * np.array([[0.5, 2.0, 0.0], [0.0, 0.0, 10.0]])
    x = np.array([0.5, 2.0, 10.0])
    assert Weights(res, "linear", 0.1) is None
    np.testing.assert_allclose(
        Weights(res, "huber", 0.1), np.minimum(1.0, 1.345 / x)
    )
    np.testing.assert_allclose(
        Weights(res, "cauchy", 0.1), 1.0 / (1.0 + (x / 2.3849) ** 2)
    )


@pytest.mark.parametrize("sweep", [40, 180, 360])
def test_closed_form_start_is_exact_on_clean_points(sweep):
    # Taubin's circle needs no iteration on noise-free points.
    R = Rotation.from_euler("xyz", [0.2, -0.7, 0.5]).as_matrix()
    C = np.array([0.3, 0.2, -0.1])
    P, n = _Arc(30, sweep, radius=0.25, R=R, C=C)
    PT, origin, evals, evecs = CentredScatter(P)
    state = ClosedFormStart(PT, evals, evecs)
    _CheckStartState(state, C - origin, 0.25, n * np.sign(state.Normal() @ n))
    res, _ = Residuals(state, PT, 0.0, False)
    assert np.abs(res).max() < 1e-12


def test_closed_form_start_of_a_circle_centred_on_the_centroid():
    # Four points of the unit circle: the algebraic circle is centred
    # exactly on the centroid, so the direction to P0 is a default one.
    P = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]) + 0.5
    PT, origin, evals, evecs = CentredScatter(P)
    state = ClosedFormStart(PT, evals, evecs)
    _CheckStartState(
        state, np.zeros(3), 1.0, [0.0, 0.0, np.sign(state.R[2, 2])]
    )
    assert np.linalg.norm(state.p0) == pytest.approx(1.0)


def test_plane_checks_are_relative_to_the_spread():
    # Collinear when the spread off the line is under 1e-6 of that along
    # it (sqrt of the eigenvalue ratio), at any scale.
    for scale in (1e-6, 1.0, 1e6):
        PlaneChecks(scale * np.array([0.0, 1e-8, 1.0]))  # ratio 1e-4
        PlaneChecks(scale * np.array([0.0, 1.21e-12, 1.0]))  # 1.1e-6
        with pytest.raises(ArcFitError, match="straight line"):
            PlaneChecks(scale * np.array([0.0, 0.81e-12, 1.0]))  # 0.9e-6
    PlaneChecks(np.array([0.0, 1e-12, 1.0]))  # exactly 1e-6: not collinear
    with pytest.raises(
        ArcFitError,
        match=r"^FitArc: the points lie on a straight line; a straight rod "
        r"has no arc \(radius unobservable\)\. Treat the rod as straight "
        r"upstream\.$",
    ):
        PlaneChecks(np.array([0.0, 0.0, 1.0]))
    with pytest.raises(
        ArcFitError,
        match=r"^FitArc: all points coincide; an arc needs points spread "
        r"along the rod\.$",
    ):
        PlaneChecks(np.zeros(3))


def _ArcAfterOutliers(n_out, n_in, seed):
    """n_out uniform outliers first, then n_in clean points of the
    r = 0.2 arc about the origin in z = 0, as columns (3, N)."""
    rng = np.random.default_rng(seed)
    P, _ = _Arc(n_in, 150)
    Q = rng.uniform(P.min(0) - 0.05, P.max(0) + 0.05, (n_out, 3))
    return np.concatenate((Q, P)).T


@pytest.mark.parametrize(("n_out", "n_in"), [(40, 60), (1200, 1800)])
def test_ransac_start_keeps_the_least_median_circle(n_out, n_in):
    # With 60 % clean points the exact circle has a zero median distance:
    # LMedS must keep it, whether all points are scored or (above 1000)
    # a random subset, and whatever the first points are.
    PT = _ArcAfterOutliers(n_out, n_in, seed=15)
    state = RansacStart(PT, np.random.default_rng(16), 200, 0.0)
    np.testing.assert_allclose(state.Center(), 0.0, atol=1e-9)
    assert 1.0 / abs(state.k) == pytest.approx(0.2, rel=1e-9)
    assert abs(state.Normal()[2]) == pytest.approx(1.0)


def test_ransac_start_samples_every_point():
    # Three points: only the triple of all three is a circle.
    PT = np.array([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [-0.2, 0.0, 0.0]]).T
    state = RansacStart(PT, np.random.default_rng(0), 50, 0.0)
    np.testing.assert_allclose(state.Center(), 0.0, atol=1e-12)
    assert 1.0 / abs(state.k) == pytest.approx(0.2)


def test_ransac_start_refuses_nearly_collinear_points():
    # Bent by 1e-9 m over 1 m: every triple is within the tolerance.
    t = np.linspace(0.0, 1.0, 30)
    PT = np.stack((t, 1e-9 * t * t, 0 * t))
    with pytest.raises(ArcFitError, match="RANSAC found no non-collinear"):
        RansacStart(PT, np.random.default_rng(0), 100, 0.0)


def test_ransac_with_a_threshold_that_admits_every_point():
    # Every point within 1 m: one least-squares refinement from the RANSAC
    # start on all points, i.e. the plain fit, in that one stage's
    # iterations.
    P, n = _Arc(80, 120, sigma=0.002, seed=17)
    dut = FitArc(P, ransac=True, seed=3, inlier_threshold=1.0, normal_hint=n)
    plain = FitArc(P, normal_hint=n)
    assert dut.inliers.all()
    assert dut.radius == pytest.approx(plain.radius, abs=1e-9)
    np.testing.assert_allclose(dut.center, plain.center, atol=1e-9)
    PT, _, evals, _ = CentredScatter(P)
    start = RansacStart(PT, np.random.default_rng(3), 300, 0.0)
    L = math.sqrt(float(evals.sum()) / P.shape[0])
    assert dut.iterations == Refine(start, PT, 0.0, "linear", L, 100).iterations


def test_ransac_fixed_inlier_threshold_is_applied():
    P, n = _Arc(300, 150, sigma=0.002, seed=18)
    dut = FitArc(P, ransac=True, seed=5, inlier_threshold=0.003)
    dist = [
        np.linalg.norm(
            p - _NearestOnCircle(p, dut.center, dut.radius, dut.normal)
        )
        for p in P
    ]
    np.testing.assert_array_equal(dut.inliers, np.array(dist) <= 0.003 + 1e-9)
    assert 0.3 < dut.inliers.mean() < 0.9


def test_refine_on_inliers_needs_four():
    # Exactly 4 points on the circle (the others 5 cm off): refined; 3: no
    # dominant arc.
    P, _ = _Arc(4, 90)
    far = 0.25 * np.array([[1.0, 1.0, 0.1], [-1, 1, 0.1], [1, -1, 0.1]])
    state = StartFromCircle(np.zeros((3, 1)), np.zeros(3), 0.2, np.eye(3)[2])
    for n_on, ok in ((4, True), (3, False)):
        PT = np.concatenate((P[:n_on], far)).T
        args = (state, PT, 0.0, "linear", 0.2, 100, 1e-6)
        if ok:
            fit, inliers = RefineOnInliers(*args)
            np.testing.assert_array_equal(inliers, [True] * 4 + [False] * 3)
            assert 1.0 / fit.state.k == pytest.approx(0.2)
        else:
            with pytest.raises(ArcFitError, match="fewer than 4 inliers"):
                RefineOnInliers(*args)


def test_ransac_tube_fit_recovers_the_centreline():
    rng = np.random.default_rng(19)
    cam = np.array([0.0, 0.0, 1.0])
    P = _TubeSurface(rng, 800, 150, 0.01, 0.0003, cam)
    Q = rng.uniform(P.min(0) - 0.03, P.max(0) + 0.03, (150, 3))
    dut = FitArc(np.concatenate((P, Q)), tube_radius=0.01, ransac=True, seed=2)
    np.testing.assert_allclose(dut.center, 0.0, atol=5e-4)
    assert dut.radius == pytest.approx(0.2, abs=5e-4)
    assert dut.inliers[:800].mean() > 0.95 and dut.inliers[800:].mean() < 0.2


def test_ransac_start_on_a_full_circle():
    # The centroid is the centre: P0 is placed towards the first point.
    P, _ = _Arc(13, 360)
    state = RansacStart(P[:12].T, np.random.default_rng(2), 30, 0.0)
    np.testing.assert_allclose(state.Center(), 0.0, atol=1e-12)
    np.testing.assert_allclose(state.p0, P[0], atol=1e-12)


def test_ransac_iterations_are_the_total_over_the_rounds(monkeypatch):
    from drake_shapeservo.perception.arc_fit import ransac

    counts = []

    def CountingRefine(*args):
        fit = Refine(*args)
        counts.append(fit.iterations)
        return fit

    monkeypatch.setattr(ransac, "Refine", CountingRefine)
    PT = _ArcAfterOutliers(100, 300, seed=20)
    PT[:, 100:] += 0.001 * np.random.default_rng(21).standard_normal((3, 300))
    # A start 3 mm off: the inliers change after the first refinement.
    start = StartFromCircle(PT, np.array([0.003, 0.0, 0.0]), 0.2, np.eye(3)[2])
    fit, _ = RefineOnInliers(start, PT, 0.0, "linear", 0.2, 100, None)
    assert len(counts) >= 2
    assert fit.iterations == sum(counts)


def test_refine_from_a_far_start_takes_damped_steps_to_the_same_fit(
    monkeypatch,
):
    # A start with 20 times the curvature makes the Gauss-Newton step
    # increase the cost: Refine damps it (Levenberg-Marquardt) and still
    # reaches the least-squares circle of scipy's independent fit.
    import drake_shapeservo.perception.arc_fit.refine as refine

    P, _ = _Arc(60, 90, sigma=0.002)
    PT, origin, evals, evecs = CentredScatter(P)
    length_scale = math.sqrt(float(evals.sum()) / 60)
    good = ClosedFormStart(PT, evals, evecs)
    far = CircleState(p0=good.p0, R=good.R, k=20.0 * good.k)
    lams = []
    try_step = refine._TryStep

    def Recording(*args):
        step = try_step(*args)
        lams.append(step.lam)
        return step

    monkeypatch.setattr(refine, "_TryStep", Recording)
    fit = Refine(far, PT, 0.0, "linear", length_scale, 100)
    assert max(lams) > 0.0  # the damped branch was taken
    r, center, normal = _ReferenceFit(
        PT.T, np.r_[1.0 / abs(good.k), good.Center(), good.Normal()]
    )
    assert 1.0 / abs(fit.state.k) == pytest.approx(r, abs=1e-7)
    np.testing.assert_allclose(fit.state.Center(), center, atol=1e-7)
    assert abs(fit.state.Normal() @ normal) == pytest.approx(1.0, abs=1e-12)


def _CentredProblem(P):
    PT, _, evals, evecs = CentredScatter(P)
    length_scale = math.sqrt(float(evals.sum()) / P.shape[0])
    return PT, length_scale, ClosedFormStart(PT, evals, evecs)


def test_refine_counts_its_iterations_and_honours_the_cap():
    # From the exact circle of clean points: one iteration (its step is
    # zero). A noisy short arc needs n: max_iterations = n is enough,
    # n - 1 is not.
    P, _ = _Arc(50, 90)
    PT, length_scale, start = _CentredProblem(P)
    assert Refine(start, PT, 0.0, "linear", length_scale, 100).iterations == 1
    P, _ = _Arc(200, 30, sigma=0.002, seed=1)
    PT, length_scale, start = _CentredProblem(P)
    n = Refine(start, PT, 0.0, "linear", length_scale, 100).iterations
    assert n >= 3
    fit = Refine(start, PT, 0.0, "linear", length_scale, n)
    assert fit.iterations == n
    with pytest.raises(ArcFitError, match=f"did not converge in {n - 1} "):
        Refine(start, PT, 0.0, "linear", length_scale, n - 1)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
@pytest.mark.parametrize("tube", [0.0, 0.01])
def test_robust_refine_reports_its_own_weights_and_normal_matrix(loss, tube):
    # The Refinement's weights are the IRLS weights of its residuals, H is
    # J^T W J at its state, and refining it again does not move it (a fixed
    # point of the reweighting).
    P, _, _ = _WithOutliers(5, n=400)
    if tube > 0.0:
        rng = np.random.default_rng(6)
        offset = rng.standard_normal(P.shape)
        P = P + tube * offset / np.linalg.norm(offset, axis=1, keepdims=True)
    PT, length_scale, start = _CentredProblem(P)
    fit = Refine(start, PT, tube, loss, length_scale, 100)
    res, J = Residuals(fit.state, PT, tube, True)
    np.testing.assert_allclose(fit.residuals, res, atol=1e-9)
    w = Weights(res, loss, RobustScale(res))
    np.testing.assert_allclose(fit.weights, w, atol=1e-6)
    Jw = J * np.tile(w, res.shape[0])
    np.testing.assert_allclose(
        fit.H, Jw @ J.T, rtol=1e-6, atol=1e-6 * np.abs(fit.H).max()
    )
    again = Refine(fit.state, PT, tube, loss, length_scale, 100)
    np.testing.assert_allclose(
        again.state.Center(), fit.state.Center(), atol=1e-8
    )
    assert again.state.k == pytest.approx(fit.state.k, rel=1e-7)


def test_tube_fit_reports_its_radius_and_names_the_bulge_in_mm():
    rng = np.random.default_rng(3)
    P = _TubeSurface(rng, 400, 180, 0.01, 0.0005, np.array([0.0, 0.0, 1.0]))
    assert FitArc(P, tube_radius=0.01).tube_radius == 0.01
    assert FitArc(P).tube_radius == 0.0
    # The straight tube of the test above: its bulge and the rod radius in
    # millimetres (0.01 m is 10 mm; the bulge is below it, above 1 um).
    s = np.linspace(0, 0.5, 400)[:, None]
    line = np.array([-0.4, 0.3, 0.0]) + s * [1.0, 0.0, 0.0]
    line = line + 1e-3 * np.random.default_rng(0).standard_normal(line.shape)
    with pytest.raises(
        ArcFitError, match="less than the rod radius 10 mm"
    ) as e:
        FitArc(line, tube_radius=0.01)
    bulge_mm = float(re.search(r"bulges only (\S+) mm", str(e.value))[1])
    assert 1e-3 < bulge_mm < 10.0


# --- fit.py's result: the normal's sign, the inlier statistics, the tube ---


def _CleanTube(radius, rho, sweep_deg, n=240):
    """Clean surface points of a tube of radius rho about the arc of the
    given radius in the XY plane, centre 0, from 0 to sweep_deg; the first
    point lies rho above the plane (off it), the rest at phases spread
    around the tube. Both ends of the arc are sampled."""
    th = np.linspace(0.0, math.radians(sweep_deg), n)
    ph = math.pi / 2 + 2.399963 * np.arange(n)  # golden-angle phases
    radial = np.stack((np.cos(th), np.sin(th), 0 * th), 1)
    nu = np.cos(ph)[:, None] * radial + np.sin(ph)[:, None] * [0, 0, 1.0]
    return radius * radial + rho * nu


def test_without_a_hint_the_normal_s_largest_component_is_positive():
    # Random poses, and normals whose largest component is not the first
    # one and of another sign than it: the rule reads the largest.
    rotations = [Rotation.random(random_state=s).as_matrix() for s in range(8)]
    for n_ in ([0.3, -0.9, 0.2], [-0.4, 0.1, 0.8], [0.5, 0.3, -0.8]):
        n_ = np.array(n_) / np.linalg.norm(n_)
        a = np.cross(n_, [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        rotations.append(np.column_stack((a, np.cross(n_, a), n_)))
    for R in rotations:
        for Rs in (R, R @ np.diag([1.0, -1.0, -1.0])):  # both senses
            P, n = _Arc(40, 120, R=Rs, C=[0.1, -0.2, 0.3])
            for dut in (FitArc(P), FitArc(P[::-1])):
                i = np.argmax(np.abs(dut.normal))
                assert dut.normal[i] > 0.0
                assert abs(dut.normal @ n) == pytest.approx(1.0, abs=1e-9)


def test_robust_fit_statistics_are_over_the_inliers_only():
    # A robust fit without RANSAC classifies the inliers after the fit; the
    # reported statistics are those of the inliers, recomputed here from
    # the reported circle (points by projection).
    P, n_in, n = _WithOutliers(3)
    for loss in ("huber", "cauchy"):
        dut = FitArc(P, loss=loss, normal_hint=n)
        assert 0 < dut.inliers.sum() < len(P)
        S = P[dut.inliers] - dut.center
        f1 = S @ dut.normal
        f2 = np.einsum("ij,ij->i", S, S) - dut.radius**2
        e = f1 * f1 + f2 * f2
        assert dut.residual_mean == pytest.approx(e.mean(), rel=1e-9)
        assert dut.residual_variance == pytest.approx(e.var(), rel=1e-9)
        in_plane = np.linalg.norm(S - np.outer(f1, dut.normal), axis=1)
        d2 = f1 * f1 + (in_plane - dut.radius) ** 2
        assert dut.rms_distance == pytest.approx(math.sqrt(d2.mean()), rel=1e-6)


@pytest.mark.parametrize("scale", [0.01, 1.0])
def test_tube_fatter_than_its_centreline_radius_is_refused(scale):
    # Surface points of a spindle torus (tube radius 1.5 times the
    # centreline radius): the tube fit is exact and its radius is below
    # the tube radius. At scale 1 the tube radius is 3 m (above 1 m).
    P = _CleanTube(2.0 * scale, 3.0 * scale, 180)
    with pytest.raises(ArcFitError, match="not larger than the tube radius"):
        FitArc(P, tube_radius=3.0 * scale)


def test_tube_sagitta_is_over_half_the_swept_angle():
    # Over 60 degrees a centreline arc of radius 0.2 m bulges by
    # r (1 - cos(30 deg)) = 26.8 mm; a tube just thinner is accepted, one
    # just fatter refused.
    sagitta = 0.2 * (1.0 - math.cos(math.radians(30.0)))
    thin = 0.95 * sagitta
    dut = FitArc(_CleanTube(0.2, thin, 60), tube_radius=thin)
    assert dut.radius == pytest.approx(0.2, rel=1e-9)
    fat = 1.05 * sagitta
    with pytest.raises(ArcFitError, match="less than the rod radius"):
        FitArc(_CleanTube(0.2, fat, 60), tube_radius=fat)


def test_swept_angle_of_a_tube_from_points_off_the_plane():
    # The angles are measured in the plane: the first point, rho above it,
    # is projected onto it first.
    for sweep in (60, 150, 270):
        dut = FitArc(_CleanTube(0.2, 0.02, sweep), tube_radius=0.02)
        assert dut.swept_angle == pytest.approx(math.radians(sweep), abs=1e-9)


def test_swept_angle_of_two_points():
    # Two points 100 degrees apart about the normal: the gap between them
    # the other way round is the larger one.
    a = math.radians(100.0)
    ST = np.array([[1.0, math.cos(a)], [0.0, math.sin(a)], [0.3, -0.2]])
    n = np.array([0.0, 0.0, 1.0])
    assert fit_module._SweptAngle(ST, n) == pytest.approx(a, abs=1e-12)
    assert fit_module._SweptAngle(ST[:, :1], n) == 0.0


# --- fit.py's inputs, warm start, straightness test and options ---


def test_input_checks_name_what_is_wrong():
    P, n = _Arc(20, 90)
    bad = P.copy()
    bad[3, 1] = np.nan
    bad[7] = np.inf  # one point, three bad coordinates
    with pytest.raises(ArcFitError, match="FitArc: 2 of 20 points have non"):
        FitArc(bad)
    for rho in (-0.01, math.inf, math.nan):
        with pytest.raises(ArcFitError, match="finite and >= 0"):
            FitArc(P, tube_radius=rho)
    with pytest.raises(
        ArcFitError, match="one of linear, huber, cauchy, got 'l1'"
    ):
        FitArc(P, loss="l1")
    for hint in ([0.0, 0.0, 0.0], [math.inf, 0.0, 0.0], [math.nan, 0, 1]):
        with pytest.raises(ArcFitError, match="finite non-zero 3-vector"):
            FitArc(P, normal_hint=hint)


def test_fewest_points_are_accepted():
    # Three points determine the circle exactly (no noise estimate: the
    # curvature's std is NaN); a tube needs six.
    P, n = _Arc(3, 90)
    dut = FitArc(P)
    assert dut.radius == pytest.approx(0.2, rel=1e-12)
    assert math.isnan(dut.curvature_std)
    T = _CleanTube(0.2, 0.01, 180, n=6)
    dut = FitArc(T, tube_radius=0.01)
    assert dut.num_points == 6 and math.isnan(dut.curvature_std)


def test_inputs_may_be_object_or_integer_arrays():
    # What mixed float / AutoDiffXd code yields: object arrays of floats.
    P, n = _Arc(30, 120, sigma=0.001, seed=4)
    ref = FitArc(P, normal_hint=n)
    for hint in (n.astype(object), np.reshape(n, (1, 1, 3))):
        dut = FitArc(P.astype(object), normal_hint=hint)
        np.testing.assert_array_equal(dut.center, ref.center)
        np.testing.assert_array_equal(dut.normal, ref.normal)
    dut = FitArc(P, normal_hint=np.array([0, 0, 1]))
    np.testing.assert_array_equal(dut.normal, ref.normal)


def test_fit_reports_a_boolean_mask_over_the_points():
    P, n = _Arc(25, 90, sigma=0.001)
    for kw in ({}, dict(loss="huber"), dict(ransac=True, seed=1)):
        dut = FitArc(P, **kw)
        assert dut.inliers.dtype == bool and dut.inliers.shape == (25,), kw


def test_warm_start_from_a_circle_centred_on_the_new_centroid():
    # A full circle: its centroid is its centre, so the warm start places
    # its first point from the first of the new points.
    P, _ = _Arc(13, 360)
    first = FitArc(P[:12])
    dut = FitArc(P[:12] + [0.0, 0.0, 0.001], initial=first)
    assert dut.radius == pytest.approx(0.2, rel=1e-12)
    np.testing.assert_allclose(dut.center, [0.0, 0.0, 0.001], atol=1e-12)


def test_noise_correction_is_ignored_without_a_tube():
    P, n = _Arc(200, 120, sigma=0.002, seed=7)
    ref = FitArc(P)
    dut = FitArc(P, noise_correction=True)
    assert dut.radius == ref.radius
    np.testing.assert_array_equal(dut.center, ref.center)


def test_ransac_noise_correction_refits_the_inliers_only():
    rng = np.random.default_rng(19)
    P = _TubeSurface(rng, 800, 150, 0.01, 0.0003, np.array([0.0, 0.0, 1.0]))
    Q = rng.uniform(P.min(0) - 0.03, P.max(0) + 0.03, (150, 3))
    dut = FitArc(
        np.concatenate((P, Q)),
        tube_radius=0.01,
        ransac=True,
        seed=2,
        noise_correction=True,
    )
    np.testing.assert_allclose(dut.center, 0.0, atol=5e-4)
    assert dut.radius == pytest.approx(0.2, abs=5e-4)


def test_fit_arc_passes_its_defaults_and_length_scale_on(monkeypatch):
    # The documented defaults reach the pieces, and the convergence test's
    # length is the points' RMS distance from their centroid.
    seen = {}
    refine, ransac_start = fit_module.Refine, fit_module.RansacStart

    def Refine_(state, PT, **kw):
        seen.setdefault("refine", kw)
        return refine(state, PT, **kw)

    def RansacStart_(PT, rng, iterations, tube):
        seen["ransac_iterations"] = iterations
        return ransac_start(PT, rng, iterations, tube)

    monkeypatch.setattr(fit_module, "Refine", Refine_)
    monkeypatch.setattr(fit_module, "RansacStart", RansacStart_)
    P, _ = _Arc(40, 120, sigma=0.001, C=[0.3, 0.1, -0.2])
    FitArc(P)
    FitArc(P, ransac=True, seed=0)
    rms = math.sqrt(((P - P.mean(0)) ** 2).sum(axis=1).mean())
    assert seen["refine"]["length_scale"] == pytest.approx(rms, rel=1e-12)
    assert (
        seen["refine"]["max_iterations"] == 500
    )  # FitArc.DEFAULT_MAX_ITERATIONS
    assert seen["ransac_iterations"] == 300


def _CurvatureStdOf(res, w, H, k, snr=0.0):
    fit = Refinement(
        state=CircleState(p0=np.zeros(3), R=np.eye(3), k=k),
        iterations=1,
        H=H,
        weights=w,
        residuals=res,
    )
    return fit_module._CurvatureStd(fit, snr)


def test_curvature_std_is_the_gauss_newton_one():
    # sigma_k^2 = cost / dof * (H^-1)_kk, dof = residual count (or the
    # weighted count of points times their components) minus 6.
    H = np.diag([4.0, 4.0, 4.0, 4.0, 4.0, 4.0])
    k_index = fit_module.CURVATURE
    cov_kk = 0.25
    res = np.full((2, 10), 0.5)  # cost 5, 20 residuals
    s = _CurvatureStdOf(res, None, H, 1.0)
    assert s == pytest.approx(math.sqrt(5.0 / 14 * cov_kk), rel=1e-14)
    w = np.full(10, 0.5)  # weighted cost 2.5, dof 0.5 * 10 * 2 - 6 = 4
    s = _CurvatureStdOf(res, w, H, 1.0)
    assert s == pytest.approx(math.sqrt(2.5 / 4 * cov_kk), rel=1e-14)
    # Tube residuals: 7 points, one degree of freedom.
    s = _CurvatureStdOf(np.full((1, 7), 0.5), None, H, 1.0)
    assert s == pytest.approx(math.sqrt(1.75 / 1 * cov_kk), rel=1e-14)
    # Six residuals, no redundancy: NaN.
    assert math.isnan(_CurvatureStdOf(np.full((1, 6), 0.5), None, H, 1.0))
    # A curvature uncorrelated with the rest (cov_kk H_kk = 1 exactly), of
    # a tiny H_kk, is not degenerate.
    H_small = H.copy()
    H_small[k_index, k_index] = 1e-8
    s = _CurvatureStdOf(res, None, H_small, 1.0)
    assert s == pytest.approx(math.sqrt(5.0 / 14 * 1e8), rel=1e-12)


def test_curvature_std_refusals_and_their_messages():
    H = np.eye(6)
    res = np.full((2, 4), 0.5)  # cost 2, dof 2: sigma_k = 1 exactly
    # Exactly at the threshold, |k| = 5 sigma_k, the arc is accepted.
    assert _CurvatureStdOf(res, None, H, 5.0, snr=5.0) == 1.0
    with pytest.raises(ArcFitError, match=r"\(radius would be 2 m,"):
        _CurvatureStdOf(res, None, H, 0.5, snr=5.0)
    with pytest.raises(ArcFitError, match=r"^FitArc: the fit is degenerate"):
        _CurvatureStdOf(res, None, np.ones((6, 6)), 1.0)


def test_warm_start_from_an_initial_fit_of_object_arrays():
    # An ArcFit assembled by mixed float / AutoDiffXd code: its centre and
    # normal as object arrays of floats.
    P, n = _Arc(60, 120, sigma=0.001, seed=8)
    first = FitArc(P, normal_hint=n)
    as_objects = dataclasses.replace(
        first,
        center=first.center.astype(object),
        normal=first.normal.astype(object),
    )
    P2 = P + [0.002, 0.0, -0.001]
    ref = FitArc(P2, initial=first)
    dut = FitArc(P2, initial=as_objects)
    np.testing.assert_array_equal(dut.center, ref.center)
    np.testing.assert_array_equal(dut.normal, ref.normal)


def test_tube_sagitta_boundary_and_its_millimetres():
    # A bulge exactly equal to the rod radius is accepted; beyond half a
    # turn the bulge is the radius. The message's millimetres are
    # 1e3 times the metres (3 significant digits, chosen here so that a
    # 0.1 % error changes them).
    swept = math.radians(100.0)
    bulge = 0.2 * (1.0 - math.cos(swept / 2.0))
    fit_module._CheckTubeSagitta(0.2, swept, bulge)
    with pytest.raises(ArcFitError, match="bulges only"):
        fit_module._CheckTubeSagitta(0.2, swept, np.nextafter(bulge, 1.0))
    with pytest.raises(
        ArcFitError,
        match=r"bulges only 1\.23 mm, less than the rod radius 12\.3 mm",
    ):
        fit_module._CheckTubeSagitta(1.2348e-3, 1.5 * math.pi, 0.012348)
