"""Option sets that several layers and the command line choose from.

Each set is a ``typing.Literal`` (for type hints) and the tuple of its values
(for checks and argparse ``choices``), defined here once. This module imports
nothing but ``typing``, so that the command line can offer the choices
without loading pydrake.
"""

import typing

ArcFitLoss = typing.Literal["linear", "huber", "cauchy"]
"""The arc fit's loss (FitArc's ``loss``, PerceptionConfig.loss): least
squares, or IRLS with Huber's or Cauchy's weights (docs/design.md 2.1)."""

ARC_FIT_LOSSES: tuple[str, ...] = typing.get_args(ArcFitLoss)
"""The values of ArcFitLoss, in order: the one list every check uses."""

ShapeFeature = typing.Literal["arc", "centerline"]
"""What the closed loop servos (ControllerConfig.feature): the paper's arc
``y = [r, p_C, n]`` (docs/design.md 2.1-2.4), or M points along the rod's
centreline (docs/design.md 2.5)."""

SHAPE_FEATURES: tuple[str, ...] = typing.get_args(ShapeFeature)
"""The values of ShapeFeature, in order."""

ShapeJacobian = typing.Literal[
    "arc_exact", "model", "model_adaptive", "broyden"
]
"""Where the loop's Jacobian comes from (ControllerConfig.jacobian): the
arc's exact pose-shape Jacobian (feature arc), or for the centreline the
rod model's IFT Jacobian (``model``), the same with an online Broyden
correction (``model_adaptive``), or a model-free Broyden estimate started
from exploratory motions (``broyden``; docs/design.md 2.5)."""

SHAPE_JACOBIANS: tuple[str, ...] = typing.get_args(ShapeJacobian)
"""The values of ShapeJacobian, in order."""

JACOBIANS_OF_FEATURE: dict[str, tuple[str, ...]] = {
    "arc": ("arc_exact",),
    "centerline": ("model", "model_adaptive", "broyden"),
}
"""The Jacobians each feature can be servoed with."""
