"""The Meshcat replay of a run, framed on the rod, with its arcs.

``simulate --meshcat`` writes ``replay.html``, Meshcat's standalone
recording of the run. Left alone, Meshcat opens on the whole floor with the
robot small in the middle; this module makes the replay show what the plots
show:

- :func:`DrawReplayScene` (when the loop is built) points Meshcat's camera
  at the rod (:func:`ReplayCameraPose`: at the centre of the bounding box of
  F, G and the initial and target arcs, from the side the scenario's depth
  camera looks from, as near as keeps them all in view) and draws the
  target arc (magenta);
- :func:`AddFittedArcsToReplay` (after the run, before ``StaticHtml``)
  draws the fitted arc (blue), animated in the recording: one line per
  sampled frame, visible from its frame to the next sample's
  (:func:`FittedArcKeyframes`); outside the animation the last fit shows.
  It draws the rod translucent, so that the fit inside it shows.

The arcs are those of the shape model the controller uses (docs/design.md
2.2): from the clamped end F in the direction s detected on the initial
shape, to the grasped end G for a fit, or over the model's arc length L for
the target (:class:`ReplayArcs`). ``analysis.plots.CirclePoints`` draws them,
as it draws the fits in gripper_trajectory.png.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import TYPE_CHECKING

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizerParams, Rgba, Role
from pydrake.systems.framework import Diagram

from drake_shapeservo.analysis.plots import CircleAngles, CirclePoints
from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES, RADIUS
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.control.jacobian.branch import (
    BranchDetectionError,
    SweepAngle,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.targets.shapes import MeasuredShape

if TYPE_CHECKING:  # build imports this module
    from drake_shapeservo.closed_loop.build import ClosedLoop
    from drake_shapeservo.closed_loop.run_log import ClosedLoopLog

REPLAY_PATH = "/shape_servo"
"""Meshcat path of everything this module draws (outside the visualizer's
``/drake/visualizer``, which the visualizer deletes when it initializes)."""

TARGET_ARC_PATH = f"{REPLAY_PATH}/target_arc"
FITTED_ARCS_PATH = f"{REPLAY_PATH}/fitted_arc"

ROD_MODEL_INSTANCE = "rod"
"""The simulated rod's model instance in the station's plant."""

VISUALIZER_PATH = f"/drake/{MeshcatVisualizerParams().prefix}"
"""Where the station's MeshcatVisualizer (default parameters) draws."""

TARGET_ARC_RGBA = Rgba(1.0, 0.0, 1.0, 1.0)
FITTED_ARC_RGBA = Rgba(0.1, 0.25, 1.0, 1.0)
ARC_LINE_WIDTH = 3.0
"""Pixels (browsers that ignore WebGL line widths draw 1)."""

ROD_OPACITY = 0.55
"""The rod's opacity in the replay: the fitted arc runs inside it."""

MAX_REPLAY_ARCS = 200
"""Most fitted arcs a replay holds (ReplayFrames)."""

NUM_ARC_POINTS = 64
"""Points per drawn arc."""

REPLAY_MARGIN = 1.15
"""The field of view over the field the framed points span."""

REPLAY_MIN_ASPECT = 4.0 / 3.0
"""The narrowest browser window (width / height) the framing allows for."""

REPLAY_MIN_DEPTH = 0.05
"""The least distance, m, from the camera to the framed points along its
view (Meshcat's near plane is at 0.01 m)."""


class ReplayError(ShapeServoError, ValueError):
    """The replay cannot be framed (no finite point to look at)."""


@dc.dataclass(frozen=True)
class ReplayArcs:
    """How the replay draws arcs: the arc model's F, direction and length.

    Attributes:
      p_WF: the model's clamped end F in W (on the initial circle), m.
      direction: s = +1 (counter-clockwise about n from F to G) or -1; None
        when the initial shape gives no arc model (whole circles are drawn
        then, as gripper_trajectory.png does without a centreline).
      arc_length: the model's L, m (None with direction None).
    """

    p_WF: np.ndarray
    direction: int | None
    arc_length: float | None

    @classmethod
    def FromInitialShape(
        cls, initial: MeasuredShape, p_WF: np.ndarray
    ) -> ReplayArcs:
        """The arc model the controller builds from the initial shape
        (ArcShapeModel.FromInitialState); whole circles if it cannot."""
        try:
            model = ArcShapeModel.FromInitialState(
                initial.points, initial.y, initial.X_WE, p_WF
            )
        except ValueError:
            return cls(
                p_WF=np.asarray(p_WF, dtype=float),
                direction=None,
                arc_length=None,
            )
        return cls(
            p_WF=model.p_WF(),
            direction=model.direction(),
            arc_length=model.arc_length(),
        )

    def _From(self, y: np.ndarray, sweep: float) -> np.ndarray:
        s_F = float(CircleAngles(y, self.p_WF)[0])
        end = s_F + self.direction * min(sweep, 2.0 * math.pi)
        return CirclePoints(y, angles=(s_F, end), num=NUM_ARC_POINTS)

    def Target(self, y: np.ndarray) -> np.ndarray:
        """(NUM_ARC_POINTS, 3): the arc of y from F over the length L."""
        y = np.asarray(y, dtype=float)
        if self.direction is None:
            return CirclePoints(y, num=NUM_ARC_POINTS)
        return self._From(y, self.arc_length / y[RADIUS])

    def Fitted(self, y: np.ndarray, p_WG: np.ndarray) -> np.ndarray:
        """(NUM_ARC_POINTS, 3): the arc of y from F to G (p_WG)."""
        y = np.asarray(y, dtype=float)
        if self.direction is None:
            return CirclePoints(y, num=NUM_ARC_POINTS)
        try:
            sweep = SweepAngle(
                y, p_WG, p_WF=self.p_WF, direction=self.direction
            )
        except BranchDetectionError:
            return CirclePoints(y, num=NUM_ARC_POINTS)
        return self._From(y, sweep)


def _ViewBasis(side: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(right, up) of a camera looking along -side with W's z up, as
    Meshcat.SetCameraPose orients it (x of W up when looking along z)."""
    right = np.cross(-side, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(-side, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    return right, np.cross(right, -side)


def ReplayCameraPose(
    points_W: np.ndarray,
    p_W_eye: np.ndarray,
    *,
    fov_y_degrees: float = Meshcat.PerspectiveCamera().fov,
    aspect: float = REPLAY_MIN_ASPECT,
    margin: float = REPLAY_MARGIN,
) -> tuple[np.ndarray, np.ndarray]:
    """Where a perspective camera sees the points large, from one side.

    The camera looks at the centre c of the points' bounding box from the
    side of ``p_W_eye`` (along c -> p_W_eye, W's z up), from the nearest
    distance at which every point lies within the view, its field of view
    shrunk by ``margin``: ``fov_y_degrees`` vertically and, horizontally,
    the field of a window ``aspect`` times as wide as high.

    Args:
      points_W: (N, 3) points in W, m (non-finite rows are skipped).
      p_W_eye: the point whose side to look from (e.g. the scenario's
        depth camera), m; if it is at c, the camera looks down from above.
      fov_y_degrees: the camera's vertical field of view (default
        Meshcat's), deg.
      aspect: the narrowest window (width / height) to allow for.
      margin: >= 1; above 1 leaves a border.

    Returns:
      (p_W_camera, p_W_target), for Meshcat.SetCameraPose.

    Raises:
      ReplayError: no finite point.
    """
    points = np.asarray(points_W, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.size == 0:
        raise ReplayError(
            "ReplayCameraPose needs a finite point to look at; got none."
        )
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    side = np.asarray(p_W_eye, dtype=float) - center
    if not np.linalg.norm(side) > 1e-9:
        side = np.array([0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    right, up = _ViewBasis(side)
    offsets = points - center
    toward = offsets @ side  # how much nearer the camera than c, m
    tan_y = math.tan(0.5 * math.radians(fov_y_degrees)) / margin
    tan_x = aspect * tan_y
    # Point i is in view from distance D when |offset . right| <=
    # tan_x (D - toward_i), and likewise vertically.
    distance = max(
        float(np.max(np.abs(offsets @ right) / tan_x + toward)),
        float(np.max(np.abs(offsets @ up) / tan_y + toward)),
        float(np.max(toward)) + REPLAY_MIN_DEPTH,
    )
    return center + distance * side, center


def _SetLine(meshcat: Meshcat, path: str, points: np.ndarray, rgba) -> None:
    meshcat.SetLine(path, np.asfortranarray(points.T), ARC_LINE_WIDTH, rgba)


def DrawReplayScene(
    meshcat: Meshcat,
    scenario: Scenario,
    initial: MeasuredShape,
    y_desired: np.ndarray,
) -> None:
    """Frames the rod in Meshcat's camera and draws the target arc.

    Replaces what an earlier call drew (everything under REPLAY_PATH).

    Args:
      meshcat: where the loop draws.
      scenario: the set-up (clamp X_WF, the depth camera's position).
      initial: the shape measured at the start.
      y_desired: the target feature (7,) [r, p_C, n] in W.
    """
    meshcat.Delete(REPLAY_PATH)
    p_WF = scenario.X_WF.GetDeterministicValue().translation()
    p_WG0 = initial.X_WE.translation()
    arcs = ReplayArcs.FromInitialShape(initial, p_WF)
    target = arcs.Target(y_desired)
    _SetLine(meshcat, TARGET_ARC_PATH, target, TARGET_ARC_RGBA)
    rod = np.vstack(
        [
            target,
            arcs.Fitted(initial.y, p_WG0),
            np.asarray(initial.centerline, dtype=float).reshape(-1, 3),
            p_WF,
            p_WG0,
        ]
    )
    camera, target_point = ReplayCameraPose(
        rod, scenario.camera.CalcX_WC().translation()
    )
    meshcat.SetCameraPose(camera, target_point)


def ReplayFrames(usable: np.ndarray, max_arcs: int = MAX_REPLAY_ARCS):
    """Indices of the frames whose fit the replay draws, at most max_arcs.

    Of the N usable frames, every ceil(N / (max_arcs - 1))-th from the
    first, and the last one.

    Args:
      usable: (K,) whether frame k has a valid, finite fit.
      max_arcs: >= 1 (1: the last usable frame only).
    """
    frames = np.flatnonzero(np.asarray(usable, dtype=bool))
    if frames.size == 0:
        return []
    if max_arcs <= 1:
        return [int(frames[-1])]
    stride = math.ceil(frames.size / (max_arcs - 1))
    chosen = frames[::stride].tolist()
    if chosen[-1] != frames[-1]:
        chosen.append(int(frames[-1]))
    return [int(k) for k in chosen]


def FittedArcKeyframes(frames: list[int]) -> list[tuple[int, int, bool]]:
    """The visibility keyframes of the fitted arcs in the animation.

    Arc j is visible from its animation frame ``frames[j]`` to the next
    arc's; arc 0 also before its frame, the last one after its frame.

    Args:
      frames: increasing animation frames, one per arc.

    Returns:
      (animation frame, arc index, visible), in order of arc.
    """
    keys = []
    for j, frame in enumerate(frames):
        keys.append((0, j, j == 0))
        if frame > 0:
            keys.append((frame, j, True))
        if j + 1 < len(frames):
            keys.append((frames[j + 1], j, False))
    return keys


def AddFittedArcsToReplay(
    meshcat: Meshcat, loop: ClosedLoop, log: ClosedLoopLog
) -> int:
    """Draws the run's fitted arcs into the replay and republishes it.

    Call after the run (SimulateClosedLoop published the recording) and
    before ``meshcat.StaticHtml()``. Draws the rod at ROD_OPACITY (a
    simulated station's).

    Args:
      meshcat: the loop's Meshcat.
      loop: the ClosedLoop that ran (its initial shape and scenario).
      log: its ClosedLoopLog.

    Returns:
      The number of fitted arcs drawn.
    """
    p_WF = loop.scenario.X_WF.GetDeterministicValue().translation()
    arcs = ReplayArcs.FromInitialShape(loop.initial, p_WF)
    y = np.asarray(log.y, dtype=float).reshape(-1, NUM_ARC_FEATURES)
    usable = np.asarray(log.valid, dtype=bool) & np.all(np.isfinite(y), 1)
    recording = meshcat.get_mutable_recording()
    start = recording.start_time()
    # One arc per animation frame at most (a camera faster than the
    # recording's frame rate would put two on one frame).
    frames, animation_frames = [], []
    for k in ReplayFrames(usable):
        frame = recording.frame(max(float(log.t[k]), start))
        if animation_frames and frame <= animation_frames[-1]:
            frames.pop()
            animation_frames.pop()
        frames.append(k)
        animation_frames.append(frame)
    meshcat.Delete(FITTED_ARCS_PATH)
    paths = [f"{FITTED_ARCS_PATH}/{j:04d}" for j in range(len(frames))]
    for j, k in enumerate(frames):
        _SetLine(
            meshcat, paths[j], arcs.Fitted(y[k], log.p_WE[k]), FITTED_ARC_RGBA
        )
        meshcat.SetProperty(paths[j], "visible", j == len(frames) - 1)
    for frame, j, visible in FittedArcKeyframes(animation_frames):
        recording.SetProperty(frame, paths[j], "visible", visible)
    for path in RodGeometryPaths(loop.systems.station):
        meshcat.SetProperty(path, "modulated_opacity", ROD_OPACITY)
    meshcat.PublishRecording()
    return len(frames)


def RodGeometryPaths(station: Diagram) -> list[str]:
    """The Meshcat paths of the rod's visual geometries in a simulated
    station (MeshcatVisualizer's scheme: the frame's, then the geometry's
    scoped name, ``::`` as ``/``).

    The visualizer sets each geometry's own opacity, which overrides one
    set on a parent path: the rod's opacity is set geometry by geometry.
    A station without a plant (the hardware station) has none.
    """
    if not station.HasSubsystemNamed("plant"):
        return []
    plant = station.GetSubsystemByName("plant")
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    instance = plant.GetModelInstanceByName(ROD_MODEL_INSTANCE)
    paths = []
    for body in plant.GetBodyIndices(instance):
        frame = plant.GetBodyFrameIdIfExists(body)
        if frame is None:
            continue
        frame_path = inspector.GetName(frame).replace("::", "/")
        for geometry in inspector.GetGeometries(frame, Role.kIllustration):
            name = inspector.GetName(geometry).replace("::", "/")
            paths.append(f"{VISUALIZER_PATH}/{frame_path}/{name}")
    return paths
