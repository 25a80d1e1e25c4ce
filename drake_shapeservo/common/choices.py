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
