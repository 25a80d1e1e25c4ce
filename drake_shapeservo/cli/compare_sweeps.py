"""``drake-shapeservo compare-sweeps``: two sweeps of the same tasks, paired.

::

    drake-shapeservo compare-sweeps A B [--labels NAME_A NAME_B]
                                        [--output FILE]

A and B are sweep output directories or records.csv files of the same
tasks (see :mod:`drake_shapeservo.sweep.compare`). Prints the comparison as
markdown (and writes it to ``--output``). Sweeps of different tasks, or a
source without records, are ShapeServoErrors (exit 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_shapeservo.cli.options import Subcommand


def AddCompareSweepsArguments(parser: argparse.ArgumentParser) -> None:
    """Declares the compare-sweeps subcommand's arguments on ``parser``."""
    parser.add_argument(
        "a",
        metavar="A",
        help="the first sweep: its output directory or records.csv",
    )
    parser.add_argument(
        "b", metavar="B", help="the second sweep, of the same tasks"
    )
    parser.add_argument(
        "--labels",
        nargs=2,
        metavar=("NAME_A", "NAME_B"),
        help="names of the sweeps in the tables (default: A's and B's paths)",
    )
    parser.add_argument(
        "--output", metavar="FILE", help="also write the markdown to FILE"
    )


def RunCompareSweepsCommand(args: argparse.Namespace) -> int:
    """Compares, prints, writes; returns 0."""
    from drake_shapeservo.sweep.compare import (
        CompareSweeps,
        ComparisonMarkdown,
        ReadSweepRows,
    )

    label_a, label_b = args.labels or _DefaultLabels(args.a, args.b)
    comparison = CompareSweeps(
        ReadSweepRows(args.a),
        ReadSweepRows(args.b),
        label_a=label_a,
        label_b=label_b,
    )
    text = ComparisonMarkdown(comparison)
    print(text, end="")
    if args.output:
        Path(args.output).write_text(text)
    return 0


def _DefaultLabels(a: str, b: str) -> tuple[str, str]:
    """A directory's name; a records.csv's directory's name, another
    file's name without .csv; ``(A)`` and ``(B)`` added if they are the
    same."""

    def Label(source: str) -> str:
        path = Path(source).resolve()
        if path.name == "records.csv":
            return path.parent.name
        return path.stem if path.suffix == ".csv" else path.name

    label_a, label_b = Label(a), Label(b)
    if label_a == label_b:
        return f"{label_a} (A)", f"{label_b} (B)"
    return label_a, label_b


COMMAND = Subcommand(
    name="compare-sweeps",
    help="compare two sweeps of the same tasks task by task: the tasks each "
    "won or lost, and paired tests of the rates and errors",
    add_arguments=AddCompareSweepsArguments,
    run=RunCompareSweepsCommand,
)
