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
    bad = ~(np.isfinite(y).all(axis=1) & np.isfinite(y_d).all(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        n = y[:, NORMAL] / _RowNorms(y[:, NORMAL], keepdims=True)
        n_d = y_d[:, NORMAL] / _RowNorms(y_d[:, NORMAL], keepdims=True)
    bad |= ~(np.isfinite(n).all(axis=1) & np.isfinite(n_d).all(axis=1))
    d_center = y[:, CENTER] - y_d[:, CENTER]
    abs_center = np.abs(d_center)
    errors = {
        "radius_m": np.abs(y[:, RADIUS] - y_d[:, RADIUS]),
        "center_m": _RowNorms(d_center),
        "center_x_m": abs_center[:, 0],
        "center_y_m": abs_center[:, 1],
        "center_z_m": abs_center[:, 2],
        "normal_rad": np.arctan2(
            _RowNorms(_RowCross(n, n_d)), np.add.reduce(n * n_d, axis=1)
        ),
        "norm": _RowNorms(y - y_d),
    }
    for value in errors.values():
        value[bad] = np.nan
    return errors


# The two helpers do what np.linalg.norm(x, axis=1) and np.cross do on
# (K, 3) rows, with the same ufuncs in the same order (so the same bits),
# without those functions' argument handling, which costs most of the
# time on the controller's one row per update (its status errors).


def _RowNorms(x: np.ndarray, *, keepdims: bool = False) -> np.ndarray:
    """Euclidean norms of the rows of a 2-D float array."""
    return np.sqrt(np.add.reduce(x * x, axis=1, keepdims=keepdims))


def _RowCross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of two (K, 3) float arrays, (K, 3)."""
    c = np.empty(a.shape)
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    c[:, 0] = a1 * b2 - a2 * b1
    c[:, 1] = a2 * b0 - a0 * b2
    c[:, 2] = a0 * b1 - a1 * b0
    return c
