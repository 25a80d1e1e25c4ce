"""The nearest feasible arc target: y_d projected onto what the rod can take.

docs/design.md 2.2 and 6. An explicit target ``y_d = [r_d, p_Cd, n_d]``
passes ``ArcShapeModel.CheckTargetFeasible`` when |n| = 1, the clamped end F
lies on the target arc (``|F - p_C| = r`` and ``(F - p_C) . n = 0``) and the
rod's length L fits on the circle (``L / r < 2 pi``). When it does not, the
user is shown the feasible target nearest to theirs, in the plain Euclidean
norm of the feature (``|y - y_d|``, the controller's own mixed-unit norm):

    minimise    (r - r_d)^2 + |p_C - p_Cd|^2 + |n - n_d|^2
    subject to  |n| = 1,  n . (F - p_C) = 0,  |F - p_C| = r,  r >= r_min.

**Closed form.** Write ``p_C = F - r u`` with u the unit vector from the
centre to F, so the feasible set is {r >= r_min, u and n orthonormal}, one
to one. With ``f = F - p_Cd`` the objective is

    (r - r_d)^2 + r^2 - 2 r u . f - 2 n . n_d + const,

and for a fixed r the best orthonormal pair maximises ``tr(Q^T M)`` with
``Q = [u, n]`` and ``M = [r f, n_d]``: the orthogonal Procrustes problem,
solved by the polar factor ``Q = U V^T`` of M's thin SVD, with value the sum
of M's singular values, ``N(r) = sqrt(r^2 |f|^2 + |n_d|^2 + 2 r |f x n_d|)``.
What is left is one variable: minimise ``g(r) = (r - r_d)^2 + r^2 - 2 N(r)``
over ``r >= r_min``. Its minimum is r_min or a stationary point,
``2 r - r_d = (r |f|^2 + |f x n_d|) / N(r)``, and squaring that gives a
quartic in r: every candidate is among its real roots, so the minimum found
is the global one, not a local optimiser's.
"""

import numpy as np

from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    RADIUS,
)
from drake_shapeservo.common.errors import ShapeServoError

SWEEP_MARGIN = 1e-4
"""Relative margin of the smallest feasible radius over ``L / (2 pi)``
(unitless): CheckTargetFeasible refuses ``L / r >= 2 pi``, so the projected
radius keeps this much room, enough that the target printed with 6
decimals (:func:`FormatTargetYaml`) stays feasible."""

_DECIMALS = 6


class TargetProjectionError(ShapeServoError, ValueError):
    """The target or the rod given to the projection is malformed."""


def MinFeasibleRadius(arc_length: float) -> float:
    """The smallest radius a projected target gets, m.

    ``L / (2 pi)`` (the rod would close the circle) raised by
    :data:`SWEEP_MARGIN`.

    Args:
      arc_length: the rod's length L from F to G, m (> 0).
    """
    return arc_length / (2.0 * np.pi) * (1.0 + SWEEP_MARGIN)


def NearestFeasibleTarget(
    y_desired: np.ndarray, *, p_WF: np.ndarray, arc_length: float
) -> np.ndarray:
    """The feasible target nearest to y_desired (its Euclidean projection).

    Feasible: |n| = 1, F on the arc (``|F - p_C| = r``,
    ``(F - p_C) . n = 0``) and ``r >= MinFeasibleRadius(L)``. A feasible
    y_desired is returned as it is (to rounding).

    Args:
      y_desired: the target [r, p_C (3), n (3)] in W (m, m, unitless); any
        finite numbers with n != 0.
      p_WF: the clamped end F in W (3,), m: the arc model's F (the clamp
        point projected onto the first fitted circle, docs/design.md 6).
      arc_length: the rod's length L from F to G along the arc, m.

    Returns:
      (7,) the projected target [r, p_C, n] in W, |n| = 1.

    Raises:
      TargetProjectionError: y_desired is not 7 finite numbers with a
        non-zero normal, p_WF not 3 finite numbers, or L not > 0.
    """
    y_d, F = _CheckInputs(y_desired, p_WF, arc_length)
    r_d, n_d = y_d[RADIUS], y_d[NORMAL]
    f = F - y_d[CENTER]
    a2 = float(f @ f)
    b2 = float(n_d @ n_d)
    s = float(np.linalg.norm(np.cross(f, n_d)))
    r = _BestRadius(r_d, a2, b2, s, MinFeasibleRadius(arc_length))
    U, _, Vt = np.linalg.svd(np.column_stack([r * f, n_d]), full_matrices=False)
    Q = U @ Vt
    u, n = Q[:, 0], Q[:, 1]
    y = np.empty(NUM_ARC_FEATURES)
    y[RADIUS], y[CENTER], y[NORMAL] = r, F - r * u, n
    return y


def _CheckInputs(y_desired, p_WF, arc_length) -> tuple[np.ndarray, np.ndarray]:
    y_d = np.asarray(y_desired, dtype=float).reshape(-1)
    if y_d.shape != (NUM_ARC_FEATURES,) or not np.all(np.isfinite(y_d)):
        raise TargetProjectionError(
            f"y_desired must be {NUM_ARC_FEATURES} finite numbers "
            f"[r, p_C (3), n (3)]; got {np.asarray(y_desired).tolist()}."
        )
    if np.linalg.norm(y_d[NORMAL]) < 1e-12:
        raise TargetProjectionError(
            "y_desired's normal n is zero: give the arc plane's normal."
        )
    F = np.asarray(p_WF, dtype=float).reshape(-1)
    if F.shape != (3,) or not np.all(np.isfinite(F)):
        raise TargetProjectionError(f"p_WF must be 3 finite numbers: {F}.")
    if not (np.isfinite(arc_length) and arc_length > 0.0):
        raise TargetProjectionError(f"arc_length must be > 0: {arc_length}.")
    return y_d, F


def _BestRadius(r_d: float, a2: float, b2: float, s: float, r_min: float):
    """argmin over r >= r_min of g(r) = (r - r_d)^2 + r^2 - 2 N(r).

    N(r)^2 = a2 r^2 + 2 s r + b2 (a2 = |f|^2, b2 = |n_d|^2, s = |f x n_d|).
    g'(r) = 0 reads (2 r - r_d) N = a2 r + s; squared, the quartic
    (2 r - r_d)^2 N^2 - (a2 r + s)^2 = 0 holds every stationary point
    (and spurious ones with 2 r < r_d, which g itself rules out).
    """
    quartic = np.polysub(
        np.polymul([4.0, -4.0 * r_d, r_d * r_d], [a2, 2.0 * s, b2]),
        [a2 * a2, 2.0 * a2 * s, s * s],
    )
    # Every root's real part is a candidate, not only the real roots: a
    # double root comes out of np.roots with an imaginary part of order
    # sqrt(eps), and a spurious candidate costs nothing (g is evaluated at
    # feasible radii only and the least value wins).
    roots = np.roots(np.trim_zeros(quartic, "f")).real
    candidates = np.append(roots[roots >= r_min], r_min)

    N = np.sqrt(a2 * candidates**2 + 2.0 * s * candidates + b2)
    g = (candidates - r_d) ** 2 + candidates**2 - 2.0 * N
    return float(candidates[int(np.argmin(g))])


def FormatTargetYaml(y: np.ndarray) -> str:
    """The target block a user pastes into a scenario, on one line.

    YAML flow style, so that it survives being printed as one line (the
    command line joins an error's lines): ``target: {kind: explicit,
    y_desired: [r, p_C (3), n (3)]}`` with :data:`_DECIMALS` decimals (m
    and unitless).
    """
    numbers = ", ".join(
        f"{v:.{_DECIMALS}f}" for v in np.asarray(y, dtype=float)
    )
    return f"target: {{kind: explicit, y_desired: [{numbers}]}}"
