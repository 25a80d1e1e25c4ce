"""What the subcommands share: their table row, argument types, options.

A subcommand module defines ``COMMAND``, a :class:`Subcommand` whose
``add_arguments`` declares its options (with the helpers here for the ones
several subcommands take: scenario selection, ``--lcm-url``, ``--json``,
``--output``, ``--duration``) and whose ``run`` does the work.

Nothing here imports Drake: ``fit`` and ``--help`` do not pay for it.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence


@dataclasses.dataclass(frozen=True)
class Subcommand:
    """One row of the command line's table of subcommands.

    Attributes:
      name: the subcommand as typed, e.g. ``validate-jacobian``.
      help: one line for ``drake-shapeservo --help`` (lower case, no final
        full stop); capitalized, it is the subcommand's description.
      add_arguments: declares the subcommand's options on its parser.
      run: does the work and returns the exit code (0); raises a
        ShapeServoError for what the user can fix.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# ---- argument types (argparse's type=) --------------------------------------


def _Convert(text: str, convert: Callable[[str], float], expected: str):
    try:
        return convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {expected}, got {text!r}"
        ) from None


def FiniteFloat(text: str) -> float:
    """Parses a finite number; raises argparse.ArgumentTypeError if not."""
    value = _Convert(text, float, "a number")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(
            f"expected a finite number, got {text!r}"
        )
    return value


def NonNegativeMetres(text: str) -> float:
    """Parses a finite length >= 0 in metres."""
    value = _Convert(text, float, "a length in metres")
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(
            f"expected a finite length >= 0 in metres, got {text!r}"
        )
    return value


def PositiveMetres(text: str) -> float:
    """Parses a finite length > 0 in metres."""
    value = NonNegativeMetres(text)
    if value == 0.0:
        raise argparse.ArgumentTypeError(
            f"expected a length > 0 in metres, got {text!r}"
        )
    return value


def PositiveSeconds(text: str) -> float:
    """Parses a finite duration > 0 in seconds."""
    value = FiniteFloat(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def PositiveInt(text: str) -> int:
    """Parses an integer >= 1."""
    value = _Convert(text, int, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected >= 1, got {text!r}")
    return value


# ---- options several subcommands take ---------------------------------------


def AddScenarioArguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--scenario NAME | --scenario-file FILE [--name NAME]``."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--scenario",
        metavar="NAME",
        help="a scenario of the project's models/scenarios.yaml (default "
        "paper_bend)",
    )
    group.add_argument(
        "--scenario-file",
        metavar="FILE",
        help="a YAML file of named scenarios; with --name to pick one",
    )
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="the scenario to use from --scenario-file",
    )


def LoadScenarioArg(args: argparse.Namespace):
    """Returns the Scenario the options of AddScenarioArguments name.

    Raises:
      ScenarioError: no such file or scenario, or an invalid one.
    """
    # Imported here: Drake's import cost is not paid by `fit`.
    from drake_shapeservo.scenario import LoadScenario

    if args.scenario_file:
        return LoadScenario(args.name, filename=args.scenario_file)
    return LoadScenario(args.scenario)


def AddLcmUrlArgument(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    *,
    default: str | None = None,
    help: str = "LCM URL (default: the scenario's hardware.lcm)",
) -> None:
    """Adds ``--lcm-url URL``; None (the default) keeps the scenario's."""
    parser.add_argument("--lcm-url", default=default, metavar="URL", help=help)


def WithLcmUrl(scenario, url: str | None):
    """Returns ``scenario`` with ``hardware.lcm.lcm_url`` set to ``url``.

    Args:
      scenario: a Scenario (left unchanged).
      url: the ``--lcm-url`` option; None returns ``scenario`` itself.
    """
    if url is None:
        return scenario
    lcm = dataclasses.replace(scenario.hardware.lcm, lcm_url=url)
    hardware = dataclasses.replace(scenario.hardware, lcm=lcm)
    return dataclasses.replace(scenario, hardware=hardware)


def AddJsonArgument(parser: argparse.ArgumentParser, *, help: str) -> None:
    """Adds ``--json``; ``help`` says what is printed."""
    parser.add_argument("--json", action="store_true", help=help)


def AddOutputArgument(
    parser: argparse.ArgumentParser,
    *,
    help: str,
    default: str | None = None,
    metavar: str = "DIR",
) -> None:
    """Adds ``--output DIR`` (or FILE); ``help`` says what goes there."""
    parser.add_argument("--output", metavar=metavar, default=default, help=help)


def AddDurationArgument(
    parser: argparse.ArgumentParser,
    *,
    help: str,
    default: float | None = None,
) -> None:
    """Adds ``--duration S`` (seconds > 0)."""
    parser.add_argument(
        "--duration",
        type=PositiveSeconds,
        default=default,
        metavar="S",
        help=help,
    )


def FormatVector(values: Sequence[float]) -> str:
    """Returns ``[+0.12345, -1.00000, ...]``, five decimals, signed."""
    return "[" + ", ".join(f"{v:+.5f}" for v in values) + "]"
