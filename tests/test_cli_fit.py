"""Tests of ``drake-shapeservo fit`` (drake_shapeservo/cli/fit.py)."""

from pathlib import Path

import numpy as np
import pytest
from cli_testing import AssertOneLineError, RunJson, RunMain
from script_modules import LoadScript

from drake_shapeservo.common.choices import ARC_FIT_LOSSES
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.perception.cloud_io import LoadPointCloud, SavePointCloud

_REPO = Path(__file__).resolve().parents[1]
_SAMPLE = _REPO / "examples" / "data" / "arc_cloud.npy"
_ROD_RADIUS = 0.005


def _AssertMatchesFit(result, fit, num_points):
    np.testing.assert_array_equal(result["y"], fit.y)
    assert result["radius"] == fit.radius
    np.testing.assert_array_equal(result["center"], fit.center)
    np.testing.assert_array_equal(result["normal"], fit.normal)
    assert result["residual_mean"] == fit.residual_mean
    assert result["residual_variance"] == fit.residual_variance
    assert result["rms_distance"] == fit.rms_distance
    assert result["iterations"] == fit.iterations
    assert result["num_inliers"] == int(np.count_nonzero(fit.inliers))
    assert result["num_points"] == num_points
    np.testing.assert_allclose(
        result["swept_angle_deg"], np.rad2deg(fit.swept_angle)
    )


def test_sample_cloud_is_small_and_reproducible():
    assert _SAMPLE.stat().st_size < 100_000
    module = LoadScript(_REPO / "examples" / "make_sample_cloud.py")
    points, y_true = module.MakeSampleCloud()
    committed = np.load(_SAMPLE)
    assert committed.dtype == np.float32
    np.testing.assert_array_equal(committed, points.astype(np.float32))
    assert committed.shape == (2000, 3)
    # The points are on the rod surface: mean distance to the true
    # centreline circle is the rod radius (5 mm), within the noise.
    r, p_C, n = y_true[0], y_true[1:4], y_true[4:]
    d = committed - p_C
    h = d @ n
    in_plane = np.linalg.norm(d - np.outer(h, n), axis=1)
    dist = np.hypot(in_plane - r, h)
    np.testing.assert_allclose(dist.mean(), _ROD_RADIUS, atol=5e-4)


def test_fit_json_matches_direct_fit(capsys):
    result = RunJson(capsys, ["fit", _SAMPLE, "--tube-radius", _ROD_RADIUS])
    points = LoadPointCloud(_SAMPLE)
    fit = FitArc(points, tube_radius=_ROD_RADIUS)
    _AssertMatchesFit(result, fit, len(points))
    assert result["file"] == str(_SAMPLE)
    assert result["tube_radius"] == _ROD_RADIUS
    assert result["loss"] == "linear"
    assert result["ransac"] is False
    assert result["normal_hint"] is None
    # The sample's ground truth (examples/make_sample_cloud.py): the
    # tube-corrected fit recovers r = 0.16 m to well under a millimetre.
    assert abs(result["radius"] - 0.16) < 1e-3


def test_fit_options_are_passed_through(capsys):
    argv = [
        "fit",
        _SAMPLE,
        "--tube-radius",
        _ROD_RADIUS,
        "--loss",
        "huber",
        "--ransac",
        "--seed",
        3,
        "--inlier-threshold",
        0.004,
        "--normal-hint",
        0,
        -1,
        0,
    ]
    result = RunJson(capsys, argv)
    points = LoadPointCloud(_SAMPLE)
    fit = FitArc(
        points,
        tube_radius=_ROD_RADIUS,
        loss="huber",
        ransac=True,
        seed=3,
        inlier_threshold=0.004,
        normal_hint=np.array([0.0, -1.0, 0.0]),
    )
    _AssertMatchesFit(result, fit, len(points))
    assert result["normal"][1] < 0  # the hint flipped the default sign
    assert result["loss"] == "huber"
    assert result["ransac"] is True
    assert result["seed"] == 3
    assert result["inlier_threshold"] == 0.004
    assert result["normal_hint"] == [0.0, -1.0, 0.0]


def test_fit_readable_output(capsys):
    rc, out, err = RunMain(capsys, ["fit", _SAMPLE])
    assert rc == 0 and err == ""
    fit = FitArc(LoadPointCloud(_SAMPLE))
    assert out.startswith(f"{_SAMPLE}: 2000 points\n")
    assert f"radius  r     {fit.radius:.5f} m" in out
    y_text = ", ".join(f"{v:+.5f}" for v in fit.y)
    assert f"y = [r, p_C, n] = [{y_text}]" in out
    assert f"rms distance  {1e3 * fit.rms_distance:.3f} mm" in out
    assert f"iterations    {fit.iterations}" in out
    assert "inliers       2000 of 2000" in out


@pytest.mark.parametrize("suffix", [".csv", ".ply", ".pcd"])
def test_fit_other_formats(capsys, tmp_path, suffix):
    points = LoadPointCloud(_SAMPLE)[::10]
    path = tmp_path / f"cloud{suffix}"
    SavePointCloud(path, points)
    result = RunJson(capsys, ["fit", path])
    _AssertMatchesFit(result, FitArc(points), len(points))


def test_fit_bad_files(capsys, tmp_path):
    missing = tmp_path / "missing.npy"
    AssertOneLineError(capsys, ["fit", missing], str(missing), "no such file")
    odd = tmp_path / "cloud.obj"
    odd.write_text("v 1 2 3\n")
    AssertOneLineError(capsys, ["fit", odd, "--json"], str(odd), "unknown")
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n4,5,x\n")
    AssertOneLineError(capsys, ["fit", bad], str(bad), "line 2")
    binary = tmp_path / "b.ply"
    binary.write_text(
        "ply\nformat binary_little_endian 1.0\nelement vertex 0\nend_header\n"
    )
    AssertOneLineError(capsys, ["fit", binary], str(binary), "not supported")


def test_fit_unfittable_clouds(capsys, tmp_path):
    line = tmp_path / "line.npy"
    SavePointCloud(line, np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]))
    AssertOneLineError(
        capsys, ["fit", line, "--json"], str(line), "cannot fit an arc"
    )
    two = tmp_path / "two.csv"
    SavePointCloud(two, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    AssertOneLineError(capsys, ["fit", two], str(two), "cannot fit an arc")


@pytest.mark.parametrize("loss", ARC_FIT_LOSSES)
def test_fit_accepts_every_loss_of_the_arc_fit(capsys, loss):
    # The --loss choices are the arc fit's own: each one reaches FitArc.
    result = RunJson(capsys, ["fit", _SAMPLE, "--loss", loss])
    assert result["loss"] == loss
    fit = FitArc(LoadPointCloud(_SAMPLE), loss=loss)
    np.testing.assert_array_equal(result["y"], fit.y)


def test_fit_usage_errors(capsys):
    rc, out, err = RunMain(capsys, ["fit", _SAMPLE, "--tube-radius", "-1"])
    assert rc == 2 and "--tube-radius" in err
    rc, out, err = RunMain(capsys, ["fit", _SAMPLE, "--loss", "l1"])
    assert rc == 2 and "invalid choice" in err
    rc, out, err = RunMain(capsys, ["fit", _SAMPLE, "--normal-hint", 0, 1])
    assert rc == 2 and "--normal-hint" in err
    rc, out, err = RunMain(
        capsys, ["fit", _SAMPLE, "--normal-hint", 0, "nan", 1]
    )
    assert rc == 2 and "finite" in err
    AssertOneLineError(
        capsys,
        ["fit", _SAMPLE, "--inlier-threshold", "0.01"],
        "--inlier-threshold needs --ransac",
    )
