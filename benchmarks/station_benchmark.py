"""Speed of the simulated station (UR3 + SAP-welded rod + depth camera).

For rod discretizations N = 10, 20, 40 on paper_bend (2 ms SAP steps), with
and without the 848x480 camera at 30 Hz, this measures the real-time factor
(simulated s / wall s) of the station

- holding still: ``ur3.position`` fixed at q0, and
- moving slowly: q0 + a 0.5 Hz sinusoid on every joint command whose
  amplitude (about 1.1 degrees) makes the gripper's peak speed the closed
  loop's own tool speed cap (0.05 m/s),

and, after the hold, the weld-constraint gap at the grasp (distance and
angle between the rod end body's frame G and the gripper's ``grasp`` frame E,
from the plant context).

"Without the camera" is the same station with the camera's
ZeroOrderHold moved out of the window (fps = 1e-3 and a capture offset of
1000 s): the hold samples, and so renders, the camera at its own rate
whoever reads its output, so that is the one way to build the same Diagram
that never renders. Nothing else in the station pulls the render chain.

Also measured: the per-frame cost of rendering (the RgbdSensor's depth
output after the scene moved) and of the noise stage (DepthNoise on that
image), and the plant step cost (wall time per 2 ms step without camera).

Machine noise: all configurations are built first and then advanced in
turns, ``--chunks`` chunks of duration / chunks each, so they share the same
machine load; an RTF is that of the median chunk. Every RTF is also given as
a ratio to a baseline taking the same turns, the arm-only plant (same UR3,
same 2 ms SAP step, no rod, no camera) holding still. ``ms/step`` is wall
time per plant step including the camera's share.

Targets (issue): N = 20, camera at 30 Hz: RTF >= 2; without camera: >= 3.

Run: python benchmarks/station_benchmark.py [--json]
     [--duration 2.0] [--segments 10 20 40] [--chunks 8]
"""

import argparse
import dataclasses as dc
import json
import os
import sys
import time

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Sine

from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    AddUr3,
    MakeUr3ControllerPlant,
    SetUr3PositionControlGains,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.camera import FrameIndex
from drake_shapeservo.sim.depth_noise import ApplyDepthNoise, FrameRng
from drake_shapeservo.sim.station import MakeSimulatedStation

# Mesa's llvmpipe (software GL, no GPU here) rasterizes inline: its worker
# threads fought the simulation for the 2 cores, and inline was measured
# 10-15 % faster. An entry point's setting (drake_shapeservo.sim.camera's
# docstring), made before anything renders, so these numbers compare with
# earlier runs, which the library set it for.
os.environ.setdefault("LP_NUM_THREADS", "0")

_FREQUENCY = 2 * np.pi * 0.5  # rad/s.


def _SlowAmplitude(scenario) -> tuple[float, float]:
    """Joint amplitude (rad) of "moving slowly", and its peak tool speed.

    All six joint commands follow the same sine; its amplitude is chosen so
    that the grasp frame's peak speed equals the closed loop's own tool
    speed cap (controller.max_linear_speed, 0.05 m/s by default): the
    station moves as fast as the loop ever moves it. (A 3 degree wiggle on
    every joint would move the tool at 0.135 m/s, 2.7x the cap.)
    """
    plant = MakeUr3ControllerPlant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(scenario.robot.q0))
    J = plant.CalcJacobianSpatialVelocity(
        context,
        JacobianWrtVariable.kV,
        plant.GetFrameByName(GRASP_FRAME_NAME),
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    speed_per_rad = np.linalg.norm(J[3:] @ np.full(6, _FREQUENCY))
    cap = scenario.controller.max_linear_speed
    return cap / speed_per_rad, cap


_SETTLE = 0.2  # s simulated before timing (initialization, first frame).


def _Scenario(num_segments: int, camera: bool):
    scenario = LoadScenario("paper_bend")
    scenario.rod = dc.replace(scenario.rod, num_segments=num_segments)
    if not camera:
        scenario.camera.config = dc.replace(
            scenario.camera.config, fps=1e-3, capture_offset=1000.0
        )
    return scenario


def _WithCommand(station, q0: np.ndarray, moving: bool, amplitude: float):
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    q0_source = builder.AddNamedSystem("q0", ConstantVectorSource(q0))
    if moving:
        sine = builder.AddNamedSystem(
            "wiggle",
            Sine(
                amplitudes=np.full(6, amplitude),
                frequencies=np.full(6, _FREQUENCY),
                phases=np.zeros(6),
            ),
        )
        adder = builder.AddNamedSystem("q_commanded", Adder(2, 6))
        builder.Connect(q0_source.get_output_port(), adder.get_input_port(0))
        builder.Connect(sine.get_output_port(0), adder.get_input_port(1))
        command = adder.get_output_port()
    else:
        command = q0_source.get_output_port()
    builder.Connect(command, station.GetInputPort("ur3.position"))
    return builder.Build()


def _RoundRobin(simulators: dict, duration: float, chunks: int) -> dict:
    """Wall s of each chunk of each simulator, advanced in turns.

    Taking turns exposes every configuration to the same machine load;
    the median chunk then discards load bursts.
    """
    walls = {key: [] for key in simulators}
    step = duration / chunks
    for _ in range(chunks):
        for key, simulator in simulators.items():
            t = simulator.get_context().get_time()
            t0 = time.perf_counter()
            simulator.AdvanceTo(t + step)
            walls[key].append(time.perf_counter() - t0)
    return walls


def _Rtf(walls: list, step: float) -> float:
    """Real-time factor of the median chunk."""
    return step / float(np.median(walls))


def _WeldGap(simulator, parts) -> tuple[float, float]:
    plant = parts.plant
    context = plant.GetMyContextFromRoot(simulator.get_context())
    X_WG = plant.EvalBodyPoseInWorld(context, parts.rod.end_body)
    X_WE = plant.GetFrameByName(GRASP_FRAME_NAME, parts.ur3).CalcPoseInWorld(
        context
    )
    X_EG = X_WE.InvertAndCompose(X_WG)
    return (
        float(np.linalg.norm(X_EG.translation())),
        float(X_EG.rotation().ToAngleAxis().angle()),
    )


def _BaselineDiagram(scenario):
    """The arm-only SAP plant (no rod, no camera) holding q0."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(scenario.plant_config, builder)
    ur3 = AddUr3(plant, X_WBase=scenario.robot.X_WBase.GetDeterministicValue())
    SetUr3PositionControlGains(
        plant, ur3, kp=scenario.robot.kp, kd=scenario.robot.kd
    )
    plant.Finalize()
    q0 = np.asarray(scenario.robot.q0)
    plant.SetDefaultPositions(ur3, q0)
    source = builder.AddSystem(ConstantVectorSource(np.r_[q0, np.zeros(6)]))
    builder.Connect(
        source.get_output_port(), plant.get_desired_state_input_port(ur3)
    )
    return (builder.Build(),)


def FrameCosts(num_segments: int, repeats: int = 15) -> dict:
    """Median ms per camera frame of rendering and of the noise stage."""
    scenario = _Scenario(num_segments, camera=True)
    station, parts = MakeSimulatedStation(scenario)
    context = station.CreateDefaultContext()
    sensor = station.GetSubsystemByName("camera0_sensor")
    noise = station.GetSubsystemByName("camera0_noise")
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sensor_context = sensor.GetMyContextFromRoot(context)
    cfg = scenario.camera.config
    info_f = noise._info.focal_x()
    q = plant.GetPositions(plant_context)
    render, apply = [], []
    for k in range(repeats + 1):
        # Move the arm a little so the render cache is invalidated.
        plant.SetPositions(plant_context, q + 1e-4 * k)
        t0 = time.perf_counter()
        image = sensor.depth_image_32F_output_port().Eval(sensor_context)
        t1 = time.perf_counter()
        ApplyDepthNoise(
            image.data[:, :, 0],
            focal_px=info_f,
            subpixel=cfg.subpixel,
            baseline=cfg.baseline,
            dropout_probability=cfg.dropout_probability,
            rng=FrameRng(scenario.seed, FrameIndex(k / cfg.fps, fps=cfg.fps)),
            z_min=cfg.z_near,
            z_max=cfg.z_far,
        )
        t2 = time.perf_counter()
        if k > 0:  # The first render warms VTK up.
            render.append(t1 - t0)
            apply.append(t2 - t1)
    valid = int(np.sum(np.isfinite(image.data) & (image.data > 0)))
    return {
        "render_ms": 1e3 * float(np.median(render)),
        "noise_ms": 1e3 * float(np.median(apply)),
        "valid_pixels": valid,
    }


def main(argv=None) -> int:
    args = _ParseArgs(argv)
    result, amplitude, tool_speed = _Measure(args)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _PrintReport(result, amplitude, tool_speed)
    return 0


def _ParseArgs(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument(
        "--duration", type=float, default=2.0, help="timed sim time, s"
    )
    parser.add_argument("--segments", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument(
        "--chunks", type=int, default=8, help="turns per configuration"
    )
    return parser.parse_args(argv)


def _Measure(args) -> tuple[dict, float, float]:
    """Runs every configuration; returns the result and the sine's joint
    amplitude (rad) and peak tool speed (m/s)."""
    base_scenario = LoadScenario("paper_bend")
    h = base_scenario.plant_config.time_step
    q0 = np.asarray(base_scenario.robot.q0)
    amplitude, tool_speed = _SlowAmplitude(base_scenario)
    configs = [
        (N, camera, moving)
        for N in args.segments
        for camera in (False, True)
        for moving in (False, True)
    ]
    runs = {"baseline": _BaselineDiagram(base_scenario)}
    parts = {}
    for key in configs:
        N, camera, moving = key
        station, parts[key] = MakeSimulatedStation(_Scenario(N, camera))
        runs[key] = (_WithCommand(station, q0, moving, amplitude), station)
    simulators = {}
    for key, diagram in runs.items():
        simulators[key] = Simulator(diagram[0])
        simulators[key].Initialize()
        simulators[key].AdvanceTo(_SETTLE)
    walls = _RoundRobin(simulators, args.duration, args.chunks)
    baseline = _Rtf(walls["baseline"], args.duration / args.chunks)
    rows = []
    for key in configs:
        N, camera, moving = key
        rtf = _Rtf(walls[key], args.duration / args.chunks)
        gap, angle = _WeldGap(simulators[key], parts[key])
        rows.append(
            {
                "N": N,
                "camera": camera,
                "motion": "sine" if moving else "hold",
                "rtf": rtf,
                "rtf_vs_baseline": rtf / baseline,
                "step_ms": 1e3 * h / rtf,
                "weld_gap_mm": 1e3 * gap,
                "weld_angle_mrad": 1e3 * angle,
            }
        )
    frames = {N: FrameCosts(N) for N in args.segments}
    result = {
        "time_step_s": h,
        "duration_s": args.duration,
        "chunks": args.chunks,
        "baseline_arm_only_rtf": baseline,
        "rows": rows,
        "frame_costs": {str(k): v for k, v in frames.items()},
        "targets_met": _TargetsMet(rows, args.segments),
    }
    return result, amplitude, tool_speed


def _TargetsMet(rows: list[dict], segments: list[int]) -> dict:
    """The issue's RTF targets for N = 20 (none if N = 20 was not run)."""

    def Find(N, camera, motion):
        for r in rows:
            if (r["N"], r["camera"], r["motion"]) == (N, camera, motion):
                return r["rtf"]
        return float("nan")

    if 20 not in segments:
        return {}
    return {
        "N20_camera_hold_rtf>=2": Find(20, True, "hold") >= 2.0,
        "N20_camera_sine_rtf>=2": Find(20, True, "sine") >= 2.0,
        "N20_nocamera_hold_rtf>=3": Find(20, False, "hold") >= 3.0,
        "N20_nocamera_sine_rtf>=3": Find(20, False, "sine") >= 3.0,
    }


def _PrintReport(result: dict, amplitude: float, tool_speed: float) -> None:
    h = result["time_step_s"]
    print(
        f"station benchmark: {result['duration_s']} s simulated per row, h = "
        f"{1e3 * h:g} ms; baseline (arm-only plant, hold) RTF "
        f"{result['baseline_arm_only_rtf']:.2f}; sine: "
        f"{np.degrees(amplitude):.2f} deg at "
        f"{_FREQUENCY / (2 * np.pi):g} Hz on every joint, peak tool speed "
        f"{tool_speed:g} m/s (the loop's cap)"
    )
    print(
        f"{'N':>3} {'camera':>6} {'motion':>6} {'RTF':>6} {'/base':>6} "
        f"{'ms/step':>8} {'gap mm':>8} {'gap mrad':>9}"
    )
    for r in result["rows"]:
        print(
            f"{r['N']:>3} {'30Hz' if r['camera'] else 'off':>6} "
            f"{r['motion']:>6} {r['rtf']:6.2f} {r['rtf_vs_baseline']:6.3f} "
            f"{r['step_ms']:8.3f} {r['weld_gap_mm']:8.4f} "
            f"{r['weld_angle_mrad']:9.4f}"
        )
    print("per frame (848x480, median):")
    for N, f in result["frame_costs"].items():
        print(
            f"  N = {int(N):>2}: render {f['render_ms']:6.2f} ms, noise "
            f"{f['noise_ms']:5.2f} ms ({f['valid_pixels']} valid pixels)"
        )
    for name, ok in result["targets_met"].items():
        print(f"  target {name}: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    sys.exit(main())
