"""Tests of common.arc_feature: the feature layout and its errors."""

import numpy as np
import pytest

from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    RADIUS,
    ArcFeatureErrors,
)


def test_layout_covers_the_seven_entries_once():
    covered = [RADIUS, *range(7)[CENTER], *range(7)[NORMAL]]
    assert sorted(covered) == list(range(NUM_ARC_FEATURES))


def test_errors_against_an_independent_computation():
    rng = np.random.default_rng(3)
    y = rng.normal(size=(20, 7))
    y_d = rng.normal(size=(20, 7))
    dut = ArcFeatureErrors(y, y_d)
    for k in range(20):
        n = y[k, 4:] / np.linalg.norm(y[k, 4:])
        n_d = y_d[k, 4:] / np.linalg.norm(y_d[k, 4:])
        assert dut["normal_rad"][k] == pytest.approx(
            np.arccos(np.clip(n @ n_d, -1, 1)), abs=1e-7
        )
        assert dut["radius_m"][k] == pytest.approx(abs(y[k, 0] - y_d[k, 0]))
        assert dut["center_m"][k] == pytest.approx(
            np.linalg.norm(y[k, 1:4] - y_d[k, 1:4])
        )
        assert dut["center_y_m"][k] == pytest.approx(abs(y[k, 2] - y_d[k, 2]))
        assert dut["norm"][k] == pytest.approx(np.linalg.norm(y[k] - y_d[k]))


def test_tiny_and_opposite_normal_angles_are_accurate():
    y_d = np.array([0.2, 0, 0, 0, 0, 0, 1.0])
    tilt = 1e-9
    y = np.array([0.2, 0, 0, 0, np.sin(tilt), 0, np.cos(tilt)])
    assert ArcFeatureErrors(y, y_d)["normal_rad"][0] == pytest.approx(tilt)
    flipped = y_d * np.array([1, 1, 1, 1, 1, 1, -1])
    assert ArcFeatureErrors(flipped, y_d)["normal_rad"][0] == pytest.approx(
        np.pi
    )


@pytest.mark.parametrize("bad_index", [0, 2, 5])
def test_a_non_finite_entry_makes_its_row_nan_only(bad_index):
    y = np.tile([0.2, 0, 0.3, 0, 0, 0, 1.0], (3, 1))
    y[1, bad_index] = np.nan
    dut = ArcFeatureErrors(y, y[0])
    for value in dut.values():
        assert np.isnan(value[1]) and np.all(np.isfinite(value[[0, 2]]))


def test_a_zero_normal_is_nan():
    y = np.array([0.2, 0, 0, 0, 0, 0, 0.0])
    dut = ArcFeatureErrors(y, [0.2, 0, 0, 0, 0, 0, 1.0])
    assert all(np.isnan(v[0]) for v in dut.values())


def _ArcFeatureErrorsBefore(y, y_desired):
    """ArcFeatureErrors as it was before its helpers replaced
    np.linalg.norm and np.cross (the reference for bit-identity)."""
    y = np.array(y, dtype=float, ndmin=2)
    y_d = np.array(y_desired, dtype=float, ndmin=2)
    bad = ~(np.all(np.isfinite(y), axis=1) & np.all(np.isfinite(y_d), axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        n = y[:, NORMAL] / np.linalg.norm(y[:, NORMAL], axis=1, keepdims=True)
        n_d = y_d[:, NORMAL] / np.linalg.norm(
            y_d[:, NORMAL], axis=1, keepdims=True
        )
    bad |= ~(np.all(np.isfinite(n), axis=1) & np.all(np.isfinite(n_d), axis=1))
    d_center = np.abs(y[:, CENTER] - y_d[:, CENTER])
    errors = {
        "radius_m": np.abs(y[:, RADIUS] - y_d[:, RADIUS]),
        "center_m": np.linalg.norm(y[:, CENTER] - y_d[:, CENTER], axis=1),
        "center_x_m": d_center[:, 0],
        "center_y_m": d_center[:, 1],
        "center_z_m": d_center[:, 2],
        "normal_rad": np.arctan2(
            np.linalg.norm(np.cross(n, n_d), axis=1), np.sum(n * n_d, axis=1)
        ),
        "norm": np.linalg.norm(y - y_d, axis=1),
    }
    for value in errors.values():
        value[bad] = np.nan
    return errors


@pytest.mark.parametrize("rows", [1, 2, 7, 50])
def test_errors_are_bit_identical_to_the_numpy_norm_and_cross(rows):
    """The row helpers keep every bit of np.linalg.norm / np.cross."""
    rng = np.random.default_rng(rows)
    for scale in (1e-9, 1e-3, 1.0, 1e3):
        y = scale * rng.normal(size=(rows, NUM_ARC_FEATURES))
        y_d = y + scale * 1e-4 * rng.normal(size=y.shape)
        y_d[::3, NORMAL] = -y[::3, NORMAL]
        y[1::4, 2] = np.nan
        y_d[2::5, NORMAL] = 0.0
        dut = ArcFeatureErrors(y, y_d)
        expected = _ArcFeatureErrorsBefore(y, y_d)
        assert dut.keys() == expected.keys()
        for key, value in expected.items():
            np.testing.assert_array_equal(dut[key], value, err_msg=key)
    single = ArcFeatureErrors(y[0], y_d[0])
    for key, value in _ArcFeatureErrorsBefore(y[0], y_d[0]).items():
        np.testing.assert_array_equal(single[key], value, err_msg=key)
