"""Speed of the closed loop against a pinned older commit, side by side.

This machine's speed swings by 2x from hour to hour, so an RTF measured
today is not comparable with one measured yesterday. This benchmark runs,
in ONE invocation, alternating subprocesses of

- ``new``: the loop of this checkout (closed_loop.BuildClosedLoop +
  SimulateClosedLoop, the path ``drake-shapeservo simulate`` runs, its
  loggers included);
- ``old``: the loop of another checkout (``--base``, by default the
  pinned commit cd2e6fa checked out at /tmp/base: ``git worktree add
  --detach /tmp/base cd2e6fa``), run through its own RunClosedLoop (its
  per-frame Python log included, as its ``simulate`` ran it);
- ``station``: this checkout's station alone holding q0 with the camera on
  (the camera-on, holding case of station_benchmark.py: same plant, same
  renders, no perception or control),
- ``replay``: this checkout's station alone, camera on, replaying the
  joint commands of one closed-loop run of this checkout (recorded in the
  same subprocess first, untimed): the plant moves and the rod bends as
  in the loop, so the plant's work per step is the loop's (a moving,
  bending rod costs the solver more than a still one),

each with PYTHONPATH set to its checkout, ``--repeats`` times in the order
new, old, station (reversed on every other round, so that neither side
always runs first after the other). Every subprocess simulates the
scenario (default paper_bend, its default settings: camera 848x480 at
30 Hz, 2 ms plant steps) for ``--duration`` simulated seconds (default the
scenario's own duration, 15 s) and reports its real-time factor
(simulated s / wall s of the simulation alone; set-up is not timed). The
report gives the median RTF of each, the ratio new / old (the speed-up)
and the loop's share of the station's speed, loop RTF / station RTF (1 if
perception and control cost nothing), against the holding and the
replaying station, each also per round. The replaying station is the
denominator that measures what the definition says: with it, a loop whose
perception and control cost nothing would score 1.

``--clock cpu`` times every run by its process's CPU time instead of the
wall clock (simulated s per CPU s): when other jobs share the cores, a
wall-clock RTF measures the load as much as the code (RTFs of one run
swung 2.3x within one round here), the CPU time much less.

Both loops render inline (LP_NUM_THREADS=0): the old commit's camera
module set it itself, this checkout's entry points set it (see
sim/camera.py), and this script sets it for every subprocess.

Run: python benchmarks/loop_benchmark.py [--json] [--repeats 3]
     [--duration S] [--scenario paper_bend] [--base /tmp/base]
     [--clock wall|cpu]
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

_NEW_ROOT = Path(__file__).resolve().parent.parent
_DEFAULT_BASE = Path("/tmp/base")
_BASE_COMMIT = "cd2e6fa"
_SETTLE = 0.2  # s simulated by the station before timing.


def _LoopRtf(scenario_name: str, duration: float | None) -> dict:
    """In a worker: one closed-loop run of the checkout on sys.path."""
    from drake_shapeservo.scenario import LoadScenario

    scenario = LoadScenario(scenario_name)
    t0 = time.perf_counter()
    try:
        from drake_shapeservo.closed_loop.build import BuildClosedLoop
        from drake_shapeservo.closed_loop.simulate import SimulateClosedLoop
    except ImportError:  # The flat layout before the layered package.
        from drake_shapeservo.closed_loop import RunClosedLoop

        result = RunClosedLoop(scenario, duration=duration, progress=False)
        return {
            "rtf": float(result.metrics["real_time_factor"]),
            "wall_s": time.perf_counter() - t0,
            "y_end": np.asarray(result.log["y"])[-1].tolist(),
        }
    loop = BuildClosedLoop(scenario)
    log = SimulateClosedLoop(loop, duration=duration, progress=False)
    return {
        "rtf": float(log.real_time_factor),
        "wall_s": time.perf_counter() - t0,
        "y_end": log.y[-1].tolist(),
    }


def _StationSimulator(station, source):
    """An initialized Simulator of ``station`` with its ``ur3.position``
    input fed by the system ``source``."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    builder.AddNamedSystem("commands", source)
    builder.Connect(
        source.get_output_port(), station.GetInputPort("ur3.position")
    )
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator


def _MeasuredJoints(station, simulator) -> np.ndarray:
    """The UR3's measured joint positions [rad] in the simulator's state."""
    return np.array(
        station.GetOutputPort("ur3.position_measured").Eval(
            station.GetMyContextFromRoot(simulator.get_context())
        )
    )


def _StationRtf(scenario_name: str, duration: float | None) -> dict:
    """In a worker: the station alone, camera on, holding q0."""
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sim.station import MakeSimulatedStation

    scenario = LoadScenario(scenario_name)
    duration = scenario.duration if duration is None else duration
    station, _ = MakeSimulatedStation(scenario)
    simulator = _StationSimulator(
        station, ConstantVectorSource(np.asarray(scenario.robot.q0))
    )
    simulator.AdvanceTo(_SETTLE)
    t0 = time.perf_counter()
    simulator.AdvanceTo(_SETTLE + duration)
    return {"rtf": duration / (time.perf_counter() - t0)}


def _LoopCommands(scenario, duration: float | None):
    """The joint commands of one closed-loop run (untimed): (times (K,),
    commands (K, 6), duration, q_end): the station's ``ur3.position``
    input after every simulator step, the time simulated and the UR3's
    measured joint positions [rad] at its end."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from drake_shapeservo.closed_loop.build import BuildClosedLoop

    duration = scenario.duration if duration is None else duration
    loop = BuildClosedLoop(scenario)
    station = loop.systems.station
    command = station.GetInputPort("ur3.position")
    times, commands = [], []

    def record(root_context):
        context = station.GetMyContextFromRoot(root_context)
        times.append(root_context.get_time())
        commands.append(np.array(command.Eval(context)))
        return EventStatus.Succeeded()

    simulator = Simulator(loop.diagram)
    simulator.set_monitor(record)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    q_end = _MeasuredJoints(station, simulator)
    # The monitor also runs at Initialize (t = 0), and steps can end a
    # round-off apart (k / fps against sums of 2 ms): keep the last.
    times = np.array(times)
    last = np.r_[np.diff(times) > 1e-12, True]
    return times[last], np.array(commands)[last], duration, q_end


def _ReplayRtf(scenario_name: str, duration: float | None) -> dict:
    """In a worker: the station alone, camera on, replaying the joint
    commands of one closed-loop run of this checkout (recorded first,
    untimed): the same plant motion, renders and noise as in the loop, so
    loop RTF / this RTF is the share of the loop's time that is the
    station's (1 if perception and control cost nothing)."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from drake_shapeservo.diagram import WithScenarioFaults
    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sim.station import MakeSimulatedStation

    scenario = LoadScenario(scenario_name)
    times, commands, duration, q_loop_end = _LoopCommands(scenario, duration)
    # The monitor runs at the end of a step, before the updates due at its
    # time t_k: the command it saw is the one the plant's update at t_k
    # reads. Hold it from just before t_k.
    trajectory = PiecewisePolynomial.ZeroOrderHold(times - 1e-9, commands.T)
    station = WithScenarioFaults(scenario, MakeSimulatedStation(scenario)[0])
    simulator = _StationSimulator(station, TrajectorySource(trajectory))
    t0 = time.perf_counter()
    simulator.AdvanceTo(duration)
    rtf = duration / (time.perf_counter() - t0)
    q_end = _MeasuredJoints(station, simulator)
    return {
        "rtf": rtf,
        # How far the replayed arm ends from where the loop's arm ended:
        # the replay's check (0: the same commands at the same steps).
        "q_end_vs_loop_rad": float(np.max(np.abs(q_end - q_loop_end))),
    }


def _Worker(args) -> int:
    if args.clock == "cpu":
        # Every RTF here (the old RunClosedLoop's and SimulateClosedLoop's
        # own included) is simulated time over a time.perf_counter()
        # interval; on the process's CPU clock it no longer counts the
        # time other processes hold the cores (renders are inline, so the
        # process's CPU time is all its work).
        time.perf_counter = time.process_time
    measure = {
        "loop": _LoopRtf,
        "station": _StationRtf,
        "replay": _ReplayRtf,
    }[args.worker]
    result = measure(args.scenario, args.duration)
    sys.stdout.write("RESULT " + json.dumps(result) + "\n")
    return 0


def _RunWorker(kind: str, root: Path, args) -> dict:
    """Runs one measurement in a fresh interpreter on checkout ``root``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root)
    env.setdefault("LP_NUM_THREADS", "0")
    env.setdefault("MPLBACKEND", "Agg")
    command = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        kind,
        "--scenario",
        args.scenario,
        "--clock",
        args.clock,
    ]
    if args.duration is not None:
        command += ["--duration", str(args.duration)]
    # Run from the checkout's root so nothing else is importable first.
    done = subprocess.run(
        command, cwd=root, env=env, capture_output=True, text=True
    )
    lines = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(
            f"{kind} worker on {root} failed ({done.returncode}):\n"
            f"{done.stderr[-3000:]}"
        )
    return json.loads(lines[-1][len("RESULT ") :])


def _Measure(args) -> dict:
    base = Path(args.base).resolve()
    if not (base / "drake_shapeservo").is_dir():
        raise SystemExit(
            f"no checkout at {base}: make one with `git worktree add "
            f"--detach {base} {_BASE_COMMIT}` or pass --base."
        )
    runs = [("new", "loop", _NEW_ROOT), ("old", "loop", base)]
    runs.append(("station", "station", _NEW_ROOT))
    runs.append(("replay", "replay", _NEW_ROOT))
    rounds = []
    for r in range(args.repeats):
        order = runs if r % 2 == 0 else runs[::-1]
        row = {}
        for name, kind, root in order:
            row[name] = _RunWorker(kind, root, args)
            if not args.json:
                print(
                    f"  round {r + 1}: {name:7s} RTF {row[name]['rtf']:.3f}",
                    file=sys.stderr,
                    flush=True,
                )
        rounds.append(row)
    median = {
        name: float(np.median([row[name]["rtf"] for row in rounds]))
        for name, _, _ in runs
    }
    return {
        "scenario": args.scenario,
        "duration_s": args.duration,
        "repeats": args.repeats,
        "clock": args.clock,
        "base": str(base),
        "median_rtf": median,
        "speedup_new_vs_old": median["new"] / median["old"],
        "loop_vs_station_new": median["new"] / median["station"],
        "loop_vs_station_old": median["old"] / median["station"],
        "loop_vs_replay_new": median["new"] / median["replay"],
        "loop_vs_replay_old": median["old"] / median["replay"],
        "per_round": [
            {
                "rtf": {k: v["rtf"] for k, v in row.items()},
                "speedup": row["new"]["rtf"] / row["old"]["rtf"],
                "loop_vs_station": row["new"]["rtf"] / row["station"]["rtf"],
                "loop_vs_replay": row["new"]["rtf"] / row["replay"]["rtf"],
            }
            for row in rounds
        ],
        "y_end": {k: rounds[-1][k].get("y_end") for k in ("new", "old")},
    }


def _PrintReport(result: dict) -> None:
    m = result["median_rtf"]
    duration = result["duration_s"]
    print(
        f"loop benchmark: {result['scenario']} "
        f"({'its duration' if duration is None else f'{duration} s'}), "
        f"{result['repeats']} rounds, {result['clock']} clock, old = "
        f"{result['base']}"
    )
    print(
        f"  median RTF: new {m['new']:.3f}, old {m['old']:.3f}, "
        f"station alone (camera on) {m['station']:.3f}, station "
        f"replaying the loop's commands {m['replay']:.3f}"
    )
    print(f"  speed-up new / old: {result['speedup_new_vs_old']:.2f}x")
    print(
        "  loop RTF / station RTF: new "
        f"{result['loop_vs_station_new']:.3f}, old "
        f"{result['loop_vs_station_old']:.3f} (holding); against the "
        f"replaying station: new {result['loop_vs_replay_new']:.3f}, old "
        f"{result['loop_vs_replay_old']:.3f}"
    )
    for k, row in enumerate(result["per_round"]):
        print(
            f"  round {k + 1}: new {row['rtf']['new']:.3f} old "
            f"{row['rtf']['old']:.3f} station {row['rtf']['station']:.3f} "
            f"replay {row['rtf']['replay']:.3f} -> {row['speedup']:.2f}x, "
            f"loop/station {row['loop_vs_station']:.3f}, loop/replay "
            f"{row['loop_vs_replay']:.3f}"
        )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated s per run (default: the scenario's duration)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="rounds")
    parser.add_argument("--scenario", default="paper_bend")
    parser.add_argument(
        "--base",
        default=str(_DEFAULT_BASE),
        help=f"checkout of the old code (default {_DEFAULT_BASE}, at "
        f"{_BASE_COMMIT})",
    )
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="time RTFs by the wall clock (the RTF) or by each process's "
        "CPU time (robust when other jobs share the cores)",
    )
    parser.add_argument(
        "--worker",
        choices=("loop", "station", "replay"),
        help=argparse.SUPPRESS,
    )
    args = parser.parse_args(argv)
    if args.worker:
        return _Worker(args)
    result = _Measure(args)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _PrintReport(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
