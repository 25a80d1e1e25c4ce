"""Tests for drake_shapeservo.sim.depth_noise."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_shapeservo.sim.depth_noise import (
    ApplyDepthNoise,
    DepthNoiseError,
    DepthNoiseSigma,
    FrameRng,
    MapInvalidDepthToZero,
)

_F = 659.4  # D415 848x480 focal length [px]
_PARAMS = dict(focal_px=_F, subpixel=0.08, baseline=0.055)


def test_sigma_closed_form():
    # Disparity d = f b / z; sigma_z = |dz/dd| sigma_d = z^2 sigma_d / (f b).
    z = np.array([0.3, 1.0, 2.5])
    d = _F * 0.055 / z
    h = 1e-6
    dz_dd = (_F * 0.055 / (d + h) - _F * 0.055 / (d - h)) / (2 * h)
    np.testing.assert_allclose(
        DepthNoiseSigma(z, **_PARAMS), np.abs(dz_dd) * 0.08, rtol=1e-6
    )
    assert DepthNoiseSigma(1.0, **_PARAMS) == pytest.approx(2.206e-3, 1e-3)


@pytest.mark.parametrize("z", [0.6, 2.0])
def test_noise_std_matches_sigma_on_plane(z):
    depth = np.full((480, 848), z, np.float32)
    dut = ApplyDepthNoise(
        depth, **_PARAMS, dropout_probability=0.0, rng=FrameRng(1, 0)
    )
    error = dut - depth
    sigma = DepthNoiseSigma(z, **_PARAMS)
    np.testing.assert_allclose(error.std(), sigma, rtol=0.05)
    # Unbiased: the mean error is within 5 standard errors of 0.
    assert abs(error.mean()) < 5 * sigma / np.sqrt(error.size)


def test_dropout_fraction():
    p = 0.07
    depth = np.full((480, 848), 1.0, np.float32)
    dut = ApplyDepthNoise(
        depth, **_PARAMS, dropout_probability=p, rng=FrameRng(2, 5)
    )
    n = depth.size
    dropped = np.count_nonzero(dut == 0.0)
    assert abs(dropped - p * n) < 5 * np.sqrt(n * p * (1 - p))
    # Dropout does not change the noise of the kept pixels.
    kept = dut[dut > 0] - 1.0
    np.testing.assert_allclose(
        kept.std(), DepthNoiseSigma(1.0, **_PARAMS), rtol=0.05
    )


def test_seeds_and_frames():
    depth = np.full((60, 80), 1.5, np.float32)

    def Noisy(seed, k):
        return ApplyDepthNoise(
            depth, **_PARAMS, dropout_probability=0.1, rng=FrameRng(seed, k)
        )

    np.testing.assert_array_equal(Noisy(3, 4), Noisy(3, 4))
    assert not np.array_equal(Noisy(3, 4), Noisy(4, 4))
    assert not np.array_equal(Noisy(3, 4), Noisy(3, 5))
    # Negative frame indices (times before the first capture) are accepted.
    np.testing.assert_array_equal(Noisy(3, -1), Noisy(3, -1))
    with pytest.raises(DepthNoiseError):
        FrameRng(-1, 0)
    with pytest.raises(DepthNoiseError):
        FrameRng(1.5, 0)


def test_invalid_pixels_map_to_zero():
    depth = np.array([[0.0, np.inf, np.nan, -1.0, 1.0]], np.float32)
    np.testing.assert_array_equal(
        MapInvalidDepthToZero(depth), [[0, 0, 0, 0, 1.0]]
    )
    dut = ApplyDepthNoise(
        depth, **_PARAMS, dropout_probability=0.0, rng=FrameRng(0, 0)
    )
    np.testing.assert_array_equal(dut[0, :4], 0.0)
    assert dut[0, 4] > 0
    assert dut.dtype == np.float32


def test_out_of_range_after_noise_is_zero():
    # At z = 4 m sigma is 35 mm; about half the pixels fall beyond z_max.
    depth = np.full((100, 100), 4.0, np.float32)
    dut = ApplyDepthNoise(
        depth,
        **_PARAMS,
        dropout_probability=0.0,
        rng=FrameRng(0, 0),
        z_max=4.0,
    )
    assert np.all(dut <= 4.0)
    assert 0.4 < np.mean(dut == 0) < 0.6


def test_rejects_bad_arguments():
    depth = np.ones((4, 4), np.float32)
    rng = FrameRng(0, 0)
    with pytest.raises(DepthNoiseError, match="squeeze"):
        ApplyDepthNoise(
            depth[:, :, None], **_PARAMS, dropout_probability=0, rng=rng
        )
    for bad in [
        dict(focal_px=0.0),
        dict(subpixel=-0.1),
        dict(baseline=np.inf),
    ]:
        with pytest.raises(DepthNoiseError):
            ApplyDepthNoise(
                depth,
                **{**_PARAMS, **bad},
                dropout_probability=0.0,
                rng=rng,
            )
    with pytest.raises(DepthNoiseError):
        ApplyDepthNoise(depth, **_PARAMS, dropout_probability=1.5, rng=rng)


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**32),
    st.floats(0.0, 1.0),
    st.lists(
        st.one_of(st.floats(0.2, 3.0), st.just(0.0), st.just(np.inf)),
        min_size=1,
        max_size=64,
    ),
)
def test_property_zero_iff_invalid_or_dropped(seed, p, values):
    depth = np.array(values, np.float32)[None, :]
    noiseless = ApplyDepthNoise(
        depth,
        focal_px=_F,
        subpixel=0.0,
        baseline=0.055,
        dropout_probability=p,
        rng=FrameRng(seed, 0),
    )
    valid = np.isfinite(depth) & (depth > 0)
    # Without disparity noise, kept pixels are exact, others are 0.
    kept = noiseless > 0
    assert np.all(~kept | valid)
    np.testing.assert_array_equal(noiseless[kept], depth[kept])
    if p == 0.0:
        np.testing.assert_array_equal(kept, valid)
    if p == 1.0:
        assert not kept.any()
