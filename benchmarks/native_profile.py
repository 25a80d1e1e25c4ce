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
(Debian's linux-perf, 5.9 or newer for ``--control``) and permission to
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

_ROW = re.compile(r"^\s*([0-9.]+)%\s+(?:([0-9.]+)%\s+)?(.*\S)\s*$")


def ParseReport(text: str, *, children: bool) -> list[tuple[float, str]]:
    """(percent, name) per row of ``perf report --stdio -g none`` output.

    With ``children`` the report has two percentage columns (children,
    self) and the first is returned. Comment lines (``#``) and blank lines
    are skipped; a row's name is everything after its percentages, with
    perf's ``[.] `` / ``[k] `` marker removed.
    """
    rows = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        match = _ROW.match(line)
        if match is None:
            continue
        if children and match.group(2) is None:
            continue
        name = re.sub(r"^\[[.k]\]\s+", "", match.group(3))
        rows.append((float(match.group(1)), name))
    return rows


def InclusiveShares(rows, patterns=INCLUSIVE) -> list[tuple[str, float, bool]]:
    """Each pattern's largest inclusive share [%] among matching symbols
    (a symbol's children total; the largest, because a function that calls
    itself or has several instantiations appears more than once)."""
    out = []
    for label, needle, indented in patterns:
        shares = [p for p, name in rows if needle in name]
        out.append((label, max(shares, default=0.0), indented))
    return out


def SelfShares(rows, groups=SELF_BY_OBJECT) -> list[tuple[str, float]]:
    """Each group's summed self share [%] over the shared objects whose
    names contain one of its substrings."""
    return [
        (label, sum(p for p, name in rows if any(s in name for s in needles)))
        for label, needles in groups
    ]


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
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--frequency", type=int, default=999)
    parser.add_argument("--control", help=argparse.SUPPRESS)
    parser.add_argument("--ack", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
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
        done = subprocess.run(
            ["perf", "record", "-F", str(args.frequency), "-g", "-D", "-1",
             f"--control=fifo:{control},{ack}", "-o", str(data), "--",
             sys.executable, __file__, "--scenario", args.scenario,
             "--duration", str(args.duration),
             "--control", str(control), "--ack", str(ack)],
            capture_output=True,
            text=True,
        )  # fmt: skip
        lines = [x for x in done.stdout.splitlines() if x.startswith("{")]
        if done.returncode != 0 or not lines:
            print(
                f"perf record failed ({done.returncode}): "
                f"{done.stderr.strip()[-2000:]}",
                file=sys.stderr,
            )
            return 2
        cpu = json.loads(lines[-1])["cpu_s"]
        symbols = ParseReport(
            _Report(data, "--children", "--sort", "sym"), children=True
        )
        objects = ParseReport(
            _Report(data, "--no-children", "--sort", "dso"), children=False
        )
    print(
        f"native profile: {args.scenario}, {args.duration:g} s simulated, "
        f"{cpu / args.duration:.3f} CPU s per simulated s under perf at "
        f"{args.frequency} Hz; load {os.getloadavg()[0]:.2f}"
    )
    print(f"{'inclusive (C++ call trees)':<42} {'share':>6}")
    for label, share, indented in InclusiveShares(symbols):
        print(f"{('  ' if indented else '') + label:<42} {share:5.1f}%")
    print(f"{'self, by where the samples land':<42} {'share':>6}")
    for label, share in SelfShares(objects):
        print(f"{label:<42} {share:5.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
