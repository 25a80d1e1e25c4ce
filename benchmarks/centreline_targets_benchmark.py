"""The centreline loop on four hand-made taught targets, per Jacobian mode,
with and without a model mismatch (docs/design.md 2.5, "Measured").

Each run builds paper_bend's loop with ``controller.feature: centerline``
and the target's rest shape measured by the loop's own perception
(targets.centreline.MeasureCentreline), simulates it with Drake's
Simulator in 0.1 s steps up to 15 s, and stops early once the true rod
(the station's ``rod.centerline``) has stayed within 1 mm of the target's
true rest shape for 2 s. It reports the true error at the start and the
end (max node distance, mm), the time from which the true error stays
under 3 mm, and the controller's hold reasons. ``arc_exact`` runs the
paper's arc loop on the same target, for comparison.

The sweep specs ``benchmarks/shape-30-*.yaml`` are the randomised
benchmark of issue 11; this script is the quick look at the hard cases
(an inflected rod, a near-straight one, an out-of-plane target).

    python benchmarks/centreline_targets_benchmark.py \\
        [--modes model,model_adaptive,broyden] [--tasks out_of_plane,...] \\
        [--mismatch none,E1.5_L1.02] [--output results.jsonl]
"""

import argparse
import dataclasses as dc
import json
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.scenario import LoadScenario, LoadScenarioFromString
from drake_shapeservo.targets.centreline import MeasureCentreline
from drake_shapeservo.targets.shapes import MeasureShape

MAX_TIME_S = 15.0
STEP_S = 0.1
SETTLED_ERROR_M = 1e-3
SETTLED_FOR_S = 2.0
CONVERGED_ERROR_M = 3e-3

# The model's belief of the rod: (E scale, length scale).
MISMATCHES = {"none": (1.0, 1.0), "E1.5_L1.02": (1.5, 1.02)}

# Poses overriding paper_bend's (W, m, deg); None: paper_bend's own target.
TASKS = {
    # paper_bend's taught target: G 5 cm out of the plane, tilted 30 deg.
    "out_of_plane": None,
    # The grasp pitched back 45 deg (the tangent tilted away from F): the
    # rod inflects.
    "pitched_back": """
t:
  robot: {X_WG0: {translation: [-0.05, 0.30, 0.0]}}
  X_WF: {translation: [-0.368, 0.30, 0.0], rotation: !Rpy {deg: [0, 180, 0]}}
  target:
    kind: taught
    X_WG: {translation: [-0.02, 0.30, 0.0], rotation: !Rpy {deg: [0, 45, 0]}}
""",
    # Clamped horizontally, from a bend to nearly straight (chord 0.96 L),
    # with the automatic crop (the arm reaches into paper_bend's box) and a
    # 50 MPa rod (the 100 MPa one needs more than the wrist's 12 N m).
    "near_straight": """
t:
  robot:
    X_WG0:
      translation: [-0.08, 0.30, -0.05]
      rotation: !Rpy {deg: [0, 60, 0]}
  X_WF: {translation: [-0.50, 0.30, -0.10], rotation: !Rpy {deg: [0, 90, 0]}}
  rod: {youngs_modulus: 5.0e+7}
  target:
    kind: taught
    X_WG: {translation: [-0.02, 0.30, -0.13], rotation: !Rpy {deg: [0, 95, 0]}}
""",
    # In the plane: a tighter U, G 4 cm towards F, 3 cm up, tilted 20 deg.
    "tighter_u": """
t:
  robot: {X_WG0: {translation: [-0.05, 0.30, 0.0]}}
  X_WF: {translation: [-0.368, 0.30, 0.0], rotation: !Rpy {deg: [0, 180, 0]}}
  target:
    kind: taught
    X_WG: {translation: [-0.09, 0.30, 0.03], rotation: !Rpy {deg: [0, -20, 0]}}
""",
}


def TaskScenario(task: str, mode: str, mismatch: str):
    """paper_bend with the task's poses, the mode's controller and the
    mismatch's model rod."""
    base = LoadScenario("paper_bend")
    scenario = base
    if TASKS[task] is not None:
        poses = LoadScenarioFromString(TASKS[task], "t")
        scenario = dc.replace(
            base,
            robot=dc.replace(base.robot, q0=poses.robot.q0, X_WG0=None),
            X_WF=poses.X_WF,
            target=poses.target,
        )
    if task == "near_straight":
        scenario = dc.replace(
            scenario,
            rod=dc.replace(base.rod, youngs_modulus=poses.rod.youngs_modulus),
            perception=dc.replace(base.perception, box_min=[], box_max=[]),
        )
    E_scale, L_scale = MISMATCHES[mismatch]
    return dc.replace(
        scenario,
        name=task,
        controller=dc.replace(
            scenario.controller,
            feature="arc" if mode == "arc_exact" else "centerline",
            jacobian=mode,
        ),
        faults=dc.replace(
            scenario.faults,
            model_youngs_modulus_scale=E_scale,
            model_length_scale=L_scale,
        ),
    )


def _ConvergenceTime(times, true_errors):
    """The time from which the true error stays under 3 mm, or None."""
    above = np.nonzero(true_errors >= CONVERGED_ERROR_M)[0]
    if len(above) == 0:
        return float(times[0])
    if above[-1] < len(true_errors) - 1:
        return float(times[above[-1] + 1])
    return None


def Run(task: str, mode: str, mismatch: str) -> dict:
    scenario = TaskScenario(task, mode, mismatch)
    start = time.perf_counter()
    q_taught = np.asarray(scenario.target.q_taught)
    target = MeasureCentreline(scenario, q_taught)
    if mode == "arc_exact":
        y_d = MeasureShape(scenario, q_taught).y
        diagram, _ = BuildShapeServoDiagram(scenario, y_d)
    else:
        diagram, _ = BuildShapeServoDiagram(
            scenario, centreline_desired=target.points
        )
    simulator = Simulator(diagram)
    context = simulator.get_context()
    simulator.Initialize()
    build_s = time.perf_counter() - start
    start = time.perf_counter()
    times, true_errors, reasons = [], [], {}
    settled_since = None
    for t in np.arange(STEP_S, MAX_TIME_S + 1e-9, STEP_S):
        simulator.AdvanceTo(t)
        status = diagram.GetOutputPort("controller_status").Eval(context)
        nodes = diagram.GetOutputPort("rod.centerline").Eval(context)
        error = np.linalg.norm(
            np.reshape(nodes, (-1, 3)) - target.centerline, axis=1
        ).max()
        times.append(t)
        true_errors.append(error)
        reasons[status.reason] = reasons.get(status.reason, 0) + 1
        if error < SETTLED_ERROR_M:
            settled_since = t if settled_since is None else settled_since
            if t - settled_since >= SETTLED_FOR_S:
                break
        else:
            settled_since = None
    times, true_errors = np.array(times), np.array(true_errors)
    return dict(
        task=task,
        mode=mode,
        mismatch=mismatch,
        t_end_s=float(times[-1]),
        start_true_mm=1e3 * float(true_errors[0]),
        final_true_mm=1e3 * float(true_errors[-1]),
        converged_3mm_s=_ConvergenceTime(times, true_errors),
        reasons=reasons,
        build_s=build_s,
        simulation_wall_s=time.perf_counter() - start,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--modes", default="model,model_adaptive,broyden")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--mismatch", default=",".join(MISMATCHES))
    parser.add_argument("--output", default="centreline_targets.jsonl")
    args = parser.parse_args(argv)
    for mismatch in args.mismatch.split(","):
        for task in args.tasks.split(","):
            for mode in args.modes.split(","):
                try:
                    result = Run(task, mode, mismatch)
                except Exception as e:  # noqa: BLE001 (recorded, go on)
                    result = dict(
                        task=task,
                        mode=mode,
                        mismatch=mismatch,
                        error=f"{type(e).__name__}: {e}",
                    )
                print(json.dumps(result), flush=True)
                with open(args.output, "a") as f:
                    f.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
