"""Centreline targets beyond the taught one: a file of points, a sequence.

The centreline feature servoes M points on the rod's axis at arc lengths
``s_k = k L / M``, k = 1..M, from the clamp F (docs/design.md 2.5). A
target is M such points in W. Besides a taught rest shape (measured at a
pose by ``targets.centreline``), it can be

- **a file** (``target.kind: centreline_file``):
  :func:`LoadCentrelinePoints` reads N x 3 points in W (m) from a CSV or
  YAML file and :func:`CentrelineTargetFromPoints` checks them against the
  rod (the first point near F, the length near L: a target the rod cannot
  take is refused with what to do) and resamples the polyline by arc
  length to the M points (:func:`ResampleCentreline`);
- **a sequence** (``target.kind: sequence``): :func:`ResolveCentrelineSequence`
  resolves each shape (taught, through the caller's measurement, or a
  file) to (S, M, 3); ``targets.centreline_sequence``'s
  CentrelineTargetSequence steps through them in the loop.

All errors a user can cause are TargetError (``targets.shapes``).
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load

from drake_shapeservo.scenario import Scenario
from drake_shapeservo.scenario.target import CentrelineShape
from drake_shapeservo.targets.shapes import TargetError

MIN_FILE_POINTS = 2
"""Fewest points a centreline file may hold (a straight rod needs two)."""

_FILE_FORMAT = (
    "N >= 2 points x, y, z in W (m), one per line (CSV, a header line and "
    "'#' comments allowed) or a YAML list of [x, y, z] (or 'points:' "
    "holding one), ordered from the clamp F to the grasp"
)


def _ReadCsv(path: Path) -> list:
    rows = []
    with path.open(newline="") as f:
        lines = [
            ln for ln in f if ln.strip() and not ln.lstrip().startswith("#")
        ]
    for i, row in enumerate(csv.reader(lines)):
        cells = [c.strip() for c in row if c.strip()]
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            if i == 0 and rows == []:
                continue  # a header line
            raise TargetError(
                f"centreline file '{path}': line {i + 1} ({','.join(row)}) "
                f"is not three numbers; the file must hold {_FILE_FORMAT}."
            ) from None
    return rows


def _ReadYaml(path: Path) -> list:
    try:
        data = yaml_load(filename=str(path))
    except Exception as e:  # pydrake's parser raises RuntimeError et al.
        raise TargetError(
            f"centreline file '{path}' is not valid YAML ({e}); it must hold "
            f"{_FILE_FORMAT}."
        ) from e
    if isinstance(data, dict):
        if set(data) != {"points"}:
            raise TargetError(
                f"centreline file '{path}': a YAML mapping must have the one "
                f"key 'points'; got {sorted(data)}. It must hold "
                f"{_FILE_FORMAT}."
            )
        data = data["points"]
    if not isinstance(data, list):
        raise TargetError(
            f"centreline file '{path}' holds {type(data).__name__}, not a "
            f"list of points; it must hold {_FILE_FORMAT}."
        )
    return data


def LoadCentrelinePoints(path: str | Path) -> np.ndarray:
    """The points of a centreline file, (N, 3) in W, m, as ordered there.

    ``.csv`` (or ``.txt``) files are read as CSV, ``.yaml``/``.yml`` as
    YAML (see TargetConfig's ``centreline_file``).

    Raises:
      TargetError: the file is missing or unreadable, of another type, not
        N x 3 numbers, has a non-finite value, or fewer than
        MIN_FILE_POINTS points; the message says what the file must hold.
    """
    path = Path(path)
    if not path.is_file():
        raise TargetError(
            f"centreline file '{path}' does not exist (relative paths are "
            f"taken from the current directory, {Path.cwd()}); give the path "
            f"of a file of {_FILE_FORMAT}."
        )
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        rows = _ReadCsv(path)
    elif suffix in (".yaml", ".yml"):
        rows = _ReadYaml(path)
    else:
        raise TargetError(
            f"centreline file '{path}': unknown type '{suffix}'; use .csv "
            f"or .yaml holding {_FILE_FORMAT}."
        )
    try:
        points = np.asarray(rows, dtype=float)
    except (TypeError, ValueError) as e:
        raise TargetError(
            f"centreline file '{path}' is not N x 3 numbers ({e}); it must "
            f"hold {_FILE_FORMAT}."
        ) from e
    if points.ndim != 2 or points.shape[1] != 3:
        raise TargetError(
            f"centreline file '{path}' holds {points.shape} values, not N x "
            f"3; it must hold {_FILE_FORMAT}."
        )
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(points), axis=1))[0])
        raise TargetError(
            f"centreline file '{path}': point {bad + 1} "
            f"{points[bad].tolist()} is not finite; give finite coordinates "
            "in m."
        )
    if points.shape[0] < MIN_FILE_POINTS:
        raise TargetError(
            f"centreline file '{path}' holds {points.shape[0]} point(s); a "
            f"centreline needs at least {MIN_FILE_POINTS} (from the clamp F "
            "to the grasp)."
        )
    return points


def PolylineLength(points: np.ndarray) -> float:
    """The length of the polyline through ``points`` (N, 3), m."""
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def ResampleCentreline(points: np.ndarray, num_points: int) -> np.ndarray:
    """The polyline's points at the fractions k / M of its length, k = 1..M
    (the first point, at 0, is left out as F is; the last is its end).

    Args:
      points: (N, 3) ordered points, N >= 2, m.
      num_points: M >= 1.

    Returns:
      (M, 3), m.
    """
    points = np.asarray(points, dtype=float)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    # Repeated points add nothing to the curve and would make the arc
    # length non-increasing.
    keep = np.concatenate([[True], steps > 0])
    points, steps = points[keep], steps[steps > 0]
    if points.shape[0] < 2:
        raise TargetError(
            "the centreline's points all coincide: it has no length."
        )
    s = np.concatenate([[0.0], np.cumsum(steps)])
    at = s[-1] * np.arange(1, num_points + 1) / num_points
    return np.column_stack([np.interp(at, s, points[:, i]) for i in range(3)])


def CentrelineTargetFromPoints(
    points: np.ndarray,
    *,
    p_WF: np.ndarray,
    rod_length: float,
    num_points: int,
    clamp_tolerance: float,
    length_tolerance: float,
    where: str = "the target's points",
) -> np.ndarray:
    """Checks N ordered points against the rod and resamples them to M.

    Args:
      points: (N, 3) in W from the clamp to the grasp, m.
      p_WF: the clamp F in W, m.
      rod_length: L, m.
      num_points: M.
      clamp_tolerance: the largest distance of the first point from F, m.
      length_tolerance: the largest |length - L| / L of the polyline.
      where: what the points are (for the messages).

    Returns:
      (M, 3) the target points at s_k = k l / M of the polyline's length l.

    Raises:
      TargetError: the first point is not near F (the points may be
        reversed, or in another frame), or the length is not the rod's.
    """
    points = np.asarray(points, dtype=float)
    p_WF = np.asarray(p_WF, dtype=float).reshape(3)
    start = float(np.linalg.norm(points[0] - p_WF))
    if start > clamp_tolerance:
        end = float(np.linalg.norm(points[-1] - p_WF))
        hint = (
            " The last point is near F: list the points from the clamp to "
            "the grasp (reverse them)."
            if end <= clamp_tolerance
            else " Give the points in the world frame W (m), the first at "
            "the clamp."
        )
        raise TargetError(
            f"{where} start {start * 1e3:.1f} mm from the clamp F = "
            f"{np.round(p_WF, 4).tolist()} m, more than "
            f"target.clamp_tolerance ({clamp_tolerance * 1e3:g} mm).{hint}"
        )
    length = PolylineLength(points)
    if abs(length - rod_length) > length_tolerance * rod_length:
        raise TargetError(
            f"{where} are {length:.4f} m long, the rod {rod_length:.4f} m "
            f"({100 * (length / rod_length - 1):+.1f} %, more than "
            f"target.length_tolerance {100 * length_tolerance:g} %): the "
            "rod is inextensible and cannot take that shape. Give a curve "
            "of the rod's length (points dense enough that the polyline's "
            "length is the curve's), or raise target.length_tolerance."
        )
    return ResampleCentreline(points, num_points)


def CentrelineTargetFromFile(
    scenario: Scenario, path: str | Path, num_points: int
) -> np.ndarray:
    """A centreline file's target: (M, 3) points in W, m, checked with the
    scenario's target.clamp_tolerance and target.length_tolerance.

    Raises:
      TargetError: see LoadCentrelinePoints and CentrelineTargetFromPoints.
    """
    target = scenario.target
    return CentrelineTargetFromPoints(
        LoadCentrelinePoints(path),
        p_WF=scenario.X_WF.GetDeterministicValue().translation(),
        rod_length=scenario.rod.length,
        num_points=num_points,
        clamp_tolerance=target.clamp_tolerance,
        length_tolerance=target.length_tolerance,
        where=f"scenario '{scenario.name}': the points of '{path}'",
    )


def ResolveCentrelineSequence(
    scenario: Scenario,
    num_points: int,
    *,
    measure_taught: Callable[[CentrelineShape], np.ndarray] | None = None,
) -> np.ndarray:
    """The shapes of a ``sequence`` target, (S, M, 3) in W, m, in order.

    Args:
      scenario: with ``target.kind: sequence``.
      num_points: M.
      measure_taught: returns the (M, 3) (or 3M) target points of a taught
        shape (``q_taught`` or ``X_WG`` given), e.g. targets.centreline's
        measurement of the rest shape there; needed only if the sequence
        has one.

    Raises:
      TargetError: the target is not a sequence, a file is refused, or a
        taught shape cannot be measured (no measure_taught, or a result
        that is not M finite points).
    """
    target = scenario.target
    if target.kind != "sequence" or not target.sequence:
        raise TargetError(
            f"scenario '{scenario.name}': target.kind is '{target.kind}' "
            f"with {len(target.sequence)} shapes; a sequence target needs "
            "kind 'sequence' and a list of shapes in target.sequence."
        )
    shapes = []
    for i, shape in enumerate(target.sequence):
        if shape.centreline_file:
            shapes.append(
                CentrelineTargetFromFile(
                    scenario, shape.centreline_file, num_points
                )
            )
            continue
        if measure_taught is None:
            raise TargetError(
                f"scenario '{scenario.name}': target.sequence[{i}] is "
                "taught, and no measurement of a taught shape was given "
                "(measure_taught)."
            )
        points = np.asarray(measure_taught(shape), dtype=float)
        if points.size != 3 * num_points or not np.all(np.isfinite(points)):
            raise TargetError(
                f"scenario '{scenario.name}': target.sequence[{i}]'s taught "
                f"shape came back as {points.shape} values; it needs "
                f"{num_points} finite points."
            )
        shapes.append(points.reshape(num_points, 3))
    return np.stack(shapes)
