"""Tests for drake_shapeservo.control.jacobian.branch."""

import numpy as np
import pytest
from arc_states import RandomCircle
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
    r, p_C, n, u = RandomCircle(rng)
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


def _UnitCircleAt(*angles):
    """Points of the unit circle about z at the given angles (rad)."""
    return np.array([[np.cos(a), np.sin(a), 0.0] for a in angles])


def test_detection_fraction_boundaries():
    # Unit circle about z, F at angle 0, G at 2 rad: the ccw side is (0, 2).
    y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    (p_F, p_G) = _UnitCircleAt(0.0, 2.0)
    three_ccw = _UnitCircleAt(0.5, 1.0, 1.5, 4.0)
    assert DetectDirection(three_ccw, y, p_WF=p_F, p_WG=p_G) == 1
    with pytest.raises(BranchDetectionError, match="75% of 4 points"):
        DetectDirection(three_ccw, y, p_WF=p_F, p_WG=p_G, min_fraction=0.76)
    three_cw = _UnitCircleAt(0.5, 3.0, 4.0, 5.0)
    assert DetectDirection(three_cw, y, p_WF=p_F, p_WG=p_G) == -1
    with pytest.raises(BranchDetectionError, match="Ambiguous"):
        DetectDirection(three_cw, y, p_WF=p_F, p_WG=p_G, min_fraction=0.76)
    # Points exactly at F or G lie on neither open side's ccw part.
    for end in (0.0, 2.0):
        points = _UnitCircleAt(0.5, 1.0, end, 4.0)
        with pytest.raises(BranchDetectionError, match="50% of 4 points"):
            DetectDirection(points, y, p_WF=p_F, p_WG=p_G)
    # G must be apart from F by more than 1e-6 rad.
    assert (
        DetectDirection(
            _UnitCircleAt(1e-6, 2e-6, 3e-6),
            y,
            p_WF=p_F,
            p_WG=_UnitCircleAt(4e-6)[0],
        )
        == 1
    )
    with pytest.raises(BranchDetectionError, match="coincides"):
        DetectDirection(three_ccw, y, p_WF=p_F, p_WG=_UnitCircleAt(5e-7)[0])
    with pytest.raises(BranchDetectionError, match="coincides"):
        DetectDirection(three_ccw, y, p_WF=p_F, p_WG=_UnitCircleAt(-5e-7)[0])


def test_wrap_to_pi_returns_a_python_float_for_scalars():
    assert type(WrapToPi(7.0)) is float
    assert type(WrapToPi(np.float64(7.0))) is float
    assert isinstance(WrapToPi(np.zeros(2)), np.ndarray)


def test_wrap_to_pi_of_an_object_array_is_a_float_array():
    # Mixed float / AutoDiffXd code yields object arrays of floats: they
    # wrap to a float64 array like any other array of angles.
    got = WrapToPi(np.array([7.0, -7.0, 0.5], dtype=object))
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, [7.0 - 2 * np.pi, 2 * np.pi - 7.0, 0.5])


def test_sweep_angle_normalises_n_and_refuses_a_full_turn():
    y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    (p_F, p_G) = _UnitCircleAt(0.0, 2.0)
    long_n = np.r_[y[:4], 0.0, 0.0, 3.0]
    assert SweepAngle(long_n, p_G, p_WF=p_F, direction=1) == pytest.approx(
        2.0, abs=1e-15
    )
    assert SweepAngle(long_n, p_G, p_WF=p_F, direction=-1) == pytest.approx(
        2.0 * np.pi - 2.0, abs=1e-15
    )
    np.testing.assert_array_equal(long_n[4:], [0.0, 0.0, 3.0])  # Unchanged.
    for angle in (1e-10, -1e-10):
        for s in (1, -1):
            with pytest.raises(
                BranchDetectionError,
                match=r"^G coincides with F: no arc to sweep\.$",
            ):
                SweepAngle(y, _UnitCircleAt(angle)[0], p_WF=p_F, direction=s)
    assert SweepAngle(y, _UnitCircleAt(1e-8)[0], p_WF=p_F, direction=1) > 0


def test_paper_counts_default_cone_and_unit_normal():
    y, p_F, p_G, points = _Arc(6, 2.0, 1, num_points=400)
    counts = PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G)
    assert counts == PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G, delta=0.1)
    assert counts != PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G, delta=0.3)
    long_n = np.r_[y[:4], 4.0 * y[4:]]
    assert PaperBranchCounts(points, long_n, p_WF=p_F, p_WG=p_G) == counts
    assert DetectDirection(points, long_n, p_WF=p_F, p_WG=p_G) == 1


def test_paper_table_edges():
    # A half circle is not a minor arc.
    assert PaperCaseFromDirection(1, np.pi) == 2
    assert PaperCaseFromDirection(-1, np.pi) == 4
    assert PaperCaseFromDirection(1, np.pi - 1e-9) == 1
    # Rounding may push cos just outside [-1, 1]: clipped, not NaN.
    assert PaperTableArcLength(1, r0=0.5, cos_angle0=1.0 + 1e-9) == 0.0
    assert PaperTableArcLength(2, r0=0.5, cos_angle0=1.0 + 1e-9) == (
        pytest.approx(np.pi)
    )
    assert PaperTableArcLength(3, r0=0.5, cos_angle0=-1.0 - 1e-9) == (
        pytest.approx(0.5 * np.pi)
    )


def test_input_messages():
    y, p_F, p_G, points = _Arc(7, 2.0, 1)
    with pytest.raises(
        BranchDetectionError,
        match=r"^y must be a finite \[r > 0, p_C \(3\), n \(3\)\], got ",
    ):
        DetectDirection(points, y[:6], p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="r > 0"):
        DetectDirection(points, np.r_[0.0, y[1:]], p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="r > 0"):
        DetectDirection(points, np.r_[y[:6], np.nan], p_WF=p_F, p_WG=p_G)
    with pytest.raises(
        BranchDetectionError, match=r"^The arc normal n is zero\.$"
    ):
        DetectDirection(points, np.r_[y[:4], 0, 0, 0], p_WF=p_F, p_WG=p_G)
    with pytest.raises(
        BranchDetectionError,
        match=r"^points_W must be \(N, 3\) or \(3, N\), got shape \(5, 4\)\.$",
    ):
        DetectDirection(np.zeros((5, 4)), y, p_WF=p_F, p_WG=p_G)
    with pytest.raises(BranchDetectionError, match="got shape"):
        DetectDirection(np.zeros(3), y, p_WF=p_F, p_WG=p_G)
    # A column y is a feature too.
    assert DetectDirection(points, y.reshape(7, 1), p_WF=p_F, p_WG=p_G) == 1
    with pytest.raises(
        BranchDetectionError, match=r"^No finite points to detect direction\.$"
    ):
        DetectDirection(np.zeros((0, 3)), y, p_WF=p_F, p_WG=p_G)
    with pytest.raises(
        BranchDetectionError,
        match=r"^G coincides with F in angle: the arc direction is "
        r"undefined\.$",
    ):
        DetectDirection(points, y, p_WF=p_F, p_WG=p_F)
    half, p_F, p_G, points = _Arc(4, np.pi, 1)
    with pytest.raises(
        BranchDetectionError,
        match=r"^CF and CG are antiparallel \(half circle\): the paper's a3 = "
        r"CF \+ d_C vanishes and its Table 2 is undefined\.$",
    ):
        PaperBranchCounts(points, half, p_WF=p_F, p_WG=p_G)
    with pytest.raises(
        BranchDetectionError,
        match=r"counter-clockwise from F to G and the rest clockwise \(need "
        r"75%\)\. Check the fit, F and G\.$",
    ):
        DetectDirection(
            _UnitCircleAt(0.5, 4.0),
            np.array([1.0, 0, 0, 0, 0, 0, 1.0]),
            p_WF=_UnitCircleAt(0.0)[0],
            p_WG=_UnitCircleAt(2.0)[0],
        )


def test_paper_counts_of_placed_points():
    # Unit circle about z, F at 0, G at 1 rad: a1 at +atan(delta), a2 at
    # -atan(delta), a3 the bisector at 0.5 rad, a4 opposite (0.5 + pi);
    # a point counts for a_k within delta of it.
    p_F, p_G = _UnitCircleAt(0.0, 1.0)
    points = _UnitCircleAt(0.15, 0.17, -0.15, 0.5, 0.55, 3.6, 3.64, 3.7)
    for norm in (1.0, 4.0):  # n need not be a unit vector
        y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, norm])
        counts = PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G, delta=0.1)
        assert counts == (2, 1, 2, 3)
    # Beyond 120 degrees from F (|a3| < r) the table is still defined.
    y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    (p_G,) = _UnitCircleAt(2.5)
    counts = PaperBranchCounts(
        _UnitCircleAt(1.25, 1.3, 1.25 + np.pi), y, p_WF=p_F, p_WG=p_G
    )
    assert counts == (0, 0, 2, 1)


def test_paper_counts_antiparallel_tolerance_is_relative():
    # a3 = CF + d_C has length ~ r eps for G at pi - eps: undefined below
    # eps = 1e-9 whatever the radius.
    for r in (10.0, 0.01):
        y = np.array([r, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        p_F = r * _UnitCircleAt(0.0)[0]
        for eps, defined in ((5e-10, False), (5e-9, True)):
            p_G = r * _UnitCircleAt(np.pi - eps)[0]
            points = r * _UnitCircleAt(0.5, 1.0)
            if defined:
                PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G)
            else:
                with pytest.raises(BranchDetectionError, match="antiparallel"):
                    PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G)


def test_paper_case_and_arc_length_of_each_row():
    # Table 2: case from (N1 > N2, N3 > N4); L = r alpha for the minor
    # arcs (1, 3), 2 pi r - r alpha for the major ones (2, 4).
    assert PaperBranchCase((5, 1, 5, 1)) == 1
    assert PaperBranchCase((5, 1, 1, 5)) == 2
    assert PaperBranchCase((1, 5, 5, 1)) == 3
    assert PaperBranchCase((1, 5, 1, 5)) == 4
    for counts in ((2, 2, 5, 1), (5, 1, 0, 0)):
        with pytest.raises(BranchDetectionError, match="tie"):
            PaperBranchCase(counts)
    r, alpha = 0.4, 1.0
    for case, L in (
        (1, r),
        (2, 2 * np.pi * r - r),
        (3, r),
        (4, 2 * np.pi * r - r),
    ):
        got = PaperTableArcLength(case, r0=r, cos_angle0=np.cos(alpha))
        assert got == pytest.approx(L * alpha, rel=1e-12), case


def test_detection_angle_tolerance_with_a_non_unit_normal():
    # G within 1e-6 rad of F is "at F" whatever the length of n.
    p_F, p_G, p_far = _UnitCircleAt(0.0, 5e-7, 1.0)
    points = _UnitCircleAt(0.2, 0.4)
    for norm in (1.0, 4.0):
        y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, norm])
        with pytest.raises(BranchDetectionError, match="coincides with F"):
            DetectDirection(points, y, p_WF=p_F, p_WG=p_G)
        assert DetectDirection(points, y, p_WF=p_F, p_WG=p_far) == 1


def test_detection_accepts_g_exactly_at_the_angle_tolerance():
    # G at exactly 1e-6 rad from F is apart from it (the test is strict).
    y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    p_F, p_G = _UnitCircleAt(0.0, 1e-6)
    points = _UnitCircleAt(2e-7, 5e-7, 8e-7)
    assert DetectDirection(points, y, p_WF=p_F, p_WG=p_G) == 1


def test_inputs_may_be_integer_or_object_arrays():
    # Any array-like of real numbers is accepted: lists of ints, and object
    # arrays of floats (the dtype of mixed float / AutoDiffXd code); the
    # results are those of the float arrays.
    y = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    p_F, p_G = _UnitCircleAt(0.0, 2.0)
    points = _UnitCircleAt(0.5, 1.0, 1.5, 3.0, 0.2, 1.1, 1.7, 1.9)
    y_int = [1, 0, 0, 0, 0, 0, 3]
    assert SweepAngle(y_int, p_G, p_WF=p_F, direction=1) == pytest.approx(
        2.0, abs=1e-15
    )
    assert SweepAngle(y_int, p_G, p_WF=p_F, direction=-1) == pytest.approx(
        2.0 * np.pi - 2.0, abs=1e-15
    )
    expected_counts = PaperBranchCounts(points, y, p_WF=p_F, p_WG=p_G)

    def Obj(a):
        return np.asarray(a, dtype=float).astype(object)

    assert (
        DetectDirection(Obj(points), Obj(y), p_WF=Obj(p_F), p_WG=Obj(p_G)) == 1
    )
    assert (
        PaperBranchCounts(Obj(points), Obj(y), p_WF=Obj(p_F), p_WG=Obj(p_G))
        == expected_counts
    )
