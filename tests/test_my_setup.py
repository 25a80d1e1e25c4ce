"""The README's example scenario, examples/my_setup.yaml: the README shows
that file, and the command the README gives for it runs and converges."""

import json
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest
from cli_testing import RunMain

from drake_shapeservo.closed_loop.measure import CONVERGENCE_FRACTION

_REPO = Path(__file__).resolve().parents[1]
_FILE = _REPO / "examples" / "my_setup.yaml"
_README = (_REPO / "README.md").read_text()


def _Section() -> str:
    """The README's text about the user scenario file."""
    start = _README.index("A user scenario file works the same way")
    return _README[start : _README.index("What is in the scene", start)]


def test_the_readme_shows_the_file():
    blocks = re.findall(r"```yaml\n(.*?)```", _Section(), flags=re.S)
    assert blocks == [_FILE.read_text()]
    assert "examples/my_setup.yaml" in _Section()


def _Command() -> list[str]:
    """The command the README gives for the file, without the program."""
    (block,) = re.findall(r"```bash\n(.*?)```", _Section(), flags=re.S)
    (line,) = block.strip().splitlines()
    argv = shlex.split(line)
    assert argv[:2] == ["drake-shapeservo", "simulate"]
    assert "examples/my_setup.yaml" in argv
    return argv[1:]


_PROGRESS = re.compile(
    r"t = +([0-9.]+)/[0-9.]+ s .* normalised error ([0-9.e+-]+) +"
    r"\(converges < ([0-9.e+-]+)\)"
)


def test_the_readme_command_converges(capsys, monkeypatch, tmp_path):
    # As a user runs it from a clone: the relative path, output/ in the
    # working directory.
    (tmp_path / "examples").mkdir()
    shutil.copy(_FILE, tmp_path / "examples" / "my_setup.yaml")
    monkeypatch.chdir(tmp_path)
    rc, out, err = RunMain(capsys, _Command())
    metrics = json.loads(
        (tmp_path / "output" / "my_setup" / "metrics.json").read_text()
    )
    assert rc == 0, out + err
    assert metrics["outcome"] == "converged"
    conv = metrics["convergence_time_s"]
    assert out.splitlines()[0] == metrics["outcome_description"]
    assert out.startswith(f"converged in {conv:.1f} s: radius ")
    assert metrics["held_fraction"] == 0.0
    assert metrics["valid_fraction"] == 1.0
    # Converged means under the threshold at the end: here (5 % of 0.19)
    # about 5 mm of radius and centre error together, or 0.5 deg.
    error = metrics["convergence_error"]
    assert error["final"] < error["threshold"] < 0.01
    final = metrics["final_error"]
    assert np.hypot(final["radius_m"], final["center_m"]) < 0.005
    assert final["normal_deg"] < 0.5
    # The progress names its quantity and shows the one that decided
    # convergence: every line from the convergence time on is under the
    # threshold, which is 5 % of the first valid frame's error.
    lines = err.splitlines()
    assert lines[0].startswith("progress: normalised error = sqrt(")
    rows = [
        (float(m[1]), float(m[2]), m[3])
        for m in map(_PROGRESS.search, lines)
        if m
    ]
    assert len(rows) == len(lines) - 2
    threshold = metrics["convergence_error"]["threshold"]
    assert threshold == pytest.approx(
        CONVERGENCE_FRACTION * metrics["normalised_error"]["initial"]
    )
    t_conv = metrics["run_time_s"] - metrics["duration_s"] + conv
    after = [e for t, e, _ in rows if t >= t_conv - 1e-9]
    assert after and all(e < threshold for e in after)
    assert {thr for *_, thr in rows} == {f"{threshold:.3g}"}
    assert rows[0][1] > threshold
    assert lines[-1] == f"outcome: converged in {conv:.2f} s [converged]"
