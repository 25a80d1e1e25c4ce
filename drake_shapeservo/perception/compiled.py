"""Compiled kernels for the cloud's neighbour filters (optional: numba).

The statistical outlier filter and the cluster pruning of
cloud_processing share one k-nearest-neighbour table a frame; with scipy's
cKDTree that query is the largest single part of the closed loop's own
work (docs/design.md 6, "Where the closed loop's time goes"). This module
computes the same table, and the clusters' sizes from it, in code compiled
by numba, when numba is installed (``pip install drake_shapeservo[fast]``).

**The same numbers.** `NearestNeighbours` returns cKDTree's distances to
the bit (each squared distance summed over x, y, z in that order, as
cKDTree sums, then one square root) and the same neighbours, sorted by
distance; only points at exactly equal distance from a point may be listed
in another order (on a depth camera's noisy points that does not happen;
tests/test_compiled_perception.py compares both on clouds and on a
rendered frame). `ComponentSizes` gives the connected components' sizes
that scipy's ``connected_components`` gives. A closed loop runs the same,
bit for bit, with or without numba.

**Switching it off.** The kernels are used when numba is installed and
the environment variable ``DRAKE_SHAPESERVO_COMPILED`` is not ``0``
(`Enabled`, read at every call). They live in _compiled_kernels, which
imports numba, itself imported on the first use only (importing the
package does not import numba). numba compiles them on their first call
in a process (about 10 s) and caches the machine code beside that module,
so later processes load it (about 1 s with numba's import);
RodCloudExtractor calls `Warm` at construction, outside the simulated
loop.

The k-nearest-neighbour search: the points are sorted into a uniform grid
of cubic cells (about one point per cell for a cloud filling its bounding
box, more for a curve or surface); each point scans the cells around its
own in growing cubic shells until its k-th distance is less than the
distance from it to the unsearched space, so every answer is exact.
"""

import importlib.util
import os

import numpy as np

ENVIRONMENT_VARIABLE = "DRAKE_SHAPESERVO_COMPILED"

# The grid has at most this many cells per point (a few far points then
# make the cells larger instead of the grid huge).
_MAX_CELLS_PER_POINT = 64


_NUMBA_INSTALLED = importlib.util.find_spec("numba") is not None
_NO_NUMBA = (
    "the compiled kernels need numba: pip install 'drake_shapeservo[fast]'."
)


def Available() -> bool:
    """Whether numba is installed (found, not imported)."""
    return _NUMBA_INSTALLED


def Enabled() -> bool:
    """Whether cloud_processing uses these kernels: numba is installed and
    ``DRAKE_SHAPESERVO_COMPILED`` is not ``0``."""
    return Available() and os.environ.get(ENVIRONMENT_VARIABLE) != "0"


def _Kernels():
    """The kernel module (imports numba on the first call).

    Raises:
        RuntimeError: numba is not installed, or does not import.
    """
    if not Available():
        raise RuntimeError(_NO_NUMBA)
    try:
        return _ImportKernels()
    except Exception as error:  # numba's own, e.g. a numpy it cannot use.
        raise RuntimeError(
            f"numba is installed but does not import ({error}); fix it, or "
            f"set {ENVIRONMENT_VARIABLE}=0 to use scipy instead."
        ) from error


def _ImportKernels():
    from drake_shapeservo.perception import _compiled_kernels

    return _compiled_kernels


def NearestNeighbours(
    points: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """cloud_processing.NearestNeighbours, compiled: (distances [m],
    indices), each (N, min(k, N - 1) + 1), every point's nearest points,
    itself first (1-D arrays when that is 1 column, as cKDTree's).

    Raises:
        RuntimeError: numba is not installed (see `Available`).
    """
    kernels = _Kernels()
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {points.shape}.")
    if not np.all(np.isfinite(points)):
        raise ValueError(  # cKDTree's words for the same input.
            "data must be finite, check for nan or inf values"
        )
    distances, indices = kernels.NearestNeighbours(
        points, int(k), _MAX_CELLS_PER_POINT
    )
    if distances.shape[1] == 1:
        return distances[:, 0], indices[:, 0]
    return distances, indices


def ComponentSizes(indices: np.ndarray, linked: np.ndarray) -> np.ndarray:
    """The size of each point's connected component (N,), the points
    linked i -- indices[i, j] wherever linked[i, j] ((N, m) each).

    Raises:
        RuntimeError: numba is not installed.
    """
    return _Kernels().ComponentSizes(
        np.ascontiguousarray(indices, dtype=np.int64),
        np.ascontiguousarray(linked, dtype=np.bool_),
    )


def Warm() -> None:
    """Compiles (or loads from numba's cache) both kernels now, so that
    their first use in a simulation does not pay for it. No-op unless
    `Enabled`."""
    if not Enabled():
        return
    points = np.arange(24, dtype=np.float64).reshape(8, 3) ** 1.5
    _, indices = NearestNeighbours(points, 3)
    ComponentSizes(indices, np.ones(indices.shape, dtype=bool))
