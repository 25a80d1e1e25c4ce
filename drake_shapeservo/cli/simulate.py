"""``drake-shapeservo simulate``: the closed loop, simulated or over LCM.

Runs ``closed_loop.RunClosedLoop`` from the scenario's initial shape to its
target and writes metrics.json, plots and log.npz; with ``--hardware`` the
same controller runs against drake-ur-driver (or ``sim-driver``) and a
depth camera over LCM, in real time.

The summary's first line is the run's outcome in words (metrics.json's
``outcome_description``), and the exit code follows the outcome
(:data:`EPILOG`): 0 only when the run converged, 4 when it did not
(``not_converged`` or ``held``), 3 when the robot link was lost (metrics.json
then records ``link_lost``), 2 for what the user must fix.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

import numpy as np

from drake_shapeservo.cli.errors import (
    EXIT_HARDWARE_ERROR,
    EXIT_INPUT_ERROR,
    EXIT_NOT_CONVERGED,
    EXIT_SUCCESS,
    CommandLineError,
    LinkFailureError,
)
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


_EXIT_CODES = (
    (EXIT_SUCCESS, 'the run converged (metrics.json: "outcome": "converged")'),
    (
        EXIT_INPUT_ERROR,
        "a usage error, or a bad file, scenario, option or target (one "
        "line on stderr says what was wrong and what to do)",
    ),
    (
        EXIT_HARDWARE_ERROR,
        "the robot or camera link failed: no driver or camera at the start, "
        'or the robot status stopped mid-run ("outcome": "link_lost" in '
        "metrics.json, written with the frames before the loss)",
    ),
    (
        EXIT_NOT_CONVERGED,
        'the run ended without converging: "not_converged" (the error did '
        'not stay below its threshold) or "held" (the controller held on '
        "nearly every frame); all outputs are written and the summary's "
        "first line says why",
    ),
)

EPILOG = (
    "exit codes:\n"
    + "\n".join(
        textwrap.fill(
            text,
            width=76,
            initial_indent=f"  {code}  ",
            subsequent_indent=" " * 5,
        )
        for code, text in _EXIT_CODES
    )
    + "\n\n"
    + textwrap.fill(
        "The progress line shows the error that decides convergence: the "
        "normalised error sqrt((|r - r_d| / L)^2 + (|p_C - p_Cd| / L)^2 + "
        "angle(n, n_d)^2) (L the rod length, the angle in rad; "
        "dimensionless) after a trailing median over the last 0.2 s; the "
        "run converges once it stays below 5% of its first value.",
        width=78,
    )
)
"""The ``simulate --help`` epilog: the exit codes and the progress line's
quantity."""


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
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
    except HardwareTimeoutError as e:
        raise LinkFailureError(str(e)) from e
    except HardwareLinkLostError as e:
        recorded = (
            ""
            if e.metrics is None
            else f" The frames before the loss are measured in {output}/"
            "metrics.json (outcome link_lost)."
        )
        raise LinkFailureError(str(e) + recorded) from e
    _PrintMetrics(args, scenario.name, result.metrics, output)
    return ExitCode(result.metrics["outcome"])


def ExitCode(outcome: str) -> int:
    """The exit code of a run that ended with ``outcome`` (metrics.json's
    ``outcome``): 0 converged, 3 link_lost, 4 not_converged or held."""
    return {
        "converged": EXIT_SUCCESS,
        "not_converged": EXIT_NOT_CONVERGED,
        "held": EXIT_NOT_CONVERGED,
        "link_lost": EXIT_HARDWARE_ERROR,
    }[outcome]


def _PrintMetrics(
    args: argparse.Namespace, name: str, metrics: dict, output: Path
) -> None:
    if args.json:
        from drake_shapeservo.analysis.tables import MetricsToJson

        print(MetricsToJson(metrics, indent=None))
        return
    conv = metrics["convergence_time_s"]
    print(metrics["outcome_description"])
    print(f"scenario          {name}")
    print(
        "convergence time  "
        + ("never (within the run)" if conv is None else f"{conv:.2f} s")
    )
    held = metrics["held_fraction"]
    print(
        f"held fraction     {held:.3f}"
        + "".join(f", {r} {n}" for r, n in metrics["hold_reasons"].items())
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
