"""Points a depth camera sees on a tube about a known curve (for tests and
benchmarks of the estimator; no rendering).

The surface of a tube of radius r about the curve is sampled evenly, the
side facing the camera kept (outward normal towards the camera), and each
kept point accepted with probability ``cos`` of the angle between its normal
and the line of sight: a camera's pixels sample a surface evenly in the
image, not on the surface. Occlusion of one strand by another is not
modelled. Noise is added along the line of sight (a depth camera's error),
and uniform outliers in the curve's bounding box.
"""

from __future__ import annotations

import numpy as np

from drake_shapeservo.perception.centreline.spline import (
    ResampleByArcLength,
)


def SampleVisibleTube(
    curve_W: np.ndarray,
    *,
    radius: float,
    p_WC: np.ndarray,
    spacing: float = 0.002,
    noise: float = 0.0,
    num_outliers: int = 0,
    rng: np.random.Generator,
) -> np.ndarray:
    """Visible surface points of a tube about a curve.

    Args:
        curve_W: (K, 3) the tube's axis, a polyline dense enough to be
            smooth, in W [m].
        radius: the tube radius r [m].
        p_WC: the camera position in W [m].
        spacing: the surface is sampled about this far apart [m].
        noise: standard deviation of the error along the line of sight [m].
        num_outliers: uniform outliers added in the curve's box (grown by
            5 cm).
        rng: the generator (the caller seeds it).

    Returns:
        (N, 3) points in W [m], rows in the curve's order, outliers last.
    """
    curve_W = np.asarray(curve_W, dtype=float)
    length = float(np.sum(np.linalg.norm(np.diff(curve_W, axis=0), axis=1)))
    num = max(int(np.ceil(length / spacing)) + 1, 2)
    axis = ResampleByArcLength(curve_W, np.linspace(0.0, 1.0, num))
    tangent = np.gradient(axis, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    # A normal to the tangent from whichever world axis is least parallel.
    pick = np.argmin(np.abs(tangent), axis=1)
    ref = np.eye(3)[pick]
    n1 = np.cross(tangent, ref)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(tangent, n1)
    psi = np.linspace(0.0, 2 * np.pi, int(2 * np.pi * radius / spacing) + 1)
    m = (
        np.cos(psi)[None, :, None] * n1[:, None, :]
        + np.sin(psi)[None, :, None] * n2[:, None, :]
    ).reshape(-1, 3)
    q = np.repeat(axis, len(psi), axis=0) + radius * m
    sight = p_WC - q
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", m, sight)
    keep = rng.uniform(size=len(q)) < facing
    q, sight = q[keep], sight[keep]
    q = q + (noise * rng.standard_normal(len(q)))[:, None] * sight
    lo = curve_W.min(axis=0) - 0.05
    hi = curve_W.max(axis=0) + 0.05
    junk = rng.uniform(lo, hi, size=(num_outliers, 3))
    return np.vstack([q, junk])
