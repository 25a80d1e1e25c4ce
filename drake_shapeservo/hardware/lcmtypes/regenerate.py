"""Regenerates the committed Python LCM bindings from the ``.lcm`` sources.

Run ``python -m drake_shapeservo.hardware.lcmtypes.regenerate`` after editing a
``.lcm`` file, or ``... --check`` to verify the committed bindings are what
lcm-gen produces now (exit status 1 if not).
"""

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from drake_shapeservo.common.errors import ShapeServoError

LCMTYPES_DIR = Path(__file__).resolve().parent
"""The directory holding the ``.lcm`` sources."""

LCM_PACKAGE = "drake_ur_driver"
"""The LCM package the sources declare; lcm-gen writes it as a subdirectory."""


class LcmGenNotFoundError(ShapeServoError, RuntimeError):
    """Raised when no ``lcm-gen`` executable can be found."""


def FindLcmGen() -> Path:
    """Returns the ``lcm-gen`` executable.

    Looks next to ``sys.executable`` first (the ``lcm`` wheel installs it in
    the environment's ``bin``), then on ``PATH``.

    Raises:
        LcmGenNotFoundError: if neither place has one.
    """
    beside = Path(sys.executable).parent / "lcm-gen"
    if beside.is_file():
        return beside
    found = shutil.which("lcm-gen")
    if found is not None:
        return Path(found)
    raise LcmGenNotFoundError(
        f"lcm-gen is neither next to {sys.executable} nor on PATH; install "
        "the 'lcm' package (pip install lcm) into this environment."
    )


def LcmSources() -> list[Path]:
    """Returns the ``.lcm`` sources, sorted by name."""
    return sorted(LCMTYPES_DIR.glob("*.lcm"))


def GenerateLcmTypes(*, output_dir: Path, lcm_gen: Path | None = None) -> Path:
    """Runs lcm-gen on every source, writing Python bindings.

    Args:
        output_dir: The directory to write into; lcm-gen creates
            ``output_dir/drake_ur_driver/``.
        lcm_gen: The lcm-gen executable; found with FindLcmGen() if None.

    Returns:
        The generated package directory ``output_dir/drake_ur_driver``.

    Raises:
        LcmGenNotFoundError: if lcm_gen is None and none can be found.
        RuntimeError: if lcm-gen fails (its stderr is in the message).
    """
    if lcm_gen is None:
        lcm_gen = FindLcmGen()
    output_dir = Path(output_dir)
    package_dir = output_dir / LCM_PACKAGE
    # lcm-gen appends to an existing __init__.py instead of rewriting it, so
    # start from an empty package directory to get a reproducible file.
    if package_dir.exists():
        for generated in package_dir.glob("*.py"):
            generated.unlink()
    command = [str(lcm_gen), "--python", "--ppath", str(output_dir)]
    command += [str(source) for source in LcmSources()]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(
            f"lcm-gen failed (exit {result.returncode}) on "
            f"{' '.join(command)}:\n{result.stderr}"
        )
    return package_dir


def DiffGeneratedLcmTypes(*, lcm_gen: Path | None = None) -> list[str]:
    """Returns the names of committed bindings that differ from lcm-gen's.

    Generates into a temporary directory and compares byte for byte with
    ``drake_ur_driver/``; a file present on only one side counts as
    differing. An empty list means the committed code is up to date.
    """
    committed_dir = LCMTYPES_DIR / LCM_PACKAGE
    with tempfile.TemporaryDirectory() as temp:
        fresh_dir = GenerateLcmTypes(output_dir=Path(temp), lcm_gen=lcm_gen)
        fresh = {p.name: p.read_bytes() for p in fresh_dir.glob("*.py")}
    committed = {p.name: p.read_bytes() for p in committed_dir.glob("*.py")}
    names = sorted(set(fresh) | set(committed))
    return [name for name in names if fresh.get(name) != committed.get(name)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check",
        action="store_true",
        help="only compare the committed bindings with lcm-gen's output",
    )
    args = parser.parse_args(argv)
    if args.check:
        differing = DiffGeneratedLcmTypes()
        if differing:
            print(f"Out of date: {', '.join(differing)}; run without --check.")
            return 1
        print("Generated LCM bindings are up to date.")
        return 0
    package_dir = GenerateLcmTypes(output_dir=LCMTYPES_DIR)
    print(f"Regenerated {package_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
