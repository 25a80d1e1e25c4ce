"""Metrics of a centreline run: point errors, true-shape error, observability.

A run of the centreline feature logs, per frame k, the M estimated points
``points[k]`` (M, 3) on the rod's axis in W at arc lengths s_j = j L / M
(j = 1..M, from the clamp F; the last is the grasp G), the target's points
``points_desired[k]`` in the same layout (a target sequence changes them
during the run), the estimate's validity and, in simulation, the rod's true
centreline (its N+1 nodes, F first). All lengths in m.

- :func:`PointErrors`: each point's distance to its target, (K, M);
  :func:`MaxPointError`, :func:`RmsPointError` their max and RMS per frame.
- :func:`CentrelinePointsAt`: a polyline (the true nodes) resampled at the
  M arc lengths, to compare it with the estimate and the target point by
  point.
- :func:`CentrelineConvergenceError`: the error that decides a centreline
  run's convergence, the max point error over the rod length after a
  trailing median, dimensionless, so that ``analysis.convergence``'s rule
  and the outcome's tolerances apply as to the arc's normalised error
  (docs/design.md 6).
- :func:`CentrelineRunMetrics`: the metrics dict of a run.

Invalid frames are NaN errors and are skipped, as in ``metrics``.
"""

from __future__ import annotations

import numpy as np

from drake_shapeservo.analysis.convergence import (
    ConvergenceTime,
    TrailingMedian,
)
from drake_shapeservo.analysis.inputs import (
    AnalysisInputError,
    AsFloatArray,
    AsMask,
    AsTimes,
)
from drake_shapeservo.analysis.metrics import GripperPathLength
from drake_shapeservo.analysis.true_shape import TrueShapeError


def AsPoints(name: str, value, num_frames: int | None = None) -> np.ndarray:
    """``value`` as (K, M, 3) points in W; (M, 3) becomes one frame and a
    flat (K, 3M) or (3M,) vector (the ports' point-major layout
    ``[x1 y1 z1 x2 ...]``) is reshaped."""
    array = AsFloatArray(name, value)
    if array.ndim == 1:
        array = array[np.newaxis, :]
    if array.ndim == 2 and array.shape[-1] != 3:
        if array.shape[-1] % 3:
            raise AnalysisInputError(
                f"{name} must be (K, M, 3) points or (K, 3M) point-major "
                f"vectors; got {np.shape(value)}."
            )
        array = array.reshape(array.shape[0], -1, 3)
    elif array.ndim == 2:
        array = array[np.newaxis]
    if array.ndim != 3 or array.shape[-1] != 3 or array.shape[1] < 1:
        raise AnalysisInputError(
            f"{name} must be (K, M, 3) points, M >= 1; got {np.shape(value)}."
        )
    if num_frames is not None and array.shape[0] != num_frames:
        raise AnalysisInputError(
            f"{name} has {array.shape[0]} frames but the run has "
            f"{num_frames}; log one set of points per frame."
        )
    return array


def PointErrors(points, points_desired, *, valid=None) -> np.ndarray:
    """Each point's distance to its target, m.

    Args:
      points: (K, M, 3) estimated points in W (or (K, 3M), see AsPoints).
      points_desired: (K, M, 3) or one (M, 3) target for every frame.
      valid: optional (K,) bool; invalid frames become NaN rows.

    Returns:
      (K, M) distances |p_j - p_j_desired|, m.
    """
    p = AsPoints("points", points)
    d = AsPoints("points_desired", points_desired)
    if d.shape[0] == 1:
        d = np.broadcast_to(d, p.shape)
    if d.shape != p.shape:
        raise AnalysisInputError(
            f"points_desired {d.shape} must match points {p.shape} (the "
            "same M points per frame)."
        )
    errors = np.linalg.norm(p - d, axis=-1)
    if valid is not None:
        mask = AsMask("valid", valid, p.shape[0])
        errors = np.where(mask[:, None], errors, np.nan)
    return errors


def MaxPointError(errors) -> np.ndarray:
    """(K,) the largest of each frame's M point errors (NaN if any is)."""
    errors = AsFloatArray("errors", errors)
    return errors.max(axis=-1)


def RmsPointError(errors) -> np.ndarray:
    """(K,) the RMS of each frame's M point errors (NaN if any is)."""
    errors = AsFloatArray("errors", errors)
    return np.sqrt(np.mean(errors**2, axis=-1))


def CentrelinePointsAt(nodes, num_points: int) -> np.ndarray:
    """A polyline's points at the fractions j / M of its length, j = 1..M.

    The rod's nodes are the ends of rigid segments, so the polyline's
    length is the rod's and these are the points at s_j = j L / M, the
    estimate's and the target's arc lengths; the last is the end (G).

    Args:
      nodes: (N+1, 3) or (K, N+1, 3) node positions in W, first at F, m.
      num_points: M >= 1.

    Returns:
      (M, 3) or (K, M, 3) points, m; NaN for a centreline with a
      non-finite node.
    """
    c = AsFloatArray("nodes", nodes)
    if c.ndim not in (2, 3) or c.shape[-1] != 3 or c.shape[-2] < 2:
        raise AnalysisInputError(
            f"nodes must be (N+1, 3) or (K, N+1, 3), N >= 1; got {c.shape}."
        )
    if not (isinstance(num_points, (int, np.integer)) and num_points >= 1):
        raise AnalysisInputError(f"num_points must be >= 1: {num_points!r}.")
    frames = c.reshape(-1, *c.shape[-2:])
    fractions = np.arange(1, num_points + 1) / num_points
    out = np.full((frames.shape[0], num_points, 3), np.nan)
    for k, line in enumerate(frames):
        if not np.all(np.isfinite(line)):
            continue
        s = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
        )
        at = fractions * s[-1]
        out[k] = np.column_stack(
            [np.interp(at, s, line[:, i]) for i in range(3)]
        )
    return out[0] if c.ndim == 2 else out


def CentrelineConvergenceError(
    t,
    max_point_error,
    *,
    rod_length: float,
    smoothing_s: float,
    before_last_shape=None,
    first_error: float | None = None,
) -> np.ndarray:
    """The error that decides a centreline run's convergence, per frame.

    ``max_j |p_j - p_j_desired| / L`` (dimensionless, L the rod length)
    after a trailing median over ``smoothing_s``: the arc's normalised
    error divides lengths by L too, so the outcome's at-target tolerance
    means the same share of the rod for both features.

    A target sequence converges on its last shape only: on the frames
    ``before_last_shape`` the error counts as at least ``first_error`` (the
    run's first valid max point error, m), above any threshold that is a
    fraction of it, so neither a convergence time nor an early stop can
    fall before the sequence's last step.

    Args:
      t: (K,) frame times, s.
      max_point_error: (K,) MaxPointError, m (NaN = invalid frame).
      rod_length: L > 0, m.
      smoothing_s: trailing-median window, s.
      before_last_shape: optional (K,) bool, the frames on which a
        sequence's target was not yet its last shape.
      first_error: with before_last_shape, m.

    Returns:
      (K,) dimensionless; NaN where no valid frame is in the window.
    """
    e = AsFloatArray("max_point_error", max_point_error)
    if not (np.isfinite(rod_length) and rod_length > 0):
        raise AnalysisInputError(f"rod_length must be > 0: {rod_length!r}.")
    if before_last_shape is not None:
        before = AsMask("before_last_shape", before_last_shape, e.shape[0])
        if first_error is None or not np.isfinite(first_error):
            raise AnalysisInputError(
                "first_error must be a finite error, m, with before_last_shape."
            )
        # np.fmax would turn NaN (invalid) frames into first_error.
        e = np.where(before & np.isfinite(e), np.maximum(e, first_error), e)
    return TrailingMedian(t, e / rod_length, window_s=smoothing_s)


def BeforeLastShape(target_index, target_count) -> np.ndarray | None:
    """(K,) bool, the frames on which a sequence's target was not yet its
    last shape; None without a sequence (empty arrays)."""
    index = np.asarray(target_index)
    count = np.asarray(target_count)
    if index.size == 0:
        return None
    if count.shape != index.shape:
        raise AnalysisInputError(
            f"target_count {count.shape} must match target_index "
            f"{index.shape} (one per frame)."
        )
    return index < count - 1


def _NanMean(values) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _SingularValueSummary(singular_values, num_frames: int) -> dict:
    """min / max over the run of the finite singular values, and the
    largest condition number sigma_max / sigma_min of a frame."""
    if singular_values is None:
        return {"min": None, "max": None, "max_condition": None}
    sigma = AsFloatArray("singular_values", singular_values)
    if sigma.ndim != 2 or sigma.shape[0] != num_frames:
        raise AnalysisInputError(
            f"singular_values must be (K, n) with K = {num_frames}; got "
            f"{sigma.shape}."
        )
    finite = sigma[np.isfinite(sigma)]
    if finite.size == 0:
        return {"min": None, "max": None, "max_condition": None}
    rows = sigma[np.any(np.isfinite(sigma), axis=1)]
    with np.errstate(divide="ignore", invalid="ignore"):
        condition = np.nanmax(rows, axis=1) / np.nanmin(rows, axis=1)
    condition = condition[np.isfinite(condition)]
    return {
        "min": float(finite.min()),
        "max": float(finite.max()),
        "max_condition": float(condition.max()) if condition.size else None,
    }


def _PointErrorSummary(errors: np.ndarray, frames) -> dict:
    return {
        "max_m": _NanMean(MaxPointError(errors[frames])),
        "rms_m": _NanMean(RmsPointError(errors[frames])),
    }


def CentrelineRunMetrics(
    *,
    t,
    points,
    points_desired,
    valid,
    rod_length: float,
    scenario: str,
    real_time_factor: float | None,
    held=None,
    saturated=None,
    singular_values=None,
    p_WE=None,
    true_centerline=None,
    target_centerline=None,
    target_index=None,
    target_count=None,
    final_window_s: float = 1.0,
    fraction: float = 0.05,
    smoothing_s: float = 0.2,
) -> dict:
    """Summary metrics of one centreline run (JSON-ready).

    Keys: ``feature`` ("centreline"), ``scenario``, ``real_time_factor``,
    ``duration_s``, ``num_frames``, ``num_points`` (M), ``valid_fraction``,
    ``final_window_s``, ``point_error`` {``initial`` (first valid frame),
    ``final`` (means over the valid frames of the final window, as the
    arc's final_error), ``peak`` (the run's largest)}, each {``max_m``,
    ``rms_m``}; ``final_point_errors_m`` (M,) each point's mean over the
    final window; ``convergence_fraction``, ``convergence_smoothing_s``,
    ``convergence_time_s`` (ConvergenceTime of
    :func:`CentrelineConvergenceError` with ``fraction``, from t[0]; None
    if it never converged); ``held_fraction`` and ``saturated_fraction``
    (None when not given); ``singular_values`` {``min``, ``max``,
    ``max_condition``} over the run (None when not given or none finite);
    ``gripper_path_length_m``; with the true centreline (simulation):
    ``true_point_error_m`` (the final true centreline at the M arc lengths
    against the final target points, max over the points) and
    ``estimate_error_m`` {``median``, ``p95``, ``final``} (the per-frame
    max distance of the estimate from the true centreline's points, over
    the valid frames); with the target's rest shape too (its N+1 nodes,
    a taught target): ``true_shape_error_m`` (analysis.true_shape's
    TrueShapeError of the final true centreline). Unknown values are None.

    Args:
      t: (K,) frame times, s.
      points: (K, M, 3) estimated points in W, m.
      points_desired: (K, M, 3) or (M, 3) target points, m.
      valid: (K,) bool, the frames whose estimate was valid.
      rod_length: L, m.
      scenario: the scenario's name (stored).
      real_time_factor: simulated over wall-clock seconds (or None).
      held, saturated: optional (K,) controller flags.
      singular_values: optional (K, n) the Jacobian's (NaN = none).
      p_WE: optional (K, 3) gripper positions, m.
      true_centerline: optional (K, N+1, 3) true nodes (empty: none).
      target_centerline: optional (N+1, 3) the target's rest-shape nodes.
      target_index, target_count: optional (K,) a target sequence's
        current shape and number of shapes per frame: the run converges on
        its last shape only (CentrelineConvergenceError).
      final_window_s: length of the final averaging window, s.
      fraction: the convergence threshold's fraction of the first error.
      smoothing_s: the convergence error's trailing-median window, s.

    Raises:
      AnalysisInputError: inconsistent shapes, or no valid frame.
    """
    p = AsPoints("points", points)
    t = AsTimes(t, p.shape[0])
    errors = PointErrors(p, points_desired, valid=valid)
    desired = np.broadcast_to(
        AsPoints("points_desired", points_desired), p.shape
    )
    usable = np.all(np.isfinite(errors), axis=1)
    if not usable.any():
        raise AnalysisInputError(
            "No valid frame in the run: nothing to analyse (check the "
            "centreline estimator's status)."
        )
    if not (np.isfinite(final_window_s) and final_window_s > 0):
        raise AnalysisInputError(
            f"final_window_s must be positive, got {final_window_s!r}."
        )
    first = int(np.flatnonzero(usable)[0])
    final = t >= t[-1] - final_window_s
    max_error = MaxPointError(errors)
    before = (
        None
        if target_index is None
        else BeforeLastShape(target_index, target_count)
    )
    e = CentrelineConvergenceError(
        t,
        max_error,
        rod_length=rod_length,
        smoothing_s=smoothing_s,
        before_last_shape=before,
        first_error=float(max_error[first]),
    )
    t_conv = ConvergenceTime(t, e, fraction=fraction)
    with np.errstate(invalid="ignore"):
        peak = {
            "max_m": float(np.nanmax(max_error)),
            "rms_m": float(np.nanmax(RmsPointError(errors))),
        }
    metrics = {
        "feature": "centreline",
        "scenario": str(scenario),
        "real_time_factor": real_time_factor,
        "duration_s": float(t[-1] - t[0]),
        "num_frames": int(t.size),
        "num_points": int(p.shape[1]),
        "valid_fraction": float(np.mean(usable)),
        "final_window_s": float(final_window_s),
        "point_error": {
            "initial": _PointErrorSummary(errors, slice(first, first + 1)),
            "final": _PointErrorSummary(errors, final),
            "peak": peak,
        },
        "final_point_errors_m": [
            _NanMean(errors[final, j]) for j in range(p.shape[1])
        ],
        "convergence_fraction": float(fraction),
        "convergence_smoothing_s": float(smoothing_s),
        "convergence_time_s": None if t_conv is None else float(t_conv - t[0]),
    }
    for name, flags in (("held", held), ("saturated", saturated)):
        metrics[f"{name}_fraction"] = (
            None
            if flags is None
            else float(np.mean(AsMask(name, flags, t.size)))
        )
    metrics["singular_values"] = _SingularValueSummary(singular_values, t.size)
    metrics["gripper_path_length_m"] = (
        None if p_WE is None else GripperPathLength(p_WE)
    )
    metrics.update(
        _TrueShapeMetrics(
            p, desired, usable, true_centerline, target_centerline
        )
    )
    return metrics


def _TrueShapeMetrics(p, desired, usable, true_centerline, target) -> dict:
    """The keys of CentrelineRunMetrics that need the true centreline."""
    out = {
        "true_point_error_m": None,
        "estimate_error_m": None,
        "true_shape_error_m": None,
    }
    if true_centerline is None or np.size(true_centerline) == 0:
        return out
    nodes = AsFloatArray("true_centerline", true_centerline)
    if nodes.ndim != 3 or nodes.shape[0] != p.shape[0]:
        raise AnalysisInputError(
            f"true_centerline must be (K, N+1, 3) with K = {p.shape[0]}; "
            f"got {nodes.shape}."
        )
    true_points = CentrelinePointsAt(nodes, p.shape[1])
    out["true_point_error_m"] = float(
        np.linalg.norm(true_points[-1] - desired[-1], axis=-1).max()
    )
    estimate = np.linalg.norm(p - true_points, axis=-1).max(axis=-1)
    estimate = estimate[usable & np.isfinite(estimate)]
    if estimate.size:
        out["estimate_error_m"] = {
            "median": float(np.median(estimate)),
            "p95": float(np.percentile(estimate, 95)),
            "final": float(estimate[-1]),
        }
    if target is not None and np.size(target) > 0:
        out["true_shape_error_m"] = TrueShapeError(nodes[-1], target)
    return out
