"""examples/closed_loop_scenarios.py: its table's outcome column."""

import sys
import types
from pathlib import Path

import pytest
from script_modules import LoadScript

from drake_shapeservo.targets.shapes import TargetError

_EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
_FILE = _EXAMPLES / "closed_loop_scenarios.py"


@pytest.fixture(scope="module")
def example():
    return LoadScript(_FILE, "example")


def _Metrics(outcome: str, conv) -> dict:
    """The keys of metrics.json the table reads (MeasureClosedLoop's)."""
    return {
        "outcome": outcome,
        "final_error": {"radius_m": 2e-4, "center_m": 4e-4, "normal_deg": 0.06},
        "controller": {"coupling": "full"},
        "convergence_time_s": conv,
        "valid_fraction": 1.0,
        "held_fraction": 0.0,
        "real_time_factor": 1.1,
    }


def test_the_row_carries_the_runs_outcome(example):
    row = example.Row("paper_bend", _Metrics("converged", 4.6))
    assert len(row) == len(example.HEADERS)
    assert example.HEADERS[1] == "outcome"
    assert row[:3] == ["paper_bend", "converged", "full"]
    assert row[example.HEADERS.index("converged s")] == "4.60"
    held = example.Row("x", _Metrics("held", None))
    assert held[1] == "held"
    assert held[example.HEADERS.index("converged s")] == "never"


def test_a_refused_scenario_gets_a_row_and_the_others_still_run(
    example, monkeypatch, tmp_path, capsys
):
    def Load(name):
        return name

    def Run(scenario, **kwargs):
        if scenario == "bad":
            raise TargetError("scenario 'bad': target.y_desired is not a shape")
        return types.SimpleNamespace(metrics=_Metrics("not_converged", None))

    monkeypatch.setattr(example, "LoadScenario", Load)
    monkeypatch.setattr(example, "RunClosedLoop", Run)
    monkeypatch.setattr(
        sys, "argv", ["x", "bad", "good", "--output", str(tmp_path)]
    )
    example.main()
    out, err = capsys.readouterr()
    assert "bad: refused: scenario 'bad': target.y_desired" in err
    table = (tmp_path / "closed_loop_scenarios.md").read_text()
    header, _, bad, good = table.splitlines()
    assert header.split("|")[2].strip() == "outcome"
    cells = [c.strip() for c in bad.split("|")[1:-1]]
    assert cells == ["bad", "refused"] + ["-"] * (len(example.HEADERS) - 2)
    assert good.split("|")[2].strip() == "not_converged"
    assert table.strip() in out
