"""The arc shape feature ``y = [r, p_C, n]``: its layout and its errors.

``y`` has 7 entries: the radius r (m), the centre p_C (3, m, frame W) and
the unit normal n of the arc's plane (3, frame W). A gripper twist has 6
entries, angular velocity first: ``[w_WE; v_WE]`` (docs/design.md 2.3).
"""

import math

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError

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


class ArcFeatureShapeError(ShapeServoError, ValueError):
    """An arc feature does not have NUM_ARC_FEATURES entries."""


_NAN_ERRORS = dict.fromkeys(
    (
        "radius_m",
        "center_m",
        "center_x_m",
        "center_y_m",
        "center_z_m",
        "normal_rad",
        "norm",
    ),
    math.nan,
)


def ArcFeatureErrorsOfRow(y, y_desired) -> dict[str, float]:
    """:func:`ArcFeatureErrors` of one pair of (7,) features, as floats.

    The same numbers, to the bit, as ``ArcFeatureErrors(y, y_desired)[key]
    [0]``: the same operations in the same order (numpy sums a row of
    fewer than 8 entries from +0.0, left to right), on Python floats, which a
    controller's every update can afford where numpy's per-call cost on
    3-vectors is most of the time. The angle uses np.arctan2, whose
    results differ from math.atan2's in the last bit.

    Args:
        y: (7,) feature ``[r, p_C, n]`` in W (m).
        y_desired: (7,) desired feature.

    Returns:
        The keys of ArcFeatureErrors, each a float; all NaN if an entry is
        not finite or a normal is zero.

    Raises:
        ArcFeatureShapeError: y or y_desired without 7 entries.
    """
    a = np.asarray(y, dtype=float).reshape(-1).tolist()
    b = np.asarray(y_desired, dtype=float).reshape(-1).tolist()
    if len(a) != NUM_ARC_FEATURES or len(b) != NUM_ARC_FEATURES:
        raise ArcFeatureShapeError(
            f"y and y_desired must be [r, p_C, n] with {NUM_ARC_FEATURES} "
            f"entries each, got {len(a)} and {len(b)}."
        )
    if not all(map(math.isfinite, a + b)):
        return dict(_NAN_ERRORS)
    n = _Normalised(a[NORMAL])
    n_d = _Normalised(b[NORMAL])
    if n is None or n_d is None:
        return dict(_NAN_ERRORS)
    dx, dy, dz = (p - q for p, q in zip(a[CENTER], b[CENTER], strict=True))
    d = [p - q for p, q in zip(a, b, strict=True)]
    norm_sq = 0.0
    for v in d:
        norm_sq += v * v
    cx = n[1] * n_d[2] - n[2] * n_d[1]
    cy = n[2] * n_d[0] - n[0] * n_d[2]
    cz = n[0] * n_d[1] - n[1] * n_d[0]
    # numpy's sum starts from +0.0: n . n_d of zero products is +0.0, and
    # atan2(0, +0.0) = 0 where atan2(0, -0.0) would be pi.
    dot = 0.0 + n[0] * n_d[0] + n[1] * n_d[1] + n[2] * n_d[2]
    return {
        "radius_m": abs(a[RADIUS] - b[RADIUS]),
        "center_m": math.sqrt(dx * dx + dy * dy + dz * dz),
        "center_x_m": abs(dx),
        "center_y_m": abs(dy),
        "center_z_m": abs(dz),
        "normal_rad": float(
            np.arctan2(math.sqrt(cx * cx + cy * cy + cz * cz), dot)
        ),
        "norm": math.sqrt(norm_sq),
    }


def _Normalised(v: list) -> list | None:
    """v / |v| for a list of 3 finite floats; None if that is not finite
    (a zero vector), as ArcFeatureErrors' NaN rows."""
    norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if norm == 0.0:
        return None
    u = [x / norm for x in v]
    return u if all(map(math.isfinite, u)) else None


# The two helpers do what np.linalg.norm(x, axis=1) and np.cross do on
# (K, 3) rows, with the same ufuncs in the same order (so the same bits),
# without those functions' argument handling, which costs most of the
# time on the controller's one row per update.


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
