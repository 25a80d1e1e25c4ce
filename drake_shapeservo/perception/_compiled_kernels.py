"""numba kernels of perception.compiled (see there): imported only when
numba is installed and the kernels are first used, so that importing the
package does not import numba."""

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def Grid(points, max_cells_per_point):
    """Cell edge h [m], the grid's origin and size, each point's cell, and
    the points sorted by cell (counting sort: ``order``, and ``start[c]``
    to ``start[c + 1]`` the sorted positions in cell c)."""
    n = points.shape[0]
    lo = np.empty(3)
    extent = np.empty(3)
    for a in range(3):
        lo[a] = points[:, a].min()
        extent[a] = points[:, a].max() - lo[a]
    largest = max(extent[0], max(extent[1], extent[2]))
    if largest > 0.0:
        volume = 1.0
        for a in range(3):
            volume *= max(extent[a], 1e-3 * largest)
        h = (volume / n) ** (1.0 / 3.0)
    else:
        h = 1.0
    dims = np.empty(3, dtype=np.int64)
    max_cells = max(max_cells_per_point * n, 4096)
    while True:
        total = 1
        for a in range(3):
            dims[a] = np.int64(extent[a] / h) + 1
            total *= dims[a]
        if total <= max_cells:
            break
        h *= 1.25
    cells = np.empty((n, 3), dtype=np.int64)
    flat = np.empty(n, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            c = np.int64((points[i, a] - lo[a]) / h)
            cells[i, a] = min(c, dims[a] - 1)
        flat[i] = (cells[i, 0] * dims[1] + cells[i, 1]) * dims[2] + cells[i, 2]
    start = np.zeros(total + 1, dtype=np.int64)
    for i in range(n):
        start[flat[i] + 1] += 1
    for c in range(total):
        start[c + 1] += start[c]
    next_slot = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[next_slot[flat[i]]] = i
        next_slot[flat[i]] += 1
    return h, lo, dims, cells, start, order


@_jit
def NearestNeighbours(points, k, max_cells_per_point):
    n = points.shape[0]
    kk = min(k, max(n - 1, 0)) + 1
    distances = np.empty((n, kk))
    indices = np.empty((n, kk), dtype=np.int64)
    if n == 0:
        return distances, indices
    h, lo, dims, cells, start, order = Grid(points, max_cells_per_point)
    sorted_points = np.empty((n, 3))
    for t in range(n):
        for a in range(3):
            sorted_points[t, a] = points[order[t], a]
    best_d2 = np.empty(kk)
    best_i = np.empty(kk, dtype=np.int64)
    largest_dim = max(dims[0], max(dims[1], dims[2]))
    # A point's cell comes from a rounded division: it may lie that far
    # outside its cell's faces, so the unsearched space is that much nearer.
    slack = 1e-12 * (np.abs(points).max() + h)
    for t_p in range(n):  # Cell by cell: neighbouring queries share cells.
        p = order[t_p]
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        cx, cy, cz = cells[p, 0], cells[p, 1], cells[p, 2]
        found = 0
        r = 0  # The shell: the cells at Chebyshev distance r from p's.
        while True:
            for ax in range(max(cx - r, 0), min(cx + r, dims[0] - 1) + 1):
                x_face = ax == cx - r or ax == cx + r
                for ay in range(max(cy - r, 0), min(cy + r, dims[1] - 1) + 1):
                    xy_face = x_face or ay == cy - r or ay == cy + r
                    row = (ax * dims[1] + ay) * dims[2]
                    az = max(cz - r, 0)
                    az_end = min(cz + r, dims[2] - 1)
                    while az <= az_end:
                        if not xy_face and az != cz - r and az != cz + r:
                            az = cz + r  # The inside was searched before.
                            continue
                        c = row + az
                        for t in range(start[c], start[c + 1]):
                            # cKDTree's sum: x, then y, then z.
                            d = sorted_points[t, 0] - px
                            d2 = d * d
                            d = sorted_points[t, 1] - py
                            d2 += d * d
                            d = sorted_points[t, 2] - pz
                            d2 += d * d
                            if found < kk:
                                j = found
                                found += 1
                            elif d2 < best_d2[kk - 1]:
                                j = kk - 1
                            else:
                                continue
                            while j > 0 and best_d2[j - 1] > d2:
                                best_d2[j] = best_d2[j - 1]
                                best_i[j] = best_i[j - 1]
                                j -= 1
                            best_d2[j] = d2
                            best_i[j] = order[t]
                        az += 1
            # Every point not yet seen is at least this far from p.
            gap = min(
                min(px - (lo[0] + (cx - r) * h), lo[0] + (cx + r + 1) * h - px),
                min(
                    min(
                        py - (lo[1] + (cy - r) * h),
                        lo[1] + (cy + r + 1) * h - py,
                    ),
                    min(
                        pz - (lo[2] + (cz - r) * h),
                        lo[2] + (cz + r + 1) * h - pz,
                    ),
                ),
            )
            gap -= slack
            if found == kk and gap > 0.0 and best_d2[kk - 1] < gap * gap:
                break
            if r > largest_dim:  # Every cell searched.
                break
            r += 1
        for j in range(kk):
            distances[p, j] = np.sqrt(best_d2[j])
            indices[p, j] = best_i[j]
    return distances, indices


@_jit
def ComponentSizes(indices, linked):
    """Union-find over the links point i -> indices[i, j] where
    linked[i, j]; each point's component size."""
    n = indices.shape[0]
    parent = np.arange(n)
    for i in range(n):
        for j in range(indices.shape[1]):
            if not linked[i, j]:
                continue
            a = i
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            b = indices[i, j]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                parent[max(a, b)] = min(a, b)
    sizes = np.zeros(n, dtype=np.int64)
    root = np.empty(n, dtype=np.int64)
    for i in range(n):
        a = i
        while parent[a] != a:
            a = parent[a]
        root[i] = a
        sizes[a] += 1
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = sizes[root[i]]
    return out
