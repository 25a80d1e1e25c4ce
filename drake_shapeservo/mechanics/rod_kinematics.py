"""Kinematics, stiffness and mass of the discretized rod (docs/design.md 3).

The rod of length L is N rigid segments of length l = L / N. Node i
(0 = the clamped end F ... N = the grasped end G) carries three revolute
joints in the order z (twist about the tangent), x, y (bending); joint
k = 3 i + a (a = 0, 1, 2 for z, x, y). The frame after node i's joints is
segment i's frame (i < N) or the end frame G (i = N): origin at node i on
the centreline, z along the segment. Node i + 1 sits l along segment i's
z axis. At zero angles the rod runs straight along F's +z.

Mass: segment i is a solid cylinder (density, radius) with its centre of
mass half way along it; the end body at G carries `END_BODY_MASS_FRACTION`
of a segment's mass (the plant needs a massive terminal body; see
sim/rod.py). These are the numbers `sim.rod.AddRod` gives the plant, so
the potential energy here is the plant's `CalcPotentialEnergy`.
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario.rod import RodConfig

END_BODY_MASS_FRACTION = 1e-3
"""Mass of the end body at G as a fraction of a segment's mass."""

GRAVITY_W = np.array([0.0, 0.0, -9.81])
"""Gravity [m/s^2] in W, MultibodyPlant's default."""

JOINT_AXIS_NAMES = ("z", "x", "y")


class RodModelError(ShapeServoError, RuntimeError):
    """The rod model cannot be built or used as requested."""


def RodJointStiffnesses(config: RodConfig) -> np.ndarray:
    """Spring stiffness of every rod joint [N m/rad], shape (3 (N+1),).

    Ordered node by node (0 = F ... N = G), each node (z twist, x bend,
    y bend). The end nodes are twice as stiff as interior nodes.
    """
    config.Validate()
    node = np.array(
        [
            config.TwistStiffness(),
            config.BendingStiffness(),
            config.BendingStiffness(),
        ]
    )
    k = np.tile(node, (config.num_segments + 1, 1))
    k[0] *= 2.0
    k[-1] *= 2.0
    return k.reshape(-1)


def RodJointName(index: int, prefix: str = "rod") -> str:
    """The name `sim.rod.AddRod` gives joint `index`: {prefix}_node{i}_{a}."""
    return f"{prefix}_node{index // 3}_{JOINT_AXIS_NAMES[index % 3]}"


def RodBodyMasses(config: RodConfig) -> tuple[float, float]:
    """(segment mass, end body mass) [kg]."""
    m_segment = (
        config.density * math.pi * config.radius**2 * config.SegmentLength()
    )
    return m_segment, END_BODY_MASS_FRACTION * m_segment


@dataclasses.dataclass(frozen=True)
class RodKinematics:
    """The rod's configuration in W at one set of joint angles.

    Attributes:
        p_WN: Node positions [m], shape (N+1, 3), F to G (node N = G).
        R_WS: Orientation of the frame after each node's joints, shape
            (N+1, 3, 3): segment i's frame (i < N), the end frame G (i = N).
        axes_W: Unit axis of every joint in W, shape (3 (N+1), 3), joint
            order; joint k turns about axes_W[k] through p_WN[k // 3].
    """

    p_WN: np.ndarray
    R_WS: np.ndarray
    axes_W: np.ndarray

    def X_WG(self) -> RigidTransform:
        """Pose of the end frame G in W."""
        return RigidTransform(RotationMatrix(self.R_WS[-1]), self.p_WN[-1])


def CalcRodKinematics(
    config: RodConfig, X_WF: RigidTransform, q: np.ndarray
) -> RodKinematics:
    """Forward kinematics of the rod from its joint angles.

    Args:
        config: The rod (not validated here: this is the inner loop).
        X_WF: Pose of the clamp frame F in W.
        q: Joint angles [rad], shape (3 (N+1),), node by node (z, x, y).

    Returns:
        Node positions, segment orientations and joint axes in W.
    """
    N = config.num_segments
    l_seg = config.SegmentLength()
    q = np.asarray(q, dtype=float)
    # Plain Python floats: for 3-vectors they are several times faster
    # than numpy's per-call overhead, and this loop is the statics' inner
    # loop (SLSQP calls it once per iterate).
    cos, sin = np.cos(q).tolist(), np.sin(q).tolist()
    R = X_WF.rotation().matrix()
    x, y, z = R[:, 0].tolist(), R[:, 1].tolist(), R[:, 2].tolist()
    p = X_WF.translation().tolist()
    points, frames, axes = [], [], []
    for i in range(N + 1):
        points.append(p)
        ca, cb, cc = cos[3 * i : 3 * i + 3]
        sa, sb, sc = sin[3 * i : 3 * i + 3]
        axes.append(z)
        # R Rz(a), then Rx(b), then Ry(c), column by column.
        x, y = _Mix(ca, x, sa, y), _Mix(ca, y, -sa, x)
        axes.append(x)
        y, z = _Mix(cb, y, sb, z), _Mix(cb, z, -sb, y)
        axes.append(y)
        z, x = _Mix(cc, z, sc, x), _Mix(cc, x, -sc, z)
        frames.append((x, y, z))
        if i < N:
            p = [p[0] + l_seg * z[0], p[1] + l_seg * z[1], p[2] + l_seg * z[2]]
    p_WN = np.array(points)
    R_WS = np.array(frames).transpose(0, 2, 1)
    axes = np.array(axes)
    return RodKinematics(p_WN=p_WN, R_WS=R_WS, axes_W=axes)


def Cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (..., 3) arrays (broadcast); np.cross costs several times
    more for the small arrays of the statics' inner loop."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack(
        [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1
    )


def _Mix(a: float, u: list, b: float, v: list) -> list:
    """a u + b v for 3-vectors of floats."""
    return [a * u[0] + b * v[0], a * u[1] + b * v[1], a * u[2] + b * v[2]]


def CalcRodCenterOfMassMoments(
    config: RodConfig, kinematics: RodKinematics
) -> tuple[np.ndarray, np.ndarray]:
    """Mass and first moment of the rod beyond every node.

    Returns:
        (mass [kg], shape (N+1,); r [kg m], shape (N+1, 3)): at node i, the
        mass of the bodies beyond it (segments i ... N-1 and the end body)
        and their first moment about node i, sum m_b (p_WBcm - p_WNi), in W.
    """
    N = config.num_segments
    m_segment, m_end = RodBodyMasses(config)
    p_WN = kinematics.p_WN
    p_com = 0.5 * (p_WN[:-1] + p_WN[1:])
    # Suffix sums of m_b p_WBcm over the bodies beyond each node.
    first = np.empty((N + 1, 3))
    first[N] = m_end * p_WN[N]
    first[:N] = m_segment * np.cumsum(p_com[::-1], axis=0)[::-1] + first[N]
    mass = m_segment * (N - np.arange(N + 1)) + m_end
    return mass, first - mass[:, None] * p_WN


def CalcRodGravityEnergy(
    config: RodConfig, kinematics: RodKinematics, g_W: np.ndarray
) -> float:
    """Gravitational potential energy -sum m_b g . p_WBcm [J]."""
    m_segment, m_end = RodBodyMasses(config)
    p_WN = kinematics.p_WN
    p_com = 0.5 * (p_WN[:-1] + p_WN[1:])
    return float(
        -(m_segment * np.sum(p_com @ g_W) + m_end * float(p_WN[-1] @ g_W))
    )


def CalcRodEndJacobian(kinematics: RodKinematics) -> np.ndarray:
    """Jacobian J_G (6, 3 (N+1)) of G's spatial velocity [w_WG; v_WG] in W
    (v at G's origin) with respect to the joint rates."""
    p_WN, axes = kinematics.p_WN, kinematics.axes_W
    lever = p_WN[-1] - np.repeat(p_WN, 3, axis=0)
    return np.vstack([axes.T, Cross(axes, lever).T])


def CenterlineArcLengths(config: RodConfig, num_points: int) -> np.ndarray:
    """Arc lengths s_k = k L / M [m], k = 1 ... M, of the M centreline
    points: equally spaced from the clamp, F (s = 0, fixed) excluded, G
    (s = L) the last one.

    Raises:
        RodModelError: num_points is not a positive integer.
    """
    if isinstance(num_points, bool) or not isinstance(
        num_points, (int, np.integer)
    ):
        raise RodModelError(
            f"num_points must be an integer >= 1; got {num_points!r}."
        )
    if num_points < 1:
        raise RodModelError(
            f"num_points must be an integer >= 1; got {num_points}."
        )
    return config.length * np.arange(1, num_points + 1) / num_points


def _PointSegments(config: RodConfig, s: np.ndarray):
    """Segment index (0 ... N-1) and offset along it [m] of arc lengths s."""
    l_seg = config.SegmentLength()
    # A point on a node belongs to the segment ending there, so that G
    # (s = L) lies on segment N - 1; the rounding guard keeps s = i l on
    # node i, not a hair before it.
    index = np.clip(
        np.ceil(s / l_seg - 1e-9).astype(int) - 1, 0, config.num_segments - 1
    )
    return index, s - index * l_seg


def CalcCenterlinePoints(
    config: RodConfig, kinematics: RodKinematics, s: np.ndarray
) -> np.ndarray:
    """Points p_WP [m], shape (M, 3), at arc lengths s (M,) along the
    centreline (the polyline of the nodes, which the segments span)."""
    index, offset = _PointSegments(config, np.asarray(s, dtype=float))
    return (
        kinematics.p_WN[index] + offset[:, None] * kinematics.R_WS[index, :, 2]
    )


def CalcCenterlinePointJacobian(
    config: RodConfig, kinematics: RodKinematics, s: np.ndarray
) -> np.ndarray:
    """Jacobian (3 M, 3 (N+1)) of the stacked points at arc lengths s
    (`CalcCenterlinePoints`) with respect to the joint angles: joint k at
    node i moves a point beyond node i by axis_k x (p_WP - p_WNi)."""
    s = np.asarray(s, dtype=float)
    points = CalcCenterlinePoints(config, kinematics, s)
    index, _ = _PointSegments(config, s)
    n = kinematics.axes_W.shape[0]
    joint_node = np.arange(n) // 3
    lever = points[:, None, :] - kinematics.p_WN[joint_node][None, :, :]
    columns = Cross(kinematics.axes_W[None, :, :], lever)
    # Only the joints of nodes 0 ... index move a point on segment index.
    columns *= (joint_node[None, :] <= index[:, None])[:, :, None]
    return columns.transpose(0, 2, 1).reshape(3 * len(s), n)


def _Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _DecomposeZXY(R: np.ndarray) -> tuple[float, float, float]:
    """Angles (a, b, c) with R = Rz(a) Rx(b) Ry(c)."""
    b = math.asin(float(np.clip(R[2, 1], -1.0, 1.0)))
    c = math.atan2(-R[2, 0], R[2, 2])
    a = math.atan2(-R[0, 1], R[1, 1])
    return a, b, c


def _MinimalRotation(z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector z_from to z_to."""
    axis = np.cross(z_from, z_to)
    s = np.linalg.norm(axis)
    c = float(np.dot(z_from, z_to))
    if s < 1e-14:
        if c > 0:
            return np.eye(3)
        raise RodModelError(
            "The target centreline reverses direction between two segments."
        )
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = math.atan2(s, c)
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def RodJointPositionsForCenterline(
    config: RodConfig,
    p_WN: np.ndarray,
    *,
    R_WF: RotationMatrix,
    R_WG: RotationMatrix | None = None,
) -> np.ndarray:
    """Joint angles that point each segment along a target polyline.

    Segment i is aimed along the chord p_WN[i+1] - p_WN[i]; the segment
    frames are carried along by parallel transport (no twist) from F. If
    R_WG is given, the end frame is turned to R_WG and the twist this needs
    is spread evenly over the twist joints. The segments are rigid, so the
    rod's nodes coincide with the targets only if every chord has length
    l = L / N (sample a curve at arc-length spacing l); the F end position
    comes from the plant, not from p_WN[0]. Use `SolveRodEquilibrium` to get
    the rest shape that meets a grasp pose exactly.

    Args:
        config: The rod.
        p_WN: Target node positions [m], shape (N+1, 3), F to G.
        R_WF: Orientation of the clamp frame F in W.
        R_WG: Desired orientation of the end frame G in W (optional).

    Returns:
        Joint angles [rad], shape (3 (N+1),), in `RodModel.joints` order.

    Raises:
        RodModelError: Wrong shape, repeated or reversing points.
    """
    config.Validate()
    N = config.num_segments
    p_WN = np.asarray(p_WN, dtype=float)
    if p_WN.shape != (N + 1, 3):
        raise RodModelError(
            f"p_WN must have shape ({N + 1}, 3); got {p_WN.shape}."
        )
    chords = np.diff(p_WN, axis=0)
    norms = np.linalg.norm(chords, axis=1)
    if np.any(norms < 1e-12):
        raise RodModelError("p_WN has repeated consecutive points.")
    directions = chords / norms[:, None]
    R_prev = R_WF.matrix()
    frames = []
    for i in range(N):
        R_i = _MinimalRotation(R_prev[:, 2], directions[i]) @ R_prev
        frames.append(R_i)
        R_prev = R_i
    if R_WG is not None:
        R_end = R_WG.matrix()
        # Twist of the transported frame needed at the end, about z_G.
        R_last = _MinimalRotation(frames[-1][:, 2], R_end[:, 2]) @ frames[-1]
        twist = _DecomposeZXY(R_last.T @ R_end)[0]
        frames = [
            R @ _Rz(twist * (i + 1) / (N + 1)) for i, R in enumerate(frames)
        ]
    else:
        R_end = frames[-1]
    q = []
    R_parent = R_WF.matrix()
    for R_child in (*frames, R_end):
        q.extend(_DecomposeZXY(R_parent.T @ R_child))
        R_parent = R_child
    return np.array(q)
