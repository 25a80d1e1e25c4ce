"""benchmarks/shape_servo_table.py on small synthetic sweep records."""

import csv
import io
import json
from pathlib import Path

import pytest
from script_modules import LoadScript

SCRIPT = (
    Path(__file__).resolve().parents[1] / "benchmarks" / "shape_servo_table.py"
)


@pytest.fixture(scope="module")
def table():
    return LoadScript(SCRIPT)


def _Record(task, outcome="converged", error=0.001, time=2.0):
    return {
        "task": task,
        "outcome": outcome,
        "true_shape_error_m": error,
        "convergence_time_s": time,
    }


def _Write(root: Path, records) -> Path:
    for record in records:
        path = root / f"task_{record['task']:04d}" / "record.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps(record))
    return root


ARC = [
    _Record(0, error=0.002, time=4.0),  # success
    _Record(1, outcome="not_converged", error=0.074, time=None),
    _Record(2, outcome="refused", error=None, time=None),
    _Record(3, error=0.0035, time=5.0),  # converged, 3.5 mm: a failure
]
MODEL = [
    _Record(0, error=0.0005, time=1.0),
    _Record(1, error=0.001, time=2.0),
    _Record(2, error=0.0029, time=3.0),
    _Record(3, error=0.001, time=21.0),  # too late: a failure
]


def test_success_needs_both_the_error_and_the_time(table):
    assert table.Succeeded(_Record(0, error=0.0029, time=20.0))
    assert not table.Succeeded(_Record(0, error=0.003, time=1.0))
    assert not table.Succeeded(_Record(0, error=0.001, time=20.5))
    assert not table.Succeeded(_Record(0, outcome="held"))
    assert not table.Succeeded(_Record(0, error=None))
    assert not table.Succeeded(_Record(0, error=float("nan")))


def test_the_rows_and_the_tasks_where_the_centreline_wins(table, tmp_path):
    arc = _Write(tmp_path / "arc", ARC)
    model = _Write(tmp_path / "model", MODEL)
    variants = {
        "arc": table.ReadVariant(arc),
        "model": table.ReadVariant(model),
    }
    rows = {row["variant"]: row for row in table.Table(variants)}
    assert rows["arc"]["tasks"] == 4
    assert rows["arc"]["successes"] == 1
    assert rows["arc"]["success_rate"] == pytest.approx(0.25)
    # Over the three measured errors 2, 74 and 3.5 mm.
    assert rows["arc"]["true_shape_error_measured"] == 3
    assert rows["arc"]["true_shape_error_median_mm"] == pytest.approx(3.5)
    assert rows["arc"]["true_shape_error_p95_mm"] == pytest.approx(
        3.5 + 0.9 * (74 - 3.5)
    )
    # Median convergence over the converged tasks (4 and 5 s).
    assert rows["arc"]["convergence_time_median_s"] == pytest.approx(4.5)
    assert rows["arc"]["succeeds_where_arc_fails"] is None
    assert rows["model"]["successes"] == 3
    assert rows["model"]["convergence_time_median_s"] == pytest.approx(2.5)
    assert rows["model"]["succeeds_where_arc_fails"] == [1, 2]


def test_the_script_writes_markdown_and_csv(table, tmp_path, capsys):
    arc = _Write(tmp_path / "arc", ARC)
    model = _Write(tmp_path / "m", MODEL)
    out = tmp_path / "table"
    assert (
        table.main([f"arc={arc}", f"model={model}", "--output", str(out)]) == 0
    )
    markdown = (out / "shape_servo_table.md").read_text()
    assert markdown == capsys.readouterr().out
    lines = markdown.splitlines()
    assert lines[0].startswith("| variant | tasks | success |")
    assert lines[2].startswith("| arc | 4 | 1 | 25 % | 3.5 |")
    assert lines[3].startswith("| model | 4 | 3 | 75 % |")
    assert lines[3].endswith("| 1 2 |")
    rows = list(
        csv.DictReader(io.StringIO((out / "shape_servo_table.csv").read_text()))
    )
    assert [r["variant"] for r in rows] == ["arc", "model"]
    assert rows[1]["succeeds_where_arc_fails"] == "1 2"
    assert rows[0]["succeeds_where_arc_fails"] == ""
    assert float(rows[1]["success_rate"]) == pytest.approx(0.75)


def test_a_directory_is_labelled_by_its_name(table, tmp_path, capsys):
    _Write(tmp_path / "broyden", MODEL[:1])
    assert table.main([str(tmp_path / "broyden")]) == 0
    assert "| broyden | 1 | 1 | 100 % |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no such sweep output"):
        table.main([str(tmp_path / "missing")])


def test_estimate_errors_and_the_speed_up_over_broyden(table, tmp_path):
    def WithEstimate(record, median, p95):
        record["metrics"] = {
            "estimate_error_m.median": median,
            "estimate_error_m.p95": p95,
        }
        return record

    model = [
        WithEstimate(_Record(0, time=1.0), 0.0003, 0.0006),
        WithEstimate(_Record(1, time=2.0), 0.0005, 0.0010),
        WithEstimate(_Record(2, time=3.0), None, None),  # no usable frame
    ]
    broyden = [_Record(0, time=6.0), _Record(1, time=10.0)]
    variants = {
        "model": table.ReadVariant(_Write(tmp_path / "m", model)),
        "broyden": table.ReadVariant(_Write(tmp_path / "b", broyden)),
    }
    rows = table.Table(variants)
    by = {row["variant"]: row for row in rows}
    assert by["model"]["estimate_error_median_mm"] == pytest.approx(0.4)
    assert by["model"]["estimate_error_p95_mm"] == pytest.approx(
        0.6 + 0.95 * (1.0 - 0.6)
    )
    assert by["model"]["convergence_time_p95_s"] == pytest.approx(2.9)
    assert by["broyden"]["estimate_error_median_mm"] is None
    # Per task both converged on: 6 s / 1 s and 10 s / 2 s; task 2 only
    # the model converged on, so it is not timed against broyden.
    assert table.SpeedUp(variants["model"], variants["broyden"]) == (
        pytest.approx(5.5),
        2,
    )
    assert table.SpeedUp(variants["model"], {}) is None
    lines = table.SpeedUpLines(variants)
    assert lines == [
        "model converges 5.50x as fast as broyden (median ratio of "
        "convergence times over the 2 tasks both converged on)."
    ]
    markdown = table.ToMarkdown(rows, lines)
    assert lines[0] in markdown
    assert "| model | 3 | 3 | 100 % |" in markdown
