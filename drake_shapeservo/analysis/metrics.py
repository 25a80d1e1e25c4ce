"""Analysis of logged closed-loop shape-servo runs (pure numpy, no Drake).

The closed loop logs, at camera/controller rate, the times ``t`` (K,) in
seconds, the estimated shape feature ``y`` (K, 7) = ``[r, p_C (3), n (3)]``
in the world frame W (metres; n unitless), the desired feature ``y_d``
((K, 7) or a constant (7,)), a per-frame validity flag, the gripper position
``p_WE`` (K, 3) and the commanded tool twist ``V_WE`` (K, 6) =
``[w_WE; v_WE]``. This module turns those arrays into the errors the paper
plots (|r - r_d|, the angle between n and n_d, |p_C - p_Cd| and the per-axis
centre errors), a convergence time, the decay rate actually achieved and a
JSON-ready metrics dictionary (:func:`RunMetrics`, :func:`MetricsToJson`).

Invalid frames. A frame whose fit was invalid is represented by NaN errors
(pass ``valid`` to :func:`ShapeErrors`, or log NaN in y). Every statistic
here skips NaN frames rather than treating them as zero or as large: a
dropped camera frame says nothing about the shape.

Why not every target is reached. The paper's Lyapunov argument assumes
``J_S^+ J_S = I``; with 7 features, at most 4 admissible shape directions
(|n| = 1 and the clamped end F on the arc) and 6 pose DoF it is false.
:func:`AchievableShapeSubspace` measures the shape directions the robot can
produce at a given y and how much of a shape error lies in them;
:func:`RunMetrics` fits the exponential rate really achieved.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

from drake_shapeservo.common.arc_feature import (
    NUM_ARC_FEATURES,
    ArcFeatureErrors,
)
from drake_shapeservo.common.errors import ShapeServoError

#: Keys of the per-component error dictionaries (ShapeErrors, final_error).
ERROR_KEYS = (
    "radius_m",
    "center_m",
    "normal_deg",
    "center_x_m",
    "center_y_m",
    "center_z_m",
)


class AnalysisInputError(ShapeServoError, ValueError):
    """Logged arrays handed to the analysis have the wrong shape, are
    inconsistent with each other, or a parameter is out of range."""


def _AsFloatArray(name: str, value) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise AnalysisInputError(f"{name} must be a numeric array: {e}") from e


def _AsFeatures(name: str, value) -> np.ndarray:
    array = _AsFloatArray(name, value)
    if array.ndim == 1:
        array = array[np.newaxis, :]
    if array.ndim != 2 or array.shape[1] != NUM_ARC_FEATURES:
        raise AnalysisInputError(
            f"{name} must have shape (K, 7) or (7,) (features [r, p_C, n]), "
            f"got {np.shape(value)}."
        )
    return array


def _AsTimes(t, num_frames: int | None = None) -> np.ndarray:
    t = _AsFloatArray("t", t)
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


def _AsMask(name: str, value, num_frames: int) -> np.ndarray:
    mask = np.asarray(value)
    if mask.shape != (num_frames,):
        raise AnalysisInputError(
            f"{name} must have shape ({num_frames},), got {mask.shape}."
        )
    return mask.astype(bool)


def ShapeErrors(y, y_d, *, valid=None) -> dict[str, np.ndarray]:
    """The paper's shape errors, frame by frame.

    Args:
        y: (K, 7) or (7,) estimated features ``[r, p_C, n]`` in W (metres).
        y_d: (K, 7) or (7,) desired features, broadcast against y.
        valid: optional (K,) bool; frames flagged False get NaN errors.

    Returns:
        A dict of (K,) arrays (K = 1 for a single frame):
        ``radius_m`` = |r - r_d| (m), ``center_m`` = |p_C - p_Cd| (m),
        ``normal_deg`` = angle between n and n_d in degrees (both normalised
        first; computed with atan2(|n x n_d|, n . n_d), accurate near 0 and
        180 degrees, where arccos is not), and ``center_x_m``,
        ``center_y_m``, ``center_z_m`` = |x_C - x_Cd| etc. (m). Frames with
        a NaN anywhere in their row of y (or n = 0) give NaN in every
        error.

    Raises:
        AnalysisInputError: shapes wrong or inconsistent.
    """
    y = _AsFeatures("y", y)
    y_d = _AsFeatures("y_d", y_d)
    try:
        y, y_d = np.broadcast_arrays(y, y_d)
    except ValueError as e:
        raise AnalysisInputError(
            f"y {y.shape} and y_d {y_d.shape} do not broadcast; give y_d as "
            "(7,) or with one row per frame."
        ) from e
    y = np.array(y, dtype=float)
    if valid is not None:
        y[~_AsMask("valid", valid, y.shape[0])] = np.nan
    errors = ArcFeatureErrors(y, y_d)
    return {
        "radius_m": errors["radius_m"],
        "center_m": errors["center_m"],
        "normal_deg": np.degrees(errors["normal_rad"]),
        "center_x_m": errors["center_x_m"],
        "center_y_m": errors["center_y_m"],
        "center_z_m": errors["center_z_m"],
    }


@dataclasses.dataclass(frozen=True)
class ErrorScales:
    """Scales that make the three shape errors dimensionless.

    The normalised error (see :func:`NormalisedError`) is

        e = sqrt((|r - r_d| / radius_m)^2 + (|p_C - p_Cd| / center_m)^2
                 + (angle(n, n_d) / normal_rad)^2)

    Attributes:
        radius_m: length scale for the radius error, metres. A natural
            choice is the rod length L (:meth:`Uniform`) or the initial
            radius error (:meth:`FromInitialError`).
        center_m: length scale for the centre error, metres.
        normal_rad: angle scale for the normal error, radians (default 1:
            the angle in radians is already dimensionless).
    """

    radius_m: float
    center_m: float
    normal_rad: float = 1.0

    def __post_init__(self):
        for field in ("radius_m", "center_m", "normal_rad"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value > 0):
                raise AnalysisInputError(
                    f"ErrorScales.{field} must be positive and finite, got "
                    f"{value!r}."
                )
            object.__setattr__(self, field, float(value))

    @classmethod
    def Uniform(cls, length_m: float, normal_rad: float = 1.0) -> ErrorScales:
        """Radius and centre both divided by ``length_m`` (e.g. the rod
        length L, metres); the angle by ``normal_rad`` (radians)."""
        return cls(radius_m=length_m, center_m=length_m, normal_rad=normal_rad)

    @classmethod
    def FromInitialError(
        cls, y0, y_d0, *, floor_m: float = 1e-3, floor_rad: float = 1e-2
    ) -> ErrorScales:
        """Each component divided by its own initial error, so each starts
        at 1. A component that starts (nearly) at its target would divide by
        zero; its scale is floored at ``floor_m`` (metres) or ``floor_rad``
        (radians).

        Raises:
            AnalysisInputError: the initial frame is not finite.
        """
        errors = ShapeErrors(y0, y_d0)
        r0 = float(errors["radius_m"][0])
        c0 = float(errors["center_m"][0])
        a0 = math.radians(float(errors["normal_deg"][0]))
        if not all(np.isfinite([r0, c0, a0])):
            raise AnalysisInputError(
                "The initial frame has no finite error; pass the first valid "
                "frame to ErrorScales.FromInitialError."
            )
        return cls(
            radius_m=max(r0, floor_m),
            center_m=max(c0, floor_m),
            normal_rad=max(a0, floor_rad),
        )


def NormalisedError(y, y_d, *, scales: ErrorScales, valid=None) -> np.ndarray:
    """Dimensionless combined shape error, one value per frame.

    Args:
        y: (K, 7) or (7,) estimated features in W.
        y_d: (K, 7) or (7,) desired features.
        scales: the :class:`ErrorScales` (documents the formula).
        valid: optional (K,) bool; invalid frames give NaN.

    Returns:
        (K,) array ``sqrt((dr/s_r)^2 + (|dp_C|/s_c)^2 + (angle/s_n)^2)``,
        NaN on invalid frames.
    """
    errors = ShapeErrors(y, y_d, valid=valid)
    return np.sqrt(
        (errors["radius_m"] / scales.radius_m) ** 2
        + (errors["center_m"] / scales.center_m) ** 2
        + (np.radians(errors["normal_deg"]) / scales.normal_rad) ** 2
    )


def _AsErrorSeries(t, e) -> tuple[np.ndarray, np.ndarray]:
    e = _AsFloatArray("e", e)
    if e.ndim != 1:
        raise AnalysisInputError(f"e must have shape (K,), got {e.shape}.")
    t = _AsTimes(t, e.shape[0])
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
        keep &= _AsMask("mask", mask, e.shape[0])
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


def _NanMean(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _ErrorSummary(errors: dict, frames: np.ndarray) -> dict[str, float]:
    return {key: _NanMean(errors[key][frames]) for key in ERROR_KEYS}


def RunMetrics(
    *,
    t,
    y,
    y_d,
    valid,
    scenario: str,
    real_time_factor: float | None,
    V_WE=None,
    p_WE=None,
    held=None,
    saturated=None,
    gains=None,
    scales: ErrorScales | None = None,
    final_window_s: float = 1.0,
    fraction: float = 0.05,
    smoothing_s: float = 0.2,
) -> dict:
    """Summary metrics of one closed-loop run, as read by the other tools.

    Keys always present (other tools read these): ``scenario``,
    ``real_time_factor``, ``valid_fraction``, ``convergence_time_s`` and
    ``final_error`` = {``radius_m``, ``center_m``, ``normal_deg``,
    ``center_x_m``, ``center_y_m``, ``center_z_m``}. Extra keys:
    ``duration_s``, ``num_frames``, ``final_window_s``, ``initial_error``
    (same keys, first valid frame), ``normalised_error`` {``scales``,
    ``initial``, ``final``}, ``convergence_fraction``,
    ``max_tool_linear_speed_mps``, ``max_tool_angular_speed_radps``,
    ``held_fraction``, ``saturated_fraction``,
    ``gripper_path_length_m``, and ``decay_rate``: per component
    (``normalised``, ``radius``, ``center``, ``normal``) the achieved rate
    from :func:`FitDecayRate` next to the commanded gain. Unavailable values
    are None (null in JSON) or NaN (converted to null by
    :func:`MetricsToJson`), never a made-up number.

    Final window: the errors in ``final_error`` are means over the *valid*
    frames with ``t >= t[-1] - final_window_s`` (the last second by
    default; the whole run if it is shorter). NaN if no valid frame falls in
    the window.

    Convergence: :func:`ConvergenceTime` of the normalised error, after a
    trailing median over ``smoothing_s`` (:func:`TrailingMedian`: measurement
    noise of single frames near the end of a run with a small initial error
    would otherwise decide it; the median lags a decay by about half the
    window), with ``fraction``. ``convergence_time_s`` is
    measured from ``t[0]``.

    Decay rate: fitted on valid frames up to the convergence time (or the
    end), above ``fraction`` of the initial error, and, when ``held`` /
    ``saturated`` are given, only on frames neither held nor saturated
    (where the law is linear). Ideally (J_S^+ J_S = I on the error, no
    saturation) the radius error decays at K[0], the centre error at K[1:4]
    (compared with their mean) and the normal at K[4:7] (mean); the
    normalised error decays at a rate between min(K) and max(K). The
    ``ratio`` = achieved / commanded measures what the real loop achieves.

    Args:
        t: (K,) frame times, seconds.
        y: (K, 7) estimated features in W.
        y_d: (K, 7) or (7,) desired features.
        valid: (K,) bool, True where the fit was valid.
        scenario: scenario name (stored as given).
        real_time_factor: simulated seconds per wall-clock second, as
            measured by the caller (None if unknown).
        V_WE: optional (K, 6) commanded twist [w (rad/s); v (m/s)].
        p_WE: optional (K, 3) gripper position in W, metres.
        held: optional (K,) bool, True where the controller held.
        saturated: optional (K,) bool, True where a speed limit scaled
            the command.
        gains: optional (7,) diagonal K (1/s) for the decay comparison.
        scales: error scales; default :meth:`ErrorScales.FromInitialError`
            of the first valid frame.
        final_window_s: length of the final averaging window, seconds.
        fraction: convergence threshold as a fraction of the initial
            normalised error.

    Returns:
        A dict (see above); pass it to :func:`MetricsToJson`.

    Raises:
        AnalysisInputError: inconsistent shapes, no valid frame at all, or
            bad parameters.
    """
    y = _AsFeatures("y", y)
    num_frames = y.shape[0]
    t = _AsTimes(t, num_frames)
    valid = _AsMask("valid", valid, num_frames)
    y_d = _AsFeatures("y_d", y_d)
    if y_d.shape[0] not in (1, num_frames):
        raise AnalysisInputError(
            f"y_d has {y_d.shape[0]} rows; give one per frame "
            f"({num_frames}) or a constant (7,)."
        )
    if not (np.isfinite(final_window_s) and final_window_s > 0):
        raise AnalysisInputError(
            f"final_window_s must be positive, got {final_window_s!r}."
        )
    errors = ShapeErrors(y, y_d, valid=valid)
    usable = np.isfinite(errors["radius_m"])
    if not np.any(usable):
        raise AnalysisInputError(
            "No valid frame in the run: nothing to analyse (check the "
            "validity flags and the estimator)."
        )
    first = int(np.flatnonzero(usable)[0])
    if scales is None:
        y_d_first = y_d[min(first, y_d.shape[0] - 1)]
        scales = ErrorScales.FromInitialError(y[first], y_d_first)
    e = NormalisedError(y, y_d, scales=scales, valid=valid)
    t_conv = ConvergenceTime(
        t, TrailingMedian(t, e, window_s=smoothing_s), fraction=fraction
    )

    final = t >= t[-1] - final_window_s
    metrics = {
        "scenario": str(scenario),
        "real_time_factor": real_time_factor,
        "duration_s": float(t[-1] - t[0]),
        "num_frames": int(num_frames),
        "valid_fraction": float(np.mean(usable)),
        "final_window_s": float(final_window_s),
        "final_error": _ErrorSummary(errors, final),
        "initial_error": {k: float(errors[k][first]) for k in ERROR_KEYS},
        "normalised_error": {
            "scales": dataclasses.asdict(scales),
            "initial": float(e[first]),
            "final": _NanMean(e[final]),
        },
        "convergence_fraction": float(fraction),
        "convergence_smoothing_s": float(smoothing_s),
        "convergence_time_s": (
            None if t_conv is None else float(t_conv - t[0])
        ),
    }

    if V_WE is not None:
        V_WE = _AsFloatArray("V_WE", V_WE)
        if V_WE.shape != (num_frames, 6):
            raise AnalysisInputError(
                f"V_WE must have shape ({num_frames}, 6), got {V_WE.shape}."
            )
        w_norm = np.linalg.norm(V_WE[:, :3], axis=1)
        v_norm = np.linalg.norm(V_WE[:, 3:], axis=1)
        metrics["max_tool_angular_speed_radps"] = _NanMax(w_norm)
        metrics["max_tool_linear_speed_mps"] = _NanMax(v_norm)
    else:
        metrics["max_tool_angular_speed_radps"] = None
        metrics["max_tool_linear_speed_mps"] = None

    fit_mask = np.ones(num_frames, dtype=bool)
    for name, flags in (("held", held), ("saturated", saturated)):
        if flags is None:
            metrics[f"{name}_fraction"] = None
            continue
        flags = _AsMask(name, flags, num_frames)
        metrics[f"{name}_fraction"] = float(np.mean(flags))
        fit_mask &= ~flags

    if p_WE is not None:
        p_WE = _AsFloatArray("p_WE", p_WE)
        if p_WE.shape != (num_frames, 3):
            raise AnalysisInputError(
                f"p_WE must have shape ({num_frames}, 3), got {p_WE.shape}."
            )
        metrics["gripper_path_length_m"] = GripperPathLength(p_WE)
    else:
        metrics["gripper_path_length_m"] = None

    metrics["decay_rate"] = _DecayRates(
        t,
        errors,
        e,
        gains=gains,
        t_end=t_conv,
        mask=fit_mask,
        floor_fraction=fraction,
    )
    return metrics


def _NanMax(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.max()) if values.size else float("nan")


def _DecayRates(t, errors, e, *, gains, t_end, mask, floor_fraction):
    if gains is not None:
        gains = _AsFloatArray("gains", gains)
        if gains.shape != (NUM_ARC_FEATURES,):
            raise AnalysisInputError(
                f"gains must be the 7 diagonal entries of K, got shape "
                f"{gains.shape}."
            )
    series = {
        "normalised": (e, None if gains is None else float(gains.min())),
        "radius": (errors["radius_m"], None if gains is None else gains[0]),
        "center": (
            errors["center_m"],
            None if gains is None else gains[1:4].mean(),
        ),
        "normal": (
            errors["normal_deg"],
            None if gains is None else gains[4:7].mean(),
        ),
    }
    result = {}
    for name, (values, commanded) in series.items():
        # A component that starts at (or near) zero has no transient.
        fit = FitDecayRate(
            t, values, floor_fraction=floor_fraction, t_end=t_end, mask=mask
        )
        achieved = None if fit is None else fit.rate_per_s
        entry = {
            "achieved_per_s": achieved,
            "commanded_per_s": None if commanded is None else float(commanded),
            "ratio": (
                None
                if achieved is None or commanded is None
                else achieved / float(commanded)
            ),
            "fit_r2": None if fit is None else fit.r2,
            "fit_frames": 0 if fit is None else fit.num_frames,
        }
        if name == "normalised" and gains is not None:
            entry["commanded_max_per_s"] = float(gains.max())
        result[name] = entry
    return result


def GripperPathLength(p_WE) -> float:
    """Length of the polyline through the gripper positions, metres.

    Args:
        p_WE: (K, 3) positions in W, metres. Rows with NaN are skipped (the
            polyline joins the neighbouring finite rows).
    """
    p_WE = _AsFloatArray("p_WE", p_WE)
    if p_WE.ndim != 2 or p_WE.shape[1] != 3:
        raise AnalysisInputError(
            f"p_WE must have shape (K, 3), got {p_WE.shape}."
        )
    p = p_WE[np.all(np.isfinite(p_WE), axis=1)]
    if p.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def _JsonReady(value):
    if isinstance(value, Mapping):
        return {str(k): _JsonReady(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_JsonReady(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_JsonReady(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _JsonReady(dataclasses.asdict(value))
    raise AnalysisInputError(
        f"Cannot write {type(value).__name__} to JSON; convert it to a "
        "number, string, list or dict first."
    )


def MetricsToJson(metrics: Mapping, *, indent: int | None = 2) -> str:
    """Serialises a metrics dict to strict JSON.

    NaN and +-inf become null, numpy scalars and arrays become Python
    numbers and lists, dataclasses become dicts. The output is strict JSON
    (``allow_nan=False``), readable by any parser.

    Raises:
        AnalysisInputError: a value has a type JSON cannot hold.
    """
    return json.dumps(
        _JsonReady(metrics), indent=indent, allow_nan=False, sort_keys=False
    )


@dataclasses.dataclass(frozen=True)
class ShapeSubspace:
    """Shape directions the robot can produce at one configuration.

    Attributes:
        singular_values: (k,) singular values of ``J_S Q`` (descending),
            where Q (7, k) is an orthonormal basis of the admissible
            directions (the range of P). Units: pose rate per shape rate.
        admissible_dim: k = rank of P (4 for an arc through a fixed F).
        achievable_dim: numerical rank of ``J_S Q``: the number of
            admissible shape directions that move the gripper, i.e. that the
            robot can produce (and, conversely, command) to first order.
        basis: (7, achievable_dim) orthonormal basis of those directions.
        error_fraction: if a shape error was given, ``|B B^T e|^2 / |e|^2``
            (B = basis) in the unweighted y-space metric: the share of the
            error's squared norm that the robot can remove to first order.
            None otherwise.
    """

    singular_values: np.ndarray
    admissible_dim: int
    achievable_dim: int
    basis: np.ndarray
    error_fraction: float | None = None


def AchievableShapeSubspace(
    J_S, projector, *, shape_error=None, rtol: float = 1e-8
) -> ShapeSubspace:
    """Which shape directions the robot can actually produce.

    The law commands ``V_WE = J_S P u``. With k admissible directions (the
    range of the projector P: |n| = 1 and F on the arc, at most 4 for
    7 features) and J_S of rank at most 6, ``J_S^+ J_S`` is not the identity
    on R^7 (the paper's Lyapunov argument assumes it is). Shape error
    outside ``range(P)`` cannot be removed at all (to first order); error
    inside ``range(P)`` but in the null space of ``J_S`` produces no motion.
    The achievable subspace is therefore the row space of ``J_S Q`` mapped
    back into y-space by Q.

    Args:
        J_S: (6, 7) pose-shape Jacobian (rows [w_WE; v_WE]).
        projector: (7, 7) orthogonal projector onto admissible shape rates
            (e.g. ArcShapeModel.AdmissibleProjector(y)).
        shape_error: optional (7,) error y - y_d to decompose (metres for
            r and p_C, unitless for n; the metric is unweighted, so rescale
            the components first if another weighting is wanted).
        rtol: singular values below ``rtol * max(1, s_max)`` and projector
            eigenvalues below ``1 - 0.5`` are treated as zero (P's
            eigenvalues are 0 or 1).

    Returns:
        A :class:`ShapeSubspace`.

    Raises:
        AnalysisInputError: shapes wrong, non-finite entries, or P not a
            symmetric idempotent matrix.
    """
    J_S = _AsFloatArray("J_S", J_S)
    P = _AsFloatArray("projector", projector)
    if J_S.shape != (6, NUM_ARC_FEATURES) or P.shape != (7, 7):
        raise AnalysisInputError(
            f"J_S must be (6, 7) and projector (7, 7), got {J_S.shape} and "
            f"{P.shape}."
        )
    if not (np.all(np.isfinite(J_S)) and np.all(np.isfinite(P))):
        raise AnalysisInputError("J_S and projector must be finite.")
    if not np.allclose(P, P.T, atol=1e-8) or not np.allclose(
        P @ P, P, atol=1e-8
    ):
        raise AnalysisInputError(
            "projector must be an orthogonal projector (P = P^T = P P); use "
            "ArcShapeModel.AdmissibleProjector or I - pinv(C) C."
        )
    eigenvalues, eigenvectors = np.linalg.eigh(P)
    Q = eigenvectors[:, eigenvalues > 0.5]
    k = Q.shape[1]
    if k == 0:
        singular, basis = np.zeros(0), np.zeros((7, 0))
    else:
        _, singular, Vt = np.linalg.svd(J_S @ Q, full_matrices=False)
        tol = rtol * max(1.0, singular[0] if singular.size else 0.0)
        rank = int(np.sum(singular > tol))
        basis = Q @ Vt[:rank].T
    fraction = None
    if shape_error is not None:
        err = _AsFloatArray("shape_error", shape_error)
        if err.shape != (NUM_ARC_FEATURES,) or not np.all(np.isfinite(err)):
            raise AnalysisInputError(
                f"shape_error must be a finite (7,) vector, got {err.shape}."
            )
        norm2 = float(err @ err)
        if norm2 == 0.0:
            fraction = float("nan")
        else:
            inside = basis.T @ err
            fraction = float(inside @ inside / norm2)
    return ShapeSubspace(
        singular_values=singular,
        admissible_dim=int(k),
        achievable_dim=int(basis.shape[1]),
        basis=basis,
        error_fraction=fraction,
    )


def _AsAxes(name: str, value) -> np.ndarray:
    array = _AsFloatArray(name, value)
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
        _AsFloatArray("threshold", threshold), (c.shape[1],)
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
    r = _AsFloatArray("residuals", residuals).ravel()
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


def FormatTable(
    rows: Sequence[Sequence],
    *,
    headers: Sequence[str],
    markdown: bool = True,
    float_format: str = ".4g",
) -> str:
    """Formats a table (e.g. the paper's Table 1) as markdown or plain text.

    Args:
        rows: sequence of rows, each with ``len(headers)`` cells; floats are
            written with ``float_format``, None/NaN as "-", anything else
            with str().
        headers: column headers.
        markdown: True for a GitHub markdown table, False for aligned
            plain text.
        float_format: format spec for float cells.

    Returns:
        The table as text, one line per row, no trailing newline.

    Raises:
        AnalysisInputError: a row has the wrong number of cells.
    """
    headers = [str(h) for h in headers]
    cells = []
    for i, row in enumerate(rows):
        row = list(row)
        if len(row) != len(headers):
            raise AnalysisInputError(
                f"Row {i} has {len(row)} cells but there are "
                f"{len(headers)} headers."
            )
        cells.append([_FormatCell(v, float_format) for v in row])
    widths = [
        max([len(headers[j])] + [len(r[j]) for r in cells])
        for j in range(len(headers))
    ]

    def Line(values):
        padded = [v.ljust(w) for v, w in zip(values, widths, strict=True)]
        if markdown:
            return "| " + " | ".join(padded) + " |"
        return "  ".join(padded).rstrip()

    lines = [Line(headers)]
    if markdown:
        lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    else:
        lines.append("  ".join("-" * w for w in widths))
    lines.extend(Line(r) for r in cells)
    return "\n".join(lines)


def _FormatCell(value, float_format: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            return "-"
        return format(float(value), float_format)
    return str(value)
