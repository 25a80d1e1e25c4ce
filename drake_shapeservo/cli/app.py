"""The top-level parser of ``drake-shapeservo``, dispatch and exit codes.

Every subcommand is a module of this package with a ``COMMAND`` row
(:class:`~drake_shapeservo.cli.options.Subcommand`); :data:`SUBCOMMANDS`
lists them in the order ``--help`` shows them.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import drake_shapeservo
from drake_shapeservo.cli import (
    compare_sweeps,
    fit,
    identify,
    measure,
    realsense_publisher,
    sim_driver,
    simulate,
    sweep,
    validate_jacobian,
)
from drake_shapeservo.cli.errors import (
    EXIT_HARDWARE_ERROR,
    EXIT_INPUT_ERROR,
    PROG,
    LinkFailureError,
    PrintError,
)
from drake_shapeservo.common.errors import ShapeServoError

SUBCOMMANDS = (
    fit.COMMAND,
    simulate.COMMAND,
    measure.COMMAND,
    sim_driver.COMMAND,
    identify.COMMAND,
    validate_jacobian.COMMAND,
    realsense_publisher.COMMAND,
    sweep.COMMAND,
    compare_sweeps.COMMAND,
)


def MakeArgumentParser() -> argparse.ArgumentParser:
    """Returns the argument parser of the ``drake-shapeservo`` command."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Vision-based shape servoing of elastic rods, built on "
        "Drake.",
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {drake_shapeservo.__version__}",
    )
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", title="commands"
    )
    for subcommand in SUBCOMMANDS:
        sub = subparsers.add_parser(
            subcommand.name,
            help=subcommand.help,
            description=subcommand.help[0].upper() + subcommand.help[1:] + ".",
        )
        subcommand.add_arguments(sub)
        sub.set_defaults(_run=subcommand.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command line and returns its exit code.

    A ShapeServoError (an error the user can fix) is printed as one line
    on stderr naming the subcommand; any other exception is a bug and
    propagates with its traceback.

    Args:
        argv: the arguments without the program name; None means
            ``sys.argv[1:]``.

    Returns:
        0 on success; 2 (EXIT_INPUT_ERROR) on a usage error or a
        ShapeServoError; 3 (EXIT_HARDWARE_ERROR) when the robot or camera
        link fails; 4 (EXIT_NOT_CONVERGED) when ``simulate`` did not
        converge (the subcommand's own code).
    """
    parser = MakeArgumentParser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors
        return e.code if isinstance(e.code, int) else EXIT_INPUT_ERROR
    run = getattr(args, "_run", None)
    if run is None:
        parser.print_usage(sys.stderr)
        PrintError(None, "a command is required")
        return EXIT_INPUT_ERROR
    try:
        return run(args)
    except LinkFailureError as e:
        PrintError(args.command, e)
        return EXIT_HARDWARE_ERROR
    except ShapeServoError as e:
        PrintError(args.command, e)
        return EXIT_INPUT_ERROR


def ConsoleMain(argv: Sequence[str] | None = None) -> None:
    """Entry point of the ``drake-shapeservo`` script and ``python -m``.

    Like ``sys.exit(main(argv))``, with two things that belong to a
    process, not to the library:

    - ``LP_NUM_THREADS=0`` unless the user set it: Mesa's llvmpipe (the
      software GL of a machine without a GPU) then rasterizes in the
      rendering thread instead of handing each frame to worker threads,
      which on the project's 2-core machines fought the simulation for the
      cores (inline rendering was measured 10-15 % faster). It must be set
      before the first GL context exists, hence here, before any
      subcommand runs; GPU drivers ignore it.
    - after a hardware link failure (exit code 3) the process ends at
      once, skipping the interpreter's teardown of pydrake (about 0.25 s
      here), so a controller whose driver died is gone within half a
      second of the last status.

    Args:
        argv: as for :func:`main`; None (the console script) means
            ``sys.argv[1:]``.
    """
    os.environ.setdefault("LP_NUM_THREADS", "0")
    code = main(argv)
    if code == EXIT_HARDWARE_ERROR:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
