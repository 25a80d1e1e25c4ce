"""Figures of a centreline run (analysis.centreline_plots): what each panel
draws, checked on the figure's artists, and the saved files."""

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from drake_shapeservo.analysis.centreline_plots import (
    ROD_STYLES,
    SHAPE_PROJECTIONS,
    DistinctTargets,
    MakeCentrelineShapesFigure,
    MakePointErrorsFigure,
    PlotCentrelineShapes,
    PlotPointErrors,
)
from drake_shapeservo.analysis.plots import PlotInputError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
M = 5
P_WF = np.array([0.1, -0.2, 0.3])


def _Shape(lift):
    s = 0.5 * np.arange(1, M + 1) / M
    return P_WF + np.column_stack([s, 0 * s, lift * s**2])


def test_point_errors_figure_draws_each_point_then_max_and_rms():
    t = np.arange(1, 31) / 30.0
    errors = np.outer(np.exp(-t), np.arange(1, M + 1)) * 1e-3
    errors[10] = np.nan
    fig = MakePointErrorsFigure(t, errors, convergence_time_s=0.5, title="x")
    top, bottom = fig.axes
    point_lines = [ln for ln in top.lines if ln.get_linestyle() == "-"]
    assert len(point_lines) == M
    for j, line in enumerate(point_lines):
        np.testing.assert_allclose(line.get_ydata(), errors[:, j] * 1e3)
    max_line, rms_line = bottom.lines[:2]
    np.testing.assert_allclose(max_line.get_ydata(), errors.max(axis=1) * 1e3)
    np.testing.assert_allclose(
        rms_line.get_ydata(), np.sqrt((errors**2).mean(axis=1)) * 1e3
    )
    # The invalid frame is a gap.
    assert np.isnan(max_line.get_ydata()[10])
    # The convergence line at t[0] + 0.5 on both panels.
    for ax in (top, bottom):
        dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
        assert dashed and dashed[0].get_xdata()[0] == pytest.approx(t[0] + 0.5)
    with pytest.raises(PlotInputError, match="t has"):
        MakePointErrorsFigure(t[:-1], errors)


def test_shapes_figure_draws_the_rods_from_the_clamp_in_three_views():
    targets = np.stack([_Shape(0.5), _Shape(1.0)])
    nodes = np.vstack([P_WF, _Shape(0.2)])
    fig = MakeCentrelineShapesFigure(
        P_WF,
        targets,
        start=_Shape(0.0),
        final=_Shape(0.9),
        true_start=nodes,
        true_final=nodes + 0.001,
        p_WG_start=_Shape(0.0)[-1],
        p_WG_final=_Shape(0.9)[-1],
        title="t",
    )
    ax3d, top, side = fig.axes
    assert [ax.get_title() for ax in (top, side)] == [
        name for name, _ in SHAPE_PROJECTIONS
    ]
    # Six rods: two targets, start, final (estimated), start, final (true).
    assert len(top.lines) == len(side.lines) == len(ax3d.lines) == 6
    final_colour = to_rgba(ROD_STYLES["final"][1])
    final = [ln for ln in top.lines if to_rgba(ln.get_color()) == final_colour]
    assert len(final) == 1
    # Drawn from F through the estimated points, in the top view's (x, y).
    expected = np.vstack([P_WF, _Shape(0.9)])
    np.testing.assert_allclose(final[0].get_xdata(), expected[:, 0])
    np.testing.assert_allclose(final[0].get_ydata(), expected[:, 1])
    side_target = [
        ln
        for ln in side.lines
        if to_rgba(ln.get_color()) == to_rgba(ROD_STYLES["target"][1])
    ]
    # The sequence's earlier shape dotted, the last solid; side view (x, z).
    assert [ln.get_linestyle() for ln in side_target] == [":", "-"]
    np.testing.assert_allclose(
        side_target[1].get_ydata(), np.vstack([P_WF, _Shape(1.0)])[:, 2]
    )
    labels = ax3d.get_legend_handles_labels()[1]
    for label in (
        "target",
        "earlier targets",
        "start (estimated)",
        "final (estimated)",
        "start (true)",
        "final (true)",
        "clamp F",
        "grasp G (start)",
        "grasp G (final)",
    ):
        assert label in labels


def test_shapes_figure_with_the_target_only_and_bad_input():
    fig = MakeCentrelineShapesFigure(P_WF, _Shape(1.0).ravel())
    assert len(fig.axes[1].lines) == 1
    with pytest.raises(PlotInputError, match="targets"):
        MakeCentrelineShapesFigure(P_WF, np.zeros((2, 2, 2)))
    with pytest.raises(PlotInputError, match="start"):
        MakeCentrelineShapesFigure(P_WF, _Shape(1.0), start=np.zeros(4))


def test_distinct_targets_keep_the_order_of_a_sequence():
    a, b = _Shape(0.1), _Shape(0.2)
    log = np.stack([a, a, b, b, b, a])
    dut = DistinctTargets(log)
    assert dut.shape == (2, M, 3)
    np.testing.assert_array_equal(dut[0], a)
    np.testing.assert_array_equal(dut[1], b)
    assert DistinctTargets(np.stack([a, a])).shape == (1, M, 3)
    with pytest.raises(PlotInputError, match="no finite"):
        DistinctTargets(np.full((2, M, 3), np.nan))


def test_the_figures_are_saved(tmp_path):
    t = np.arange(1, 11) / 30.0
    path = PlotPointErrors(tmp_path / "a" / "e.png", t, np.ones((10, M)))
    assert path.read_bytes()[:8] == PNG_MAGIC
    path = PlotCentrelineShapes(
        tmp_path / "s.png", P_WF, _Shape(1.0), final=_Shape(0.8)
    )
    assert path.read_bytes()[:8] == PNG_MAGIC
