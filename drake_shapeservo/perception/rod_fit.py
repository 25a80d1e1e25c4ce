"""One frame's rod points -> arc, with every PerceptionConfig option applied.

The single shape measurement of the project (docs/design.md 1, step 2):
the loop's ArcEstimator calls `FitRodPoints` at every update, and the taught
target, ``identify`` and ``measure`` over LCM call it through
``targets.shapes.FitRodFrame``, so a frame gives the same y whoever fits it.
"""

from __future__ import annotations

import numpy as np

from drake_shapeservo.perception.arc_fit import ArcFit, ArcFitError, FitArc
from drake_shapeservo.scenario.perception import PerceptionConfig


class TooFewRodPointsError(ArcFitError):
    """Fewer rod points than PerceptionConfig.min_points (occlusion, empty
    crop)."""


def FitRodPoints(
    points: np.ndarray,
    config: PerceptionConfig,
    *,
    tube_radius: float,
    seed: int,
    previous: ArcFit | None = None,
) -> ArcFit:
    """Fits the arc to one frame's rod points, as the loop does.

    Applies ``config.min_points``, ``loss``, ``ransac`` and ``normal_hint``
    (``box_*`` and ``filters`` apply to the points upstream, in
    RodCloudExtractor; ``max_jump`` compares frames, in ArcEstimator).

    Args:
        points: rod surface points (N, 3) in W [m].
        config: the scenario's perception section.
        tube_radius: the rod's radius rho [m] (the points are on its
            surface; 0 fits the points themselves).
        seed: RANSAC's seed (the scenario's seed); the same every frame,
            so one frame always gives one fit.
        previous: the last accepted fit of this rod, if any: the fit is
            warm-started from it (unless ``config.ransac``) and its normal,
            rather than ``config.normal_hint``, fixes the sign of n.

    Returns:
        The fit, with ``n . n_ref >= 0`` for the normal reference above.

    Raises:
        TooFewRodPointsError: fewer than ``config.min_points`` points.
        ArcFitError: FitArc's reasons (degenerate, too straight, ...).
    """
    n = len(points) if np.ndim(points) == 2 else 0
    if n < config.min_points:
        raise TooFewRodPointsError(
            f"{n} rod points, need at least {config.min_points} (occlusion "
            "or empty crop?)"
        )
    hint = (
        np.asarray(previous.normal, dtype=float)
        if previous is not None
        else np.asarray(config.normal_hint, dtype=float)
    )
    return FitArc(
        points,
        tube_radius=tube_radius,
        normal_hint=hint,
        initial=None if config.ransac else previous,
        loss=config.loss,
        ransac=config.ransac,
        seed=seed,
    )
