"""The true-shape error: how far the rod is from the shape it was taught.

The arc errors (``metrics``) compare fitted features; a simulated run also
knows the rod's true centreline (the station's ``rod.centerline``, node
positions from the plant's rod body poses) and, for a taught target, the
rod's rest shape at the taught grasp. :func:`TrueShapeError` is the largest
distance between the two, node by node: the rod's nodes are material
points (node 0 at the clamp F, node N at the grasp G), so matching them
one to one measures where each piece of the rod is, also along the rod,
which a distance between the two curves as point sets would miss.
"""

from __future__ import annotations

import numpy as np

from drake_shapeservo.analysis.inputs import AnalysisInputError, AsFloatArray


def TrueShapeError(centerline, target_centerline) -> float | np.ndarray:
    """Largest node-to-node distance between centrelines, m.

    Args:
      centerline: (N+1, 3) node positions p_WNi in W, m, or (K, N+1, 3)
        one centreline per frame.
      target_centerline: (N+1, 3) the target's node positions in W, m.

    Returns:
      max_i |p_WNi - p_WNi_target|: a float for one centreline, (K,) for K.
      NaN where a centreline has a non-finite node.

    Raises:
      AnalysisInputError: the shapes differ or are not (.., N+1, 3).
    """
    c = AsFloatArray("centerline", centerline)
    target = AsFloatArray("target_centerline", target_centerline)
    if target.ndim != 2 or target.shape[1] != 3 or target.shape[0] < 2:
        raise AnalysisInputError(
            "target_centerline must have shape (N+1, 3), N >= 1; got "
            f"{target.shape}."
        )
    if c.ndim not in (2, 3) or c.shape[-2:] != target.shape:
        raise AnalysisInputError(
            f"centerline must have shape {target.shape} or (K, "
            f"{target.shape[0]}, 3), as the target; got {c.shape}."
        )
    distance = np.linalg.norm(c - target, axis=-1).max(axis=-1)
    if c.ndim == 2:
        return float(distance)
    return distance
