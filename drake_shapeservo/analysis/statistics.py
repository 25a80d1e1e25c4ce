"""Validation statistics: computed against measured, and fit residuals.

For the paper's experiments (``experiments``): per-axis sign agreement and
correlation of computed and measured pose increments (the Jacobian
validation) and the residual statistics of an arc fit (Table 1). NaN
samples are skipped everywhere.
"""

from __future__ import annotations

import math

import numpy as np

from drake_shapeservo.analysis.inputs import AnalysisInputError, AsFloatArray


def _AsAxes(name: str, value) -> np.ndarray:
    array = AsFloatArray(name, value)
    if array.ndim == 1:
        array = array[:, np.newaxis]
    if array.ndim != 2:
        raise AnalysisInputError(
            f"{name} must have shape (K,) or (K, m), got {array.shape}."
        )
    return array


def _PairAxes(computed, measured):
    c = _AsAxes("computed", computed)
    m = _AsAxes("measured", measured)
    if c.shape != m.shape:
        raise AnalysisInputError(
            f"computed {c.shape} and measured {m.shape} must match."
        )
    return c, m, np.ndim(computed) == 1


def SignAgreement(
    computed,
    measured,
    *,
    threshold=None,
    relative_threshold: float = 0.05,
):
    """Per-axis fraction of samples whose computed and measured signs agree.

    For the Jacobian-validation experiment: ``computed`` are pose increments
    predicted by J_S from the shape increments, ``measured`` the increments
    the robot really made. Samples with ``|measured| <= threshold`` are
    ignored: the sign of a near-zero increment is noise (the paper's z axis
    "oscillates around zero" for this reason). Samples with NaN in either
    array are ignored too. A computed value of exactly 0 counts as a
    disagreement with a non-negligible measured value.

    Args:
        computed: (K,) or (K, m) computed increments (e.g. m = 6,
            [rotation (3); translation (3)]).
        measured: same shape, measured increments.
        threshold: absolute threshold, scalar or (m,), in the units of each
            axis. Default: ``relative_threshold`` times the largest finite
            |measured| on that axis.
        relative_threshold: used when threshold is None, in [0, 1).

    Returns:
        (m,) fractions in [0, 1] (a float for 1-D input); NaN on an axis
        where no sample passes the threshold.
    """
    c, m, scalar = _PairAxes(computed, measured)
    finite = np.isfinite(c) & np.isfinite(m)
    if threshold is None:
        if not 0.0 <= relative_threshold < 1.0:
            raise AnalysisInputError(
                "relative_threshold must be in [0, 1), got "
                f"{relative_threshold!r}."
            )
        abs_m = np.where(finite, np.abs(m), 0.0)
        threshold = relative_threshold * abs_m.max(axis=0)
    threshold = np.broadcast_to(
        AsFloatArray("threshold", threshold), (c.shape[1],)
    )
    used = finite & (np.abs(np.nan_to_num(m)) > threshold)
    agree = used & (np.sign(np.nan_to_num(c)) == np.sign(np.nan_to_num(m)))
    counts = used.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        result = np.where(counts > 0, agree.sum(axis=0) / counts, np.nan)
    return float(result[0]) if scalar else result


def Correlation(computed, measured):
    """Per-axis Pearson correlation of computed and measured increments.

    Rows with NaN in either array are skipped per axis.

    Returns:
        (m,) correlations in [-1, 1] (a float for 1-D input); NaN on an
        axis with fewer than 2 samples or zero variance in either series.
    """
    c, m, scalar = _PairAxes(computed, measured)
    result = np.full(c.shape[1], np.nan)
    for axis in range(c.shape[1]):
        ok = np.isfinite(c[:, axis]) & np.isfinite(m[:, axis])
        if ok.sum() < 2:
            continue
        a = c[ok, axis] - c[ok, axis].mean()
        b = m[ok, axis] - m[ok, axis].mean()
        denominator = math.sqrt(float(a @ a) * float(b @ b))
        if denominator > 0:
            result[axis] = float(np.clip(a @ b / denominator, -1.0, 1.0))
    return float(result[0]) if scalar else result


def ResidualStatistics(residuals) -> dict[str, float]:
    """Statistics of per-point fit residuals, as in the paper's Table 1.

    Args:
        residuals: (N,) per-point residuals (e.g. the paper's
            ``f1^2 + f2^2`` or orthogonal distances in metres); non-finite
            entries are dropped.

    Returns:
        ``{"num_points", "mean", "variance", "std", "max",
        "within_3_sigma"}``; variance is the population variance (ddof=0);
        ``within_3_sigma`` is the fraction of residuals within 3 std of the
        mean (the paper's acceptance test).

    Raises:
        AnalysisInputError: no finite residual.
    """
    r = AsFloatArray("residuals", residuals).ravel()
    r = r[np.isfinite(r)]
    if r.size == 0:
        raise AnalysisInputError("ResidualStatistics needs a finite residual.")
    mean, std = float(r.mean()), float(r.std())
    return {
        "num_points": int(r.size),
        "mean": mean,
        "variance": float(r.var()),
        "std": std,
        "max": float(r.max()),
        "within_3_sigma": float(np.mean(np.abs(r - mean) <= 3.0 * std)),
    }
