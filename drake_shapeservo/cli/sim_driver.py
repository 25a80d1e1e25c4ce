"""``drake-shapeservo sim-driver``: the simulated station served on LCM.

Serves the simulated robot and camera in real time the way drake-ur-driver
serves a UR arm (``hardware.sim_driver.RunSimDriver``), so that
``simulate --hardware`` and ``measure`` can be run without hardware.
"""

from __future__ import annotations

import argparse
import json

from drake_shapeservo.cli.options import (
    AddDurationArgument,
    AddJsonArgument,
    AddLcmUrlArgument,
    AddScenarioArguments,
    LoadScenarioArg,
    Subcommand,
)


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    AddScenarioArguments(parser)
    AddDurationArgument(
        parser,
        help="stop after S simulated seconds (default: run until SIGINT or "
        "SIGTERM)",
    )
    AddLcmUrlArgument(parser)
    AddJsonArgument(
        parser, help="print how the run ended as one JSON object on stdout"
    )


def _Run(args: argparse.Namespace) -> int:
    import logging

    from drake_shapeservo.hardware.sim_driver import RunSimDriver

    logging.basicConfig(
        level=logging.INFO, format="%(name)s: %(levelname)s: %(message)s"
    )
    scenario = LoadScenarioArg(args)
    result = RunSimDriver(
        scenario, duration=args.duration, lcm_url=args.lcm_url
    )
    if args.json:
        summary = {
            "scenario": scenario.name,
            "sim_time": result.sim_time,
            "wall_time": result.wall_time,
            "real_time_factor": result.real_time_factor,
            "stop_reason": result.stop_reason,
            "counts": result.counts,
            "q_final": result.q_final.tolist(),
        }
        print(json.dumps(summary), flush=True)
    return 0


COMMAND = Subcommand(
    name="sim-driver",
    help="serve the simulated station on LCM in real time the way "
    "drake-ur-driver serves a UR arm (status, position commands, depth "
    "images)",
    add_arguments=_AddArguments,
    run=_Run,
)
