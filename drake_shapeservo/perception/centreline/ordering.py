"""Ordering the rod's points from F to G, or refusing to.

The points are voxelised (centroid per voxel, edge about the rod radius)
and the voxels linked to their neighbours closer than a few voxels. Pieces
of the cloud (an occlusion cuts the rod) are joined by their closest pair
of voxels when that gap is at most ``max_gap``. The geodesic distance d
from F along that graph (Dijkstra, F linked to the voxels within the gap
of it) then orders the voxels along the rod.

The rod is the pieces its shortest path from F to G runs through; every
other piece is clutter and is dropped (the robot's own links inside the
crop box, off the rod by centimetres: shape-30's pitched and rolled
grasps). A stretch of the rod cannot be among them unnoticed: the rod is
inextensible, so a path that skips a stretch is short by it, and the
coarse centreline's and the fitted curve's length checks refuse it.

The ordering is accepted only if it describes one curve: every level set
of d (a slab of voxels with d in one bin) must be one compact blob, the
rod's cross-section. Where the rod touches or crosses itself the graph
short-cuts between its strands, two fronts of d run round the loop, and a
level set holds two blobs; a branch (clutter attached to the rod) does the
same. The centroids of the level sets, shifted from the visible surface
to the axis, are a coarse centreline: the fit's start.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from drake_shapeservo.perception.centreline.errors import (
    CentrelineGapError,
    CentrelineOrderingError,
)

# Mean depth of the visible half of a tube below its silhouette's axis, in
# radii: the points of a half cylinder seen uniformly across its width lie
# on average r pi / 4 in front of the axis.
SURFACE_DEPTH = math.pi / 4.0

# A level set may spread this far from its centroid, in units of
# (r + bin / 2 + voxel): the cross-section's half width r, half the bin
# along the rod, and a voxel's jitter, with margin for a bend.
_LEVEL_SET_SPREAD = 1.6

# Pieces of the cloud holding less than this share of the points are stray
# points, not rod.
_MIN_PIECE_FRACTION = 0.02

# A level set with more than this share of its points beyond the spread
# limit is two blobs (a few stray points attached to the rod are not).
_MAX_FAR_SHARE = 0.2

# Level sets holding less than this share of the median level set's points
# are stray points, not a cross-section of the rod.
_MIN_LEVEL_SET_WEIGHT = 0.25

# The coarse centreline (F, level-set centroids, G) must be at least this
# share of L long: shorter means the order short-cut a loop.
_MIN_SKELETON_FRACTION = 0.8


@dataclasses.dataclass(frozen=True)
class Ordering:
    """The accepted order of a frame's points.

    Attributes:
        skeleton: (K, 3) coarse centreline from F to G in W [m]: F, the
            level sets' centroids shifted onto the axis, G.
        max_gap: the longest unobserved stretch found [m]: between pieces
            of the cloud, or from F or G to the nearest voxel.
        num_voxels: voxels of the graph.
        on_rod: (N,) mask of the points on the rod's pieces; the others
            are clutter (stray points and pieces off the rod's path).
    """

    skeleton: np.ndarray
    max_gap: float
    num_voxels: int
    on_rod: np.ndarray

    @property
    def num_clutter_points(self) -> int:
        """The points dropped as clutter."""
        return int(np.count_nonzero(~self.on_rod))


def Voxelise(
    points: np.ndarray, voxel: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroids (V, 3) [m], counts (V,), the voxel of each point (N,))
    of the occupied voxels."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(
        flat, return_inverse=True, return_counts=True
    )
    centroids = np.column_stack(
        [np.bincount(inverse, weights=points[:, i]) / counts for i in range(3)]
    )
    return centroids, counts, inverse.reshape(-1)


def _Pieces(n: int, counts: np.ndarray, i, j):
    """(piece label of each voxel (n,), mask of the pieces big enough to
    be rod, by label) of the voxel graph with links i, j: pieces holding
    less than _MIN_PIECE_FRACTION of the points are stray points (outliers
    the upstream filter left)."""
    # The CSR arrays directly (links sorted by their first voxel): scipy's
    # COO constructor and conversion cost more than the components here.
    order = np.argsort(i, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(i, minlength=n), out=indptr[1:])
    graph = csr_matrix(
        (np.ones(len(i)), j[order].astype(np.int32), indptr), shape=(n, n)
    )
    _, labels = connected_components(graph, directed=False)
    share = np.bincount(labels, weights=counts) / counts.sum()
    return labels, share >= _MIN_PIECE_FRACTION


def _JoinPieces(nodes: np.ndarray, labels, pieces, i, j, max_gap):
    """The links i, j and their lengths over the kept pieces (labels in
    ``pieces``), with the pieces joined by their closest pair of voxels
    when that is within max_gap: (kept nodes mask, edges i, j, lengths)."""
    keep = np.isin(labels, pieces)
    edge_kept = keep[i]
    i, j = i[edge_kept], j[edge_kept]
    w = np.linalg.norm(nodes[i] - nodes[j], axis=1)
    bridges = []
    for m, a in enumerate(pieces):
        in_a = np.flatnonzero(labels == a)
        d, k = cKDTree(nodes[in_a]).query(nodes, distance_upper_bound=max_gap)
        for b in pieces[m + 1 :]:
            in_b = np.flatnonzero(labels == b)
            best = in_b[np.argmin(d[in_b])]
            if np.isfinite(d[best]):
                bridges.append((in_a[k[best]], best, d[best]))
    if bridges:
        bi, bj, bw = (np.array(x) for x in zip(*bridges, strict=True))
        i, j, w = (np.concatenate(x) for x in ((i, bi), (j, bj), (w, bw)))
    return keep, i, j, w


def _EndDistances(keep, i, j, w, to_F, to_G, max_gap):
    """(d, p): d (2, n + 2) the geodesic distances from F (row 0) and G (row
    1), p (n + 2,) every node's predecessor on its shortest path from F
    (scipy's convention, -9999 for none), over the voxel graph with F and G
    as nodes n and n + 1, each linked to the kept
    voxels within max_gap of it that are nearer it than the other end (a
    grasp near the clamp must not start there)."""
    n = len(keep)
    ends_i, ends_j, ends_w = [i], [j], [w]
    for end, name, to, other in (
        (n, "clamp F", to_F, to_G),
        (n + 1, "grasp G", to_G, to_F),
    ):
        near = np.flatnonzero(keep & (to <= max_gap) & (to <= other))
        if len(near) == 0:
            raise CentrelineGapError(
                f"no rod point within {max_gap:.3f} m of the {name} (the "
                f"nearest is {to.min():.3f} m away): the rod there is hidden "
                "or outside the crop box."
            )
        ends_i.append(np.full(len(near), end))
        ends_j.append(near)
        ends_w.append(to[near])
    graph = csr_matrix(
        (
            np.concatenate(ends_w),
            (np.concatenate(ends_i), np.concatenate(ends_j)),
        ),
        shape=(n + 2, n + 2),
    )
    d, predecessors = dijkstra(
        graph, directed=False, indices=[n, n + 1], return_predecessors=True
    )
    return d, predecessors[0]


def OrderPoints(
    points: np.ndarray,
    *,
    p_WF: np.ndarray,
    p_WG: np.ndarray,
    p_WC: np.ndarray,
    length: float,
    radius: float,
    voxel: float,
    link_factor: float,
    max_gap: float,
) -> Ordering:
    """Orders the rod's points from F to G along a coarse centreline.

    Args:
        points: (N, 3) rod surface points in W [m].
        p_WF, p_WG: the clamped and grasped ends in W [m].
        p_WC: the camera's position in W [m] (the surface faces it).
        length: the rod length L [m].
        radius: the rod radius r [m].
        voxel: the voxel edge [m].
        link_factor: voxels closer than link_factor * voxel are linked.
        max_gap: the longest unobserved stretch accepted [m].

    Returns:
        The Ordering; the big pieces of the cloud off the path from F to
        G are clutter (Ordering.on_rod).

    Raises:
        CentrelineGapError: an end is farther than max_gap from every
            point, or a stretch longer than max_gap is hidden (G cannot be
            reached from F).
        CentrelineOrderingError: a level set is not one blob, or the
            coarse centreline is far shorter than L.
    """
    nodes, counts, voxel_of = Voxelise(points, voxel)
    n = len(nodes)
    to_F = np.linalg.norm(nodes - p_WF, axis=1)
    to_G = np.linalg.norm(nodes - p_WG, axis=1)
    pairs = cKDTree(nodes).query_pairs(
        link_factor * voxel, output_type="ndarray"
    )
    links = pairs[:, 0], pairs[:, 1]
    labels, big = _Pieces(n, counts, *links)
    d, reached, clutter = _RodDistances(
        nodes, counts, labels, big, links, to_F, to_G, max_gap
    )
    d_F, d_G = d[0, :n][reached], d[1, :n][reached]
    nodes, counts = nodes[reached], counts[reached]
    _LevelSets(nodes, counts, d_F, p_WC, radius=radius, voxel=voxel)
    # The coarse centreline follows the shortest path from F to G: stray
    # points and spurs (the gripper's fingers, clutter touching the rod's
    # end) are off it by more than the tube's width there and back.
    on_path = d_F + d_G <= d[0, n + 1] + 2.0 * (2.0 * radius + voxel)
    skeleton = _LevelSets(
        nodes[on_path],
        counts[on_path],
        d_F[on_path],
        p_WC,
        radius=radius,
        voxel=voxel,
    )
    skeleton = np.vstack([p_WF, skeleton, p_WG])
    skeleton_length = float(
        np.sum(np.linalg.norm(np.diff(skeleton, axis=0), axis=1))
    )
    if skeleton_length < _MIN_SKELETON_FRACTION * length:
        raise CentrelineOrderingError(
            f"the points ordered from F to G span only {skeleton_length:.3f} "
            f"m of the {length:.3f} m rod: the order short-cuts a loop (the "
            "rod touches or crosses itself)."
        )
    gaps = np.diff(np.sort(np.concatenate([[0.0], d_F[on_path]])))
    return Ordering(
        skeleton=skeleton,
        max_gap=max(float(gaps.max()), float(to_G[reached].min())),
        num_voxels=n,
        on_rod=~np.isin(labels, clutter)[voxel_of],
    )


def _RodDistances(nodes, counts, labels, big, links, to_F, to_G, max_gap):
    """The geodesic distances from F and G over the rod's pieces:
    (d (2, n + 2) as _EndDistances gives it, reached voxels (n,), labels
    of the big pieces dropped as clutter).

    All voxels first; a cloud in pieces (an occlusion, or clutter) has its
    stray pieces dropped and the others joined across gaps up to max_gap;
    then the big pieces off the path from F to G are dropped as clutter.

    Raises:
        CentrelineGapError: G cannot be reached from F.
    """
    n = len(nodes)
    i, j = links
    keep = np.ones(n, dtype=bool)
    w = np.linalg.norm(nodes[i] - nodes[j], axis=1)
    d, path = _EndDistances(keep, i, j, w, to_F, to_G, max_gap)
    reached = np.isfinite(d[0, :n])
    if counts[~reached].sum() >= _MIN_PIECE_FRACTION * counts.sum():
        keep, i, j, w = _JoinPieces(
            nodes, labels, np.flatnonzero(big), *links, max_gap
        )
        d, path = _EndDistances(keep, i, j, w, to_F, to_G, max_gap)
        reached = np.isfinite(d[0, :n])
    if not np.isfinite(d[0, n + 1]):
        unreached = 1.0 - counts[reached].sum() / counts[keep].sum()
        raise CentrelineGapError(
            f"G cannot be reached from F over the rod points: "
            f"{100 * unreached:.0f}% of them lie more than {max_gap:.3f} m "
            "from the rod seen from F: a stretch of it is hidden (an "
            "occlusion)."
        )
    clutter = _ClutterPieces(labels, big, path)
    if clutter.size:
        rod = np.setdiff1d(np.flatnonzero(big), clutter)
        keep, i, j, w = _JoinPieces(nodes, labels, rod, *links, max_gap)
        d, path = _EndDistances(keep, i, j, w, to_F, to_G, max_gap)
        reached = np.isfinite(d[0, :n])
    return d, reached, clutter


def _ClutterPieces(labels, big, predecessors) -> np.ndarray:
    """The labels of the big pieces the shortest path from F (node n) to G
    (node n + 1) does not run through: clutter, off the rod or beyond its
    ends (a piece near G is linked to G but not on the way to it)."""
    n = len(labels)
    rod = np.zeros(len(big), dtype=bool)
    node = predecessors[n + 1]
    while node != n:
        rod[labels[node]] = True
        node = predecessors[node]
    return np.flatnonzero(big & ~rod)


def _LevelSets(nodes, counts, d, p_WC, *, radius: float, voxel: float):
    """The level sets' centroids, on the axis, in order; raises if a level
    set is not one blob."""
    width = 2.0 * voxel
    bins = np.floor(d / width).astype(np.int64)
    order = np.argsort(bins, kind="stable")
    bins, nodes, counts = bins[order], nodes[order], counts[order]
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], bins])))
    weights = np.add.reduceat(counts, starts)
    centroids = (
        np.add.reduceat(nodes * counts[:, None], starts) / weights[:, None]
    )
    member = np.repeat(np.arange(len(starts)), np.diff([*starts, len(bins)]))
    limit = _LEVEL_SET_SPREAD * (radius + 0.5 * width + voxel)
    far = np.linalg.norm(nodes - centroids[member], axis=1) > limit
    far_share = np.bincount(member, weights=counts * far) / weights
    worst = int(np.argmax(far_share))
    if far_share[worst] > _MAX_FAR_SHARE:
        raise CentrelineOrderingError(
            f"{100 * far_share[worst]:.0f}% of the rod points "
            f"{width * bins[starts[worst]]:.3f} m along the rod from F lie "
            f"more than {limit:.3f} m from their centroid: two strands of "
            "the rod are linked (it touches, crosses or hides behind "
            "itself) or clutter branches off it; the points cannot be "
            "ordered."
        )
    # Level sets of a few stray points (not the rod's cross-section) are
    # left out of the coarse centreline.
    solid = weights >= _MIN_LEVEL_SET_WEIGHT * np.median(weights)
    centroids = centroids[solid]
    rays = centroids - p_WC
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return centroids + SURFACE_DEPTH * radius * rays
