"""``drake-shapeservo validate-jacobian``: both Jacobians against motion.

Moves the simulated robot open loop and compares the pose increments the
exact and the paper's Jacobian compute from the measured shape changes with
the measured ones (``experiments.jacobian_validation``), per axis.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_shapeservo.cli.options import (
    AddDurationArgument,
    AddJsonArgument,
    AddOutputArgument,
    AddScenarioArguments,
    LoadScenarioArg,
    PositiveInt,
    Subcommand,
)

_HEADERS = ("axis", "sign exact", "sign paper", "corr exact", "corr paper")


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    AddScenarioArguments(parser)
    AddDurationArgument(
        parser,
        default=6.0,
        help="simulated time of the open-loop motion in seconds (default 6)",
    )
    parser.add_argument(
        "--step",
        type=PositiveInt,
        default=3,
        metavar="N",
        help="camera frames per pose increment (default 3)",
    )
    AddOutputArgument(
        parser,
        default=str(Path("output") / "validate_jacobian"),
        help="where jacobian_validation.png and .json go (default "
        "output/validate_jacobian)",
    )
    AddJsonArgument(parser, help="print jacobian_validation.json to stdout")


def _AgreementRows(result: dict, axes) -> list[list]:
    excited = set(result["excited_axes"])
    exact, paper = result["exact"], result["paper"]
    rows = [
        [
            axis + (" *" if axis in excited else ""),
            exact["sign_agreement"][axis],
            paper["sign_agreement"][axis],
            exact["correlation"][axis],
            paper["correlation"][axis],
        ]
        for axis in axes
    ]
    rows.append(
        [
            "mean *",
            exact["mean_sign_agreement_excited"],
            paper["mean_sign_agreement_excited"],
            exact["mean_correlation_excited"],
            paper["mean_correlation_excited"],
        ]
    )
    return rows


def _Run(args: argparse.Namespace) -> int:
    from drake_shapeservo.analysis.tables import FormatTable, MetricsToJson
    from drake_shapeservo.experiments.jacobian_validation import (
        AXES,
        RunJacobianValidation,
    )

    scenario = LoadScenarioArg(args)
    result = RunJacobianValidation(
        scenario,
        duration=args.duration,
        step=args.step,
        output_dir=args.output,
    )
    if args.json:
        print(MetricsToJson(result, indent=None))
        return 0
    print(
        f"Jacobian validation, scenario {scenario.name}: "
        f"{result['num_increments']} increments over "
        f"{result['step_frames']} frames ({1e3 * result['step_s']:.0f} ms)"
    )
    table = FormatTable(
        _AgreementRows(result, AXES),
        headers=_HEADERS,
        markdown=False,
        float_format=".2f",
    )
    print(table)
    print("(* excited axes the arc observes)")
    print(f"outputs           {args.output}/")
    return 0


COMMAND = Subcommand(
    name="validate-jacobian",
    help="move the robot open loop and compare the pose increments "
    "computed by the exact and the paper's Jacobian with the measured "
    "ones",
    add_arguments=_AddArguments,
    run=_Run,
)
