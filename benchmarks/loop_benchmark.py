"""Speed of the closed loop (station + perception + controller) and where
the time goes.

Builds the closed loop on a scenario (default paper_bend, camera at its
scenario rate, 30 Hz) with BuildShapeServoDiagram towards the scenario's
target, simulates a few seconds and reports

- the real-time factor of the loop (target >= 1.0 on this machine), and
  its ratio to a baseline measured in the same run: the station alone
  (camera on) holding q0, which renders the same frames and steps the same
  plant, so loop / station isolates the loop's own cost from machine load;
- a breakdown of the wall time of a second, instrumented run of the loop:

  * per-system Python callbacks, timed exclusively (a callback's time minus
    the time of instrumented callbacks it triggers): DepthNoise (noise
    only), DepthCloudProcessor, ArcEstimator (with FitArc inside it shown
    separately), ShapeServoController (with ArcShapeModel's autodiff
    PoseShapeJacobian shown separately), PoseIntegrator,
    GripperPoseFromJoints;
  * rendering: the RgbdSensor's depth output as DepthNoise pulls it;
  * plant/SAP stepping: steps x the wall time per step of the station
    alone with the camera off, measured in the same run;
  * DiffIK (C++): calls x its isolated discrete-update cost;
  * the rest: Drake's framework (event dispatch, caching, ZOH copies) and
    pybind/Python overhead.

Instrumentation wraps the callbacks' classes before the Diagram is built
(each wrapper adds ~1 us per call, negligible here); no library file is
changed. The first 0.2 s (initialization, first frames) are not timed.

Run: python benchmarks/loop_benchmark.py [--json]
     [--duration 3.0] [--scenario paper_bend]
"""

import argparse
import contextlib
import dataclasses as dc
import functools
import json
import os
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

import drake_shapeservo.perception.arc_estimator as arc_estimator_module
from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.control.jacobian.arc_model import ArcShapeModel
from drake_shapeservo.control.kinematics import GripperPoseFromJoints
from drake_shapeservo.control.pose_integrator import PoseIntegrator
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.perception.arc_estimator import ArcEstimator
from drake_shapeservo.perception.depth_cloud_processor import (
    DepthCloudProcessor,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.camera import DepthNoise
from drake_shapeservo.sim.station import MakeSimulatedStation
from drake_shapeservo.targets.shapes import ResolveTarget

# Mesa's llvmpipe (software GL, no GPU here) rasterizes inline: its worker
# threads fought the simulation for the 2 cores, and inline was measured
# 10-15 % faster. An entry point's setting (drake_shapeservo.sim.camera's
# docstring), made before anything renders, so these numbers compare with
# earlier runs, which the library set it for.
os.environ.setdefault("LP_NUM_THREADS", "0")

_WARMUP = 0.2  # s simulated before timing.


class _Timers:
    """Exclusive wall time per category over nested instrumented calls."""

    def __init__(self):
        self.enabled = False
        self.total = {}
        self.calls = {}
        self._stack = []  # [category, start, child time]

    def Reset(self):
        self.total.clear()
        self.calls.clear()

    @contextlib.contextmanager
    def Measure(self, category: str):
        if not self.enabled:
            yield
            return
        frame = [category, time.perf_counter(), 0.0]
        self._stack.append(frame)
        try:
            yield
        finally:
            self._stack.pop()
            elapsed = time.perf_counter() - frame[1]
            self.total[category] = (
                self.total.get(category, 0.0) + elapsed - frame[2]
            )
            self.calls[category] = self.calls.get(category, 0) + 1
            if self._stack:
                self._stack[-1][2] += elapsed


TIMERS = _Timers()


def _Wrap(owner, name: str, category: str):
    original = getattr(owner, name)

    @functools.wraps(original)
    def Timed(*args, **kwargs):
        with TIMERS.Measure(category):
            return original(*args, **kwargs)

    setattr(owner, name, Timed)


def _Instrument():
    """Wraps the loop's Python callbacks (before any system is built)."""
    original_noise = DepthNoise._CalcDepth

    def CalcDepth(self, context, output):
        with TIMERS.Measure("noise (DepthNoise)"):
            with TIMERS.Measure("render (RgbdSensor, VTK)"):
                self._depth_in_port.Eval(context)  # Cached for the next.
            original_noise(self, context, output)

    DepthNoise._CalcDepth = CalcDepth
    for name in ("_CalcRodPoints", "_CalcNumPoints"):
        _Wrap(DepthCloudProcessor, name, "DepthCloudProcessor")
    for name in ("_Update", "_CalcShapeFeature", "_CalcFitStatus"):
        _Wrap(ArcEstimator, name, "ArcEstimator (w/o FitArc)")
    _Wrap(arc_estimator_module, "FitArc", "  FitArc")
    for name in ("_Update", "_CalcStatus"):
        _Wrap(ShapeServoController, name, "ShapeServoController (w/o J)")
    _Wrap(ArcShapeModel, "PoseShapeJacobian", "  PoseShapeJacobian (autodiff)")
    for name in ("_Update", "_CalcX_WE_desired", "_Initialize"):
        _Wrap(PoseIntegrator, name, "PoseIntegrator")
    _Wrap(GripperPoseFromJoints, "_CalcX_WE", "GripperPoseFromJoints")


def _StationRtf(scenario, duration: float, *, camera: bool) -> float:
    """RTF of the station alone holding q0 (camera on or never sampled)."""
    if not camera:
        scenario = dc.replace(
            scenario,
            camera=dc.replace(
                scenario.camera,
                config=dc.replace(
                    scenario.camera.config, fps=1e-3, capture_offset=1e3
                ),
            ),
        )
    station, _ = MakeSimulatedStation(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    source = builder.AddSystem(
        ConstantVectorSource(np.asarray(scenario.robot.q0))
    )
    builder.Connect(
        source.get_output_port(), station.GetInputPort("ur3.position")
    )
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(_WARMUP)
    t0 = time.perf_counter()
    simulator.AdvanceTo(_WARMUP + duration)
    return duration / (time.perf_counter() - t0)


def _RunLoop(scenario, y_desired, duration: float, *, instrumented: bool):
    diagram, systems = BuildShapeServoDiagram(scenario, y_desired)
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(_WARMUP)
    TIMERS.Reset()
    TIMERS.enabled = instrumented
    t0 = time.perf_counter()
    simulator.AdvanceTo(_WARMUP + duration)
    wall = time.perf_counter() - t0
    TIMERS.enabled = False
    y = systems.estimator.GetOutputPort("shape_feature").Eval(
        systems.estimator.GetMyContextFromRoot(simulator.get_context())
    )
    return wall, simulator, diagram, systems, np.array(y)


def _DiffIkCallCost(diagram, simulator, repeats: int = 200) -> float:
    """Wall s of one DiffIK discrete update, at the loop's final state."""
    diff_ik = diagram.GetSubsystemByName("diff_ik")
    loop_context = diff_ik.GetMyContextFromRoot(simulator.get_context())
    # A standalone copy with the loop's inputs fixed, so its time can move.
    context = diff_ik.CreateDefaultContext()
    context.SetTimeStateAndParametersFrom(loop_context)
    for name in ("robot_state", "X_AE_desired", "use_robot_state"):
        port = diff_ik.GetInputPort(name)
        if port.HasValue(loop_context):
            port.FixValue(context, port.EvalAbstract(loop_context))
    t = context.get_time()
    diff_ik.EvalUniquePeriodicDiscreteUpdate(context)
    t0 = time.perf_counter()
    for k in range(repeats):
        # A new time invalidates the cached update so each call computes.
        context.SetTime(t + 1e-9 * (k + 1))
        diff_ik.EvalUniquePeriodicDiscreteUpdate(context)
    return (time.perf_counter() - t0) / repeats


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument(
        "--duration", type=float, default=3.0, help="timed sim time, s"
    )
    parser.add_argument("--scenario", default="paper_bend")
    args = parser.parse_args(argv)
    result = _Measure(args.scenario, args.duration)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _PrintReport(result)
    return 0


def _Measure(scenario_name: str, T: float) -> dict:
    """Times the station, the loop and an instrumented loop over T s."""
    _Instrument()
    scenario = LoadScenario(scenario_name)
    y_desired = ResolveTarget(scenario)
    h = scenario.plant_config.time_step

    station_rtf = _StationRtf(scenario, T, camera=True)
    station_nocam_rtf = _StationRtf(scenario, T, camera=False)
    wall, *_, y_end = _RunLoop(scenario, y_desired, T, instrumented=False)
    loop_rtf = T / wall
    wall_i, simulator, diagram, systems, _ = _RunLoop(
        scenario, y_desired, T, instrumented=True
    )
    diff_ik_call = _DiffIkCallCost(diagram, simulator)
    breakdown = _Breakdown(
        wall_i,
        plant_steps=round(T / h),
        plant_step_wall=h / station_nocam_rtf,
        diff_ik_calls=round(T / scenario.controller.period),
        diff_ik_call=diff_ik_call,
    )
    return {
        "scenario": scenario_name,
        "duration_s": T,
        "camera_fps": scenario.camera.config.fps,
        "controller_period_s": scenario.controller.period,
        "plant_time_step_s": h,
        "loop_rtf": loop_rtf,
        "station_rtf_camera": station_rtf,
        "station_rtf_no_camera": station_nocam_rtf,
        "loop_vs_station": loop_rtf / station_rtf,
        "loop_rtf_target_met": loop_rtf >= 1.0,
        "instrumented_wall_s": wall_i,
        "breakdown": breakdown,
        "y_end": y_end.tolist(),
        "error_end_mm": 1e3 * float(np.linalg.norm((y_end - y_desired)[:4])),
    }


def _Breakdown(
    wall_i: float,
    *,
    plant_steps: int,
    plant_step_wall: float,
    diff_ik_calls: int,
    diff_ik_call: float,
) -> list[dict]:
    """The instrumented run's wall time wall_i (s) by part, largest first:
    the timed callbacks, the plant steps and DiffIK calls at their isolated
    costs (s each), and the rest."""
    parts = dict(TIMERS.total)
    calls = dict(TIMERS.calls)
    parts["plant/SAP stepping (station, camera off)"] = (
        plant_steps * plant_step_wall
    )
    calls["plant/SAP stepping (station, camera off)"] = plant_steps
    parts["DiffIK (isolated call cost)"] = diff_ik_calls * diff_ik_call
    calls["DiffIK (isolated call cost)"] = diff_ik_calls
    parts["framework + Python overhead (rest)"] = wall_i - sum(
        v for k, v in parts.items()
    )
    calls["framework + Python overhead (rest)"] = 0
    return [
        {
            "part": k,
            "seconds": v,
            "share": v / wall_i,
            "calls": calls[k],
            "ms_per_call": 1e3 * v / calls[k] if calls[k] else None,
        }
        for k, v in sorted(parts.items(), key=lambda kv: -kv[1])
    ]


def _PrintReport(result: dict) -> None:
    loop_rtf = result["loop_rtf"]
    station_rtf = result["station_rtf_camera"]
    print(
        f"loop benchmark: {result['scenario']}, {result['duration_s']} s "
        f"simulated, camera {result['camera_fps']:g} Hz, controller "
        f"{1e3 * result['controller_period_s']:g} ms, plant "
        f"{1e3 * result['plant_time_step_s']:g} ms"
    )
    print(
        f"  loop RTF {loop_rtf:.2f} (target >= 1.0: "
        f"{'met' if loop_rtf >= 1.0 else 'NOT met'}); station alone RTF "
        f"{station_rtf:.2f} with camera, "
        f"{result['station_rtf_no_camera']:.2f} without; "
        f"loop / station {loop_rtf / station_rtf:.3f}"
    )
    print(f"  |y - y_d| (r, p_C) at the end: {result['error_end_mm']:.2f} mm")
    print(
        "breakdown of an instrumented run "
        f"({result['instrumented_wall_s']:.2f} s wall):"
    )
    print(f"  {'part':44s} {'s':>6} {'share':>6} {'calls':>6} {'ms/call':>8}")
    for row in result["breakdown"]:
        per = row["ms_per_call"]
        print(
            f"  {row['part']:44s} {row['seconds']:6.3f} "
            f"{100 * row['share']:5.1f}% {row['calls']:6d} "
            f"{per if per is not None else float('nan'):8.3f}"
        )


if __name__ == "__main__":
    sys.exit(main())
