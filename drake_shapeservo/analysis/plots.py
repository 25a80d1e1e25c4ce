"""Figures of closed-loop runs and experiments (matplotlib, no windows).

Every ``Plot*`` function saves a PNG (or any format matplotlib infers from
the suffix) and returns the saved path; the matching ``Make*Figure``
function returns the :class:`matplotlib.figure.Figure` for callers that want
to adjust or inspect it. Figures are built with the object-oriented API
(``matplotlib.figure.Figure`` and its Agg canvas), never ``pyplot``: no
window opens, no global figure state leaks, and it works headless whatever
``MPLBACKEND`` says.

Inputs follow :mod:`drake_shapeservo.analysis.metrics`: features
``y = [r, p_C, n]``
in the world frame W (metres), errors as returned by
:func:`~drake_shapeservo.analysis.metrics.ShapeErrors` (metres and degrees; the
plots show millimetres). NaN marks invalid frames and shows as a gap.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from drake_shapeservo.analysis.metrics import ERROR_KEYS
from drake_shapeservo.analysis.statistics import Correlation, SignAgreement
from drake_shapeservo.common.errors import ShapeServoError

DPI = 120

#: Default axis names of a pose increment [rotation (3); translation (3)].
POSE_INCREMENT_LABELS = (
    "rot x [rad]",
    "rot y [rad]",
    "rot z [rad]",
    "x [m]",
    "y [m]",
    "z [m]",
)

#: Drawing order in the gripper-trajectory figure (higher is on top): the
#: rods, the fitted arcs over them, the start and end markers, and the
#: gripper's path above everything.
GRIPPER_TRAJECTORY_ZORDER = {"rod": 1.0, "fit": 2.0, "ends": 3.0, "path": 4.0}

#: Marker area of the gripper's start and end, points^2 (hollow markers,
#: small enough that the path stays visible through them).
GRIPPER_END_MARKER_SIZE = 25.0

_FEATURE_LABELS = (
    "r [m]",
    "x_C [m]",
    "y_C [m]",
    "z_C [m]",
    "n_x [-]",
    "n_y [-]",
    "n_z [-]",
)


class PlotInputError(ShapeServoError, ValueError):
    """Data handed to a plot has the wrong shape or is inconsistent."""


def _Save(fig: Figure, path) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def _Array(name: str, value, ndim: int | None = None, last=None):
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise PlotInputError(f"{name} must be numeric: {e}") from e
    if ndim is not None and array.ndim != ndim:
        raise PlotInputError(
            f"{name} must have {ndim} dimensions, got shape {array.shape}."
        )
    if last is not None and array.shape[-1] != last:
        raise PlotInputError(
            f"{name} must have last dimension {last}, got {array.shape}."
        )
    return array


def _Times(t, num_frames: int) -> np.ndarray:
    t = _Array("t", t, ndim=1)
    if t.shape[0] != num_frames:
        raise PlotInputError(
            f"t has {t.shape[0]} samples but the data has {num_frames}."
        )
    return t


def MakeShapeErrorsFigure(
    t,
    errors: Mapping[str, np.ndarray],
    *,
    title: str | None = None,
    convergence_time_s: float | None = None,
) -> Figure:
    """The paper's shape-error figure: 3 rows x 2 columns.

    Left column: |r - r_d| (mm), angle(n, n_d) (deg), |p_C - p_Cd| (mm);
    right column: |x_C - x_Cd|, |y_C - y_Cd|, |z_C - z_Cd| (mm), as in the
    paper's "left three" and "right three" panels.

    Args:
        t: (K,) times, seconds.
        errors: dict with the keys of ``analysis.ERROR_KEYS`` (metres and
            degrees), each (K,); NaN = invalid frame (drawn as a gap).
        title: optional figure title.
        convergence_time_s: if given, a dashed vertical line on every panel.
    """
    missing = [k for k in ERROR_KEYS if k not in errors]
    if missing:
        raise PlotInputError(
            f"errors lacks {missing}; pass analysis.ShapeErrors(y, y_d)."
        )
    data = {k: _Array(k, errors[k], ndim=1) for k in ERROR_KEYS}
    t = _Times(t, data["radius_m"].shape[0])
    panels = (
        ("radius_m", 1e3, "|r - r_d| [mm]"),
        ("center_x_m", 1e3, "|x_C - x_Cd| [mm]"),
        ("normal_deg", 1.0, "angle(n, n_d) [deg]"),
        ("center_y_m", 1e3, "|y_C - y_Cd| [mm]"),
        ("center_m", 1e3, "|p_C - p_Cd| [mm]"),
        ("center_z_m", 1e3, "|z_C - z_Cd| [mm]"),
    )
    fig = Figure(figsize=(10, 7.5), layout="tight")
    axes = fig.subplots(3, 2, sharex=True)
    for ax, (key, factor, label) in zip(axes.flat, panels, strict=True):
        ax.plot(t, data[key] * factor, color="C0", lw=1.2)
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        if convergence_time_s is not None:
            ax.axvline(
                convergence_time_s,
                color="C3",
                ls="--",
                lw=1.0,
                label=f"converged {convergence_time_s:.1f} s",
            )
    if convergence_time_s is not None:
        axes[0, 0].legend(loc="upper right", fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return fig


def PlotShapeErrors(
    path,
    t,
    errors: Mapping[str, np.ndarray],
    *,
    title: str | None = None,
    convergence_time_s: float | None = None,
) -> pathlib.Path:
    """Saves :func:`MakeShapeErrorsFigure` to ``path``; returns the path."""
    return _Save(
        MakeShapeErrorsFigure(
            t, errors, title=title, convergence_time_s=convergence_time_s
        ),
        path,
    )


def MakeShapeFeaturesFigure(t, y, y_d, *, title: str | None = None) -> Figure:
    """The 7 features (solid) against their targets (dashed), 7 panels.

    Args:
        t: (K,) times, seconds.
        y: (K, 7) features [r, p_C, n] in W; NaN rows are gaps.
        y_d: (K, 7) or (7,) desired features.
    """
    y = _Array("y", y, ndim=2, last=7)
    t = _Times(t, y.shape[0])
    y_d = np.broadcast_to(_Array("y_d", y_d, last=7), y.shape)
    fig = Figure(figsize=(10, 8), layout="tight")
    grid = fig.subplots(4, 2, sharex=True)
    # Left column r, p_C; right column n; the eighth cell stays empty.
    cells = [grid[0, 0], grid[1, 0], grid[2, 0], grid[3, 0]]
    cells += [grid[0, 1], grid[1, 1], grid[2, 1]]
    fig.delaxes(grid[3, 1])
    for i, ax in enumerate(cells):
        ax.plot(t, y[:, i], color="C0", lw=1.2, label="estimated")
        ax.plot(t, y_d[:, i], color="k", ls="--", lw=1.0, label="desired")
        ax.set_ylabel(_FEATURE_LABELS[i])
        ax.grid(True, alpha=0.3)
    cells[0].legend(loc="best", fontsize="small")
    cells[3].set_xlabel("t [s]")
    cells[6].set_xlabel("t [s]")
    cells[6].xaxis.set_tick_params(labelbottom=True)
    if title:
        fig.suptitle(title)
    return fig


def PlotShapeFeatures(
    path, t, y, y_d, *, title: str | None = None
) -> pathlib.Path:
    """Saves :func:`MakeShapeFeaturesFigure` to ``path``; returns the path."""
    return _Save(MakeShapeFeaturesFigure(t, y, y_d, title=title), path)


def _CircleBasis(y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, n): orthonormal, u and v in the circle's plane, u x v = n."""
    n = y[4:7] / np.linalg.norm(y[4:7])
    u = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u), n


def CirclePoints(y, *, angles=None, num: int = 200) -> np.ndarray:
    """Points on the circle of a feature y, or on an arc of it.

    The circle is parametrised by the angle s about n (counter-clockwise
    about n) from a fixed in-plane direction u:
    ``p(s) = p_C + r (cos(s) u + sin(s) v)``; :func:`CircleAngles` gives
    the s of given points, so an arc from point A to point B is
    ``angles = (s_A, s_B)`` (s_B > s_A runs counter-clockwise about n).

    Args:
        y: feature [r, p_C (3), n (3)] in W, metres (n need not be unit).
        angles: (start, end) angles, rad; default the whole circle.
        num: number of points, start and end included.

    Returns:
        (num, 3) points in W, metres.
    """
    y = np.asarray(y, dtype=float)
    u, v, _ = _CircleBasis(y)
    if angles is None:
        angles = (0.0, 2.0 * math.pi)
    s = np.linspace(angles[0], angles[1], num)
    return y[1:4] + y[0] * (np.outer(np.cos(s), u) + np.outer(np.sin(s), v))


def CircleAngles(y, points) -> np.ndarray:
    """Angles (rad, in (-pi, pi]) of points about n, as CirclePoints uses.

    Args:
        y: feature [r, p_C (3), n (3)] in W.
        points: (N, 3) points in W (projected onto the circle's plane).

    Returns:
        (N,) angles s such that CirclePoints(y, angles=(s, s)) is the
        point's projection onto the circle (for points off its centre).
    """
    y = np.asarray(y, dtype=float)
    u, v, _ = _CircleBasis(y)
    d = np.asarray(points, dtype=float).reshape(-1, 3) - y[1:4]
    return np.arctan2(d @ v, d @ u)


def _ArcSpan(y, points) -> tuple[float, float] | None:
    """Angle range, in CirclePoints' parametrisation, spanned by points."""
    angles = np.unwrap(CircleAngles(y, points))
    if angles.size < 2:
        return None
    return float(angles.min()), float(angles.max())


def _SetEqual3d(ax, points: np.ndarray) -> None:
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.size == 0:
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = max(0.5 * float(np.max(hi - lo)), 1e-3) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))


def _FirstLastFinite(rows: np.ndarray) -> list[int]:
    ok = np.flatnonzero(np.all(np.isfinite(rows.reshape(len(rows), -1)), 1))
    if ok.size == 0:
        return []
    return [int(ok[0])] if ok[0] == ok[-1] else [int(ok[0]), int(ok[-1])]


def MakeGripperTrajectoryFigure(
    p_WE,
    *,
    rod_centerlines=None,
    y=None,
    title: str | None = None,
) -> Figure:
    """3-D gripper trajectory with start/end markers and the rod.

    Args:
        p_WE: (K, 3) gripper positions in W, metres; NaN rows are gaps.
        rod_centerlines: optional (K, N+1, 3) ground-truth centrelines (or
            any (M, N+1, 3)); the first and last finite ones are drawn.
        y: optional (K, 7) or (7,) fitted features; the first and last
            finite ones are drawn as arcs (the span of the matching
            centreline when ``rod_centerlines`` has the same number of
            frames, else the full circle, dotted).
        title: optional title.
    """
    p_WE = _Array("p_WE", p_WE, ndim=2, last=3)
    fig = Figure(figsize=(7, 6.5), layout="tight")
    ax = fig.add_subplot(projection="3d")
    # Draw in the order of GRIPPER_TRAJECTORY_ZORDER, not by depth: the
    # gripper's path is a few centimetres long and would otherwise vanish
    # under its start and end markers.
    ax.computed_zorder = False
    everything = [p_WE]
    ax.plot(
        *p_WE.T,
        color="C0",
        lw=2.0,
        label="gripper path",
        zorder=GRIPPER_TRAJECTORY_ZORDER["path"],
    )
    ends = _FirstLastFinite(p_WE)
    if ends:
        for idx, (name, color, marker) in zip(
            (ends[0], ends[-1]),
            (("start", "C2", "o"), ("end", "C3", "s")),
            strict=True,
        ):
            ax.scatter(
                *p_WE[idx],
                s=GRIPPER_END_MARKER_SIZE,
                marker=marker,
                facecolors="none",
                edgecolors=color,
                linewidths=1.2,
                label=name,
                zorder=GRIPPER_TRAJECTORY_ZORDER["ends"],
            )
    lines = None
    if rod_centerlines is not None:
        lines = _Array("rod_centerlines", rod_centerlines, ndim=3, last=3)
        for i, (idx, style) in enumerate(
            zip(_FirstLastFinite(lines), (":", "-"), strict=False)
        ):
            ax.plot(
                *lines[idx].T,
                color="0.4",
                ls=style,
                lw=2.5,
                label=("initial rod" if i == 0 else "final rod"),
                zorder=GRIPPER_TRAJECTORY_ZORDER["rod"],
            )
            everything.append(lines[idx])
    if y is not None:
        y = _Array("y", y, last=7).reshape(-1, 7)
        for i, idx in enumerate(_FirstLastFinite(y)):
            span, style = None, ":"
            if lines is not None and lines.shape[0] == y.shape[0]:
                if np.all(np.isfinite(lines[idx])):
                    span, style = _ArcSpan(y[idx], lines[idx]), "-"
            arc = CirclePoints(y[idx], angles=span)
            ax.plot(
                *arc.T,
                color="k" if i else "C1",
                ls=style,
                lw=1.0,
                label=("initial fit" if i == 0 else "final fit"),
                zorder=GRIPPER_TRAJECTORY_ZORDER["fit"],
            )
            everything.append(arc)
    _SetEqual3d(ax, np.vstack(everything))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(title or "Gripper trajectory (world frame W)")
    return fig


def PlotGripperTrajectory(
    path, p_WE, *, rod_centerlines=None, y=None, title: str | None = None
) -> pathlib.Path:
    """Saves :func:`MakeGripperTrajectoryFigure`; returns the path."""
    return _Save(
        MakeGripperTrajectoryFigure(
            p_WE, rod_centerlines=rod_centerlines, y=y, title=title
        ),
        path,
    )


#: The pose-increment axes measured in one unit (rad, then m): an axis's
#: excitation is judged against the others of its unit only.
POSE_INCREMENT_UNIT_GROUPS = ((0, 1, 2), (3, 4, 5))

#: An axis whose measured increments' RMS is below this fraction of the
#: largest RMS among the axes of its unit is not excited: the fraction
#: below which SignAgreement treats a measured increment as noise.
NOT_EXCITED_FRACTION = SignAgreement.__kwdefaults__["relative_threshold"]

#: The note on the panel of an axis the task does not excite.
NOT_EXCITED_NOTE = "weakly excited: not judged"

#: Background of the panels of axes the task does not excite.
NOT_EXCITED_FACECOLOR = "0.88"


def ExcitedAxes(
    measured, *, fraction: float = NOT_EXCITED_FRACTION
) -> list[int]:
    """The pose-increment axes a task excites, judged by their spread.

    Axis i is excited when the RMS of its finite measured increments is at
    least ``fraction`` times the largest RMS among the axes of its unit
    (:data:`POSE_INCREMENT_UNIT_GROUPS`: rotations in rad and translations
    in m are not compared with each other).

    Args:
        measured: (K, 6) measured increments [rotation (3); translation
            (3)]; NaN samples are skipped.
        fraction: in [0, 1).

    Returns:
        The excited axes' indices, increasing.
    """
    measured = _Array("measured", measured, ndim=2, last=6)
    if not 0.0 <= fraction < 1.0:
        raise PlotInputError(f"fraction must be in [0, 1), got {fraction!r}.")
    finite = np.isfinite(measured)
    counts = finite.sum(axis=0)
    squares = np.where(finite, measured, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(counts > 0, np.sqrt(squares.sum(axis=0) / counts), 0.0)
    excited = []
    for group in POSE_INCREMENT_UNIT_GROUPS:
        largest = max(rms[i] for i in group)
        excited += [
            i for i in group if largest > 0 and rms[i] >= fraction * largest
        ]
    return sorted(excited)


def MakeJacobianValidationFigure(
    t,
    computed,
    measured,
    *,
    labels: Sequence[str] = POSE_INCREMENT_LABELS,
    title: str | None = None,
    excited: Sequence[int] | None = None,
) -> Figure:
    """Computed vs measured pose increments, 6 rows x one column per J.

    Each panel shows the measured increment (thick blue) and the computed
    one (thin red), as the paper does, and is annotated with the sign
    agreement and Pearson correlation from :mod:`analysis` (default
    threshold: 5% of the axis's largest |measured|). The rows of the axes
    the task does not excite are greyed and noted :data:`NOT_EXCITED_NOTE`:
    their agreement says little about the Jacobian.

    Args:
        t: (K,) times, seconds.
        computed: (K, 6) increments from one Jacobian, or a dict
            {name: (K, 6)} for several side by side (e.g. {"exact": ...,
            "paper": ...}).
        measured: (K, 6) measured increments [rotation (3); translation
            (3)].
        labels: 6 axis names with units.
        title: optional title.
        excited: the indices (0 to 5) of the axes the task excites;
            default :func:`ExcitedAxes` of ``measured``.
    """
    measured = _Array("measured", measured, ndim=2, last=6)
    t = _Times(t, measured.shape[0])
    excited = _ExcitedIndices(measured, excited)
    if not isinstance(computed, Mapping):
        computed = {"computed": computed}
    if not computed:
        raise PlotInputError("computed must hold at least one Jacobian.")
    series = {}
    for name, value in computed.items():
        value = _Array(f"computed[{name!r}]", value, ndim=2, last=6)
        if value.shape != measured.shape:
            raise PlotInputError(
                f"computed[{name!r}] {value.shape} must match measured "
                f"{measured.shape}."
            )
        series[name] = value
    if len(labels) != 6:
        raise PlotInputError(f"labels must hold 6 names, got {len(labels)}.")
    columns = len(series)
    fig = Figure(figsize=(4.5 * columns + 1, 10), layout="tight")
    axes = fig.subplots(6, columns, sharex=True, squeeze=False)
    for j, (name, value) in enumerate(series.items()):
        agree = SignAgreement(value, measured)
        corr = Correlation(value, measured)
        for i in range(6):
            ax = axes[i, j]
            ax.plot(t, measured[:, i], color="C0", lw=2.2, label="measured")
            ax.plot(t, value[:, i], color="C3", lw=0.9, label="computed")
            ax.axhline(0.0, color="0.6", lw=0.5)
            ax.grid(True, alpha=0.3)
            ax.text(
                0.01,
                0.97,
                f"sign {_Pct(agree[i])}  corr {_Num(corr[i])}",
                transform=ax.transAxes,
                va="top",
                fontsize="small",
                bbox={"facecolor": "white", "alpha": 0.7, "lw": 0},
            )
            if j == 0:
                ax.set_ylabel(labels[i])
            if i not in excited:
                _GreyNotExcited(ax)
        axes[0, j].set_title(name)
        axes[-1, j].set_xlabel("t [s]")
    axes[0, -1].legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def _ExcitedIndices(measured: np.ndarray, excited) -> set[int]:
    if excited is None:
        return set(ExcitedAxes(measured))
    indices = {int(i) for i in excited}
    if not indices <= set(range(6)) or len(indices) != len(list(excited)):
        raise PlotInputError(
            f"excited must name distinct axes 0 to 5, got {list(excited)}."
        )
    return indices


def _GreyNotExcited(ax) -> None:
    ax.set_facecolor(NOT_EXCITED_FACECOLOR)
    ax.text(
        0.99,
        0.03,
        NOT_EXCITED_NOTE,
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize="small",
        style="italic",
        color="0.3",
    )


def _Pct(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{100 * value:.0f}%"


def _Num(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:+.2f}"


def PlotJacobianValidation(
    path,
    t,
    computed,
    measured,
    *,
    labels: Sequence[str] = POSE_INCREMENT_LABELS,
    title: str | None = None,
    excited: Sequence[int] | None = None,
) -> pathlib.Path:
    """Saves :func:`MakeJacobianValidationFigure`; returns the path."""
    return _Save(
        MakeJacobianValidationFigure(
            t,
            computed,
            measured,
            labels=labels,
            title=title,
            excited=excited,
        ),
        path,
    )


def MakeArcFitsFigure(
    clouds: Sequence,
    fits: Sequence,
    *,
    titles: Sequence[str] | None = None,
    elev: float = 25.0,
    azim: float = -60.0,
) -> Figure:
    """Point clouds with their fitted arcs, up to 4 panels, one view.

    Each panel: the cloud as green points, the fitted circle as a black
    line, the plane normal as a red arrow from the centre (length r / 2),
    and the plane as a translucent disc. All panels share the camera view
    (``elev``, ``azim`` in degrees) and each has equal axis scales.

    Args:
        clouds: 1 to 4 arrays (N_i, 3) of points in W, metres.
        fits: as many fitted features y (7,) = [r, p_C, n].
        titles: optional panel titles.
    """
    if not 1 <= len(clouds) <= 4 or len(fits) != len(clouds):
        raise PlotInputError(
            f"Give 1 to 4 clouds and one fit per cloud, got {len(clouds)} "
            f"clouds and {len(fits)} fits."
        )
    if titles is not None and len(titles) != len(clouds):
        raise PlotInputError("titles must have one entry per cloud.")
    count = len(clouds)
    rows, cols = (1, count) if count <= 2 else (2, 2)
    fig = Figure(figsize=(5 * cols, 4.6 * rows), layout="tight")
    for k, (cloud, fit) in enumerate(zip(clouds, fits, strict=True)):
        cloud = _Array(f"clouds[{k}]", cloud, ndim=2, last=3)
        fit = _Array(f"fits[{k}]", fit, ndim=1, last=7)
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        ax.scatter(*cloud.T, color="tab:green", s=4, alpha=0.6, label="cloud")
        circle = CirclePoints(fit)
        ax.plot(*circle.T, color="k", lw=1.5, label="fitted circle")
        r, p_C = fit[0], fit[1:4]
        n = fit[4:7] / np.linalg.norm(fit[4:7])
        ax.plot_trisurf(
            *np.vstack([p_C, circle[::8]]).T,
            triangles=_FanTriangles(circle[::8].shape[0]),
            color="tab:red",
            alpha=0.08,
            linewidth=0,
        )
        ax.quiver(
            *p_C,
            *(0.5 * r * n),
            color="tab:red",
            lw=2,
            arrow_length_ratio=0.2,
            label="normal n",
        )
        ax.scatter(*p_C, color="tab:red", s=15)
        _SetEqual3d(ax, np.vstack([cloud, circle]))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        label = titles[k] if titles is not None else f"Case {k + 1}"
        ax.set_title(f"{label}: r = {1e3 * r:.1f} mm")
        if k == 0:
            ax.legend(loc="upper left", fontsize="small")
    return fig


def _FanTriangles(num_rim: int) -> np.ndarray:
    rim = np.arange(1, num_rim + 1)
    return np.column_stack([np.zeros(num_rim, int), rim, np.roll(rim, -1)])


def PlotArcFits(
    path,
    clouds: Sequence,
    fits: Sequence,
    *,
    titles: Sequence[str] | None = None,
    elev: float = 25.0,
    azim: float = -60.0,
) -> pathlib.Path:
    """Saves :func:`MakeArcFitsFigure`; returns the path."""
    return _Save(
        MakeArcFitsFigure(clouds, fits, titles=titles, elev=elev, azim=azim),
        path,
    )
