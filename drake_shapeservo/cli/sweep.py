"""``drake-shapeservo sweep``: hundreds of randomised tasks, locally or on Dask.

::

    drake-shapeservo sweep SPEC --output DIR [--workers N]
                                [--scheduler ADDRESS] [--resume] [--quiet]
                                [--tasks 10,24,30-33]

SPEC is a scenario with distributions (see :mod:`drake_shapeservo.sweep`).
Errors a user can cause (a bad spec, records in the way, no scheduler) are
ShapeServoErrors (exit 2). Ctrl-C ends the sweep with exit code
:data:`EXIT_INTERRUPTED` after keeping the finished records.
"""

from __future__ import annotations

import argparse
import sys

from drake_shapeservo.cli.options import Subcommand

EXIT_INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT, as a shell reports it)."""


def _PositiveInt(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a whole number, got {text!r}"
        ) from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected >= 1, got {value}")
    return value


def _TaskList(text: str) -> list[int]:
    """``10,24,30-33`` -> [10, 24, 30, 31, 32, 33]."""
    tasks = []
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected task numbers and ranges such as 10,24,30-33, got "
                f"{text!r}"
            ) from None
        if lo < 0 or hi < lo:
            raise argparse.ArgumentTypeError(
                f"{part.strip()!r}: a task number is >= 0 and a range goes up"
            )
        tasks.extend(range(lo, hi + 1))
    return tasks


def AddSweepArguments(parser: argparse.ArgumentParser) -> None:
    """Declares the sweep subcommand's arguments on ``parser``."""
    parser.add_argument(
        "spec", metavar="SPEC", help="the sweep spec (YAML; see the docs)"
    )
    parser.add_argument(
        "--output",
        required=True,
        metavar="DIR",
        help="where the task records and the summary go",
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=_PositiveInt,
        default=None,
        metavar="N",
        help="local worker processes (default: the number of cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster: the scheduler's address, e.g. "
        "tcp://10.0.0.5:8786 (needs drake_shapeservo[cluster])",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the records of an earlier run of this sweep that match "
        "their task and run the rest",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress line on stderr"
    )
    parser.add_argument(
        "--tasks",
        type=_TaskList,
        default=None,
        metavar="LIST",
        help="run only these tasks of the spec, e.g. 10,24,30-33 (each "
        "sampled as in the whole sweep; the summary covers them only)",
    )


def RunSweepCommand(args: argparse.Namespace) -> int:
    """Runs the sweep the arguments describe; returns the exit code.

    Returns:
      0 when every task has a record (whatever their outcomes), 130 after
      Ctrl-C.
    """
    # Imported here so that --help and the other subcommands do not load
    # pydrake.
    from drake_shapeservo.sweep.runner import RunSweep
    from drake_shapeservo.sweep.summary import (
        FAILURES_MD,
        RECORDS_CSV,
        SummaryTable,
    )

    try:
        result = RunSweep(
            args.spec,
            args.output,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=not args.quiet,
            tasks=args.tasks,
        )
    except KeyboardInterrupt:
        print(
            f"\nsweep interrupted: the finished records are in {args.output};"
            " rerun with --resume to do the rest.",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    stats = result.summary.stats
    counts = ", ".join(f"{k} {v}" for k, v in stats["counts"].items())
    rate = stats["success_rate"]
    rate_text = "-" if rate is None else f"{100 * rate:.1f}%"
    coupling = stats.get("coupling") or "-"
    print(
        f"{stats['num_tasks']} tasks ({result.num_run} run now), coupling "
        f"{coupling}: {counts}; success rate {rate_text} of the tasks that "
        "ran."
    )
    print(SummaryTable(stats, markdown=False))
    print(
        f"records: {result.output_dir / RECORDS_CSV}; failures: "
        f"{result.output_dir / FAILURES_MD}"
    )
    return 0


COMMAND = Subcommand(
    name="sweep",
    help="run a randomised benchmark of many tasks (local processes or a "
    "Dask cluster) and write one record per task and a summary",
    add_arguments=AddSweepArguments,
    run=RunSweepCommand,
)
