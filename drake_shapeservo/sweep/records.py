"""A sweep's files: one directory per task, written so nothing is lost.

Layout of an output directory::

    spec.yaml                 the spec the sweep ran (a copy)
    task_0007/scenario.yaml   task 7's deterministic scenario
    task_0007/record.json     task 7's record, written when it ends

Every file is written atomically (a temporary file in the same directory,
flushed to disk, then renamed over the target), so an interrupted sweep
leaves whole records or none, never half a file.
"""

import json
import os
import tempfile
from pathlib import Path

from drake_shapeservo.analysis.tables import MetricsToJson

RECORD_FILE = "record.json"
SCENARIO_FILE = "scenario.yaml"
SPEC_FILE = "spec.yaml"


def TaskDir(output_dir: str | Path, index: int) -> Path:
    """The directory of task ``index``: ``task_0007`` for 7."""
    return Path(output_dir) / f"task_{index:04d}"


def WriteAtomically(path: str | Path, text: str) -> None:
    """Writes ``text`` to ``path`` so that readers see all of it or none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def WriteRecord(output_dir: str | Path, record: dict) -> Path:
    """Writes a record (strict JSON: NaN becomes null) to its task's dir."""
    path = TaskDir(output_dir, record["task"]) / RECORD_FILE
    WriteAtomically(path, MetricsToJson(record) + "\n")
    return path


def ReadRecord(output_dir: str | Path, index: int) -> dict | None:
    """Task ``index``'s record, or None if it has none (or an unreadable
    one, which a resumed sweep then runs again)."""
    path = TaskDir(output_dir, index) / RECORD_FILE
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def HasRecords(output_dir: str | Path) -> bool:
    """Whether a directory holds records of some sweep."""
    return any(Path(output_dir).glob(f"task_*/{RECORD_FILE}"))
