"""Checks of the arrays handed to the analysis, and the error they raise.

Every public function of ``analysis`` converts its inputs with these, so a
wrong shape, a non-numeric value or an inconsistent length is an
:class:`AnalysisInputError` naming the argument and what was expected,
never a numpy traceback from deep inside.
"""

import numpy as np

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.common.errors import ShapeServoError


class AnalysisInputError(ShapeServoError, ValueError):
    """Logged arrays handed to the analysis have the wrong shape, are
    inconsistent with each other, or a parameter is out of range."""


def AsFloatArray(name: str, value) -> np.ndarray:
    """``value`` as a float array; AnalysisInputError names ``name`` if it
    is not numeric."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise AnalysisInputError(f"{name} must be a numeric array: {e}") from e


def AsFeatures(name: str, value) -> np.ndarray:
    """``value`` as (K, 7) features ``[r, p_C, n]``; a single (7,) feature
    becomes one row."""
    array = AsFloatArray(name, value)
    if array.ndim == 1:
        array = array[np.newaxis, :]
    if array.ndim != 2 or array.shape[1] != NUM_ARC_FEATURES:
        raise AnalysisInputError(
            f"{name} must have shape (K, {NUM_ARC_FEATURES}) or "
            f"({NUM_ARC_FEATURES},) (features [r, p_C, n]), got "
            f"{np.shape(value)}."
        )
    return array


def AsTimes(t, num_frames: int | None = None) -> np.ndarray:
    """``t`` as (K,) finite, non-decreasing frame times, s; with
    ``num_frames``, K must equal it."""
    t = AsFloatArray("t", t)
    if t.ndim != 1:
        raise AnalysisInputError(f"t must have shape (K,), got {t.shape}.")
    if num_frames is not None and t.shape[0] != num_frames:
        raise AnalysisInputError(
            f"t has {t.shape[0]} frames but the data has {num_frames}; log "
            "one time per frame."
        )
    if not np.all(np.isfinite(t)):
        raise AnalysisInputError("t must be finite (no NaN/inf times).")
    if np.any(np.diff(t) < 0):
        raise AnalysisInputError("t must be non-decreasing.")
    return t


def AsMask(name: str, value, num_frames: int) -> np.ndarray:
    """``value`` as a (num_frames,) bool mask."""
    mask = np.asarray(value)
    if mask.shape != (num_frames,):
        raise AnalysisInputError(
            f"{name} must have shape ({num_frames},), got {mask.shape}."
        )
    return mask.astype(bool)
