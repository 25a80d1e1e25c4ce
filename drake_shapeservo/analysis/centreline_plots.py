"""Figures of a centreline run (matplotlib's object API, no windows).

- :func:`MakePointErrorsFigure`: each of the M points' distance to its
  target over time (one thin line per point, coloured from the clamp to
  the grasp) above the frame's max and RMS;
- :func:`MakeCentrelineShapesFigure`: the target, start and final rods in
  a 3-D view and two projections (top x-y, side x-z, world frame W), the
  clamp F and the grasp G marked, the estimated points as dots and, in
  simulation, the true centrelines.

As in ``analysis.plots``: every ``Plot*`` saves and returns the path, NaN
is a gap, lengths come in m and show in mm (errors) or m (shapes). Inputs
are checked by ``analysis.plots``' PlotInputError.
"""

from __future__ import annotations

import pathlib

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from drake_shapeservo.analysis.centreline_metrics import (
    MaxPointError,
    RmsPointError,
)
from drake_shapeservo.analysis.plots import (
    PlotInputError,
    _Array,
    _Save,
    _SetEqual3d,
    _Times,
)

#: The panels of the shapes figure: the 3-D view, then the projections
#: (title, the two W axes shown).
SHAPE_PROJECTIONS = (("top (x-y)", (0, 1)), ("side (x-z)", (0, 2)))

#: How each rod is drawn: (label, colour, line style).
ROD_STYLES = {
    "target": ("target", "C3", "-"),
    "earlier_target": ("earlier targets", "C3", ":"),
    "start": ("start (estimated)", "C0", "--"),
    "final": ("final (estimated)", "C2", "-"),
    "true_start": ("start (true)", "0.55", "--"),
    "true_final": ("final (true)", "0.3", "-"),
}


def MakePointErrorsFigure(
    t,
    errors,
    *,
    title: str | None = None,
    convergence_time_s: float | None = None,
) -> Figure:
    """Point errors over time: each point's, then the max and the RMS.

    Args:
      t: (K,) frame times, s.
      errors: (K, M) distances of the points to their targets, m
        (analysis.centreline_metrics.PointErrors; NaN rows = invalid).
      title: optional figure title.
      convergence_time_s: if given (from t[0]), a dashed vertical line.
    """
    errors = _Array("errors", errors, ndim=2)
    t = _Times(t, errors.shape[0])
    num_points = errors.shape[1]
    fig = Figure(figsize=(9, 6.5), layout="tight")
    top, bottom = fig.subplots(2, 1, sharex=True)
    colours = colormaps["viridis"](np.linspace(0.0, 0.9, num_points))
    for j in range(num_points):
        top.plot(
            t,
            errors[:, j] * 1e3,
            color=colours[j],
            lw=0.9,
            label=f"point {j + 1}" if j in (0, num_points - 1) else None,
        )
    top.set_ylabel("|p_j - p_jd| [mm]")
    top.set_title(
        f"each of the {num_points} points (1 next to the clamp F, "
        f"{num_points} the grasp G)",
        fontsize="medium",
    )
    bottom.plot(t, MaxPointError(errors) * 1e3, color="C3", lw=1.4, label="max")
    bottom.plot(t, RmsPointError(errors) * 1e3, color="C0", lw=1.2, label="rms")
    bottom.set_ylabel("point error [mm]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        if convergence_time_s is not None and t.size:
            ax.axvline(t[0] + convergence_time_s, color="k", ls="--", lw=0.8)
        ax.legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def PlotPointErrors(
    path,
    t,
    errors,
    *,
    title: str | None = None,
    convergence_time_s: float | None = None,
) -> pathlib.Path:
    """Saves :func:`MakePointErrorsFigure`; returns the path."""
    return _Save(
        MakePointErrorsFigure(
            t, errors, title=title, convergence_time_s=convergence_time_s
        ),
        path,
    )


def _Points(name: str, value, *, allow_none: bool = True):
    if value is None and allow_none:
        return None
    points = _Array(name, value)
    if points.ndim == 1 and points.size % 3 == 0:
        points = points.reshape(-1, 3)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
        raise PlotInputError(
            f"{name} must be (M, 3) points in W (or 3M point-major); got "
            f"{np.shape(value)}."
        )
    return points


def _Targets(targets) -> np.ndarray:
    array = _Array("targets", targets)
    if array.ndim == 1 and array.size % 3 == 0:
        array = array.reshape(-1, 3)
    if array.ndim == 2:
        array = array[np.newaxis]
    if array.ndim != 3 or array.shape[-1] != 3 or array.shape[0] < 1:
        raise PlotInputError(
            "targets must be (M, 3) points or (S, M, 3) shapes of a "
            f"sequence; got {np.shape(targets)}."
        )
    return array


def _Rods(p_WF, targets, estimated: dict, true: dict) -> list:
    """(style key, polyline, draw dots) per rod, F prepended to the
    estimated and target points (their s_j start after F)."""
    rods = []
    for i, shape in enumerate(targets):
        key = "target" if i == len(targets) - 1 else "earlier_target"
        rods.append((key, np.vstack([p_WF, shape]), True))
    for key, points in estimated.items():
        if points is not None:
            rods.append((key, np.vstack([p_WF, points]), True))
    for key, nodes in true.items():
        if nodes is not None:
            rods.append((key, nodes, False))
    return rods


def MakeCentrelineShapesFigure(
    p_WF,
    targets,
    *,
    start=None,
    final=None,
    true_start=None,
    true_final=None,
    p_WG_start=None,
    p_WG_final=None,
    title: str | None = None,
) -> Figure:
    """The target, start and final rods: a 3-D view and two projections.

    Args:
      p_WF: (3,) the clamp F in W, m (each rod drawn from it).
      targets: (M, 3) the target's points (or 3M point-major), or
        (S, M, 3) a sequence's
        shapes in order (the last solid, earlier ones dotted).
      start, final: optional (M, 3) estimated points at the first and last
        valid frames, m (dots on a line from F).
      true_start, true_final: optional (N+1, 3) true centrelines (nodes,
        F first), m (simulation).
      p_WG_start, p_WG_final: optional (3,) the grasp G at the start and
        the end, m (marked).
      title: optional figure title.
    """
    p_WF = _Array("p_WF", p_WF, ndim=1, last=3)
    targets = _Targets(targets)
    estimated = {
        "start": _Points("start", start),
        "final": _Points("final", final),
    }
    true = {
        "true_start": _Points("true_start", true_start),
        "true_final": _Points("true_final", true_final),
    }
    grasps = [
        (name, _Array(name, g, ndim=1, last=3), marker)
        for name, g, marker in (
            ("p_WG_start", p_WG_start, "o"),
            ("p_WG_final", p_WG_final, "s"),
        )
        if g is not None
    ]
    rods = _Rods(p_WF, targets, estimated, true)
    fig = Figure(figsize=(13, 5), layout="constrained")
    # The 3-D view in a subfigure of its own: constrained layout spaces
    # subfigures by their full extent, so the 3-D axes' z label (drawn
    # outside its axes box) cannot run into the top view's y label.
    left, right = fig.subfigures(1, 2, width_ratios=[1.0, 2.0], wspace=0.04)
    ax3d = left.add_subplot(1, 1, 1, projection="3d")
    flat = [right.add_subplot(1, 2, 1 + i) for i in range(2)]
    labelled = set()
    for key, line, dots in rods:
        label, colour, style = ROD_STYLES[key]
        label = None if label in labelled else label
        labelled.add(ROD_STYLES[key][0])
        ax3d.plot(*line.T, color=colour, ls=style, lw=1.6, label=label)
        for ax, (_, (a, b)) in zip(flat, SHAPE_PROJECTIONS, strict=True):
            ax.plot(line[:, a], line[:, b], color=colour, ls=style, lw=1.6)
        if dots:
            ax3d.scatter(*line[1:].T, color=colour, s=9)
            for ax, (_, (a, b)) in zip(flat, SHAPE_PROJECTIONS, strict=True):
                ax.scatter(line[1:, a], line[1:, b], color=colour, s=9)
    marks = [("clamp F", p_WF, "k", "^")] + [
        (f"grasp G ({name[5:]})", g, "m", marker) for name, g, marker in grasps
    ]
    for label, p, colour, marker in marks:
        ax3d.scatter(*p, color=colour, marker=marker, s=40, label=label)
        for ax, (_, (a, b)) in zip(flat, SHAPE_PROJECTIONS, strict=True):
            ax.scatter(p[a], p[b], color=colour, marker=marker, s=40)
    everything = np.vstack([line for _, line, _ in rods] + [p_WF[None]])
    _SetEqual3d(ax3d, everything)
    ax3d.set_xlabel("x [m]")
    ax3d.set_ylabel("y [m]")
    ax3d.set_zlabel("z [m]")
    ax3d.legend(loc="upper left", fontsize="x-small")
    names = "xyz"
    for ax, (name, (a, b)) in zip(flat, SHAPE_PROJECTIONS, strict=True):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{names[a]} [m]")
        ax.set_ylabel(f"{names[b]} [m]")
        ax.set_title(name, fontsize="medium")
        ax.grid(True, alpha=0.3)
    fig.suptitle(title or "Target, start and final rods (world frame W)")
    return fig


def PlotCentrelineShapes(path, p_WF, targets, **kwargs) -> pathlib.Path:
    """Saves :func:`MakeCentrelineShapesFigure`; returns the path."""
    return _Save(MakeCentrelineShapesFigure(p_WF, targets, **kwargs), path)


def DistinctTargets(points_desired) -> np.ndarray:
    """The distinct target shapes of a run, in the order they were first
    commanded: (S, M, 3) from the logged (K, M, 3) desired points (one for
    a fixed target, a sequence's shapes for a sequence)."""
    d = _Array("points_desired", points_desired, ndim=3, last=3)
    shapes = []
    for frame in d:
        if not np.all(np.isfinite(frame)):
            continue
        if not shapes or not np.array_equal(frame, shapes[-1]):
            if not any(np.array_equal(frame, s) for s in shapes):
                shapes.append(frame)
    if not shapes:
        raise PlotInputError("points_desired has no finite frame to draw.")
    return np.stack(shapes)
