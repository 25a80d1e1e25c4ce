"""The arc shape feature ``y = [r, p_C, n]``: its layout and its errors.

``y`` has 7 entries: the radius r (m), the centre p_C (3, m, frame W) and
the unit normal n of the arc's plane (3, frame W). A gripper twist has 6
entries, angular velocity first: ``[w_WE; v_WE]`` (docs/design.md 2.3).
"""

import numpy as np

NUM_ARC_FEATURES = 7
"""Entries of the arc feature y = [r, p_C, n]."""

NUM_TWIST = 6
"""Entries of a gripper twist [w_WE (rad/s); v_WE (m/s)]."""

RADIUS = 0
"""Index of r in y."""

CENTER = slice(1, 4)
"""Slice of p_C in y."""

NORMAL = slice(4, 7)
"""Slice of n in y."""


def ArcFeatureErrors(y, y_desired) -> dict[str, np.ndarray]:
    """The paper's shape errors between features, row by row.

    Args:
        y: (K, 7) features ``[r, p_C, n]`` in W (m).
        y_desired: (K, 7) desired features.

    Returns:
        (K,) arrays: ``radius_m`` = |r - r_d|, ``center_m`` = |p_C - p_Cd|,
        ``center_x_m``, ``center_y_m``, ``center_z_m`` (per axis, m),
        ``normal_rad`` = the angle between n and n_d after normalising both,
        computed as atan2(|n x n_d|, n . n_d) (accurate near 0 and pi, where
        arccos is not), and ``norm`` = |y - y_d| (mixed units). A row with a
        non-finite entry, or a zero normal, is NaN in every error.
    """
    y = np.array(y, dtype=float, ndmin=2)
    y_d = np.array(y_desired, dtype=float, ndmin=2)
    bad = ~(np.all(np.isfinite(y), axis=1) & np.all(np.isfinite(y_d), axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        n = y[:, NORMAL] / np.linalg.norm(y[:, NORMAL], axis=1, keepdims=True)
        n_d = y_d[:, NORMAL] / np.linalg.norm(
            y_d[:, NORMAL], axis=1, keepdims=True
        )
    bad |= ~(np.all(np.isfinite(n), axis=1) & np.all(np.isfinite(n_d), axis=1))
    d_center = np.abs(y[:, CENTER] - y_d[:, CENTER])
    errors = {
        "radius_m": np.abs(y[:, RADIUS] - y_d[:, RADIUS]),
        "center_m": np.linalg.norm(y[:, CENTER] - y_d[:, CENTER], axis=1),
        "center_x_m": d_center[:, 0],
        "center_y_m": d_center[:, 1],
        "center_z_m": d_center[:, 2],
        "normal_rad": np.arctan2(
            np.linalg.norm(np.cross(n, n_d), axis=1), np.sum(n * n_d, axis=1)
        ),
        "norm": np.linalg.norm(y - y_d, axis=1),
    }
    for value in errors.values():
        value[bad] = np.nan
    return errors
