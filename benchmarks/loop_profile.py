"""Where the closed loop's time goes, per component (issue 10).

Profiles one closed-loop run (default paper_bend, 4 s simulated, its
default settings) with cProfile, in this process, and prints, per
simulated second, the seconds (cProfile's wall clock: run it on a quiet
machine) of

- the station's own work, which the loop cannot avoid: the plant step and
  the Systems framework (the C++ time of ``Simulator.AdvanceTo``), the
  depth render (RenderEngineVtk in software GL: the C++ time of the
  camera's input evaluation), the depth noise and the camera scene's
  frame poses;
- the loop's own work: the cloud processing (and, of it, the
  k-nearest-neighbour query), the arc fit, the controller (its Jacobian
  and law, and the forward kinematics it evaluates first in a step), the
  pose integrator, the run's log (with the true centreline it alone
  reads), and the rest (Python glue between systems);

and so the loop's speed as a share of the station's (station's own work
over the total; 1 if the loop's own work cost nothing).
A component's time is its function's cumulative time, so a cached value
(the forward kinematics, X_WE) counts where it is first evaluated in a
step. cProfile slows Python code (the loop's own work) more than C++ code,
so the shares are upper bounds for the loop's own work::

    python benchmarks/loop_profile.py [--scenario paper_bend] [--duration 4]
"""

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("LP_NUM_THREADS", "0")

_EVAL = "<built-in method pydrake.systems.framework.Eval>"
_ADVANCE = "<built-in method pydrake.systems.analysis.AdvanceTo>"

# (label, module path suffix, function, station's own work?)
_COMPONENTS = (
    ("depth noise", "sim/depth_noise.py", "ApplyDepthNoise", True),
    ("camera scene poses", "sim/camera.py", "_CalcFramePoses", True),
    (
        "true centreline (for the log)",
        "sim/station.py",
        "_CalcCenterline",
        False,
    ),
    (
        "cloud processing",
        "perception/depth_cloud_processor.py",
        "_CalcRodPoints",
        False,
    ),
    ("arc fit", "perception/arc_estimator.py", "_Step", False),
    ("controller", "control/controller.py", "_Update", False),
    ("pose integrator", "control/pose_integrator.py", "_Update", False),
    ("run log", "closed_loop/run_log.py", "_CalcVector", False),
)
_NN = ("perception/cloud_processing.py", "NearestNeighbours")


def _Find(stats: dict, suffix: str, function: str):
    for key, value in stats.items():
        if key[0].endswith(suffix) and key[2] == function:
            return value
    return None


def Breakdown(stats: pstats.Stats, total: float) -> list:
    """(label, s, station's own?) per component, the rest last: cProfile's
    seconds (wall clock), ``total`` the run's."""
    raw = stats.stats
    rows = []
    advance = [v for k, v in raw.items() if k[2] == _ADVANCE]
    rows.append(
        (
            "plant step and framework (C++)",
            advance[0][2] if advance else 0.0,
            True,
        )
    )
    render = 0.0
    for key, value in raw.items():
        if key[2] == _EVAL:
            for caller, entry in value[4].items():
                if caller[0].endswith("sim/camera.py") and caller[2] == (
                    "_CalcDepth"
                ):
                    render += entry[2]
    rows.append(("depth render (C++, VTK)", render, True))
    for label, suffix, function, own in _COMPONENTS:
        value = _Find(raw, suffix, function)
        rows.append((label, value[3] if value else 0.0, own))
    nn = _Find(raw, *_NN)
    rows.append(("  of which k-nearest neighbours", nn[3] if nn else 0.0, None))
    counted = sum(s for _, s, own in rows if own is not None)
    rows.append(("rest (Python glue)", max(total - counted, 0.0), False))
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_bend")
    parser.add_argument("--duration", type=float, default=4.0)
    args = parser.parse_args(argv)
    from drake_shapeservo.closed_loop.build import BuildClosedLoop
    from drake_shapeservo.closed_loop.simulate import SimulateClosedLoop
    from drake_shapeservo.scenario import LoadScenario

    loop = BuildClosedLoop(LoadScenario(args.scenario))
    # cProfile's own clock (wall time) for the total too, so the parts add
    # up to it; a CPU-time profiler's clock calls would slow Python more.
    profile = cProfile.Profile()
    wall = time.perf_counter()
    profile.enable()
    log = SimulateClosedLoop(loop, duration=args.duration, progress=False)
    profile.disable()
    wall = time.perf_counter() - wall
    rows = Breakdown(pstats.Stats(profile), wall)
    per_s = 1.0 / args.duration
    print(
        f"loop profile: {args.scenario}, {args.duration:g} s simulated, "
        f"{wall * per_s:.3f} s per simulated s under cProfile (RTF "
        f"{log.real_time_factor:.2f}); load {os.getloadavg()[0]:.2f}"
    )
    print(f"{'component':<34} {'s / sim s':>13} {'share':>6}")
    for label, seconds, own in rows:
        tag = "" if own is None else ("  station" if own else "  loop")
        print(f"{label:<34} {seconds * per_s:13.3f} {seconds / wall:6.1%}{tag}")
    station = sum(s for _, s, own in rows if own)
    print(
        f"station's own work: {station / wall:.1%} of the loop's time, so "
        f"the loop runs at about {station / wall:.2f} of the station's speed"
        " (1.00 if its own work cost nothing)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
