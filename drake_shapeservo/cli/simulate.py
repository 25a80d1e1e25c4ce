"""``drake-shapeservo simulate``: the closed loop, simulated or over LCM.

Runs ``closed_loop.RunClosedLoop`` from the scenario's initial shape to its
target and writes metrics.json, plots and log.npz; with ``--hardware`` the
same controller runs against drake-ur-driver (or ``sim-driver``) and a
depth camera over LCM, in real time, and a lost link exits with code 3.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from drake_shapeservo.cli.errors import CommandLineError, LinkFailureError
from drake_shapeservo.cli.options import (
    AddDurationArgument,
    AddJsonArgument,
    AddLcmUrlArgument,
    AddOutputArgument,
    AddScenarioArguments,
    FiniteFloat,
    LoadScenarioArg,
    PositiveSeconds,
    Subcommand,
    WithLcmUrl,
)

_HARDWARE_DESCRIPTION = (
    "Run the controller against drake-ur-driver and a depth camera over "
    "LCM (or against `drake-shapeservo sim-driver`), in real time. The "
    "initial shape and the target come from the camera: targets "
    "'initial' and 'explicit' work as they are; for a 'taught' target "
    "measure y_d with the robot standing at q_taught and pass it with "
    "--y-desired."
)


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    AddScenarioArguments(parser)
    AddDurationArgument(
        parser, help="simulated time in seconds (default: the scenario's)"
    )
    AddOutputArgument(
        parser,
        help="where metrics.json, plots and log.npz go (default "
        "output/SCENARIO)",
    )
    parser.add_argument(
        "--meshcat",
        action="store_true",
        help="show the scene in Meshcat and save DIR/replay.html",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    AddJsonArgument(parser, help="print metrics.json to stdout")
    _AddHardwareArguments(
        parser.add_argument_group("hardware", _HARDWARE_DESCRIPTION)
    )


def _AddHardwareArguments(hardware: argparse._ArgumentGroup) -> None:
    hardware.add_argument(
        "--hardware",
        action="store_true",
        help="use the LCM hardware station (the scenario's hardware section)",
    )
    hardware.add_argument(
        "--y-desired",
        nargs=7,
        type=FiniteFloat,
        metavar=("R", "X", "Y", "Z", "NX", "NY", "NZ"),
        help="the target feature [r, p_C, n] in W (m), overriding the "
        "scenario's target (required over hardware for a taught target)",
    )
    AddLcmUrlArgument(hardware)
    hardware.add_argument(
        "--link-timeout",
        type=PositiveSeconds,
        default=None,
        metavar="S",
        help="end the run (exit code 3) when the robot status is older "
        "than S seconds (default: the scenario's "
        "hardware.link_lost_timeout; the station holds from "
        "hardware.status_timeout on)",
    )


def _CheckOptions(args: argparse.Namespace) -> None:
    if not args.hardware:
        for flag in ("lcm_url", "link_timeout"):
            if getattr(args, flag) is not None:
                raise CommandLineError(
                    f"--{flag.replace('_', '-')} needs --hardware."
                )
    if args.hardware and args.meshcat:
        raise CommandLineError(
            "--meshcat shows a simulation; not with --hardware."
        )


def _Run(args: argparse.Namespace) -> int:
    from drake_shapeservo.closed_loop import (
        HardwareLinkLostError,
        RunClosedLoop,
    )
    from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError

    scenario = LoadScenarioArg(args)
    _CheckOptions(args)
    scenario = WithLcmUrl(scenario, args.lcm_url)
    output = Path(args.output or Path("output") / scenario.name)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    if args.hardware:
        import logging

        # The station's hold/resume and rejected-message lines are warnings.
        logging.basicConfig(
            level=logging.INFO, format="%(name)s: %(levelname)s: %(message)s"
        )
    try:
        result = RunClosedLoop(
            scenario,
            duration=args.duration,
            output_dir=output,
            meshcat=meshcat,
            progress=not args.quiet,
            y_desired=(
                None if args.y_desired is None else np.array(args.y_desired)
            ),
            hardware=args.hardware,
            # None: the scenario's hardware.link_lost_timeout.
            link_lost_timeout=args.link_timeout,
        )
    except (HardwareTimeoutError, HardwareLinkLostError) as e:
        raise LinkFailureError(str(e)) from e
    _PrintMetrics(args, scenario.name, result.metrics, output)
    return 0


def _Mm(metres) -> str:
    if metres is None or not math.isfinite(metres):
        return "n/a"
    return f"{metres * 1e3:.2f} mm"


def _Deg(degrees) -> str:
    if degrees is None or not math.isfinite(degrees):
        return "n/a"
    return f"{degrees:.2f} deg"


def _PrintMetrics(
    args: argparse.Namespace, name: str, metrics: dict, output: Path
) -> None:
    if args.json:
        from drake_shapeservo.analysis.tables import MetricsToJson

        print(MetricsToJson(metrics, indent=None))
        return
    final = metrics["final_error"]
    conv = metrics["convergence_time_s"]
    print(f"scenario          {name}")
    print(
        "final error       "
        f"radius {_Mm(final['radius_m'])}, centre {_Mm(final['center_m'])}, "
        f"normal {_Deg(final['normal_deg'])}"
    )
    print(
        "convergence time  "
        + ("never (within the run)" if conv is None else f"{conv:.2f} s")
    )
    print(f"valid fraction    {metrics['valid_fraction']:.3f}")
    print(f"real-time factor  {metrics['real_time_factor']:.2f}")
    print(f"outputs           {output}/")


COMMAND = Subcommand(
    name="simulate",
    help="simulate the closed loop from the initial shape to the target "
    "and write metrics, plots and logs",
    add_arguments=_AddArguments,
    run=_Run,
)
