"""The centreline's curve: a cubic B-spline anchored at F and G.

The curve is ``p(u) = sum_j B_j(u) P_j`` for u in [0, 1], a clamped uniform
cubic B-spline with ``n = num_intervals + 3`` control points P_j (W, m).
Clamped knots make the curve start at P_0 and end at P_{n-1} with
``p'(0) = 3 n_int (P_1 - P_0)`` and ``p'(1) = 3 n_int (P_{n-1} - P_{n-2})``,
so the anchors are four fixed control points:

    P_0 = p_WF,   P_1 = p_WF + L t_F / (3 n_int),
    P_{n-2} = p_WG - L t_G / (3 n_int),   P_{n-1} = p_WG,

t_F and t_G the rod's unit tangents at F and G (F -> G). The end speed L
makes u close to s / L, the arc length over the rod length, near the ends.
Every other control point is free, and the fit is linear in them.

The curve is handled through dense samples ``p(u_i)`` (`SampledBasis`):
the basis at any u between two samples is the linear interpolation of
theirs, which is exact to ``O(du^2)`` (micrometres at the default
sampling), so no basis is evaluated inside the fit's loop.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.interpolate import BSpline

DEGREE = 3
"""Cubic."""

SAMPLES_PER_INTERVAL = 24
"""Dense samples of the curve per knot interval (about 2 mm apart on a
0.5 m rod with 10 intervals)."""


def Knots(num_intervals: int) -> np.ndarray:
    """The clamped uniform knot vector on [0, 1]."""
    inner = np.linspace(0.0, 1.0, num_intervals + 1)
    return np.concatenate([np.zeros(DEGREE), inner, np.ones(DEGREE)])


def GrevilleAbscissae(num_intervals: int) -> np.ndarray:
    """(n,) the control points' Greville abscissae: the means of their
    three inner knots, where each control point lies near the curve."""
    return np.convolve(Knots(num_intervals), np.ones(3) / 3, "valid")[1:-1]


@functools.lru_cache(maxsize=16)
def _Basis(num_intervals: int, num_samples: int) -> tuple:
    # Constants of (num_intervals, num_samples): computed once, read-only.
    u = np.linspace(0.0, 1.0, num_samples)
    B = BSpline.design_matrix(u, Knots(num_intervals), DEGREE).toarray()
    u.setflags(write=False)
    B.setflags(write=False)
    return u, B


@dataclasses.dataclass(frozen=True)
class SampledBasis:
    """The spline's basis at dense samples of u.

    Attributes:
        num_intervals: knot intervals.
        u: (S,) sample parameters, uniform on [0, 1].
        B: (S, n) basis values B_j(u_i); rows sum to 1.
    """

    num_intervals: int
    u: np.ndarray
    B: np.ndarray

    @staticmethod
    def Make(num_intervals: int) -> SampledBasis:
        u, B = _Basis(num_intervals, SAMPLES_PER_INTERVAL * num_intervals + 1)
        return SampledBasis(num_intervals, u, B)

    @property
    def num_control_points(self) -> int:
        return self.num_intervals + DEGREE

    @property
    def free(self) -> slice:
        """The free control points' slice (all but the two at each end)."""
        return slice(2, self.num_control_points - 2)


def AnchoredControlPoints(
    basis: SampledBasis,
    *,
    p_WF: np.ndarray,
    t_F: np.ndarray,
    p_WG: np.ndarray,
    t_G: np.ndarray,
    length: float,
) -> np.ndarray:
    """Control points (n, 3) with the anchors set and the free ones on the
    Hermite cubic between the ends (end speeds L): the curve before any
    data, which the fit then replaces.

    Args:
        basis: the spline.
        p_WF, p_WG: the ends F and G in W [m].
        t_F, t_G: unit tangents there (F -> G).
        length: the rod length L [m].
    """
    n = basis.num_control_points
    P = np.empty((n, 3))
    step = length / (3.0 * basis.num_intervals)
    P[0], P[1] = p_WF, p_WF + step * t_F
    P[-1], P[-2] = p_WG, p_WG - step * t_G
    # The Hermite cubic at the Greville abscissae of the free control points
    # (a spline's control points lie close to the curve there).
    u = GrevilleAbscissae(basis.num_intervals)[basis.free]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    P[basis.free] = (
        h00[:, None] * p_WF
        + h10[:, None] * (length * t_F)
        + h01[:, None] * p_WG
        + h11[:, None] * (length * t_G)
    )
    return P


def SecondDifferences(num_control_points: int) -> np.ndarray:
    """(n - 2, n) second-difference operator on the control points."""
    n = num_control_points
    D = np.zeros((n - 2, n))
    rows = np.arange(n - 2)
    D[rows, rows] = 1.0
    D[rows, rows + 1] = -2.0
    D[rows, rows + 2] = 1.0
    return D


def CumulativeLength(samples: np.ndarray) -> np.ndarray:
    """(S,) arc length from the first sample along the polyline [m]."""
    steps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def ResampleByArcLength(samples: np.ndarray, fractions) -> np.ndarray:
    """Points at the given fractions (0..1) of the sampled curve's length.

    Args:
        samples: (S, 3) dense samples of the curve, in order [m].
        fractions: (K,) fractions of the curve's length.

    Returns:
        (K, 3) points [m].
    """
    s = CumulativeLength(samples)
    targets = np.asarray(fractions, dtype=float) * s[-1]
    return np.column_stack(
        [np.interp(targets, s, samples[:, i]) for i in range(3)]
    )
