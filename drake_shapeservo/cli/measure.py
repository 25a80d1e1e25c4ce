"""``drake-shapeservo measure``: the rod's arc over LCM, robot standing.

Averages the arc fits of a few camera frames while the robot stands still
(``targets.hardware.MeasureShapeOverLcm``) and prints y = [r, p_C, n] in W,
ready to pass to ``simulate --hardware --y-desired`` as a taught target. No
driver or camera on the link exits with code 3.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from drake_shapeservo.cli.errors import LinkFailureError
from drake_shapeservo.cli.options import (
    AddJsonArgument,
    AddLcmUrlArgument,
    AddOutputArgument,
    AddScenarioArguments,
    FormatVector,
    LoadScenarioArg,
    PositiveInt,
    Subcommand,
    WithLcmUrl,
)


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    AddScenarioArguments(parser)
    AddLcmUrlArgument(parser)
    parser.add_argument(
        "--frames",
        type=PositiveInt,
        default=10,
        metavar="N",
        help="camera frames averaged (default 10)",
    )
    AddOutputArgument(
        parser, metavar="FILE", help="also write the result as JSON to FILE"
    )
    AddJsonArgument(parser, help="print the result as JSON")


def _Run(args: argparse.Namespace) -> int:
    from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
    from drake_shapeservo.targets.hardware import MeasureShapeOverLcm

    scenario = WithLcmUrl(LoadScenarioArg(args), args.lcm_url)
    try:
        shape = MeasureShapeOverLcm(scenario, num_frames=args.frames)
    except HardwareTimeoutError as e:
        raise LinkFailureError(str(e)) from e
    result = {
        "scenario": scenario.name,
        "frames": args.frames,
        "q": shape.q.tolist(),
        "y": shape.y.tolist(),
        "y_std": shape.y_std.tolist(),
        "num_points": int(len(shape.points)),
    }
    if args.output:
        Path(args.output).write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result))
        return 0
    y = " ".join(f"{v:.5f}" for v in shape.y)
    print(f"scenario     {scenario.name}")
    print(f"robot at q   {FormatVector(shape.q)} rad")
    print(f"y            {y}")
    print(f"y std        {FormatVector(shape.y_std)}")
    print(f"rod points   {len(shape.points)} (last frame)")
    print(f"as a target  --y-desired {y}")
    return 0


COMMAND = Subcommand(
    name="measure",
    help="measure the rod's arc over LCM with the robot standing still "
    "(e.g. a taught target for simulate --hardware)",
    add_arguments=_AddArguments,
    run=_Run,
)
