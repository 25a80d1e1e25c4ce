"""Runs the closed loop on several scenarios and prints one table.

The paper's closed-loop experiment (its Fig. "arc shape error"), on every
scenario of models/scenarios.yaml or the ones named:

    python examples/closed_loop_scenarios.py
    python examples/closed_loop_scenarios.py paper_bend off_half --duration 10

Each run writes its own output/<scenario>/ (metrics.json, plots, log.npz);
the table goes to stdout and to output/closed_loop_scenarios.md. Its
``outcome`` column is the run's ``outcome`` in metrics.json (converged,
not_converged, held; docs/design.md 6), or ``refused`` for a scenario whose
set-up raised a ShapeServoError (an infeasible target, a rod with no rest
shape, ...): its row has no numbers and the reason goes to stderr, and the
other scenarios still run.
"""

import argparse
import sys
from pathlib import Path

from drake_shapeservo.analysis.tables import FormatTable
from drake_shapeservo.closed_loop import RunClosedLoop
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import ListScenarios, LoadScenario

HEADERS = [
    "scenario",
    "outcome",
    "Jacobian",
    "|r - r_d| mm",
    "|p_C - p_Cd| mm",
    "angle(n, n_d) deg",
    "converged s",
    "valid",
    "held",
    "RTF",
]
"""The table's columns, in order."""


def Row(name: str, metrics: dict) -> list:
    """The table's row for a run that ended, from its metrics.json."""
    final = metrics["final_error"]
    controller = metrics["controller"]
    conv = metrics["convergence_time_s"]
    return [
        name,
        metrics["outcome"],
        controller["coupling"],
        final["radius_m"] * 1e3,
        final["center_m"] * 1e3,
        final["normal_deg"],
        "never" if conv is None else f"{conv:.2f}",
        metrics["valid_fraction"],
        metrics["held_fraction"],
        metrics["real_time_factor"],
    ]


def RefusedRow(name: str) -> list:
    """The table's row for a scenario whose set-up was refused."""
    return [name, "refused"] + [None] * (len(HEADERS) - 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", help="default: all")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--output", default="output")
    args = parser.parse_args()
    names = args.scenarios or ListScenarios()
    rows = []
    for name in names:
        try:
            result = RunClosedLoop(
                LoadScenario(name),
                duration=args.duration,
                output_dir=Path(args.output) / name,
                progress=False,
            )
        except ShapeServoError as e:
            rows.append(RefusedRow(name))
            print(
                f"{name}: refused: {' '.join(str(e).split())}", file=sys.stderr
            )
            continue
        rows.append(Row(name, result.metrics))
        print(f"{name}: {result.metrics['outcome']}", flush=True)
    table = FormatTable(rows, float_format=".3g", headers=HEADERS)
    print(table)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "closed_loop_scenarios.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
