import math

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from drake_shapeservo.analysis.metrics import ShapeErrors
from drake_shapeservo.analysis.plots import (
    GRIPPER_END_MARKER_SIZE,
    GRIPPER_TRAJECTORY_ZORDER,
    NOT_EXCITED_FACECOLOR,
    NOT_EXCITED_FRACTION,
    NOT_EXCITED_NOTE,
    CircleAngles,
    CirclePoints,
    ExcitedAxes,
    MakeArcFitsFigure,
    MakeGripperTrajectoryFigure,
    MakeJacobianValidationFigure,
    MakeShapeErrorsFigure,
    MakeShapeFeaturesFigure,
    PlotArcFits,
    PlotGripperTrajectory,
    PlotInputError,
    PlotJacobianValidation,
    PlotShapeErrors,
    PlotShapeFeatures,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
Y0 = np.array([0.159, -0.207, 0.444, -0.178, 0.067, 0.998, -0.012])
YD = np.array([0.209, -0.246, 0.359, -0.179, -0.207, 0.935, 0.289])


def _Run(num=200):
    t = np.linspace(0.0, 60.0, num)
    s = np.exp(-t / 10.0)[:, None]
    y = YD + (Y0 - YD) * s
    y[:, 4:] /= np.linalg.norm(y[:, 4:], axis=1, keepdims=True)
    y[40:50] = np.nan  # dropped frames
    return t, y


def _AssertPng(path):
    assert path.exists()
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 5000


def _ArcPoints(y, angles):
    r, p_C, n = y[0], y[1:4], y[4:] / np.linalg.norm(y[4:])
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return p_C + r * (np.outer(np.cos(angles), u) + np.outer(np.sin(angles), v))


def test_shape_errors_plot(tmp_path):
    t, y = _Run()
    errors = ShapeErrors(y, YD)
    dut = MakeShapeErrorsFigure(t, errors, convergence_time_s=30.0)
    assert len(dut.axes) == 6
    labels = [ax.get_ylabel() for ax in dut.axes]
    assert labels[0] == "|r - r_d| [mm]" and "deg" in labels[2]
    # Values shown in millimetres, gaps kept as NaN.
    shown = dut.axes[0].lines[0].get_ydata()
    np.testing.assert_allclose(shown, 1e3 * errors["radius_m"])
    assert np.isnan(shown[45])
    path = PlotShapeErrors(tmp_path / "errors.png", t, errors, title="run")
    _AssertPng(path)
    with pytest.raises(PlotInputError):
        MakeShapeErrorsFigure(t, {"radius_m": errors["radius_m"]})


def test_shape_features_plot(tmp_path):
    t, y = _Run()
    dut = MakeShapeFeaturesFigure(t, y, YD)
    assert len(dut.axes) == 7
    np.testing.assert_allclose(dut.axes[0].lines[1].get_ydata(), YD[0])
    _AssertPng(PlotShapeFeatures(tmp_path / "f.png", t, y, YD))
    with pytest.raises(PlotInputError):
        MakeShapeFeaturesFigure(t[:-1], y, YD)


def test_gripper_trajectory_plot(tmp_path):
    t, y = _Run(50)
    K = t.size
    angles = np.linspace(0.0, math.pi / 2, 21)
    lines = np.stack(
        [
            _ArcPoints(y[k] if np.all(np.isfinite(y[k])) else YD, angles)
            for k in range(K)
        ]
    )
    p_WE = lines[:, -1, :].copy()
    p_WE[5] = np.nan
    dut = MakeGripperTrajectoryFigure(p_WE, rod_centerlines=lines, y=y)
    assert len(dut.axes) == 1
    ax = dut.axes[0]
    # Path + 2 rods + 2 fitted arcs.
    assert len(ax.lines) == 5
    # The last finite fit (frame 39; 40-49 are dropped) is drawn over the
    # span of the centreline of the same frame, end to end.
    final_arc = np.column_stack(ax.lines[-1].get_data_3d())
    np.testing.assert_allclose(final_arc[0], lines[39][0], atol=1e-9)
    np.testing.assert_allclose(final_arc[-1], lines[39][-1], atol=1e-9)
    _AssertPng(
        PlotGripperTrajectory(
            tmp_path / "traj.png", p_WE, rod_centerlines=lines
        )
    )
    _AssertPng(PlotGripperTrajectory(tmp_path / "t2.png", p_WE, y=Y0))


def test_gripper_path_is_drawn_above_small_hollow_end_markers():
    t, y = _Run(50)
    p_WE = y[:, 1:4] + 0.01  # any path with gaps
    dut = MakeGripperTrajectoryFigure(p_WE, y=y)
    ax = dut.axes[0]
    # mplot3d would sort the artists by depth and ignore zorder.
    assert ax.computed_zorder is False
    path = next(a for a in ax.lines if a.get_label() == "gripper path")
    markers = ax.collections
    assert [m.get_label() for m in markers] == ["start", "end"]
    assert path.get_zorder() == GRIPPER_TRAJECTORY_ZORDER["path"]
    assert all(path.get_zorder() > m.get_zorder() for m in markers)
    fits = [a for a in ax.lines if a is not path]
    assert all(m.get_zorder() > f.get_zorder() for m in markers for f in fits)
    for m in markers:
        np.testing.assert_array_equal(m.get_sizes(), [GRIPPER_END_MARKER_SIZE])
        assert m.get_facecolor().size == 0 or np.all(
            m.get_facecolor()[:, 3] == 0
        )
    # Start and end sit on the first and last finite samples (40-49 are
    # gaps).
    start = np.array(markers[0]._offsets3d).ravel()
    np.testing.assert_allclose(start, p_WE[0])
    end = np.array(markers[1]._offsets3d).ravel()
    np.testing.assert_allclose(end, p_WE[39])


def test_circle_points_and_angles_agree():
    angles = np.array([-3.0, -1.0, 0.0, 0.5, 2.0, 3.1])
    for y in (Y0, YD, np.array([0.1, 0, 0, 0, 1.0, 0, 0])):
        points = np.vstack(
            [CirclePoints(y, angles=(a, a), num=1) for a in angles]
        )
        np.testing.assert_allclose(
            np.linalg.norm(points - y[1:4], axis=1), y[0]
        )
        np.testing.assert_allclose(CircleAngles(y, points), angles, atol=1e-12)
        # Increasing angles run counter-clockwise about n.
        d0, d1 = points[2] - y[1:4], points[3] - y[1:4]
        assert np.cross(d0, d1) @ y[4:7] > 0


def test_jacobian_validation_plot(tmp_path):
    t = np.linspace(0.0, 10.0, 100)
    measured = np.column_stack([np.sin(t + k) for k in range(6)])
    paper = measured.copy()
    paper[:, 2] *= -1.0
    paper[10:20] = np.nan
    dut = MakeJacobianValidationFigure(
        t, {"exact": measured, "paper": paper}, measured
    )
    assert len(dut.axes) == 12
    texts = [ax.texts[0].get_text() for ax in dut.axes]
    # Row-major: axes[2 * i + j] is row i, column j.
    assert texts[0].startswith("sign 100%")
    assert "corr +1.00" in texts[0]
    assert texts[5].startswith("sign 0%")
    single = MakeJacobianValidationFigure(t, measured, measured)
    assert len(single.axes) == 6
    _AssertPng(
        PlotJacobianValidation(
            tmp_path / "jac.png",
            t,
            {"exact": measured, "paper": paper},
            measured,
        )
    )
    with pytest.raises(PlotInputError):
        MakeJacobianValidationFigure(t, measured[:, :5], measured)


def _Increments():
    t = np.linspace(0.0, 10.0, 100)
    # rad for the rotations, m for the translations: rot_z and y barely
    # move (2% of their unit's largest), rot_y moves 10%.
    amplitude = np.array([0.02, 0.002, 0.0004, 0.005, 1e-4, 0.004])
    measured = amplitude * np.column_stack([np.sin(t + k) for k in range(6)])
    return t, measured


def test_excited_axes_are_judged_within_their_unit():
    t, measured = _Increments()
    assert ExcitedAxes(measured) == [0, 1, 3, 5]
    assert ExcitedAxes(measured, fraction=0.15) == [0, 3, 5]
    # The translations are not compared with the (larger) rotations.
    measured[:, 3:] *= 1e-3
    assert ExcitedAxes(measured) == [0, 1, 3, 5]
    # NaN samples are skipped; an axis with no motion is not excited.
    measured[::3] = np.nan
    measured[:, 0] = 0.0
    assert ExcitedAxes(measured) == [1, 2, 3, 5]
    assert 0.0 < NOT_EXCITED_FRACTION < 0.1
    with pytest.raises(PlotInputError):
        ExcitedAxes(measured, fraction=1.0)


def _GreyedRows(fig, columns):
    greyed = []
    for k, ax in enumerate(fig.axes):
        grey = ax.get_facecolor() == to_rgba(NOT_EXCITED_FACECOLOR)
        noted = any(x.get_text() == NOT_EXCITED_NOTE for x in ax.texts)
        assert grey == noted
        if grey:
            greyed.append(divmod(k, columns))
    return greyed


def test_jacobian_validation_greys_the_axes_the_task_does_not_excite():
    t, measured = _Increments()
    dut = MakeJacobianValidationFigure(
        t, {"exact": measured, "paper": 2 * measured}, measured
    )
    assert _GreyedRows(dut, 2) == [(2, 0), (2, 1), (4, 0), (4, 1)]
    # The caller's own choice (the experiment's judged axes) wins.
    dut = MakeJacobianValidationFigure(
        t, measured, measured, excited=[0, 3, 4, 5]
    )
    assert _GreyedRows(dut, 1) == [(1, 0), (2, 0)]
    dut = MakeJacobianValidationFigure(t, measured, measured, excited=range(6))
    assert _GreyedRows(dut, 1) == []
    for bad in ([6], [0, 0]):
        with pytest.raises(PlotInputError, match="excited"):
            MakeJacobianValidationFigure(t, measured, measured, excited=bad)


def test_arc_fits_plot(tmp_path):
    rng = np.random.default_rng(0)
    fits = [Y0, YD, Y0 * [1.2, 1, 1, 1, 1, 1, 1]]
    clouds = [
        _ArcPoints(f, rng.uniform(0, 2, 200))
        + 0.002 * rng.standard_normal((200, 3))
        for f in fits
    ]
    dut = MakeArcFitsFigure(clouds, fits)
    assert len(dut.axes) == 3
    views = {(ax.elev, ax.azim) for ax in dut.axes}
    assert views == {(25.0, -60.0)}
    _AssertPng(PlotArcFits(tmp_path / "arcs.png", clouds[:1], fits[:1]))
    _AssertPng(
        PlotArcFits(
            tmp_path / "arcs4.png", clouds + clouds[:1], fits + fits[:1]
        )
    )
    with pytest.raises(PlotInputError):
        MakeArcFitsFigure(clouds * 2, fits * 2)
    with pytest.raises(PlotInputError):
        MakeArcFitsFigure(clouds, fits[:2])
