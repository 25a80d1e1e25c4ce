"""Where the closed loop's C++ time goes: a native profile with Linux perf.

`loop_profile.py` splits the loop's time into the station's own work and
the loop's, with cProfile, which sees Drake's C++ as one opaque call
(``Simulator.AdvanceTo``, the camera's ``Eval``). This script samples the
whole process, C++ and Python alike, with ``perf record -g`` while one
closed-loop run simulates (set-up excluded: perf runs the loop as its
child with its events off, and the child switches them on through perf's
control FIFO once the Diagram is built), and prints each part's share of
the samples:

- the plant step (``MultibodyPlant::CalcStepDiscrete``, inclusive), and in
  it the free-motion velocities (articulated-body algorithm), the SAP
  problem's linear dynamics matrix (mass matrix), the contact query and
  the SAP solve itself;
- the framework's cache invalidation (``DependencyTracker``), inclusive;
- the depth render: VTK's side (``GeometryState::RenderDepthImage``,
  inclusive) and Mesa's software rasterizer (the shared objects
  ``swrast_dri.so``, ``libLLVM`` and llvmpipe's JIT-compiled code, whose
  frames perf cannot unwind to their callers, so they are counted by
  where the samples land);
- and by where samples land (self time): the Python interpreter, numpy,
  scipy's k-d tree, the C library (malloc, memmove).

Inclusive shares overlap their indented parts; the self-time rows do not
overlap each other but do overlap the inclusive ones. Needs ``perf``
(Debian's linux-perf, 5.10 or newer for ``--control=fifo:``) and permission to
profile one's own processes (``/proc/sys/kernel/perf_event_paranoid``
<= 2)::

    python benchmarks/native_profile.py [--scenario paper_bend]
        [--duration 4] [--frequency 999]
"""

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("LP_NUM_THREADS", "0")

# (label, a substring of the symbol, indented under the row before?)
_MBP = "drake::multibody::"
INCLUSIVE = (
    (
        "plant step (MultibodyPlant, SAP)",
        _MBP + "MultibodyPlant<double>::CalcStepDiscrete",
        False,
    ),
    (
        "free-motion velocities (ABA)",
        _MBP + "internal::SapDriver<double>::CalcFreeMotionVelocities",
        True,
    ),
    (
        "linear dynamics (mass matrix)",
        _MBP + "internal::SapDriver<double>::CalcLinearDynamicsMatrix",
        True,
    ),
    (
        "contact query",
        _MBP + "internal::DiscreteUpdateManager<double>::"
        "EvalDiscreteContactPairs",
        True,
    ),
    ("SAP solve", "SapSolver<double>::SolveWithGuess", True),
    (
        "cache invalidation (framework)",
        "drake::systems::DependencyTracker::NotifySubscribers",
        False,
    ),
    (
        "depth render, VTK's side",
        "drake::geometry::GeometryState<double>::RenderDepthImage",
        False,
    ),
)
# (label, substrings of the shared objects where the samples land)
SELF_BY_OBJECT = (
    ("software rasterizer (Mesa)", ("swrast_dri", "libLLVM", "[JIT]")),
    ("Python interpreter", ("libpython",)),
    ("numpy", ("_multiarray_umath", "_generator", "_pcg64")),
    ("scipy k-d tree", ("_ckdtree",)),
    ("C library (malloc, memmove)", ("libc.so",)),
    ("Drake (libdrake.so, self)", ("libdrake",)),
)

# The profiled child's whole run, set-up included, may take this long [s].
_TIMEOUT_S = 1800.0

_ROW = re.compile(r"^\s*([0-9.]+)%\s+(?:([0-9.]+)%\s+)?(.*\S)\s*$")


def _Rows(text: str):
    """The regex matches (_ROW) of a perf report's rows: comment (``#``),
    blank and other lines skipped."""
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            match = _ROW.match(line)
            if match is not None:
                yield match


def ParseReport(
    text: str, *, children: bool, counts: bool = False
) -> list[tuple[float, str]]:
    """The rows of a ``perf report --stdio -g none`` output.

    Args:
        text: the report.
        children: whether it is a ``--children`` report, whose rows have
            two percentage columns (children, self); rows with one are
            then skipped.
        counts: whether it has a sample-count column after the
            percentages (``-n``), which is then dropped from the name.

    Returns:
        (percent of the samples, name) per row: the first percentage, and
        everything after the percentages with perf's ``[.] `` / ``[k] ``
        marker removed. Comment (``#``) and blank lines are skipped.
    """
    rows = []
    for match in _Rows(text):
        if children and match.group(2) is None:
            continue
        name = match.group(3)
        if counts:
            name = re.sub(r"^[0-9]+\s+", "", name)
        name = re.sub(r"^\[[.k]\]\s+", "", name)
        rows.append((float(match.group(1)), name))
    return rows


def InclusiveShares(
    rows: list[tuple[float, str]], patterns=INCLUSIVE
) -> list[tuple[str, float | None, bool]]:
    """Each pattern's inclusive share of the samples.

    Args:
        rows: ParseReport of a ``--children --sort sym`` report.
        patterns: (label, symbol substring, indented) triples.

    Returns:
        (label, share [%] or None, indented) per pattern: the largest
        children total among the symbols containing the substring (the
        largest: a function that calls itself, or has several
        instantiations, appears more than once); None if no symbol does
        (renamed or inlined in another Drake).
    """
    out = []
    for label, needle, indented in patterns:
        shares = [p for p, name in rows if needle in name]
        out.append((label, max(shares) if shares else None, indented))
    return out


def SelfShares(
    rows: list[tuple[float, str]], groups=SELF_BY_OBJECT
) -> list[tuple[str, float]]:
    """Each group's self share of the samples.

    Args:
        rows: ParseReport of a ``--no-children --sort dso`` report.
        groups: (label, shared-object name substrings) pairs.

    Returns:
        (label, share [%]) per group: the sum over the shared objects
        whose names contain one of its substrings (0 if none ran).
    """
    return [
        (label, sum(p for p, name in rows if any(s in name for s in needles)))
        for label, needles in groups
    ]


def SampleCount(text: str) -> int:
    """The samples of a ``perf report --stdio -n -g none --sort dso``
    output: the sum of its rows' sample-count column."""
    total = 0
    for match in _Rows(text):
        count = re.match(r"[0-9]+\s", match.group(3))
        if count is not None:
            total += int(count.group(0))
    return total


def _Report(data: Path, *args: str) -> str:
    return subprocess.run(
        ["perf", "report", "-i", str(data), "--stdio", "-g", "none", *args],
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def _Child(args) -> int:
    """Under perf: builds the loop with perf's events off, then switches
    them on (perf's control FIFO) for the simulation only."""
    from drake_shapeservo.closed_loop.build import BuildClosedLoop
    from drake_shapeservo.closed_loop.simulate import SimulateClosedLoop
    from drake_shapeservo.scenario import LoadScenario

    loop = BuildClosedLoop(LoadScenario(args.scenario))
    with open(args.control, "w") as control, open(args.ack) as ack:

        def Tell(command: str) -> None:
            control.write(command + "\n")
            control.flush()
            ack.readline()  # perf's "ack": the events are switched.

        Tell("enable")
        cpu = time.process_time()
        SimulateClosedLoop(loop, duration=args.duration, progress=False)
        cpu = time.process_time() - cpu
        Tell("disable")
    print(json.dumps({"cpu_s": cpu}))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_bend")
    parser.add_argument(
        "--duration", type=float, default=4.0, help="simulated s (> 0)"
    )
    parser.add_argument(
        "--frequency", type=int, default=999, help="samples per CPU s [Hz]"
    )
    # perf's control and ack FIFOs: given to the child perf runs.
    parser.add_argument("--control", help=argparse.SUPPRESS)
    parser.add_argument("--ack", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not args.duration > 0 or args.frequency <= 0:
        parser.error("--duration and --frequency must be > 0")
    if (args.control is None) != (args.ack is None):
        parser.error("--control and --ack go together (perf's FIFOs)")
    if args.control:
        return _Child(args)
    if shutil.which("perf") is None:
        print(
            "native_profile.py needs Linux perf on PATH (Debian: apt install "
            "linux-perf); loop_profile.py needs nothing but Python.",
            file=sys.stderr,
        )
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        data, control, ack = (Path(tmp) / n for n in ("data", "ctl", "ack"))
        os.mkfifo(control)
        os.mkfifo(ack)
        # perf runs the loop as its child (no attaching to another process:
        # that needs ptrace rights), its events off until the child, set
        # up, switches them on.
        recorder = subprocess.Popen(
            ["perf", "record", "-F", str(args.frequency), "-g", "-D", "-1",
             f"--control=fifo:{control},{ack}", "-o", str(data), "--",
             sys.executable, __file__, "--scenario", args.scenario,
             "--duration", str(args.duration),
             "--control", str(control), "--ack", str(ack)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # perf and the loop: one group to kill.
        )  # fmt: skip
        try:
            stdout, stderr = recorder.communicate(timeout=_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(recorder.pid, signal.SIGKILL)
            recorder.communicate()
            print(
                f"perf record did not finish within {_TIMEOUT_S:g} s; stopped.",
                file=sys.stderr,
            )
            return 2
        lines = [x for x in stdout.splitlines() if x.startswith("{")]
        if recorder.returncode != 0 or not lines:
            print(
                f"perf record failed ({recorder.returncode}): "
                f"{stderr.strip()[-2000:]}",
                file=sys.stderr,
            )
            return 2
        cpu = json.loads(lines[-1])["cpu_s"]
        symbols = ParseReport(
            _Report(data, "--children", "--sort", "sym"), children=True
        )
        by_object = _Report(data, "--no-children", "-n", "--sort", "dso")
        objects = ParseReport(by_object, children=False, counts=True)
        samples = SampleCount(by_object)
    print(
        f"native profile: {args.scenario}, {args.duration:g} s simulated, "
        f"{cpu / args.duration:.3f} CPU s per simulated s under perf at "
        f"{args.frequency} Hz; {samples} samples over {cpu:.2f} CPU s; "
        f"load {os.getloadavg()[0]:.2f}"
    )
    print(f"{'inclusive (C++ call trees)':<42} {'share':>6}")
    for label, share, indented in InclusiveShares(symbols):
        shown = "not found" if share is None else f"{share:5.1f}%"
        print(f"{('  ' if indented else '') + label:<42} {shown:>6}")
    print(f"{'self, by where the samples land':<42} {'share':>6}")
    for label, share in SelfShares(objects):
        print(f"{label:<42} {share:5.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
