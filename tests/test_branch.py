"""Tests for drake_shapeservo.control.jacobian.branch."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.autodiffutils import AutoDiffXd, InitializeAutoDiff

from drake_shapeservo.control.jacobian.branch import (
    BranchDetectionError,
    DetectDirection,
    PaperBranchCase,
    PaperBranchCounts,
    PaperCaseFromDirection,
    PaperTableArcLength,
    PaperTableTheta,
    SignedSweptAngle,
    SweepAngle,
    WrapToPi,
)


def _Arc(seed, sweep, s, num_points=200, noise=0.0):
    """A random circle, F on it, G at angle s*sweep, points from F to G."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.05, 0.5)
    p_C = rng.normal(size=3) * 0.3
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    w = np.cross(n, u)

    def At(phi):
        return p_C + r * (np.cos(phi) * u + np.sin(phi) * w)

    phis = s * np.linspace(0.0, sweep, num_points + 2)[1:-1]
    points = np.array([At(phi) for phi in phis])
    points += noise * rng.normal(size=points.shape)
    y = np.concatenate([[r], p_C, n])
    return y, At(0.0), At(s * sweep), points


def test_wrap_to_pi():
    np.testing.assert_allclose(
        WrapToPi(np.array([0.0, np.pi, -np.pi, 3 * np.pi, 7.0, -7.0])),
        [0.0, np.pi, np.pi, np.pi, 7.0 - 2 * np.pi, -7.0 + 2 * np.pi],
        atol=1e-12,
    )
    assert isinstance(WrapToPi(1.0), float)
    dut = WrapToPi(AutoDiffXd(7.0, np.array([2.0])))
    np.testing.assert_allclose(dut.value(), 7.0 - 2 * np.pi)
    np.testing.assert_allclose(dut.derivatives(), [2.0])


@given(
    seed=st.integers(0, 2**31),
    sweep=st.floats(0.05, 2 * np.pi - 0.05),
    s=st.sampled_from([1, -1]),
)
@example(seed=0, sweep=np.pi, s=1)
@example(seed=1, sweep=np.pi, s=-1)
@settings(max_examples=100, deadline=None)
def test_signed_angle_direction_sweep(seed, sweep, s):
    y, p_F, p_G, points = _Arc(seed, sweep, s, noise=1e-4)
    theta = SignedSweptAngle(y, p_G, p_WF=p_F)
    # The one smooth constraint of docs/design.md 2.2 holds.
    assert abs(WrapToPi(theta - s * sweep)) < 1e-9
    assert DetectDirection(points, y, p_WF=p_F, p_WG=p_G) == s
    np.testing.assert_allclose(
        SweepAngle(y, p_G, p_WF=p_F, direction=s), sweep, atol=1e-9
    )
    np.testing.assert_allclose(
        SweepAngle(y, p_G, p_WF=p_F, direction=-s),
        2 * np.pi - sweep,
        atol=1e-9,
    )


@given(seed=st.integers(0, 2**31), sweep=st.floats(0.1, 3.0))
@settings(max_examples=30, deadline=None)
def test_signed_angle_gradient(seed, sweep):
    """AutoDiff gradient of theta vs central differences."""
    y, p_F, p_G, _ = _Arc(seed, sweep, 1)
    v = np.concatenate([y, p_G])
    v_ad = InitializeAutoDiff(v).reshape(-1)
    dut = SignedSweptAngle(v_ad[:7], v_ad[7:], p_WF=p_F).derivatives()
    eps = 1e-7
    for i in range(10):
        e = np.zeros(10)
        e[i] = eps
        vp, vm = v + e, v - e
        fd = (
            SignedSweptAngle(vp[:7], vp[7:], p_WF=p_F)
            - SignedSweptAngle(vm[:7], vm[7:], p_WF=p_F)
        ) / (2 * eps)
        np.testing.assert_allclose(dut[i], fd, rtol=1e-5, atol=1e-6)


def _Away(x, points, margin):
    return all(abs(x - p) > margin for p in points)


@given(
    seed=st.integers(0, 2**31),
    sweep=st.floats(0.3, 2 * np.pi - 0.3),
    s=st.sampled_from([1, -1]),
)
@settings(max_examples=150, deadline=None)
def test_agrees_with_paper_table(seed, sweep, s):
    """Where the paper's Table 2 is defined, it makes the same decision."""
    if not _Away(sweep, [np.pi], 0.3):
        return  # a3 = CF + d_C degenerates near a half circle.
    y, p_F, p_G, points = _Arc(seed, sweep, s, num_points=400)
    counts = PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G, delta=0.05)
    case = PaperBranchCase(counts)
    our_s = DetectDirection(points, y, p_WF=p_F, p_WG=p_G)
    our_sweep = SweepAngle(y, p_G, p_WF=p_F, direction=our_s)
    assert case == PaperCaseFromDirection(our_s, our_sweep)
    assert (case in (1, 2)) == (our_s == 1)
    assert (case in (1, 3)) == (our_sweep < np.pi)
    r = y[0]
    f, d = p_F - y[1:4], p_G - y[1:4]
    eta = f @ d / r**2
    L = PaperTableArcLength(case, r0=r, cos_angle0=eta)
    np.testing.assert_allclose(L, r * our_sweep, rtol=1e-9)
    # The table's theta is s * arccos: the unsigned angle with our sign.
    np.testing.assert_allclose(
        PaperTableTheta(case, arc_length=L, r=r),
        our_s * np.arccos(eta),
        atol=1e-7,
    )
    np.testing.assert_allclose(
        WrapToPi(our_s * L / r), SignedSweptAngle(y, p_G, p_WF=p_F), atol=1e-9
    )


def test_paper_table_undefined():
    y, p_F, p_G, points = _Arc(4, np.pi, 1)
    with pytest.raises(BranchDetectionError, match="antiparallel"):
        PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="tie"):
        PaperBranchCase((3, 3, 5, 1))
    assert PaperBranchCase((5, 1, 1, 5)) == 2
    assert PaperBranchCase((1, 5, 1, 5)) == 4


def test_detection_errors():
    y, p_F, p_G, points = _Arc(5, 2.0, 1)
    _, _, _, back = _Arc(5, 2 * np.pi - 2.0, -1)
    both = np.vstack([points, back])
    with pytest.raises(BranchDetectionError, match="Ambiguous"):
        DetectDirection(both, y, p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="coincides"):
        DetectDirection(points, y, p_WF=p_F, p_WG=p_F)
    with pytest.raises(BranchDetectionError, match="No finite"):
        DetectDirection(np.full((4, 3), np.nan), y, p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="direction"):
        SweepAngle(y, p_G, p_WF=p_F, direction=0)
    with pytest.raises(BranchDetectionError, match="r > 0"):
        DetectDirection(points, -y, p_WF=p_F, p_WG=p_G)
    # (3, N) input is accepted too.
    assert DetectDirection(points.T, y, p_WF=p_F, p_WG=p_G) == 1
