"""What the loop knows about the scene without looking (docs/design.md 6).

Two cuts of the rod cloud that need no tuning and no label image, so they
work on hardware as in simulation:

- **Where the rod can be** (:func:`RodReachEllipsoid`, the automatic crop).
  The rod is clamped at F and held at G, and has length L. A centreline
  point at arc length s from F is at most s from F and L - s from G
  (a chord is never longer than its arc), so every centreline point p has
  ``|p - F| + |p - G| <= L``: it lies in the prolate spheroid with foci F
  and G and major axis L. A surface point is at most the rod's radius
  from the centreline, so the surface lies in the spheroid with major axis
  ``L + 2 (radius + margin)``. That spheroid is contained in the lens of
  the two balls of radius L around F and G, and is tighter. Its
  axis-aligned bounding box crops the image; the spheroid itself crops
  the points.
- **Where the robot is** (:class:`Ur3BodyModel`, the self filter). The
  UR3's and gripper's own shapes (primitive cylinders and boxes of
  models/ur3/, read from the parsed model once) are placed at the measured
  joint positions by the pure-numpy DH kinematics of
  drake_shapeservo.robot.ur3 and inflated by a margin; points inside any
  are dropped. The rod enters the gripper through the finger tips and ends
  at G, so the shapes fixed to the tool (wrist 3, palm, fingers) spare
  the rod: on the rod's side of the grasp plane (z_E < 0: the finger tips
  reach 1 cm past G) and over its end face (up to z_E = rod radius +
  ROD_KEEP_TOLERANCE) they drop only points farther than the rod's radius
  plus ROD_KEEP_TOLERANCE from E's z axis (the rod's tangent at G).
  Past the tool's own reach (:attr:`Ur3BodyModel.tool_reach`, the finger
  tips) the tool is there only by the margin, and the rod is spared by
  the same margin: points within the rod's radius plus ROD_KEEP_TOLERANCE
  plus the margin of E's z axis are kept. The cloud is offset from the
  robot by the camera's calibration error (up to 1 cm and 2 deg in
  random-100), and a rod bent hard at G leaves the axis within the
  margin's 1.5 cm; the tight tube alone dropped the rod's last 2.5 cm
  there, where its bend makes the gripper's rotation visible to the fit
  (docs/design.md 6, "No box").

Both are pure functions of numpy arrays (no Drake framework types after
construction). All lengths in metres; W is the world, B the UR3 base, E the
grasp frame (origin at the grasped rod end G, +z into the palm).
"""

import dataclasses
import functools

import numpy as np
from pydrake.geometry import Box, Cylinder
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.robot.ur3 import (
    BASE_FRAME_NAME,
    UR3_BODY_NAMES,
    UR3_NUM_JOINTS,
    AddUr3,
    Ur3DhFrameMatrices,
    X_Tool0Grasp,
)
from drake_shapeservo.scenario.perception import CloudProcessingError

TOOL_FRAME_INDEX = UR3_NUM_JOINTS
"""Index of the DH frame (6, tool0) the gripper's shapes are fixed to."""

ROD_KEEP_TOLERANCE = 0.002
"""How far beyond its radius a point on the rod's side of the grasp plane
may be from E's z axis and still count as rod, not finger [m]: depth noise
and the rod's bend over the finger tips' centimetre (the fingers' inner
faces are 2.5 mm off the surface of a 1 cm rod, models/ur3/gripper.sdf)."""


def RodReachEllipsoid(
    p_WF: np.ndarray, p_WG: np.ndarray, *, length: float, slack: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """The spheroid that holds every point of a rod clamped at F, held at G.

    Args:
        p_WF: the clamped end F in W (3,) [m].
        p_WG: the grasped end G in W (3,) [m].
        length: the rod's length L [m].
        slack: how far a kept point may be from the centreline: the rod's
            radius plus a margin (noise, the measured grasp pose's error)
            [m], >= 0.

    Returns:
        ``(p_WF, p_WG, major)``: the foci and the major axis
        ``L + 2 slack`` [m]: a point p is inside when
        ``|p - F| + |p - G| <= major``.

    Raises:
        CloudProcessingError: if the grasp is farther from F than the
            spheroid's major axis (no rod of that length can span it).
    """
    p_WF = np.asarray(p_WF, dtype=float).reshape(3)
    p_WG = np.asarray(p_WG, dtype=float).reshape(3)
    major = float(length) + 2.0 * float(slack)
    span = float(np.linalg.norm(p_WG - p_WF))
    if not span < major:
        raise CloudProcessingError(
            f"the grasp G {np.round(p_WG, 4).tolist()} is {span:.4f} m from "
            f"the clamp F {np.round(p_WF, 4).tolist()}, not less than the "
            f"rod's length plus slack ({major:.4f} m): the automatic crop "
            "cannot contain the rod. Check rod.length, X_WF and the grasp, "
            "or give perception.box_min and box_max."
        )
    return p_WF, p_WG, major


def EllipsoidBoundingBox(
    p_WF: np.ndarray, p_WG: np.ndarray, major: float
) -> tuple[np.ndarray, np.ndarray]:
    """The tightest axis-aligned box around the spheroid of
    :func:`RodReachEllipsoid` (foci F, G; major axis ``major``) [m].

    With centre c, semi-axes a = major / 2 along the unit axis u = (G - F)
    / |G - F| and b = sqrt(a^2 - |G - F|^2 / 4) across it, the half-extent
    along W's axis i is ``sqrt(a^2 u_i^2 + b^2 (1 - u_i^2))``.
    """
    center = 0.5 * (p_WF + p_WG)
    span = np.linalg.norm(p_WG - p_WF)
    a = 0.5 * major
    b2 = max(a * a - 0.25 * span * span, 0.0)
    u2 = ((p_WG - p_WF) / span) ** 2 if span > 0 else np.zeros(3)
    half = np.sqrt(a * a * u2 + b2 * (1.0 - u2))
    return center - half, center + half


def InEllipsoid(
    points: np.ndarray, p_WF: np.ndarray, p_WG: np.ndarray, major: float
) -> np.ndarray:
    """Mask (N,) of points with ``|p - F| + |p - G| <= major`` [m]."""
    d_F = points - p_WF
    d_G = points - p_WG
    return (
        np.sqrt(np.einsum("ij,ij->i", d_F, d_F))
        + np.sqrt(np.einsum("ij,ij->i", d_G, d_G))
    ) <= major


@dataclasses.dataclass(frozen=True)
class BodyShape:
    """One primitive shape of the robot, fixed to a DH frame.

    Attributes:
        frame: index k of the DH frame it is fixed to (0 = base_link, i =
            link i, 6 = tool0 and the gripper).
        X_KS: its pose in that frame (4, 4) (S: the shape's frame; a
            cylinder's axis is S's z).
        kind: "cylinder" or "box".
        half_extents: cylinder: (radius, radius, half length); box: the
            half sizes along S's x, y, z [m].
        body: the model's body it belongs to.
    """

    frame: int
    X_KS: np.ndarray
    kind: str
    half_extents: np.ndarray
    body: str


def _PoseMatrix(X: RigidTransform) -> np.ndarray:
    return X.GetAsMatrix4()


@functools.cache
def _Ur3Shapes() -> tuple[BodyShape, ...]:
    """The perception shapes of models/ur3/ur3_with_gripper.sdf, each in the
    DH frame its body is fixed to (parsed once per process)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    instance = AddUr3(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    context = plant.CreateDefaultContext()
    # Any q serves: a body's pose in the DH frame it is fixed to does not
    # depend on q. A generic q (no zero angles) so that a wrong frame
    # assignment shows in tests/test_self_filter.py.
    q = np.linspace(0.3, 1.3, UR3_NUM_JOINTS)
    plant.SetPositions(context, instance, q)
    X_BDh = Ur3DhFrameMatrices(q)
    base = plant.GetFrameByName(BASE_FRAME_NAME, instance)
    frame_of = {BASE_FRAME_NAME: 0}
    frame_of.update({n: i + 1 for i, n in enumerate(UR3_BODY_NAMES)})
    shapes = []
    for index in plant.GetBodyIndices(instance):
        body = plant.get_body(index)
        k = frame_of.get(body.name(), TOOL_FRAME_INDEX)
        X_BBody = _PoseMatrix(
            plant.CalcRelativeTransform(context, base, body.body_frame())
        )
        X_KBody = np.linalg.solve(X_BDh[k], X_BBody)
        for geometry in plant.GetVisualGeometriesForBody(body):
            if inspector.GetPerceptionProperties(geometry) is None:
                continue
            shape = inspector.GetShape(geometry)
            X_BodyS = _PoseMatrix(inspector.GetPoseInFrame(geometry))
            if isinstance(shape, Cylinder):
                r, h = shape.radius(), 0.5 * shape.length()
                kind, half = "cylinder", np.array([r, r, h])
            elif isinstance(shape, Box):
                kind, half = "box", 0.5 * np.array(shape.size())
            else:
                raise CloudProcessingError(
                    f"the UR3 model's body '{body.name()}' has a "
                    f"{type(shape).__name__} shape; the self filter knows "
                    "cylinders and boxes only (models/ur3/)."
                )
            shapes.append(
                BodyShape(
                    frame=k,
                    X_KS=X_KBody @ X_BodyS,
                    kind=kind,
                    half_extents=half,
                    body=body.name(),
                )
            )
    return tuple(shapes)


class Ur3BodyModel:
    """The UR3 and its gripper as inflated primitive shapes; points x q ->
    mask (the self filter).

    Immutable after construction; one instance serves any number of
    contexts.
    """

    def __init__(
        self,
        *,
        X_WBase: RigidTransform,
        margin: float,
        rod_radius: float = 0.0,
    ) -> None:
        """Constructs the model.

        Args:
            X_WBase: pose of the UR3's base frame B in W (the scenario's
                ``robot.X_WBase``).
            margin: every shape is grown by this much on each side [m]
                (depth noise, the model's simplification, calibration).
            rod_radius: the grasped rod's radius [m]: on the rod's side of
                the grasp plane the tool's shapes keep the points within
                ``rod_radius + ROD_KEEP_TOLERANCE`` of E's z axis.

        Raises:
            CloudProcessingError: if the margin is negative or not finite.
        """
        if not (np.isfinite(margin) and margin >= 0):
            raise CloudProcessingError(
                f"the self filter's margin must be finite and >= 0 [m]; got "
                f"{margin!r}."
            )
        self._shapes = _Ur3Shapes()
        self._X_WB = _PoseMatrix(X_WBase)
        self._margin = float(margin)
        self._keep = float(rod_radius) + ROD_KEEP_TOLERANCE
        self._frames = np.array([s.frame for s in self._shapes])
        self._X_KS = np.stack([s.X_KS for s in self._shapes])
        self._half = np.stack([s.half_extents for s in self._shapes]) + margin
        self._is_cylinder = np.array(
            [s.kind == "cylinder" for s in self._shapes]
        )
        self._on_tool = self._frames == TOOL_FRAME_INDEX
        # Bounding-sphere radius of each inflated shape, for culling.
        self._reach = np.linalg.norm(self._half, axis=1)
        self._X_6E = _PoseMatrix(X_Tool0Grasp())
        self._tool_reach = _ToolReach(self._shapes, self._X_6E)
        self._keep_past_tool = self._keep + self._margin

    @property
    def shapes(self) -> tuple[BodyShape, ...]:
        """The model's shapes (not inflated)."""
        return self._shapes

    @property
    def margin(self) -> float:
        return self._margin

    @property
    def tool_reach(self) -> float:
        """How far the tool's own shapes (not grown) reach past G along
        E's -z, the rod's side [m]: the finger tips."""
        return self._tool_reach

    def ShapePosesInWorld(self, q) -> np.ndarray:
        """(K, 4, 4): every shape's pose X_WS at joint positions q [rad]."""
        X_WDh = self._X_WB @ Ur3DhFrameMatrices(_CheckJoints(q))
        return X_WDh[self._frames] @ self._X_KS

    def X_WE(self, q) -> np.ndarray:
        """(4, 4): the grasp frame E in W at q, as the model places it."""
        return self._X_WB @ Ur3DhFrameMatrices(_CheckJoints(q))[-1] @ self._X_6E

    def InsideRobot(self, points_W: np.ndarray, q) -> np.ndarray:
        """Mask (N,) of points inside the inflated robot at q.

        Args:
            points_W: (N, 3) points in W [m].
            q: the six measured joint positions [rad].

        Raises:
            CloudProcessingError: if q is not six finite numbers.
        """
        q = _CheckJoints(q)
        inside = np.zeros(len(points_W), dtype=bool)
        if len(points_W) == 0:
            return inside
        X_WDh = self._X_WB @ Ur3DhFrameMatrices(q)
        X_WS = X_WDh[self._frames] @ self._X_KS
        # Cull the shapes whose bounding sphere misses the points' box
        # (column by column: numpy reduces an (N, 3) array along axis 0
        # an order of magnitude slower).
        lo = np.array([points_W[:, i].min() for i in range(3)])
        hi = np.array([points_W[:, i].max() for i in range(3)])
        centers = X_WS[:, :3, 3]
        gap = np.maximum(lo - centers, 0.0) + np.maximum(centers - hi, 0.0)
        near = np.flatnonzero(np.linalg.norm(gap, axis=1) <= self._reach)
        if len(near) == 0:
            return inside
        # All near shapes in one product, laid out (K, 3, N) so that every
        # test below runs along contiguous rows: p_S = R_WS^T (p_W - p_WS).
        R_SW = X_WS[near, :3, :3].transpose(0, 2, 1)  # (K, 3, 3)
        p_S0 = np.einsum("kij,kj->ki", R_SW, centers[near])  # (K, 3)
        local = (R_SW.reshape(-1, 3) @ points_W.T).reshape(len(near), 3, -1)
        local -= p_S0[:, :, None]
        np.abs(local, out=local)
        half = self._half[near][:, :, None]  # (K, 3, 1)
        x, y, z = local[:, 0], local[:, 1], local[:, 2]
        hit = z <= half[:, 2]
        cylinder = self._is_cylinder[near]
        if np.any(cylinder):
            hit[cylinder] &= (
                x[cylinder] ** 2 + y[cylinder] ** 2 <= half[cylinder, 0] ** 2
            )
        box = ~cylinder
        if np.any(box):
            hit[box] &= (x[box] <= half[box, 0]) & (y[box] <= half[box, 1])
        tool = self._on_tool[near]
        if np.any(tool):
            hit[tool] &= ~self._OnRodTube(points_W, X_WDh[-1] @ self._X_6E)
        return np.any(hit, axis=0)

    def _OnRodTube(self, points_W: np.ndarray, X_WE: np.ndarray):
        """Mask (N,) of the points the tool's shapes spare: the rod's tube
        about E's z axis up to its end face, grown by the margin past the
        tool's own reach (module docstring)."""
        d = points_W - X_WE[:3, 3]
        z_E = d @ X_WE[:3, 2]
        r2 = np.einsum("ij,ij->i", d, d) - z_E * z_E
        tight = (z_E <= self._keep) & (r2 <= self._keep**2)
        past_tool = (z_E < -self._tool_reach) & (r2 <= self._keep_past_tool**2)
        return tight | past_tool


def _ToolReach(shapes: tuple[BodyShape, ...], X_6E: np.ndarray) -> float:
    """How far the tool's shapes reach along E's -z from G [m] (>= 0).

    A box's extent along a unit direction u (in its frame) is
    ``sum |u_i| h_i``; a cylinder's (axis z) ``|u_z| h + r |u_xy|``.
    """
    X_E6 = np.linalg.inv(X_6E)
    reach = 0.0
    for shape in shapes:
        if shape.frame != TOOL_FRAME_INDEX:
            continue
        X_ES = X_E6 @ shape.X_KS
        u = -X_ES[2, :3]  # E's -z in the shape's frame: row 2 of R_ES.
        h = shape.half_extents
        if shape.kind == "cylinder":
            extent = abs(u[2]) * h[2] + h[0] * np.hypot(u[0], u[1])
        else:
            extent = float(np.abs(u) @ h)
        reach = max(reach, -X_ES[2, 3] + extent)
    return reach


def _CheckJoints(q) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (UR3_NUM_JOINTS,) or not np.all(np.isfinite(q)):
        raise CloudProcessingError(
            f"the self filter needs the {UR3_NUM_JOINTS} measured joint "
            f"positions, finite [rad]; got {q!r}. Connect the processor's "
            "ur3.position_measured input to the station's (a NaN: no robot "
            "status yet?)."
        )
    return q
