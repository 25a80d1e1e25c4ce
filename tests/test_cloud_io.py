import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from drake_shapeservo.perception.cloud_io import (
    SUPPORTED_SUFFIXES,
    LoadPointCloud,
    PointCloudFileError,
    SavePointCloud,
)


def _Points(n=50, seed=0):
    rng = np.random.default_rng(seed)
    # Values with full double precision, to catch any lossy formatting.
    return rng.normal(size=(n, 3)) * np.array([0.1, 1e-4, 3e3])


@pytest.mark.parametrize("suffix", SUPPORTED_SUFFIXES)
def test_round_trip_is_exact(tmp_path, suffix):
    points = _Points()
    path = tmp_path / f"cloud{suffix}"
    SavePointCloud(path, points)
    dut = LoadPointCloud(path)
    assert dut.dtype == np.float64
    assert dut.shape == (50, 3)
    np.testing.assert_array_equal(dut, points)
    # The path may be given as a str, and the extension in upper case.
    upper = tmp_path / f"CLOUD{suffix.upper()}"
    SavePointCloud(str(upper), points)
    np.testing.assert_array_equal(LoadPointCloud(str(upper)), points)


@settings(max_examples=25, deadline=None)
@given(
    points=arrays(
        np.float64,
        st.tuples(st.integers(1, 5), st.just(3)),
        elements=st.floats(allow_nan=False, allow_infinity=False),
    ),
    suffix=st.sampled_from(SUPPORTED_SUFFIXES),
)
def test_round_trip_property(tmp_path_factory, points, suffix):
    path = tmp_path_factory.mktemp("rt") / f"c{suffix}"
    SavePointCloud(path, points)
    np.testing.assert_array_equal(LoadPointCloud(path), points)


def test_npy_float32_is_converted(tmp_path):
    points = _Points().astype(np.float32)
    path = tmp_path / "f32.npy"
    np.save(path, points)
    dut = LoadPointCloud(path)
    assert dut.dtype == np.float64
    np.testing.assert_array_equal(dut, points.astype(np.float64))


def test_csv_with_header_names_and_extra_columns(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text(
        "# exported by a scanner\n"
        "intensity, Z, x ,y\n"
        "7, 3.0, 1.0, 2.0\n"
        "\n"
        "8, 6.0, 4.0, 5.0\n"
    )
    np.testing.assert_array_equal(
        LoadPointCloud(path), [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    )


def test_text_whitespace_extra_columns_and_unnamed_header(tmp_path):
    path = tmp_path / "c.txt"
    # CloudCompare-style xyz + rgb, with a '//' header of other names.
    path.write_text(
        "//a b c r g b\n1 2 3 255 0 0\n\t4   5 6 0 255 0\n7 8 9 0 0 255\n"
    )
    np.testing.assert_array_equal(
        LoadPointCloud(path), [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    )
    path = tmp_path / "h.txt"
    path.write_text("u v w\n1 2 3\n")
    np.testing.assert_array_equal(LoadPointCloud(path), [[1, 2, 3]])


def test_ply_with_extra_properties_and_faces_first(tmp_path):
    path = tmp_path / "c.ply"
    path.write_text(
        "ply\n"
        "format ascii 1.0\n"
        "comment from a mesh tool\n"
        "obj_info nothing\n"
        "element face 2\n"
        "property list uchar int vertex_indices\n"
        "element vertex 3\n"
        "property float nx\n"
        "property float z\n"
        "property float y\n"
        "property float x\n"
        "property uchar red\n"
        "end_header\n"
        "3 0 1 2\n"
        "4 0 1 2 0\n"
        "0.5 3 2 1 255\n"
        "0.5 6 5 4 255\n"
        "0.5 9 8 7 255\n"
    )
    np.testing.assert_array_equal(
        LoadPointCloud(path), [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    )


def test_pcd_with_rgb_and_count(tmp_path):
    path = tmp_path / "c.pcd"
    path.write_text(
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        "FIELDS normal x y z rgb\n"
        "SIZE 4 4 4 4 4\n"
        "TYPE F F F F U\n"
        "COUNT 3 1 1 1 1\n"
        "WIDTH 2\n"
        "HEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        "POINTS 2\n"
        "DATA ascii\n"
        "0 0 1 1 2 3 4278190080\n"
        "0 0 1 4 5 6 4278190080\n"
    )
    np.testing.assert_array_equal(LoadPointCloud(path), [[1, 2, 3], [4, 5, 6]])


def test_non_finite_points(tmp_path):
    path = tmp_path / "nan.pcd"
    path.write_text(
        "FIELDS x y z\nCOUNT 1 1 1\nPOINTS 3\nDATA ascii\n"
        "1 2 3\nnan nan nan\n4 5 6\n"
    )
    with pytest.raises(
        PointCloudFileError,
        match=r"nan\.pcd: 1 of 3 points have NaN.*point 1.*drop_non_finite",
    ):
        LoadPointCloud(path)
    dut = LoadPointCloud(path, drop_non_finite=True)
    np.testing.assert_array_equal(dut, [[1, 2, 3], [4, 5, 6]])
    only_nan = tmp_path / "allnan.csv"
    only_nan.write_text("nan,1,2\ninf,3,4\n")
    with pytest.raises(PointCloudFileError, match="no finite points"):
        LoadPointCloud(only_nan, drop_non_finite=True)


def _Write(tmp_path, name, content):
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


_PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex 2\n"
_PLY_XYZ = "property float x\nproperty float y\nproperty float z\n"


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("a.csv", "", "contains no points"),
        ("a.csv", "# only a comment\n\n", "contains no points"),
        ("a.csv", "x,y,z\n", "header line but no points"),
        ("a.csv", "1,2\n3,4\n", r"line 1: expected at least 3 columns.*2"),
        ("a.csv", "1,2,3\n4,5\n", r"line 2: expected 3 columns.*got 2"),
        ("a.csv", "1,2,3\n4,5,six\n", r"line 2: non-numeric value 'six'"),
        ("a.csv", "1,2,abc\n4,5,6\n", r"line 1: non-numeric value 'abc'"),
        ("a.txt", "x y z\n1 2 3 4\n", r"4 columns but the header.*3"),
        ("a.txt", b"\xff\xfe\x00\x01garbage", "not a text file"),
        ("a.ply", "plyx\n", "not a PLY file"),
        ("a.ply", _PLY_HEAD + _PLY_XYZ, "no 'end_header'"),
        ("a.ply", "ply\nelement vertex 1\nend_header\n", "no 'format'"),
        (
            "a.ply",
            _PLY_HEAD + "property float x\nproperty float y\nend_header\n",
            r"lacks z \(has properties x, y\)",
        ),
        (
            "a.ply",
            "ply\nformat ascii 1.0\nelement face 1\n"
            "property list uchar int vertex_indices\nend_header\n3 0 1 2\n",
            "no 'vertex' element",
        ),
        (
            "a.ply",
            _PLY_HEAD + _PLY_XYZ + "end_header\n1 2 3\n",
            "declares 2 vertices but the file has only 1",
        ),
        (
            "a.ply",
            _PLY_HEAD + _PLY_XYZ + "end_header\n1 2 3\n4 5\n",
            r"line 9: expected 3 vertex properties, got 2",
        ),
        (
            "a.ply",
            "ply\nformat ascii 1.0\nelement vertex 0\n"
            + _PLY_XYZ
            + "end_header\n",
            "contains no points",
        ),
        ("a.ply", "ply\nformat ascii 1.0\nbogus\n", "unknown PLY header"),
        (
            "a.ply",
            "ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
            + _PLY_XYZ
            + "end_header\n",
            r"PLY format 'binary_little_endian' is not supported.*ASCII",
        ),
        (
            "a.ply",
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\n"
            b"property float x\nproperty float y\nproperty float z\n"
            b"end_header\n\xff\xfe\x80\x81\x90\x91\xa0\xa1\xb0\xb1\xc0\xc1",
            r"PLY format 'binary_big_endian' is not supported",
        ),
        (
            "a.pcd",
            "VERSION 0.7\nFIELDS x y z\nPOINTS 1\nDATA binary\n",
            r"PCD 'DATA binary' is not supported",
        ),
        (
            "a.pcd",
            b"VERSION 0.7\nFIELDS x y z\nPOINTS 1\nDATA binary_compressed\n"
            b"\xff\xfe\x80\x81\x90\x91\xa0\xa1",
            r"PCD 'DATA binary_compressed' is not supported",
        ),
        ("a.pcd", "VERSION 0.7\nFIELDS x y z\n", "no DATA line"),
        ("a.pcd", "hello world\n", "unknown PCD header entry 'hello'"),
        ("a.pcd", "FIELDS x y\nDATA ascii\n1 2\n", r"FIELDS lack z"),
        ("a.pcd", "DATA ascii\n1 2 3\n", "no FIELDS"),
        (
            "a.pcd",
            "FIELDS x y z\nCOUNT 1 1\nDATA ascii\n1 2 3\n",
            "COUNT has 2 entries for 3 FIELDS",
        ),
        (
            "a.pcd",
            "FIELDS x y z\nPOINTS 2\nDATA ascii\n1 2 3\n",
            "declares POINTS 2 but the file has 1",
        ),
        (
            "a.pcd",
            "FIELDS x y z\nDATA ascii\n1 2 3\n1 2\n",
            r"line 4: expected 3 values for FIELDS x y z, got 2",
        ),
        ("a.pcd", "FIELDS x y z\nPOINTS 0\nDATA ascii\n", "no points"),
        ("a.npy", b"not numpy at all", r"not a plain \.npy"),
    ],
)
def test_malformed_files(tmp_path, name, content, match):
    path = _Write(tmp_path, name, content)
    with pytest.raises(PointCloudFileError, match=match) as info:
        LoadPointCloud(path)
    # Every message names the file.
    assert str(info.value).startswith(str(path) + ": ")
    assert info.value.path == path


@pytest.mark.parametrize(
    "array, match",
    [
        (np.zeros((4, 2)), r"shape \(N, 3\), got \(4, 2\)"),
        (np.zeros(3), r"shape \(N, 3\), got \(3,\)"),
        (np.zeros((2, 3, 1)), r"got \(2, 3, 1\)"),
        (np.zeros((0, 3)), "contains no points"),
        (np.zeros((2, 3), dtype=complex), "not real-valued"),
        (np.array([["a", "b", "c"]]), "not real-valued"),
    ],
)
def test_bad_npy_arrays(tmp_path, array, match):
    path = tmp_path / "bad.npy"
    np.save(path, array)
    with pytest.raises(PointCloudFileError, match=match):
        LoadPointCloud(path)


def test_npz_under_npy_name(tmp_path):
    path = tmp_path / "z.npy"
    with open(path, "wb") as f:
        np.savez(f, points=np.zeros((2, 3)))
    with pytest.raises(PointCloudFileError, match="npz archive"):
        LoadPointCloud(path)


def test_missing_file_directory_and_unknown_extension(tmp_path):
    with pytest.raises(PointCloudFileError, match=r"nope\.npy: no such file"):
        LoadPointCloud(tmp_path / "nope.npy")
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    with pytest.raises(PointCloudFileError, match="not a regular file"):
        LoadPointCloud(folder)
    odd = _Write(tmp_path, "cloud.obj", "v 1 2 3\n")
    with pytest.raises(
        PointCloudFileError, match=r"unknown point-cloud file type \('\.obj'\)"
    ):
        LoadPointCloud(odd)
    with pytest.raises(PointCloudFileError, match="no extension"):
        LoadPointCloud(_Write(tmp_path, "cloud", "1 2 3\n"))
    assert issubclass(PointCloudFileError, ValueError)


def test_save_errors(tmp_path):
    good = np.zeros((2, 3))
    with pytest.raises(PointCloudFileError, match="unknown point-cloud"):
        SavePointCloud(tmp_path / "a.las", good)
    with pytest.raises(PointCloudFileError, match=r"\(N, 3\), got \(3, 2\)"):
        SavePointCloud(tmp_path / "a.csv", np.zeros((3, 2)))
    with pytest.raises(PointCloudFileError, match="no points"):
        SavePointCloud(tmp_path / "a.csv", np.zeros((0, 3)))
    with pytest.raises(PointCloudFileError, match="NaN or infinite"):
        SavePointCloud(tmp_path / "a.ply", [[0.0, np.nan, 0.0]])
    with pytest.raises(PointCloudFileError, match="not numeric"):
        SavePointCloud(tmp_path / "a.ply", [["a", "b", "c"]])
    with pytest.raises(PointCloudFileError, match="cannot write"):
        SavePointCloud(tmp_path / "missing_dir" / "a.pcd", good)
    assert not (tmp_path / "a.csv").exists()
