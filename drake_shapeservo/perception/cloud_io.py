"""Reading and writing xyz point clouds from files.

Supported formats, chosen by the (case-insensitive) file extension:

- ``.npy``: a NumPy array of shape (N, 3), any real dtype (float32 is fine;
  it is converted to float64).
- ``.csv``, ``.txt``, ``.xyz``: one point per line, values separated by
  commas or by whitespace (decided from the first data line). An optional
  header line of column names is allowed; if it names columns ``x``, ``y``
  and ``z`` those are used, otherwise the first three columns are. Extra
  columns beyond xyz (colours, normals, intensities, as exported by
  CloudCompare or MeshLab) are allowed and ignored; every data line must
  have the same number of columns. Blank lines and lines starting with
  ``#`` or ``//`` are skipped.
- ``.ply``: ASCII PLY (``format ascii 1.0``) with a ``vertex`` element that
  has scalar ``x``, ``y`` and ``z`` properties; other vertex properties and
  other elements (faces, edges, in any order) are allowed and ignored.
  Binary PLY is not supported.
- ``.pcd``: ASCII PCD (``DATA ascii``, PCL format v0.7 or older) with
  ``x``, ``y`` and ``z`` among its FIELDS (COUNT is honoured). Binary and
  binary_compressed PCD are not supported.

All coordinates are returned as given in the file (metres by project
convention, frame as recorded). Non-finite coordinates are an error unless
``drop_non_finite=True`` (PCL writes NaN for invalid pixels of organised
clouds). Every problem raises PointCloudFileError naming the file.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from drake_shapeservo.common.errors import ShapeServoError

_TEXT_SUFFIXES = (".csv", ".txt", ".xyz")
SUPPORTED_SUFFIXES = (".npy", *_TEXT_SUFFIXES, ".ply", ".pcd")
"""File extensions LoadPointCloud and SavePointCloud understand."""

_PathLike = str | os.PathLike


class PointCloudFileError(ShapeServoError, ValueError):
    """Raised when a point-cloud file cannot be read or written.

    The message names the file and says what was wrong with it.
    """

    def __init__(self, path: _PathLike, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{os.fspath(path)}: {problem}")


def _Suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        shown = f"'{path.suffix}'" if path.suffix else "no extension"
        raise PointCloudFileError(
            path,
            f"unknown point-cloud file type ({shown}); use one of "
            f"{', '.join(SUPPORTED_SUFFIXES)}.",
        )
    return suffix


def LoadPointCloud(
    path: _PathLike, *, drop_non_finite: bool = False
) -> np.ndarray:
    """Loads the xyz points of a point-cloud file.

    Args:
        path: the file; its extension selects the format (see the module
            docstring).
        drop_non_finite: if True, points with a NaN or infinite coordinate
            are dropped instead of being an error.

    Returns:
        (N, 3) float64 array of points, N >= 1, all finite.

    Raises:
        PointCloudFileError: the file is missing or not a regular file, its
            extension is unknown, it is malformed (bad header, non-numeric
            value, inconsistent or too few columns, wrong point count), it is
            a binary PLY/PCD, or it holds no (finite) points.
    """
    path = Path(path)
    suffix = _Suffix(path)
    if not path.exists():
        raise PointCloudFileError(path, "no such file.")
    if not path.is_file():
        raise PointCloudFileError(path, "not a regular file.")
    try:
        if suffix == ".npy":
            points = _LoadNpy(path)
        else:
            try:
                with open(path, encoding="utf-8") as f:
                    lines = f.read().splitlines()
            except UnicodeDecodeError as e:
                # Binary PLY/PCD have a text header; report them precisely.
                if suffix in (".ply", ".pcd"):
                    _RaiseIfBinary(path, suffix)
                raise PointCloudFileError(
                    path, f"not a text file ({e.reason} at byte {e.start})."
                ) from e
            if suffix == ".ply":
                points = _ParsePly(path, lines)
            elif suffix == ".pcd":
                points = _ParsePcd(path, lines)
            else:
                points = _ParseXyzText(path, lines)
    except OSError as e:
        raise PointCloudFileError(path, f"cannot read: {e.strerror}.") from e

    finite = np.all(np.isfinite(points), axis=1)
    if not np.all(finite):
        if not drop_non_finite:
            first = int(np.flatnonzero(~finite)[0])
            raise PointCloudFileError(
                path,
                f"{int(np.count_nonzero(~finite))} of {len(points)} points "
                f"have NaN or infinite coordinates (first: point {first}); "
                "pass drop_non_finite=True to skip them.",
            )
        points = points[finite]
    if len(points) == 0:
        raise PointCloudFileError(
            path,
            "contains no points."
            if finite.size == 0
            else "contains no finite points.",
        )
    return np.ascontiguousarray(points, dtype=np.float64)


def _LoadNpy(path: Path) -> np.ndarray:
    try:
        data = np.load(path, allow_pickle=False)
    except ValueError as e:
        raise PointCloudFileError(path, f"not a plain .npy array ({e}).") from e
    if not isinstance(data, np.ndarray):
        data.close()
        raise PointCloudFileError(path, "is an .npz archive, not an .npy.")
    if not (
        np.issubdtype(data.dtype, np.floating)
        or np.issubdtype(data.dtype, np.integer)
    ):
        raise PointCloudFileError(
            path, f"array dtype {data.dtype} is not real-valued."
        )
    if data.ndim != 2 or data.shape[1] != 3:
        raise PointCloudFileError(
            path, f"array must have shape (N, 3), got {data.shape}."
        )
    return data.astype(np.float64)


_COMMENT_PREFIXES = ("#", "//")


def _SplitRow(line: str, comma: bool) -> list[str]:
    if comma:
        return [field.strip() for field in line.split(",")]
    return line.split()


def _ParseFloats(path: Path, fields: list[str], lineno: int) -> list[float]:
    try:
        return [float(field) for field in fields]
    except ValueError:
        bad = next(f for f in fields if not _IsFloat(f))
        raise PointCloudFileError(
            path, f"line {lineno}: non-numeric value {bad!r}."
        ) from None


def _IsFloat(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _ParseXyzText(path: Path, lines: list[str]) -> np.ndarray:
    rows = [
        (i + 1, line.strip())
        for i, line in enumerate(lines)
        if line.strip() and not line.strip().startswith(_COMMENT_PREFIXES)
    ]
    if not rows:
        raise PointCloudFileError(path, "contains no points.")
    comma = "," in rows[0][1]
    columns = (0, 1, 2)
    first_fields = _SplitRow(rows[0][1], comma)
    header_width = None
    if not any(_IsFloat(f) for f in first_fields):
        # A header line of column names. (A line mixing numbers and text is
        # a malformed data line, reported below, never skipped.)
        names = [f.strip().strip("\"'").lower() for f in first_fields]
        header_width = len(names)
        if all(axis in names for axis in "xyz"):
            columns = tuple(names.index(axis) for axis in "xyz")
        rows = rows[1:]
        if not rows:
            raise PointCloudFileError(
                path, "contains a header line but no points."
            )
        comma = comma or "," in rows[0][1]
    width = None
    points = np.empty((len(rows), 3))
    for k, (lineno, line) in enumerate(rows):
        fields = _SplitRow(line, comma)
        if width is None:
            width = len(fields)
            if width < 3 or max(columns) >= width:
                raise PointCloudFileError(
                    path,
                    f"line {lineno}: expected at least 3 columns (x y z), "
                    f"got {width}.",
                )
            if header_width is not None and header_width != width:
                raise PointCloudFileError(
                    path,
                    f"line {lineno}: {width} columns but the header line "
                    f"names {header_width}.",
                )
        elif len(fields) != width:
            raise PointCloudFileError(
                path,
                f"line {lineno}: expected {width} columns like the first "
                f"data line, got {len(fields)}.",
            )
        values = _ParseFloats(path, fields, lineno)
        points[k] = [values[c] for c in columns]
    return points


def _RaiseIfBinary(path: Path, suffix: str) -> None:
    """Raises the 'binary not supported' error if the header says so."""
    with open(path, "rb") as f:
        head = f.read(4096)
    text = head.decode("ascii", errors="replace")
    if suffix == ".ply":
        match = re.search(r"^format\s+(\S+)", text, re.MULTILINE)
        if match and match.group(1) != "ascii":
            raise PointCloudFileError(path, _BinaryPlyProblem(match.group(1)))
    else:
        match = re.search(r"^DATA\s+(\S+)", text, re.MULTILINE)
        if match and match.group(1).lower() != "ascii":
            raise PointCloudFileError(path, _BinaryPcdProblem(match.group(1)))


def _BinaryPlyProblem(fmt: str) -> str:
    return (
        f"PLY format '{fmt}' is not supported, only 'ascii'; convert the "
        "file to ASCII PLY (e.g. with MeshLab or Open3D) or to .npy."
    )


def _BinaryPcdProblem(fmt: str) -> str:
    return (
        f"PCD 'DATA {fmt}' is not supported, only 'DATA ascii'; convert "
        "the file (e.g. pcl_convert_pcd_ascii_binary) or save it as .npy."
    )


def _ParsePly(path: Path, lines: list[str]) -> np.ndarray:
    elements, end_header = _ParsePlyHeader(path, lines)
    count, names, start = _PlyVertexElement(path, elements)
    body = [(i + 1, line) for i, line in enumerate(lines) if i > end_header]
    body = [(n, line) for n, line in body if line.strip()]
    rows = body[start : start + count]
    if len(rows) < count:
        raise PointCloudFileError(
            path,
            f"PLY header declares {count} vertices but the file has only "
            f"{len(rows)} vertex lines.",
        )
    columns = [names.index(axis) for axis in "xyz"]
    return _XyzRows(path, rows, columns, len(names), "vertex properties")


def _ParsePlyHeader(path: Path, lines: list[str]) -> tuple[list, int]:
    """The elements ``[name, count, [(property, is_list), ...]]`` of an
    ASCII PLY header and the index of its ``end_header`` line."""
    if not lines or lines[0].strip() != "ply":
        raise PointCloudFileError(
            path, "not a PLY file (first line must be 'ply')."
        )
    elements: list[list] = []
    fmt = None
    for i, raw in enumerate(lines[1:], start=1):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        keyword = words[0]
        if keyword == "end_header":
            if fmt is None:
                raise PointCloudFileError(
                    path, "PLY header has no 'format' line."
                )
            return elements, i
        if keyword == "format":
            if len(words) < 2:
                raise PointCloudFileError(
                    path, f"line {i + 1}: malformed 'format' line."
                )
            fmt = words[1]
            if fmt != "ascii":
                raise PointCloudFileError(path, _BinaryPlyProblem(fmt))
        elif keyword == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise PointCloudFileError(
                    path,
                    f"line {i + 1}: malformed element line {raw.strip()!r}.",
                )
            elements.append([words[1], int(words[2]), []])
        elif keyword == "property":
            elements[-1][2].append(_PlyProperty(path, elements, i, raw))
        else:
            raise PointCloudFileError(
                path, f"line {i + 1}: unknown PLY header keyword {keyword!r}."
            )
    raise PointCloudFileError(path, "PLY header has no 'end_header'.")


def _PlyProperty(path: Path, elements: list, i: int, raw: str):
    """``(name, is_list)`` of the PLY property line ``raw`` (line i)."""
    words = raw.split()
    if not elements:
        raise PointCloudFileError(
            path, f"line {i + 1}: property before any element."
        )
    is_list = len(words) >= 2 and words[1] == "list"
    if (is_list and len(words) != 5) or (not is_list and len(words) != 3):
        raise PointCloudFileError(
            path,
            f"line {i + 1}: malformed property line {raw.strip()!r}.",
        )
    return words[-1], is_list


def _PlyVertexElement(path: Path, elements: list) -> tuple[int, list, int]:
    """The vertex element's count, property names and first body row."""
    start = 0
    vertex = None
    for name, count, props in elements:
        if name == "vertex":
            vertex = (count, props, start)
            break
        start += count
    if vertex is None:
        raise PointCloudFileError(path, "PLY file has no 'vertex' element.")
    count, props, start = vertex
    names = [p for p, _ in props]
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise PointCloudFileError(
            path,
            f"PLY vertex element lacks {', '.join(missing)} "
            f"(has properties {', '.join(names) or 'none'}).",
        )
    if any(is_list for _, is_list in props):
        raise PointCloudFileError(
            path, "PLY vertex element with list properties is not supported."
        )
    if count == 0:
        raise PointCloudFileError(path, "contains no points.")
    return count, names, start


def _XyzRows(
    path: Path, rows: list, columns: list[int], width: int, what: str
) -> np.ndarray:
    """The (N, 3) points of the data rows ``(line number, text)``: each
    row has ``width`` numbers (``what`` names them in the error), x, y, z
    at ``columns``."""
    points = np.empty((len(rows), 3))
    for k, (lineno, line) in enumerate(rows):
        fields = line.split()
        if len(fields) != width:
            raise PointCloudFileError(
                path,
                f"line {lineno}: expected {width} {what}, got {len(fields)}.",
            )
        values = _ParseFloats(path, fields, lineno)
        points[k] = [values[c] for c in columns]
    return points


_PCD_KEYS = (
    "VERSION",
    "FIELDS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "VIEWPOINT",
    "POINTS",
    "DATA",
)


def _ParsePcd(path: Path, lines: list[str]) -> np.ndarray:
    header, data_line = _ParsePcdHeader(path, lines)
    fields = header["FIELDS"]
    counts = _PcdCounts(path, header)
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise PointCloudFileError(
            path,
            f"PCD FIELDS lack {', '.join(missing)} (has {' '.join(fields)}).",
        )
    offsets = np.concatenate([[0], np.cumsum(counts)])
    columns = [int(offsets[fields.index(axis)]) for axis in "xyz"]
    expected = None
    if "POINTS" in header:
        try:
            (expected,) = [int(v) for v in header["POINTS"]]
        except ValueError:
            raise PointCloudFileError(
                path,
                f"PCD POINTS must be one integer, got {header['POINTS']}.",
            ) from None
    rows = [
        (i + 1, line)
        for i, line in enumerate(lines)
        if i > data_line and line.strip()
    ]
    if expected is not None and len(rows) != expected:
        raise PointCloudFileError(
            path,
            f"PCD header declares POINTS {expected} but the file has "
            f"{len(rows)} data lines.",
        )
    if not rows:
        raise PointCloudFileError(path, "contains no points.")
    what = f"values for FIELDS {' '.join(fields)}"
    return _XyzRows(path, rows, columns, int(offsets[-1]), what)


def _ParsePcdHeader(path: Path, lines: list[str]) -> tuple[dict, int]:
    """The entries of an ASCII PCD header (with FIELDS) and the index of
    its DATA line."""
    header: dict[str, list[str]] = {}
    data_line = None
    for i, raw in enumerate(lines):
        words = raw.split()
        if not words or words[0].startswith("#"):
            continue
        key = words[0].upper()
        if key not in _PCD_KEYS:
            raise PointCloudFileError(
                path,
                f"line {i + 1}: unknown PCD header entry {words[0]!r} "
                "(is this a PCD file?).",
            )
        header[key] = words[1:]
        if key == "DATA":
            data_line = i
            break
    if data_line is None:
        raise PointCloudFileError(path, "PCD header has no DATA line.")
    data = header["DATA"]
    if not data or data[0].lower() != "ascii":
        raise PointCloudFileError(
            path, _BinaryPcdProblem(data[0] if data else "")
        )
    fields = header.get("FIELDS")
    if not fields:
        raise PointCloudFileError(path, "PCD header has no FIELDS.")
    return header, data_line


def _PcdCounts(path: Path, header: dict) -> list[int]:
    """The number of values of each PCD field (COUNT, default 1 each)."""
    fields = header["FIELDS"]
    counts_text = header.get("COUNT", ["1"] * len(fields))
    try:
        counts = [int(c) for c in counts_text]
    except ValueError:
        raise PointCloudFileError(
            path, f"PCD COUNT entries must be integers, got {counts_text}."
        ) from None
    if len(counts) != len(fields) or any(c < 1 for c in counts):
        raise PointCloudFileError(
            path,
            f"PCD COUNT has {len(counts)} entries for {len(fields)} FIELDS.",
        )
    return counts


def SavePointCloud(path: _PathLike, points: np.ndarray) -> None:
    """Writes points to a file that LoadPointCloud reads back exactly.

    The format follows the extension: ``.npy`` (float64 array), ``.csv``
    (header ``x,y,z``, comma separated), ``.txt``/``.xyz`` (space separated,
    no header), ``.ply`` (ASCII, double x y z) or ``.pcd`` (ASCII v0.7,
    FIELDS x y z, 8-byte floats). Text formats print 17 significant digits,
    so a round trip is bit-exact.

    Args:
        path: the file to write (overwritten if it exists).
        points: (N, 3) finite coordinates, N >= 1.

    Raises:
        PointCloudFileError: unknown extension, points not (N, 3), empty or
            non-finite, or the file cannot be written.
    """
    path = Path(path)
    suffix = _Suffix(path)
    try:
        points = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PointCloudFileError(
            path, f"cannot save: points are not numeric ({e})."
        ) from e
    if points.ndim != 2 or points.shape[1] != 3:
        raise PointCloudFileError(
            path, f"cannot save: points must be (N, 3), got {points.shape}."
        )
    if len(points) == 0:
        raise PointCloudFileError(path, "cannot save: no points.")
    if not np.all(np.isfinite(points)):
        raise PointCloudFileError(
            path, "cannot save: points contain NaN or infinite values."
        )
    n = len(points)
    try:
        if suffix == ".npy":
            with open(path, "wb") as f:
                np.save(f, points, allow_pickle=False)
            return
        body = "\n".join(
            (
                ",".join(f"{v:.17g}" for v in row)
                if suffix == ".csv"
                else " ".join(f"{v:.17g}" for v in row)
            )
            for row in points
        )
        if suffix == ".csv":
            header = "x,y,z\n"
        elif suffix == ".ply":
            header = (
                "ply\nformat ascii 1.0\ncomment written by drake_shapeservo\n"
                f"element vertex {n}\nproperty double x\nproperty double y\n"
                "property double z\nend_header\n"
            )
        elif suffix == ".pcd":
            header = (
                "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
                "FIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
                f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
                f"POINTS {n}\nDATA ascii\n"
            )
        else:
            header = ""
        with open(path, "w", encoding="utf-8") as f:
            f.write(header + body + "\n")
    except OSError as e:
        raise PointCloudFileError(path, f"cannot write: {e.strerror}.") from e
