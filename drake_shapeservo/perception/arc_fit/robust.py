"""Robust losses of the arc fit: IRLS weights, noise scale, inlier cut.

A robust loss is minimised by iteratively reweighted least squares: at every
Gauss-Newton step each point gets the weight ``w(x)`` of its distance
``x = dist / s`` in units of the robust noise scale s (re-estimated from
the residuals' median at every step), Huber's ``min(1, c / x)`` or Cauchy's
``1 / (1 + (x / c)^2)``; "linear" is plain least squares (no weights).
The tuning constants give 95 % efficiency on Gaussian noise.
"""

from __future__ import annotations

import math

import numpy as np

from drake_shapeservo.perception.arc_fit.circle import Distances

# Median of chi^2 with 2 degrees of freedom, divided by sigma^2 (2 ln 2): the
# orthogonal distance of a point to a circle has two Gaussian components.
_CHI2_2_MEDIAN = 2.0 * math.log(2.0)
# Inlier cut-offs equivalent to 3 sigma (99.73 %): scalar residual, and the
# norm of a two-component residual (sqrt of the chi^2_2 99.73 % quantile).
_CUT_1D = 3.0
_CUT_2D = math.sqrt(-2.0 * math.log(1.0 - 0.9973))
# Tuning constants (95 % efficiency on Gaussian noise).
_HUBER_C = 1.345
_CAUCHY_C = 2.3849


def Weights(res, loss, scale):
    """IRLS weights (N,) of residuals (c, N) at noise scale ``scale``, or
    None for the linear loss (all weights 1)."""
    if loss == "linear":
        return None
    x = Distances(res) / max(scale, 1e-300)
    if loss == "huber":
        return np.minimum(1.0, _HUBER_C / np.maximum(x, 1e-300))
    return 1.0 / (1.0 + (x / _CAUCHY_C) ** 2)


def RobustScale(res):
    """Robust noise sigma (per coordinate) from the median residual."""
    if res.shape[0] == 1:
        return 1.4826 * float(np.median(np.abs(res[0])))
    d2 = res[0] ** 2 + res[1] ** 2
    return math.sqrt(float(np.median(d2)) / _CHI2_2_MEDIAN)


def InlierCut(tube) -> float:
    """The 3-sigma-equivalent inlier cut-off, in units of RobustScale: on
    the scalar residual of a tube fit, or the two-component one of a plain
    fit."""
    return _CUT_1D if tube > 0.0 else _CUT_2D


def Inliers(res, tube, threshold=None):
    """Mask (N,) of points within ``threshold`` (m) of the model, default
    InlierCut(tube) robust scales."""
    if threshold is None:
        threshold = InlierCut(tube) * RobustScale(res)
    return Distances(res) <= threshold
