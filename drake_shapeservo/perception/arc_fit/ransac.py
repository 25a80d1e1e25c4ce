"""RANSAC start of the arc fit, and the refinement on its inliers.

`RansacStart` draws random point triples, takes the circle through each,
and keeps the one with the least median of squared distances (LMedS: no
threshold needed to score). `RefineOnInliers` then alternates the inlier
classification (3 sigma of the robust scale, or a fixed threshold) with a
refinement on the inliers, until the inliers stop changing.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drake_shapeservo.perception.arc_fit.circle import (
    NUM_PARAMS,
    CircleState,
    Residuals,
)
from drake_shapeservo.perception.arc_fit.refine import Refine, Refinement
from drake_shapeservo.perception.arc_fit.result import ArcFitError
from drake_shapeservo.perception.arc_fit.robust import Inliers
from drake_shapeservo.perception.arc_fit.start import StartFromCircle

# Points scored per hypothesis at most (a random subset of larger clouds).
_MAX_SCORED_POINTS = 1000
# Classify-and-refine rounds at most.
_MAX_ROUNDS = 5


def _CircumCircles(A, B, C):
    """Circles through point triples, vectorised. Returns centres (K, 3),
    radii (K,), unit normals (K, 3) and a validity mask."""
    a = B - A
    b = C - A
    nvec = np.cross(a, b)
    nn = np.einsum("ij,ij->i", nvec, nvec)
    aa = np.einsum("ij,ij->i", a, a)
    bb = np.einsum("ij,ij->i", b, b)
    scale2 = np.maximum(aa, bb)
    valid = nn > 1e-12 * scale2 * scale2
    nn_safe = np.where(valid, nn, 1.0)
    num = np.cross(aa[:, None] * b - bb[:, None] * a, nvec)
    off = num / (2.0 * nn_safe[:, None])
    centers = A + off
    radii = np.linalg.norm(off, axis=1)
    normals = nvec / np.sqrt(nn_safe)[:, None]
    return centers, radii, normals, valid


def _CircleDistances(P, centers, radii, normals):
    """Orthogonal distances (K, M) of points P (M, 3) to K circles."""
    W = P[None, :, :] - centers[:, None, :]
    z = np.einsum("kmj,kj->km", W, normals)
    w2 = np.einsum("kmj,kmj->km", W, W)
    rho = np.sqrt(np.maximum(w2 - z * z, 0.0))
    return np.hypot(z, rho - radii[:, None])


def RansacStart(PT, rng, iterations, tube) -> CircleState:
    """The best of ``iterations`` random 3-point circles (LMedS score).

    Args:
        PT: centred points as columns (3, N).
        rng: numpy Generator for the sampling.
        iterations: number of hypotheses.
        tube: tube radius (m); hypotheses not larger are discarded, and a
            tube's points are scored by ``|dist - tube|``.

    Raises:
        ArcFitError: no hypothesis is a valid circle (the points look
            collinear).
    """
    P = PT.T
    n_pts = P.shape[0]
    idx = rng.integers(0, n_pts, size=(iterations, 3))
    centers, radii, normals, valid = _CircumCircles(
        P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    )
    valid &= radii > tube
    if not np.any(valid):
        raise ArcFitError(
            "FitArc: RANSAC found no non-collinear point triple; the points "
            "look like a straight line."
        )
    centers, radii, normals = centers[valid], radii[valid], normals[valid]
    sub = (
        P
        if n_pts <= _MAX_SCORED_POINTS
        else P[rng.choice(n_pts, _MAX_SCORED_POINTS, replace=False)]
    )
    d = _CircleDistances(sub, centers, radii, normals)
    if tube > 0.0:
        d = np.abs(d - tube)
    score = np.median(d * d, axis=1)
    best = int(np.argmin(score))
    return StartFromCircle(PT, centers[best], float(radii[best]), normals[best])


def RefineOnInliers(
    state, PT, tube, loss, length_scale, max_iterations, inlier_threshold
) -> tuple[Refinement, np.ndarray]:
    """Alternates inlier classification and refinement on the inliers.

    Returns:
        The last refinement (its ``iterations`` the total over the rounds)
        and the inlier mask (N,) it was made on.

    Raises:
        ArcFitError: fewer than 4 inliers (no dominant arc), or a
            refinement did not converge.
    """
    inliers = np.ones(PT.shape[1], dtype=bool)
    fit = None
    total_iters = 0
    for _ in range(_MAX_ROUNDS):
        res_all, _ = Residuals(state, PT, tube, False)
        new_inliers = Inliers(res_all, tube, inlier_threshold)
        if np.count_nonzero(new_inliers) < max(3, NUM_PARAMS // 2 + 1):
            raise ArcFitError(
                "FitArc: RANSAC kept fewer than 4 inliers; the cloud has "
                "no dominant arc. Check the segmentation."
            )
        if fit is not None and np.array_equal(new_inliers, inliers):
            break
        inliers = new_inliers
        fit = Refine(
            state, PT[:, inliers], tube, loss, length_scale, max_iterations
        )
        state = fit.state
        total_iters += fit.iterations
    return dataclasses.replace(fit, iterations=total_iters), inliers
