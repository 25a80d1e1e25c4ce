"""Depth noise of an Intel RealSense D415-like stereo camera (pure numpy).

A stereo camera measures disparity ``d = f_px * baseline / z`` with a
sub-pixel matching error of about ``subpixel`` pixels RMS, so the depth error
grows with the square of the distance:

    sigma_z = z**2 * subpixel / (f_px * baseline)

(docs/design.md 3; baseline 0.055 m, subpixel 0.08 for a D415). Besides
Gaussian depth noise, stereo cameras drop pixels (no match), which the
RealSense SDK reports as depth 0.

Depth conventions. Images here are float32 depth in metres along the optical
axis (z-depth, not ray length), shape (H, W). The output convention is the
RealSense one: **0 means "no data"** (dropped, too close, too far). Drake's
rendered ``ImageDepth32F`` instead uses ``0`` for "closer than the depth
range minimum" and ``+inf`` for "farther than the depth range maximum or no
geometry at all"; ``MapInvalidDepthToZero`` converts Drake's convention to
the RealSense one (NaN is treated as invalid too).
"""

from __future__ import annotations

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError


class DepthNoiseError(ShapeServoError, ValueError):
    """Raised for invalid depth-noise parameters or images."""


def DepthNoiseSigma(
    z: np.ndarray | float,
    *,
    focal_px: float,
    subpixel: float,
    baseline: float,
) -> np.ndarray | float:
    """Returns the depth RMS error of a stereo camera at depth ``z``.

    Args:
        z: depth along the optical axis [m], any shape.
        focal_px: focal length [pixels], > 0.
        subpixel: RMS disparity matching error [pixels], >= 0.
        baseline: stereo baseline [m], > 0.

    Returns:
        ``z**2 * subpixel / (focal_px * baseline)`` [m], same shape as z.

    Raises:
        DepthNoiseError: if a parameter is out of range.
    """
    _CheckParameters(
        focal_px=focal_px,
        subpixel=subpixel,
        baseline=baseline,
        dropout_probability=0.0,
    )
    return np.square(z) * (subpixel / (focal_px * baseline))


def MapInvalidDepthToZero(depth: np.ndarray) -> np.ndarray:
    """Returns a float32 copy of ``depth`` with every invalid pixel set to 0.

    Invalid means non-finite (Drake's ``+inf`` "too far"/no return, NaN) or
    non-positive (Drake's ``0`` "too close"). Valid pixels are unchanged.

    Args:
        depth: (H, W) depth image [m].
    """
    depth = np.asarray(depth, dtype=np.float32)
    out = depth.copy()
    out[~(np.isfinite(depth) & (depth > 0.0))] = 0.0
    return out


def FrameRng(seed: int, frame_index: int) -> np.random.Generator:
    """Returns the random generator of one camera frame.

    The generator depends only on ``(seed, frame_index)``, so every frame's
    noise is reproducible without keeping generator state anywhere.

    Args:
        seed: scenario seed, >= 0.
        frame_index: frame number (any integer; it is reduced modulo 2**63
            so that negative indices are accepted).

    Raises:
        DepthNoiseError: if ``seed`` is negative or not an integer.
    """
    if int(seed) != seed or seed < 0:
        raise DepthNoiseError(
            f"seed must be a non-negative integer, got {seed!r}; take it from "
            "the scenario's seed."
        )
    return np.random.default_rng([int(seed), int(frame_index) % (2**63)])


def ApplyDepthNoise(
    depth: np.ndarray,
    *,
    focal_px: float,
    subpixel: float,
    baseline: float,
    dropout_probability: float,
    rng: np.random.Generator,
    z_min: float = 0.0,
    z_max: float = np.inf,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Returns a RealSense-like noisy copy of a clean depth image.

    Each valid pixel gets independent Gaussian noise of standard deviation
    ``DepthNoiseSigma(z)``; then each pixel is dropped (set to 0) with
    probability ``dropout_probability``. Invalid input pixels (0, +inf, NaN;
    see the module docstring) are 0 in the output, and so are noisy values
    that fall outside ``[z_min, z_max]`` (the camera reports no data outside
    its range).

    Args:
        depth: (H, W) clean depth [m] (float; Drake's conventions allowed).
        focal_px: focal length [pixels], > 0.
        subpixel: RMS disparity error [pixels], >= 0 (0 disables the
            Gaussian part).
        baseline: stereo baseline [m], > 0.
        dropout_probability: probability in [0, 1] that a pixel is dropped.
        rng: the frame's generator (see FrameRng).
        z_min: smallest reported depth [m].
        z_max: largest reported depth [m].
        out: where to write the result, an (H, W) float32 array (a view
            into an image's buffer saves a copy per frame); a new array if
            None. Must not overlap ``depth``.

    Returns:
        (H, W) float32 noisy depth [m], 0 where there is no data (``out``
        if given).

    Raises:
        DepthNoiseError: if the image is not 2-D or a parameter is out of
            range.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise DepthNoiseError(
            f"depth must be an (H, W) image, got shape {depth.shape}; squeeze "
            "the channel axis of a Drake image (image.data[:, :, 0])."
        )
    _CheckParameters(
        focal_px=focal_px,
        subpixel=subpixel,
        baseline=baseline,
        dropout_probability=dropout_probability,
    )
    if out is not None and (
        out.shape != depth.shape or out.dtype != np.float32
    ):
        raise DepthNoiseError(
            f"out must be a {depth.shape} float32 array like the image, got "
            f"{out.shape} {out.dtype}."
        )
    depth = depth.astype(np.float32, copy=False)
    # Only pixels with a return get noise: a typical frame has few of them,
    # and drawing per valid pixel keeps the cost proportional to the scene.
    # Valid = finite and > 0 (NaN fails both comparisons); gathering them
    # straight from the input skips a full-image copy (MapInvalidDepthToZero
    # gives the same pixels, at about twice the cost per frame). Most
    # pixels see nothing (+inf): one pass over the image finds the finite
    # ones, the few that are not > 0 are then dropped among those (the
    # same pixels, in the same order, as one mask of both tests).
    flat = depth.ravel()
    valid_index = np.flatnonzero(flat < np.inf)
    valid_index = valid_index[flat[valid_index] > 0.0]
    z = flat[valid_index]
    sigma = DepthNoiseSigma(
        z, focal_px=focal_px, subpixel=subpixel, baseline=baseline
    ).astype(np.float32)
    noisy = z + sigma * rng.standard_normal(z.shape, dtype=np.float32)
    keep = (noisy >= z_min) & (noisy <= z_max)
    if dropout_probability > 0.0:
        keep &= rng.random(z.shape, dtype=np.float32) >= np.float32(
            dropout_probability
        )
    if out is None:
        out = np.zeros(depth.shape, dtype=np.float32)
    else:
        out.fill(0.0)
    # .flat writes through any view (reshape(-1) could silently copy).
    out.flat[valid_index[keep]] = noisy[keep]
    return out


def _CheckParameters(
    *,
    focal_px: float,
    subpixel: float,
    baseline: float,
    dropout_probability: float,
) -> None:
    if not (np.isfinite(focal_px) and focal_px > 0.0):
        raise DepthNoiseError(
            f"focal_px must be positive and finite, got {focal_px}."
        )
    if not (np.isfinite(subpixel) and subpixel >= 0.0):
        raise DepthNoiseError(
            f"subpixel must be >= 0 and finite, got {subpixel}."
        )
    if not (np.isfinite(baseline) and baseline > 0.0):
        raise DepthNoiseError(
            f"baseline must be positive and finite [m], got {baseline}."
        )
    if not (0.0 <= dropout_probability <= 1.0):
        raise DepthNoiseError(
            "dropout_probability must lie in [0, 1], got "
            f"{dropout_probability}."
        )
