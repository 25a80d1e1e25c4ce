"""The shapes figure's layout: no axis label runs into another panel's
(the 3-D view's z label used to overlap the top view's y label)."""

import itertools

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg

from drake_shapeservo.analysis.centreline_plots import (
    MakeCentrelineShapesFigure,
)

M = 5
P_WF = np.array([0.1, -0.2, 0.3])


def _Shape(lift):
    s = 0.5 * np.arange(1, M + 1) / M
    return P_WF + np.column_stack([s, 0 * s, lift * s**2])


def test_no_axis_label_of_the_shapes_figure_overlaps_another_panels():
    fig = MakeCentrelineShapesFigure(
        P_WF, np.stack([_Shape(1.0)]), start=_Shape(0.0), final=_Shape(0.9)
    )
    FigureCanvasAgg(fig)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax3d, top, side = fig.axes
    panels = {
        "3d": [ax3d.xaxis, ax3d.yaxis, ax3d.zaxis],
        "top": [top.xaxis, top.yaxis],
        "side": [side.xaxis, side.yaxis],
    }
    extents = {
        name: [a.get_tightbbox(renderer) for a in axes]
        for name, axes in panels.items()
    }
    assert ax3d.zaxis.label.get_text() == "z [m]"
    for a, b in itertools.combinations(extents, 2):
        for box_a in extents[a]:
            for box_b in extents[b]:
                assert not box_a.overlaps(box_b), (a, b)
    # The z label itself against the top view's y label (the old overlap).
    assert not ax3d.zaxis.label.get_window_extent(renderer).overlaps(
        top.yaxis.label.get_window_extent(renderer)
    )
