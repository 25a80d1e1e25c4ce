"""Metrics of one logged closed-loop run (pure numpy, no Drake).

The closed loop logs, at camera/controller rate, the times ``t`` (K,) in
seconds, the estimated shape feature ``y`` (K, 7) = ``[r, p_C (3), n (3)]``
in the world frame W (metres; n unitless), the desired feature ``y_d``
((K, 7) or a constant (7,)), a per-frame validity flag, the gripper position
``p_WE`` (K, 3) and the commanded tool twist ``V_WE`` (K, 6) =
``[w_WE; v_WE]``. This module turns those arrays into the errors the paper
plots (|r - r_d|, the angle between n and n_d, |p_C - p_Cd| and the per-axis
centre errors), a convergence time, the decay rate actually achieved and a
JSON-ready metrics dictionary (:func:`RunMetrics`; write it with
``analysis.tables.MetricsToJson``). Convergence and decay fits live in
``analysis.convergence``, the shape subspace a run can reach in
``analysis.subspace``.

Invalid frames. A frame whose fit was invalid is represented by NaN errors
(pass ``valid`` to :func:`ShapeErrors`, or log NaN in y). Every statistic
here skips NaN frames rather than treating them as zero or as large: a
dropped camera frame says nothing about the shape.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_shapeservo.analysis.convergence import (
    ConvergenceTime,
    FitDecayRate,
    TrailingMedian,
)
from drake_shapeservo.analysis.inputs import (
    AnalysisInputError,
    AsFeatures,
    AsFloatArray,
    AsMask,
    AsTimes,
)
from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    NUM_TWIST,
    RADIUS,
    ArcFeatureErrors,
)

#: Keys of the per-component error dictionaries (ShapeErrors, final_error).
ERROR_KEYS = (
    "radius_m",
    "center_m",
    "normal_deg",
    "center_x_m",
    "center_y_m",
    "center_z_m",
)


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
    y = AsFeatures("y", y)
    y_d = AsFeatures("y_d", y_d)
    try:
        y, y_d = np.broadcast_arrays(y, y_d)
    except ValueError as e:
        raise AnalysisInputError(
            f"y {y.shape} and y_d {y_d.shape} do not broadcast; give y_d as "
            f"({NUM_ARC_FEATURES},) or with one row per frame."
        ) from e
    y = np.array(y, dtype=float)
    if valid is not None:
        y[~AsMask("valid", valid, y.shape[0])] = np.nan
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
    ``tables.MetricsToJson``), never a made-up number.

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
        A dict (see above); write it with ``tables.MetricsToJson``.

    Raises:
        AnalysisInputError: inconsistent shapes, no valid frame at all, or
            bad parameters.
    """
    t, y, y_d, valid = _AsRun(t, y, y_d, valid)
    num_frames = y.shape[0]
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
    metrics.update(_ToolSpeeds(V_WE, num_frames))
    flag_fractions, fit_mask = _FlagFractions(
        num_frames, held=held, saturated=saturated
    )
    metrics.update(flag_fractions)
    metrics["gripper_path_length_m"] = _PathLength(p_WE, num_frames)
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


def _AsRun(t, y, y_d, valid):
    """The run's t (K,), y (K, 7), y_d (1 or K, 7) and valid (K,),
    checked against each other."""
    y = AsFeatures("y", y)
    num_frames = y.shape[0]
    t = AsTimes(t, num_frames)
    valid = AsMask("valid", valid, num_frames)
    y_d = AsFeatures("y_d", y_d)
    if y_d.shape[0] not in (1, num_frames):
        raise AnalysisInputError(
            f"y_d has {y_d.shape[0]} rows; give one per frame "
            f"({num_frames}) or a constant ({NUM_ARC_FEATURES},)."
        )
    return t, y, y_d, valid


def _NanMax(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.max()) if values.size else float("nan")


def _ToolSpeeds(V_WE, num_frames: int) -> dict[str, float | None]:
    """The largest commanded angular and linear tool speeds (None without
    V_WE)."""
    if V_WE is None:
        return {
            "max_tool_angular_speed_radps": None,
            "max_tool_linear_speed_mps": None,
        }
    V_WE = AsFloatArray("V_WE", V_WE)
    if V_WE.shape != (num_frames, NUM_TWIST):
        raise AnalysisInputError(
            f"V_WE must have shape ({num_frames}, {NUM_TWIST}), got "
            f"{V_WE.shape}."
        )
    return {
        "max_tool_angular_speed_radps": _NanMax(
            np.linalg.norm(V_WE[:, :3], axis=1)
        ),
        "max_tool_linear_speed_mps": _NanMax(
            np.linalg.norm(V_WE[:, 3:], axis=1)
        ),
    }


def _FlagFractions(
    num_frames: int, **flags
) -> tuple[dict[str, float | None], np.ndarray]:
    """``{name}_fraction`` of each flag (None if not given), and the mask of
    frames where no flag is set (where the law is linear)."""
    fractions = {}
    clear = np.ones(num_frames, dtype=bool)
    for name, value in flags.items():
        if value is None:
            fractions[f"{name}_fraction"] = None
            continue
        value = AsMask(name, value, num_frames)
        fractions[f"{name}_fraction"] = float(np.mean(value))
        clear &= ~value
    return fractions, clear


def _PathLength(p_WE, num_frames: int) -> float | None:
    if p_WE is None:
        return None
    p_WE = AsFloatArray("p_WE", p_WE)
    if p_WE.shape != (num_frames, 3):
        raise AnalysisInputError(
            f"p_WE must have shape ({num_frames}, 3), got {p_WE.shape}."
        )
    return GripperPathLength(p_WE)


def _DecayRates(t, errors, e, *, gains, t_end, mask, floor_fraction):
    if gains is not None:
        gains = AsFloatArray("gains", gains)
        if gains.shape != (NUM_ARC_FEATURES,):
            raise AnalysisInputError(
                f"gains must be the {NUM_ARC_FEATURES} diagonal entries of "
                f"K, got shape {gains.shape}."
            )
    series = {
        "normalised": (e, None if gains is None else float(gains.min())),
        "radius": (
            errors["radius_m"],
            None if gains is None else gains[RADIUS],
        ),
        "center": (
            errors["center_m"],
            None if gains is None else gains[CENTER].mean(),
        ),
        "normal": (
            errors["normal_deg"],
            None if gains is None else gains[NORMAL].mean(),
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
    p_WE = AsFloatArray("p_WE", p_WE)
    if p_WE.ndim != 2 or p_WE.shape[1] != 3:
        raise AnalysisInputError(
            f"p_WE must have shape (K, 3), got {p_WE.shape}."
        )
    p = p_WE[np.all(np.isfinite(p_WE), axis=1)]
    if p.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
