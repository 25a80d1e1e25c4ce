"""How a run ended: its outcome, the controller's hold reasons, in words.

:func:`RunOutcome` decides the outcome from a run's log (one pure
function, the definition); :func:`HoldReasonCounts` counts the held frames
by the controller's reason; :func:`DescribeOutcome` puts both in one line
of words (the first line of ``drake-shapeservo simulate``'s summary).
``closed_loop.measure`` stores them in metrics.json as ``outcome``,
``outcome_description`` and ``hold_reasons``.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Literal, get_args

import numpy as np

Outcome = Literal["converged", "not_converged", "held", "link_lost"]
"""How a run ended (see :func:`RunOutcome`)."""

OUTCOMES: tuple[str, ...] = get_args(Outcome)

HELD_SHARE = 0.95
"""Share of the frames from the first valid estimate on on which the
controller must have held for the run to count as ``held``: it did not
servo (a few moving frames, e.g. around a lost estimate, do not change
that)."""

AT_TARGET_TOLERANCE = 0.01
"""Normalised error (docs/design.md 6, the convergence metric) under which
a run that starts at its target and stays there counts as converged: 1 %
of the rod length on the radius and the centre, 0.57 deg on the normal
(5 mm and 0.57 deg for paper_bend's 0.5 m rod). A regulation run
(``target.kind: initial``) starts at camera-noise level (about 5e-4 on
paper_bend), so no decay to 5 % of its start can be seen. The tolerance is
of the order of what a taught run must reach: paper_bend's relative
threshold is 0.0094 (5 % of its initial 0.189)."""


def RunOutcome(
    *,
    convergence_time_s: float | None,
    error: np.ndarray,
    valid: np.ndarray,
    held: np.ndarray,
    link_lost: bool = False,
) -> Outcome:
    """The outcome of a run, decided in this order:

    1. ``link_lost``: the run was ended by a lost robot link
       (HardwareLinkLostError), whatever the error did.
    2. ``held``: the controller held (commanded zero velocity) on at least
       :data:`HELD_SHARE` of the frames from the first valid estimate on
       (of all frames if none was valid): it did not servo, whatever the
       error did.
    3. ``converged``: ``convergence_time_s`` is not None (the smoothed
       normalised error fell below its threshold, a fraction of its first
       value, and stayed there to the end), or the run started at its
       target and stayed there: the error of the first valid frame and of
       every later frame with a finite error is at most
       :data:`AT_TARGET_TOLERANCE` (regulation, where the error starts at
       noise level and no relative decay can show).
    4. ``not_converged``: otherwise.

    Args:
      convergence_time_s: from the metrics (None: never converged).
      error: (K,) the error that decides convergence
        (``measure.ConvergenceError``: the trailing-median normalised
        error; NaN where no valid frame is in the window).
      valid: (K,) bool, the frames whose fit was valid.
      held: (K,) bool, the frames on which the controller held.
      link_lost: the run was ended by a lost robot link.

    Raises:
      ValueError: the arrays differ in length (a bug of the caller).
    """
    error = np.asarray(error, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    held = np.asarray(held, dtype=bool)
    if not error.shape == valid.shape == held.shape or error.ndim != 1:
        raise ValueError(
            f"error {error.shape}, valid {valid.shape} and held "
            f"{held.shape} must be (K,) arrays of one length"
        )
    if link_lost:
        return "link_lost"
    first = int(np.argmax(valid)) if valid.any() else 0
    if held.size and np.mean(held[first:]) >= HELD_SHARE:
        return "held"
    if convergence_time_s is not None:
        return "converged"
    finite = error[first:][np.isfinite(error[first:])]
    if valid.any() and np.all(finite <= AT_TARGET_TOLERANCE):
        return "converged"
    return "not_converged"


def HoldReasonCounts(held: np.ndarray, reason: np.ndarray) -> dict[str, int]:
    """The held frames counted by the controller's reason, most first.

    Args:
      held: (K,) bool, the frames on which the controller held.
      reason: (K,) the controller's reason of each frame (strings).

    Returns:
      reason -> number of held frames (empty if it never held).
    """
    held = np.asarray(held, dtype=bool)
    reason = np.asarray(reason)
    counts = Counter(str(r) for r in reason[held])
    return dict(counts.most_common())


def DescribeOutcome(metrics: dict) -> str:
    """One line of words: the outcome, when or for how long, the errors.

    For example ``converged in 4.6 s: radius 0.24 mm, centre 0.38 mm,
    normal 0.06 deg`` or ``NOT converged after 15.0 s: held on 100% of
    frames (reasons: model_init_failed 449, not_started 1); final error:
    radius 26.5 mm, centre 122.00 mm, normal 45.00 deg``.

    A centreline run's metrics (``feature: centreline``,
    closed_loop.centreline_measure) give its final max and RMS point errors
    instead, e.g. ``converged in 3.1 s: max point error 0.84 mm, rms
    0.41 mm``.

    Args:
      metrics: as MeasureClosedLoop returns them (``outcome``,
        ``convergence_time_s``, ``run_time_s``, ``held_fraction``,
        ``hold_reasons``, ``final_error``, ``convergence_error``), or
        MeasureCentrelineRun (``point_error`` instead of ``final_error``).
    """
    outcome = metrics["outcome"]
    if metrics.get("feature") == "centreline":
        final = metrics["point_error"]["final"]
        errors = (
            f"max point error {_Mm(final['max_m'])}, rms {_Mm(final['rms_m'])}"
        )
    else:
        final = metrics["final_error"]
        errors = (
            f"radius {_Mm(final['radius_m'])}, centre "
            f"{_Mm(final['center_m'])}, normal {_Deg(final['normal_deg'])}"
        )
    run_time = metrics["run_time_s"]
    if outcome == "converged":
        conv = metrics["convergence_time_s"]
        if conv is None:
            return (
                "converged: stayed within the at-target tolerance "
                f"({AT_TARGET_TOLERANCE} normalised) from the start: " + errors
            )
        return f"converged in {conv:.1f} s: {errors}"
    held = _HeldWords(metrics)
    if outcome == "link_lost":
        return (
            f"NOT converged: robot link lost after {run_time:.1f} s"
            f"{held}; error at the loss: {errors}"
        )
    if outcome == "held":
        return (
            f"NOT converged after {run_time:.1f} s{held}; final error: {errors}"
        )
    error = metrics["convergence_error"]
    return (
        f"NOT converged after {run_time:.1f} s: normalised error "
        f"{_Number(error['final'])}, converges below "
        f"{_Number(error['threshold'])}{held}; final error: {errors}"
    )


def _HeldWords(metrics: dict) -> str:
    reasons = metrics["hold_reasons"]
    fraction = metrics["held_fraction"]
    if not reasons or fraction is None:
        return ""
    listed = ", ".join(f"{r} {n}" for r, n in reasons.items())
    return f": held on {100 * fraction:.0f}% of frames (reasons: {listed})"


def _Number(value) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}"


def _Mm(metres) -> str:
    if metres is None or not math.isfinite(metres):
        return "n/a"
    return f"{metres * 1e3:.2f} mm"


def _Deg(degrees) -> str:
    if degrees is None or not math.isfinite(degrees):
        return "n/a"
    return f"{degrees:.2f} deg"
