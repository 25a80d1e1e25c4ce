"""``drake-shapeservo identify``: the paper's Table 1 in simulation.

Fits arcs to the simulated rod in four configurations and writes
identification.png, table1.md and table1.json
(``experiments.identify.RunIdentification``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_shapeservo.cli.options import (
    AddJsonArgument,
    AddOutputArgument,
    AddScenarioArguments,
    LoadScenarioArg,
    Subcommand,
)


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    AddScenarioArguments(parser)
    AddOutputArgument(
        parser,
        default=str(Path("output") / "identify"),
        help="where identification.png, table1.md and table1.json go "
        "(default output/identify)",
    )
    AddJsonArgument(parser, help="print table1.json to stdout")


def _Run(args: argparse.Namespace) -> int:
    from drake_shapeservo.analysis.tables import MetricsToJson
    from drake_shapeservo.experiments.identify import (
        FormatTable1,
        RunIdentification,
    )

    scenario = LoadScenarioArg(args)
    result = RunIdentification(scenario, output_dir=args.output)
    if args.json:
        print(MetricsToJson(result, indent=None))
        return 0
    print(f"Table 1: arc fits, scenario {scenario.name}")
    print(FormatTable1(result["cases"], markdown=False))
    print(
        "(residual mean/variance: of f1^2 + f2^2, f1 in m, f2 in m^2; "
        "truth: fit of the true centreline)"
    )
    print(f"outputs           {args.output}/")
    return 0


COMMAND = Subcommand(
    name="identify",
    help="fit arcs to the rod in four configurations: the paper's "
    "Table 1 and a figure of the fitted circles",
    add_arguments=_AddArguments,
    run=_Run,
)
