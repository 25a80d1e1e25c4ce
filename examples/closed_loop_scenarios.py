"""Runs the closed loop on several scenarios and prints one table.

The paper's closed-loop experiment (its Fig. "arc shape error"), on every
scenario of models/scenarios.yaml or the ones named:

    python examples/closed_loop_scenarios.py
    python examples/closed_loop_scenarios.py paper_bend off_half --duration 10

Each run writes its own output/<scenario>/ (metrics.json, plots, log.npz);
the table goes to stdout and to output/closed_loop_scenarios.md.
"""

import argparse
from pathlib import Path

from drake_shapeservo.analysis.tables import FormatTable
from drake_shapeservo.closed_loop import RunClosedLoop
from drake_shapeservo.scenario import ListScenarios, LoadScenario


def _Row(name: str, metrics: dict) -> list:
    final = metrics["final_error"]
    controller = metrics["controller"]
    conv = metrics["convergence_time_s"]
    return [
        name,
        controller["coupling"],
        final["radius_m"] * 1e3,
        final["center_m"] * 1e3,
        final["normal_deg"],
        "never" if conv is None else f"{conv:.2f}",
        metrics["valid_fraction"],
        metrics["held_fraction"],
        metrics["real_time_factor"],
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", help="default: all")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--output", default="output")
    args = parser.parse_args()
    names = args.scenarios or ListScenarios()
    rows = []
    for name in names:
        scenario = LoadScenario(name)
        result = RunClosedLoop(
            scenario,
            duration=args.duration,
            output_dir=Path(args.output) / name,
            progress=False,
        )
        rows.append(_Row(name, result.metrics))
        print(f"{name}: done", flush=True)
    table = FormatTable(
        rows,
        float_format=".3g",
        headers=[
            "scenario",
            "Jacobian",
            "|r - r_d| mm",
            "|p_C - p_Cd| mm",
            "angle(n, n_d) deg",
            "converged s",
            "valid",
            "held",
            "RTF",
        ],
    )
    print(table)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "closed_loop_scenarios.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
