"""The rod's stiffness under its load, and its lowest stiffness along the
end constraint (docs/design.md 3, The shape Jacobian).

`CalcRodLoadedStiffness` is S = dF/dq of the statics F(q, w) = K q -
tau_g(q) - J_G(q)^T w at a fixed end wrench w, analytic. At a rest shape
the energy's second variation along the end constraint is S (symmetrized)
on the null space of J_G (the joint motions that keep the grasp still):
`CalcConstrainedLowestStiffness` gives its smallest eigenvalue and
direction, the stability measure of the rest shape (negative: unstable).
The statics (`rod_statics`) and the shape Jacobian (`shape_jacobian`) both
use them.
"""

import numpy as np

from drake_shapeservo.mechanics.rod_kinematics import (
    CalcRodCenterOfMassMoments,
    Cross,
    RodJointStiffnesses,
    RodKinematics,
)
from drake_shapeservo.scenario.rod import RodConfig


def _Skew(v: np.ndarray) -> np.ndarray:
    """[v]x, shape (..., 3, 3), of vectors v (..., 3)."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def CalcRodLoadedStiffness(
    config: RodConfig,
    kinematics: RodKinematics,
    end_wrench: np.ndarray,
    g_W: np.ndarray,
) -> np.ndarray:
    """S = d/dq (K q - tau_g(q) - J_G(q)^T w) at fixed w, (n, n) [N m/rad].

    Joint j at node i (axis a_j, through p_i) carries the moment
    m_i = r_i x g + tau + (p_G - p_i) x f of what lies beyond node i (r_i
    the first moment of the mass beyond it about p_i), so F_j = k_j q_j -
    a_j . m_i. Turning joint l (node i') by dq turns everything beyond it
    about a_l: a_j changes by a_l x a_j when l precedes j, and m_i by
    B_m a_l, B_m = [g]x [r_m]x + [f]x [p_G - p_m]x, m = max(i, i') (the
    part of the rod both joints carry).

    Args:
        config: The rod.
        kinematics: The rod's configuration (`CalcRodKinematics`).
        end_wrench: [tau (3) N m; f (3) N] the grasp applies, in W at G.
        g_W: Gravity [m/s^2] in W (zero for none).

    Returns:
        The loaded stiffness, not symmetric in general (the end wrench
        is held fixed in W, a non-conservative load for rotations).
    """
    stiffness = RodJointStiffnesses(config)
    n = len(stiffness)
    node = np.arange(n) // 3
    axes = kinematics.axes_W
    _, r = CalcRodCenterOfMassMoments(config, kinematics)
    tau, f = np.asarray(end_wrench[:3]), np.asarray(end_wrench[3:])
    lever = kinematics.p_WN[-1] - kinematics.p_WN
    moment = Cross(r, g_W) + tau + Cross(lever, f)
    B = _Skew(g_W) @ _Skew(r) + _Skew(f) @ _Skew(lever)
    # The axes' turn: -(a_l x a_j) . m_i = -a_l . (a_j x m_i), l < j.
    turn = Cross(axes, moment[node]) @ axes.T
    S = -np.tril(turn, -1)
    # The moments' change: -a_j . B_max(i, i') a_l.
    B_ahead = np.einsum("lab,lb->la", B[node], axes)  # B_i' a_l
    B_here = np.einsum("jab,ja->jb", B[node], axes)  # B_i^T a_j
    ahead = node[None, :] >= node[:, None]
    S -= np.where(ahead, axes @ B_ahead.T, B_here @ axes.T)
    S[np.diag_indices(n)] += stiffness
    return S


def CalcConstrainedLowestStiffness(
    S: np.ndarray, J_G: np.ndarray | None
) -> tuple[float, np.ndarray]:
    """The lowest stiffness [N m/rad] of a rest shape and its direction.

    Args:
        S: The loaded stiffness (n, n) at the rest shape
            (`CalcRodLoadedStiffness` with the rest shape's end wrench).
        J_G: The end Jacobian (6, n) of the held grasp
            (`CalcRodEndJacobian`), or None for a free end (every joint
            motion is admissible).

    Returns:
        (the smallest eigenvalue of (S + S^T) / 2 on the null space of J_G,
        its unit eigenvector in joint space (n,)).
    """
    Z = _ConstraintNullSpace(S, J_G)
    eigenvalues, eigenvectors = np.linalg.eigh(Z.T @ (0.5 * (S + S.T)) @ Z)
    return float(eigenvalues[0]), Z @ eigenvectors[:, 0]


def CalcConstrainedLowestStiffnessValue(
    S: np.ndarray, J_G: np.ndarray | None
) -> float:
    """`CalcConstrainedLowestStiffness`'s eigenvalue alone [N m/rad].

    The eigenvalues without the eigenvectors skip LAPACK's threaded back
    transformation: on the loop's 54 x 54 matrix 0.5 ms against 2-80 ms for
    the full decomposition on a loaded 2-core machine (the model Jacobian
    tracks the rest shape every 0.1 s)."""
    Z = _ConstraintNullSpace(S, J_G)
    return float(np.linalg.eigvalsh(Z.T @ (0.5 * (S + S.T)) @ Z)[0])


def _ConstraintNullSpace(S: np.ndarray, J_G: np.ndarray | None):
    """An orthonormal basis (n, n - 6) of J_G's null space (I for None)."""
    n = S.shape[0]
    if J_G is None:
        return np.eye(n)
    return np.linalg.svd(J_G)[2][J_G.shape[0] :].T
