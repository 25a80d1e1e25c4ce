"""Metrics of a centreline run (analysis.centreline_metrics), on synthetic
logs in the loop's exported layout."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_shapeservo.analysis.centreline_metrics import (
    AsPoints,
    CentrelineConvergenceError,
    CentrelinePointsAt,
    CentrelineRunMetrics,
    MaxPointError,
    PointErrors,
    RmsPointError,
)
from drake_shapeservo.analysis.convergence import ConvergenceTime
from drake_shapeservo.analysis.inputs import AnalysisInputError

M = 10
L = 0.5
FPS = 30.0


def _Straight(num=M, length=L):
    """M points along +x at s_j = j L / M (F at the origin)."""
    s = length * np.arange(1, num + 1) / num
    return np.column_stack([s, np.zeros(num), np.zeros(num)])


def _Run(K=90, rate=3.0, offset=0.02):
    """Points that approach a straight target exponentially along +z."""
    t = np.arange(1, K + 1) / FPS
    target = _Straight()
    shift = offset * np.exp(-rate * t)
    points = target[None] + shift[:, None, None] * np.array([0, 0, 1.0])
    return t, points, target


def test_point_errors_are_distances_point_by_point():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(5, M, 3))
    d = rng.normal(size=(5, M, 3))
    dut = PointErrors(p.reshape(5, 3 * M), d)
    expected = np.array(
        [
            [np.sqrt(np.sum((p[k, j] - d[k, j]) ** 2)) for j in range(M)]
            for k in range(5)
        ]
    )
    np.testing.assert_allclose(dut, expected)
    np.testing.assert_allclose(MaxPointError(dut), expected.max(axis=1))
    np.testing.assert_allclose(
        RmsPointError(dut), np.sqrt((expected**2).mean(axis=1))
    )
    valid = np.array([True, False, True, True, False])
    masked = PointErrors(p, d, valid=valid)
    assert np.all(np.isnan(masked[~valid]))
    np.testing.assert_allclose(masked[valid], expected[valid])
    # One target for every frame.
    np.testing.assert_allclose(
        PointErrors(p, d[0]), np.linalg.norm(p - d[0], axis=-1)
    )


def test_points_layouts_and_refusals():
    flat = np.arange(3.0 * M)
    assert AsPoints("p", flat).shape == (1, M, 3)
    np.testing.assert_array_equal(AsPoints("p", flat)[0, 1], [3, 4, 5])
    assert AsPoints("p", flat.reshape(M, 3)).shape == (1, M, 3)
    with pytest.raises(AnalysisInputError, match="point-major"):
        AsPoints("p", np.zeros((2, 7)))
    with pytest.raises(AnalysisInputError, match="frames"):
        AsPoints("p", np.zeros((2, M, 3)), num_frames=3)
    with pytest.raises(AnalysisInputError, match="match"):
        PointErrors(np.zeros((2, M, 3)), np.zeros((2, M - 1, 3)))


@settings(max_examples=30, deadline=None)
@given(
    num_nodes=st.integers(2, 25),
    num_points=st.integers(1, 12),
    curvature=st.one_of(st.just(0.0), st.floats(0.01, 8.0)),
)
def test_points_at_equal_arc_length_lie_on_the_curve(
    num_nodes, num_points, curvature
):
    # A circular arc of length L sampled at its nodes: the polyline points
    # at fractions j / M of its length, measured along the polyline.
    s = np.linspace(0, L, num_nodes)
    if curvature == 0:
        nodes = np.column_stack([s, 0 * s, 0 * s])
    else:
        r = 1 / curvature
        nodes = np.column_stack(
            [r * np.sin(s / r), r * (1 - np.cos(s / r)), 0 * s]
        )
    dut = CentrelinePointsAt(nodes, num_points)
    assert dut.shape == (num_points, 3)
    np.testing.assert_allclose(dut[-1], nodes[-1], atol=1e-12)
    steps = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    total = steps.sum()
    for j, point in enumerate(dut, start=1):
        # The walked length up to the point is j / M of the total.
        seg = np.searchsorted(np.cumsum(steps), j * total / num_points - 1e-12)
        walked = steps[:seg].sum() + np.linalg.norm(point - nodes[seg])
        assert walked == pytest.approx(j * total / num_points, abs=1e-9)
    frames = CentrelinePointsAt(np.stack([nodes, nodes + 1.0]), num_points)
    np.testing.assert_allclose(frames[1], dut + 1.0)
    bad = nodes.copy()
    bad[0, 0] = np.nan
    assert np.all(np.isnan(CentrelinePointsAt(np.stack([bad]), 3)))


def test_convergence_error_is_the_max_point_error_over_the_rod_length():
    t = np.arange(1, 11) / FPS
    e = np.linspace(0.05, 0.005, 10)
    dut = CentrelineConvergenceError(t, e, rod_length=L, smoothing_s=0.0)
    np.testing.assert_allclose(dut, e / L)
    smoothed = CentrelineConvergenceError(t, e, rod_length=L, smoothing_s=0.09)
    assert smoothed[-1] == pytest.approx(np.median(e[-3:]) / L)
    with pytest.raises(AnalysisInputError, match="rod_length"):
        CentrelineConvergenceError(t, e, rod_length=0.0, smoothing_s=0.0)


def test_run_metrics_of_an_exponential_approach():
    t, points, target = _Run()
    valid = np.ones(t.size, bool)
    valid[[3, 50]] = False
    held = np.zeros(t.size, bool)
    held[:9] = True
    sigma = np.tile([0.9, 0.5, 0.2, 0.1, 0.05, np.nan], (t.size, 1))
    sigma[0] = np.nan
    sigma[10, 4] = 0.01
    dut = CentrelineRunMetrics(
        t=t,
        points=points,
        points_desired=target,
        valid=valid,
        rod_length=L,
        scenario="s",
        real_time_factor=1.2,
        held=held,
        saturated=np.zeros(t.size, bool),
        singular_values=sigma,
        p_WE=np.column_stack([t, 0 * t, 0 * t]),
    )
    shift = 0.02 * np.exp(-3.0 * t)
    assert dut["feature"] == "centreline"
    assert dut["num_points"] == M and dut["num_frames"] == t.size
    assert dut["valid_fraction"] == pytest.approx(88 / 90)
    assert dut["point_error"]["initial"]["max_m"] == pytest.approx(shift[0])
    assert dut["point_error"]["initial"]["rms_m"] == pytest.approx(shift[0])
    final = t >= t[-1] - 1.0
    final_valid = final & valid
    assert dut["point_error"]["final"]["max_m"] == pytest.approx(
        shift[final_valid].mean()
    )
    assert dut["point_error"]["peak"]["max_m"] == pytest.approx(shift[0])
    np.testing.assert_allclose(
        dut["final_point_errors_m"], [shift[final_valid].mean()] * M
    )
    # The rule of analysis.convergence on the smoothed max point error / L.
    e = np.where(valid, shift, np.nan) / L
    from drake_shapeservo.analysis.convergence import TrailingMedian

    expected = ConvergenceTime(
        t, TrailingMedian(t, e, window_s=0.2), fraction=0.05
    )
    assert dut["convergence_time_s"] == pytest.approx(expected - t[0])
    assert 0.8 < dut["convergence_time_s"] + t[0] < 1.2  # ln(20) / 3 = 1.0
    assert dut["held_fraction"] == pytest.approx(0.1)
    assert dut["saturated_fraction"] == 0.0
    assert dut["singular_values"] == {
        "min": 0.01,
        "max": 0.9,
        "max_condition": pytest.approx(90.0),
    }
    assert dut["gripper_path_length_m"] == pytest.approx(t[-1] - t[0])
    # No true centreline: the true-shape keys are there, unknown.
    assert dut["true_point_error_m"] is None
    assert dut["estimate_error_m"] is None
    assert dut["true_shape_error_m"] is None


def test_a_run_that_never_settles_has_no_convergence_time():
    t, points, target = _Run(rate=0.0)
    dut = CentrelineRunMetrics(
        t=t,
        points=points,
        points_desired=target,
        valid=np.ones(t.size, bool),
        rod_length=L,
        scenario="s",
        real_time_factor=None,
    )
    assert dut["convergence_time_s"] is None
    assert dut["held_fraction"] is None
    assert dut["singular_values"] == {
        "min": None,
        "max": None,
        "max_condition": None,
    }


def test_true_shape_metrics_from_the_true_centreline():
    t, points, target = _Run(K=30)
    num_nodes = 21
    s = np.linspace(0, L, num_nodes)
    # The true rod: straight, lifted 3 mm at the end (a linear tilt).
    true_nodes = np.column_stack([s, 0 * s, 0.003 * s / L])
    true = np.broadcast_to(true_nodes, (t.size, num_nodes, 3))
    target_nodes = np.column_stack([s, 0 * s, 0 * s])
    dut = CentrelineRunMetrics(
        t=t,
        points=points,
        points_desired=target,
        valid=np.ones(t.size, bool),
        rod_length=L,
        scenario="s",
        real_time_factor=1.0,
        true_centerline=true,
        target_centerline=target_nodes,
    )
    assert dut["true_shape_error_m"] == pytest.approx(0.003, rel=1e-9)
    # The tilted rod's length is a hair over L: its points at s_j are
    # within a micrometre of s_j (x) and 3 mm s_j / L (z).
    assert dut["true_point_error_m"] == pytest.approx(0.003, abs=1e-6)
    est = dut["estimate_error_m"]
    # Estimate: z = 0.02 exp(-3t) at every point; the true point at G is
    # 3 mm up: the per-frame max is |0.02 exp(-3t) - z_true| at some point.
    expected = []
    true_points = CentrelinePointsAt(true_nodes, M)
    for k in range(t.size):
        expected.append(np.linalg.norm(points[k] - true_points, axis=1).max())
    assert est["median"] == pytest.approx(np.median(expected))
    assert est["p95"] == pytest.approx(np.percentile(expected, 95))
    assert est["final"] == pytest.approx(expected[-1])
    # A hardware run (no true centreline): empty array.
    hw = CentrelineRunMetrics(
        t=t,
        points=points,
        points_desired=target,
        valid=np.ones(t.size, bool),
        rod_length=L,
        scenario="s",
        real_time_factor=1.0,
        true_centerline=np.asarray([]),
        target_centerline=target_nodes,
    )
    assert hw["true_shape_error_m"] is None


def test_a_run_without_a_valid_frame_is_refused():
    t, points, target = _Run(K=5)
    with pytest.raises(AnalysisInputError, match="No valid frame"):
        CentrelineRunMetrics(
            t=t,
            points=points,
            points_desired=target,
            valid=np.zeros(5, bool),
            rod_length=L,
            scenario="s",
            real_time_factor=1.0,
        )


def test_a_sequence_converges_on_its_last_shape_only():
    # Two shapes: the rod reaches the first (5 mm off it at the start) by
    # 1 s, the target steps at 1.5 s to a second 0.2 mm away (within the
    # threshold, 5 % of 5 mm, all along).
    t = np.arange(1, 121) / FPS
    first, second = _Straight(), _Straight() + [0.0, 0.0, 0.0002]
    index = (t >= 1.5).astype(int)
    desired = np.where(index[:, None, None] == 0, first, second)
    z = np.where(
        t < 1.5,
        0.005 * np.exp(-5.0 * t),
        0.0002 * (1 - np.exp(-5.0 * (t - 1.5))),
    )
    points = _Straight()[None] + z[:, None, None] * np.array([0, 0, 1.0])
    kw = dict(
        t=t,
        points=points,
        points_desired=desired,
        valid=np.ones(t.size, bool),
        rod_length=L,
        scenario="s",
        real_time_factor=1.0,
    )
    count = np.full(t.size, 2)
    dut = CentrelineRunMetrics(**kw, target_index=index, target_count=count)
    # Not before the last step at 1.5 s (the first frame on the last
    # shape, after the trailing median's lag), though the first shape was
    # met (5 % of 5 mm) at about 0.6 s (0.7 s after the median).
    assert 1.5 < dut["convergence_time_s"] + t[0] < 1.65
    no_sequence = CentrelineRunMetrics(**kw)
    assert no_sequence["convergence_time_s"] + t[0] < 0.8
    # A run that never got to the last shape never converges, though it
    # met its first shape; without the sequence's index it converges.
    on_first = _Straight()[None] + (0.005 * np.exp(-5.0 * t))[
        :, None, None
    ] * np.array([0, 0, 1.0])
    kw.update(points=on_first, points_desired=first)
    stuck = CentrelineRunMetrics(
        **kw, target_index=np.zeros(t.size, int), target_count=count
    )
    assert stuck["convergence_time_s"] is None
    assert CentrelineRunMetrics(**kw)["convergence_time_s"] is not None
    e = np.array([0.001, np.nan, 0.004])
    dut = CentrelineConvergenceError(
        np.arange(3.0),
        e,
        rod_length=1.0,
        smoothing_s=0.0,
        before_last_shape=[True, True, False],
        first_error=0.003,
    )
    np.testing.assert_allclose(dut, [0.003, np.nan, 0.004])
    with pytest.raises(AnalysisInputError, match="first_error"):
        CentrelineConvergenceError(
            np.arange(3.0),
            e,
            rod_length=1.0,
            smoothing_s=0.0,
            before_last_shape=[True, True, False],
        )
