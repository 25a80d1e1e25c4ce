"""How fast an error falls: convergence time and exponential decay rate.

Functions of one error series ``e`` (K,) over frame times ``t`` (K,) in
seconds, e.g. ``metrics.NormalisedError`` of a run. NaN marks an invalid
frame; every function here skips NaN frames (they neither break nor
establish convergence and are left out of the fits).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drake_shapeservo.analysis.inputs import (
    AnalysisInputError,
    AsFloatArray,
    AsMask,
    AsTimes,
)


def _AsErrorSeries(t, e) -> tuple[np.ndarray, np.ndarray]:
    e = AsFloatArray("e", e)
    if e.ndim != 1:
        raise AnalysisInputError(f"e must have shape (K,), got {e.shape}.")
    t = AsTimes(t, e.shape[0])
    if np.any(e[np.isfinite(e)] < 0):
        raise AnalysisInputError("e must be a non-negative error magnitude.")
    return t, e


def TrailingMedian(t, e, *, window_s: float) -> np.ndarray:
    """Median of the valid samples of e over the trailing window.

    Sample k becomes the median of the finite e[j] with
    ``t[k] - window_s < t[j] <= t[k]`` (NaN if there is none); a window of
    0 returns e unchanged. A single noisy frame then cannot make a
    converged run look unconverged, while a real relapse lasting longer
    than half the window still shows.

    Args:
      t: (K,) non-decreasing times, s.
      e: (K,) samples (NaN = invalid).
      window_s: window length, s, >= 0.
    """
    t, e = _AsErrorSeries(t, e)
    if not (np.isfinite(window_s) and window_s >= 0):
        raise AnalysisInputError(
            f"window_s must be finite and >= 0, got {window_s!r}."
        )
    if window_s == 0:
        return e.copy()
    start = np.searchsorted(t, t - window_s, side="right")
    out = np.full(e.shape, np.nan)
    for k in range(e.size):
        window = e[start[k] : k + 1]
        window = window[np.isfinite(window)]
        if window.size:
            out[k] = np.median(window)
    return out


def ConvergenceTime(
    t, e, *, fraction: float = 0.05, min_hold_s: float = 0.0
) -> float | None:
    """First time after which the error stays below a fraction of its start.

    The reference ``e0`` is the first finite (valid) error. The result is the
    time of the first valid frame from which *every later valid frame*
    satisfies ``e < fraction * e0``. NaN frames (invalid fits) are skipped:
    they neither break nor establish convergence. The answer is a sample
    time (no interpolation), so for a sampled decay it lies within one frame
    period after the continuous crossing.

    Args:
        t: (K,) frame times, seconds, non-decreasing.
        e: (K,) non-negative error (e.g. :func:`NormalisedError`); NaN marks
            invalid frames.
        fraction: threshold as a fraction of e0, in (0, 1).
        min_hold_s: require the error to have stayed below the threshold for
            at least this long before the end of the log (seconds); a run
            that dips under the threshold only in its last frames is
            reported as not converged. Default 0.

    Returns:
        The convergence time in the units of t, or None if the run never
        converges (no valid frame, final valid frame above threshold, or
        the hold shorter than ``min_hold_s``). If e0 is 0 the first valid
        frame's time is returned.

    Raises:
        AnalysisInputError: shapes wrong, fraction outside (0, 1).
    """
    t, e = _AsErrorSeries(t, e)
    if not 0.0 < fraction < 1.0:
        raise AnalysisInputError(
            f"fraction must be in (0, 1), got {fraction!r}."
        )
    finite = np.flatnonzero(np.isfinite(e))
    if finite.size == 0:
        return None
    e0 = e[finite[0]]
    if e0 == 0.0:
        return float(t[finite[0]])
    above = finite[e[finite] >= fraction * e0]
    if above.size == 0:
        first = finite[0]
    else:
        later = finite[finite > above[-1]]
        if later.size == 0:
            return None
        first = later[0]
    if t[-1] - t[first] < min_hold_s:
        return None
    return float(t[first])


@dataclasses.dataclass(frozen=True)
class DecayFit:
    """Least-squares fit ``log e(t) = log a - rate * t``.

    Attributes:
        rate_per_s: fitted exponential decay rate, 1/s (positive = decays).
        r2: coefficient of determination of the log-linear fit (1 = a
            perfect exponential).
        num_frames: frames used in the fit.
        t_start: first fitted frame time, seconds.
        t_end: last fitted frame time, seconds.
    """

    rate_per_s: float
    r2: float
    num_frames: int
    t_start: float
    t_end: float


def FitDecayRate(
    t,
    e,
    *,
    floor_fraction: float = 0.05,
    t_end: float | None = None,
    mask=None,
    min_frames: int = 3,
) -> DecayFit | None:
    """Fits the exponential decay rate of an error over its transient.

    Uses the valid frames (finite, positive e) from the first valid frame up
    to ``t_end`` (default: the end of the log), keeping only frames with
    ``e > floor_fraction * e0`` so that the steady-state noise floor, where
    log e no longer falls, does not flatten the slope. ``mask`` (e.g. the
    frames where the command was neither held nor saturated, the only frames
    where the law is the linear ``ydot = -K e``) further restricts the fit.

    Args:
        t: (K,) times, seconds.
        e: (K,) non-negative error; NaN = invalid frame.
        floor_fraction: keep frames above this fraction of e0, in [0, 1).
        t_end: last time to include (e.g. the convergence time), seconds.
        mask: optional (K,) bool of frames allowed in the fit.
        min_frames: fewer usable frames than this returns None.

    Returns:
        A :class:`DecayFit`, or None if too few frames qualify or they span
        no time.
    """
    t, e = _AsErrorSeries(t, e)
    if not 0.0 <= floor_fraction < 1.0:
        raise AnalysisInputError(
            f"floor_fraction must be in [0, 1), got {floor_fraction!r}."
        )
    finite = np.isfinite(e)
    if not np.any(finite):
        return None
    e0 = e[np.flatnonzero(finite)[0]]
    keep = finite & (e > 0) & (e > floor_fraction * e0)
    if t_end is not None:
        keep &= t <= t_end
    if mask is not None:
        keep &= AsMask("mask", mask, e.shape[0])
    if keep.sum() < max(min_frames, 2) or np.ptp(t[keep]) == 0:
        return None
    tk, log_e = t[keep], np.log(e[keep])
    slope, intercept = np.polyfit(tk, log_e, 1)
    residual = log_e - (slope * tk + intercept)
    total = np.sum((log_e - log_e.mean()) ** 2)
    r2 = 1.0 - np.sum(residual**2) / total if total > 0 else 1.0
    return DecayFit(
        rate_per_s=float(-slope),
        r2=float(r2),
        num_frames=int(keep.sum()),
        t_start=float(tk[0]),
        t_end=float(tk[-1]),
    )
