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
