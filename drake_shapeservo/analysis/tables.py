"""Results as text: strict JSON and markdown or plain-text tables.

:func:`MetricsToJson` writes any metrics dict (numpy values, NaN,
dataclasses) as strict JSON; :func:`FormatTable` writes rows as the paper's
tables.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

from drake_shapeservo.analysis.inputs import AnalysisInputError


def _JsonReady(value):
    if isinstance(value, Mapping):
        return {str(k): _JsonReady(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_JsonReady(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_JsonReady(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _JsonReady(dataclasses.asdict(value))
    raise AnalysisInputError(
        f"Cannot write {type(value).__name__} to JSON; convert it to a "
        "number, string, list or dict first."
    )


def MetricsToJson(metrics: Mapping, *, indent: int | None = 2) -> str:
    """Serialises a metrics dict to strict JSON.

    NaN and +-inf become null, numpy scalars and arrays become Python
    numbers and lists, dataclasses become dicts. The output is strict JSON
    (``allow_nan=False``), readable by any parser.

    Raises:
        AnalysisInputError: a value has a type JSON cannot hold.
    """
    return json.dumps(
        _JsonReady(metrics), indent=indent, allow_nan=False, sort_keys=False
    )


def FormatTable(
    rows: Sequence[Sequence],
    *,
    headers: Sequence[str],
    markdown: bool = True,
    float_format: str = ".4g",
) -> str:
    """Formats a table (e.g. the paper's Table 1) as markdown or plain text.

    Args:
        rows: sequence of rows, each with ``len(headers)`` cells; floats are
            written with ``float_format``, None/NaN as "-", anything else
            with str().
        headers: column headers.
        markdown: True for a GitHub markdown table, False for aligned
            plain text.
        float_format: format spec for float cells.

    Returns:
        The table as text, one line per row, no trailing newline.

    Raises:
        AnalysisInputError: a row has the wrong number of cells.
    """
    headers = [str(h) for h in headers]
    cells = []
    for i, row in enumerate(rows):
        row = list(row)
        if len(row) != len(headers):
            raise AnalysisInputError(
                f"Row {i} has {len(row)} cells but there are "
                f"{len(headers)} headers."
            )
        cells.append([_FormatCell(v, float_format) for v in row])
    widths = [
        max([len(headers[j])] + [len(r[j]) for r in cells])
        for j in range(len(headers))
    ]

    def Line(values):
        padded = [v.ljust(w) for v, w in zip(values, widths, strict=True)]
        if markdown:
            return "| " + " | ".join(padded) + " |"
        return "  ".join(padded).rstrip()

    lines = [Line(headers)]
    if markdown:
        lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    else:
        lines.append("  ".join("-" * w for w in widths))
    lines.extend(Line(r) for r in cells)
    return "\n".join(lines)


def _FormatCell(value, float_format: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            return "-"
        return format(float(value), float_format)
    return str(value)
