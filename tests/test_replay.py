"""The Meshcat replay: framed on the rod, with the target and fitted arcs.

The last test opens a run's replay.html in headless Chromium (Debian's
``chromium``; .ci/run installs it) and counts the rod's pixels in the
screenshot.
"""

import base64
import math
import shutil
import struct
import subprocess

import numpy as np
import pytest
from matplotlib.image import imread
from pydrake.geometry import Meshcat

from drake_shapeservo.analysis.plots import CircleAngles, CirclePoints
from drake_shapeservo.closed_loop import (
    BuildClosedLoop,
    MeasureClosedLoop,
    SimulateClosedLoop,
    WriteClosedLoopOutputs,
)
from drake_shapeservo.closed_loop.replay import (
    FITTED_ARCS_PATH,
    NUM_ARC_POINTS,
    ROD_OPACITY,
    TARGET_ARC_PATH,
    TARGET_ARC_RGBA,
    FittedArcKeyframes,
    ReplayArcs,
    ReplayCameraPose,
    ReplayError,
    ReplayFrames,
    RodGeometryPaths,
)
from drake_shapeservo.scenario import LoadScenario

# A circle in the x-z plane, normal +y, radius 0.1 about (0, 0, -0.1).
Y = np.array([0.1, 0.0, 0.0, -0.1, 0.0, 1.0, 0.0])


def _OnCircle(angle):
    return CirclePoints(Y, angles=(angle, angle), num=1)[0]


def _ArcLength(points):
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def _InView(points, camera, target, fov_y, aspect):
    """(horizontal, vertical) |tan| of the points' directions off the
    view axis, over the field's half-width tangents (<= 1: in view)."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = points - camera
    depth = d @ forward
    assert np.all(depth > 0)
    tan_y = math.tan(math.radians(fov_y / 2))
    return (
        np.abs(d @ right) / depth / (aspect * tan_y),
        np.abs(d @ up) / depth / tan_y,
    )


def test_camera_looks_at_the_box_centre_from_the_eye_side():
    rng = np.random.default_rng(3)
    points = rng.uniform([-0.4, 0.25, -0.2], [0.0, 0.35, 0.05], (50, 3))
    points[7] = np.nan  # skipped
    eye = np.array([-0.2, 2.0, 0.5])
    camera, target = ReplayCameraPose(
        points, eye, fov_y_degrees=60.0, aspect=1.5, margin=1.25
    )
    finite = points[np.all(np.isfinite(points), axis=1)]
    centre = 0.5 * (finite.min(axis=0) + finite.max(axis=0))
    np.testing.assert_allclose(target, centre)
    side = (camera - target) / np.linalg.norm(camera - target)
    np.testing.assert_allclose(
        side, (eye - centre) / np.linalg.norm(eye - centre)
    )
    # Every point is in view with the margin, and one is on its edge: the
    # points fill the view (here the box is wide: the width decides).
    horizontal, vertical = _InView(finite, camera, target, 60.0, 1.5)
    assert max(horizontal.max(), vertical.max()) == pytest.approx(1 / 1.25)
    assert horizontal.max() > vertical.max()
    # A narrower window: the camera steps back.
    narrow, _ = ReplayCameraPose(
        points, eye, fov_y_degrees=60.0, aspect=1.0, margin=1.25
    )
    assert np.linalg.norm(narrow - target) > np.linalg.norm(camera - target)
    # An eye at the centre: look from above; a single point: from close by.
    camera, _ = ReplayCameraPose(points, centre)
    assert camera[2] > centre[2] and np.allclose(camera[:2], centre[:2])
    camera, target = ReplayCameraPose(points[:1], eye)
    assert np.linalg.norm(camera - target) == pytest.approx(0.05)
    with pytest.raises(ReplayError, match="finite point"):
        ReplayCameraPose(np.full((3, 3), np.nan), eye)


@pytest.mark.parametrize("direction", [1, -1])
def test_arcs_run_from_f_in_the_model_direction(direction):
    p_WF, p_WG = _OnCircle(0.3), _OnCircle(0.3 + direction * 2.5)
    dut = ReplayArcs(p_WF=p_WF, direction=direction, arc_length=0.25)
    fitted = dut.Fitted(Y, p_WG)
    assert fitted.shape == (NUM_ARC_POINTS, 3)
    np.testing.assert_allclose(fitted[0], p_WF, atol=1e-12)
    np.testing.assert_allclose(fitted[-1], p_WG, atol=1e-12)
    np.testing.assert_allclose(_ArcLength(fitted), 0.25, rtol=1e-3)
    # The way round: the arc's angles move in the direction s about n.
    steps = np.diff(np.unwrap(CircleAngles(Y, fitted)))
    assert np.all(direction * steps > 0)
    # The target: from F over L (here half the circle, r = 0.08).
    y_d = Y.copy()
    y_d[0] = 0.08
    target = dut.Target(y_d)
    np.testing.assert_allclose(
        np.linalg.norm(target - y_d[1:4], axis=1), 0.08, atol=1e-12
    )
    np.testing.assert_allclose(_ArcLength(target), 0.25, rtol=1e-3)
    steps = np.diff(np.unwrap(CircleAngles(y_d, target)))
    assert np.all(direction * steps > 0)
    # A target longer than its circle is drawn once round.
    y_d[0] = 0.03
    np.testing.assert_allclose(
        _ArcLength(dut.Target(y_d)), 2 * math.pi * 0.03, rtol=1e-3
    )


def test_without_an_arc_model_whole_circles_are_drawn():
    dut = ReplayArcs(p_WF=_OnCircle(0.0), direction=None, arc_length=None)
    for arc in (dut.Target(Y), dut.Fitted(Y, _OnCircle(1.0))):
        np.testing.assert_allclose(arc[0], arc[-1], atol=1e-12)
        np.testing.assert_allclose(_ArcLength(arc), 2 * math.pi * 0.1, 1e-3)
    # G at F: no arc to sweep, the fit's whole circle.
    dut = ReplayArcs(p_WF=_OnCircle(0.0), direction=1, arc_length=0.3)
    arc = dut.Fitted(Y, _OnCircle(0.0))
    np.testing.assert_allclose(_ArcLength(arc), 2 * math.pi * 0.1, 1e-3)


def test_replay_frames_sample_the_usable_frames_and_keep_the_last():
    usable = np.ones(1000, dtype=bool)
    usable[:10] = False
    usable[-3:] = False
    frames = ReplayFrames(usable, max_arcs=100)
    assert len(frames) <= 100
    assert frames[0] == 10 and frames[-1] == 996
    assert all(usable[frames])
    assert frames == sorted(set(frames))
    assert ReplayFrames(usable[:20], max_arcs=100) == list(range(10, 20))
    assert ReplayFrames(np.zeros(5, dtype=bool)) == []
    assert ReplayFrames(usable, max_arcs=1) == [996]
    assert len(ReplayFrames(usable, max_arcs=2)) == 2


def test_each_fitted_arc_shows_from_its_frame_to_the_next():
    keys = FittedArcKeyframes([0, 10, 25])
    visible_at = {}
    for frame, arc, visible in keys:
        visible_at.setdefault(arc, []).append((frame, visible))

    def Shown(arc, frame):
        # Discrete tracks: the last keyframe at or before the frame, else
        # the first one.
        track = sorted(visible_at[arc])
        before = [v for f, v in track if f <= frame] or [track[0][1]]
        return before[-1]

    for frame in range(40):
        shown = [arc for arc in range(3) if Shown(arc, frame)]
        assert shown == [0 if frame < 10 else 1 if frame < 25 else 2]
    keys = FittedArcKeyframes([5])
    assert keys == [(0, 0, True), (5, 0, True)]


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """A short paper_bend run drawn to a Meshcat, its outputs written."""
    scenario = LoadScenario("paper_bend")
    meshcat = Meshcat()
    loop = BuildClosedLoop(scenario, meshcat=meshcat)
    log = SimulateClosedLoop(loop, duration=0.3, progress=False)
    out = tmp_path_factory.mktemp("replay")
    files = WriteClosedLoopOutputs(out, loop, log, MeasureClosedLoop(loop, log))
    return meshcat, loop, log, out / "replay.html", files


def test_replay_holds_the_target_and_the_fitted_arcs(replay):
    meshcat, loop, log, html, files = replay
    assert html in files and html.stat().st_size > 100_000
    assert meshcat.HasPath(TARGET_ARC_PATH)
    rod = RodGeometryPaths(loop.systems.station)
    assert len(rod) == loop.scenario.rod.num_segments
    assert all(meshcat.HasPath(path) for path in rod)
    num = len(ReplayFrames(log.valid))
    assert num >= 5
    for j in range(num):
        assert meshcat.HasPath(f"{FITTED_ARCS_PATH}/{j:04d}")
    assert not meshcat.HasPath(f"{FITTED_ARCS_PATH}/{num:04d}")
    commands = _Commands(html)
    # The rod's geometries are translucent, the rest is not.
    opacity = dict(
        _PathAndValue(c) for c in commands if b"modulated_opacity" in c
    )
    assert {p for p, v in opacity.items() if v != 1.0} == set(rod)
    assert all(opacity[path] == ROD_OPACITY for path in rod)
    animations = [c for c in commands if b"set_animation" in c]
    assert len(animations) == 1
    assert animations[0].count(FITTED_ARCS_PATH.encode()) == num
    assert b"visible" in animations[0]


def _MsgpackString(data, i):
    """(string, next index) of the msgpack str at data[i] (fixstr, str8)."""
    if 0xA0 <= data[i] <= 0xBF:
        n, i = data[i] & 0x1F, i + 1
    else:
        assert data[i] == 0xD9
        n, i = data[i + 1], i + 2
    return data[i : i + n].decode(), i + n


def _PathAndValue(command):
    """(path, value) of a set_property command with a float64 value."""
    path, _ = _MsgpackString(command, command.index(b"\xa4path") + 5)
    i = command.index(b"\xa5value") + 6
    assert command[i] == 0xCB
    return path, struct.unpack(">d", command[i + 1 : i + 9])[0]


def _Commands(html):
    """The msgpack commands a static Meshcat page replays, as bytes (the
    strings in them are plain UTF-8)."""
    text = html.read_text()
    prefix = 'fetch("data:application/octet-binary;base64,'
    commands = []
    for chunk in text.split(prefix)[1:]:
        commands.append(base64.b64decode(chunk[: chunk.index('"')]))
    return commands


def _ChromiumScreenshot(html, png, size=(1280, 720)):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip(
            "chromium is not installed (apt-get install chromium; .ci/run "
            "installs it): the replay cannot be rendered"
        )
    # WebGL in software (SwiftShader through ANGLE); --disable-gpu would
    # leave Meshcat without WebGL and the page never settles.
    command = [
        chromium,
        "--headless=new",
        "--no-sandbox",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--hide-scrollbars",
        f"--window-size={size[0]},{size[1]}",
        "--virtual-time-budget=3000",
        f"--user-data-dir={png.parent / 'chromium-profile'}",
        f"--screenshot={png}",
        html.as_uri(),
    ]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=240
    )
    assert png.exists(), (
        f"chromium wrote no screenshot (exit {result.returncode}):\n"
        f"{result.stderr[-2000:]}"
    )
    return imread(png)[:, :, :3]


def _RodPixels(image, rgba):
    """Pixels with the rod's hue: red over green over blue in the rod's
    proportions, far from the greys of the floor and the robot."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    color = np.asarray(rgba[:3], dtype=float)
    assert color[0] > color[1] > color[2]
    return (r > 0.3) & (r - g > 0.12) & (g - b > 0.06)


def test_replay_opens_framed_on_the_rod_in_a_browser(replay, tmp_path):
    _, loop, _, html, _ = replay
    image = _ChromiumScreenshot(html, tmp_path / "replay.png")
    assert image.shape[:2] == (720, 1280)
    rod = _RodPixels(image, loop.scenario.rod.diffuse_color)
    share = rod.mean()
    cols = np.flatnonzero(rod.any(axis=0))
    rows = np.flatnonzero(rod.any(axis=1))
    assert share > 0.02, f"the rod covers {share:.1%} of the replay's view"
    width = (cols[-1] - cols[0]) / image.shape[1]
    height = (rows[-1] - rows[0]) / image.shape[0]
    assert width > 0.2, f"the rod spans {width:.0%} of the view's width"
    assert height > 0.1
    # The target arc (1 pixel wide) runs beside the rod: the run is short.
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    assert tuple(TARGET_ARC_RGBA.rgba[:3]) == (1.0, 0.0, 1.0)
    target = (r > 0.7) & (b > 0.7) & (g < 0.35)
    assert target.sum() > 300
    cols = np.flatnonzero(target.any(axis=0))
    assert (cols[-1] - cols[0]) > 0.5 * width * image.shape[1]
