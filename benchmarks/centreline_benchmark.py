"""Centreline estimator benchmark: accuracy on rendered frames and time.

Run by hand (not part of CI):

    python benchmarks/centreline_benchmark.py [--json out.json] [--quick]

Accuracy (docs/design.md 2.5). For each rest shape the simulated station
(MultibodyPlant rod, RenderEngineVtk depth rendering, the D415 noise
model) is built with the UR3 at the shape's joint angles and held there;
after ``--settle`` seconds it renders ``--frames`` frames, one per camera
period. Each frame goes through the loop's own cloud chain (the
scenario's RodCloudExtractor, with the gripper excluded around X_WE from
the arm's forward kinematics) into `EstimateCentreline` (X_WF from the
scenario, X_WG = X_WE, X_WC the camera port); its M points are compared
with the true centreline at the same arc lengths (the plant's rod nodes,
``rod.centerline``, a polyline of straight segments, read at the capture).
Reported per shape and pooled: the median and 95th percentile of the point
errors (mm), the refusals, whether FitArc refused the frame, and the
distance between X_WE and the true rod end: the SAP grasp weld gives under
the rod's end load (docs/design.md 3), so the loop's G anchor is off by
that much, and the error spreads along the rod (an inextensible curve
between wrong ends). ``anchored_at_true_rod_end`` repeats the estimate
with G at the true rod end: the estimator's own error.

The shapes: paper_bend's rest shape (a U near a half circle), its taught
target (the grasp 5 cm out of the plane, tilted 30 deg), an inflected S
(the grasp tilted 70 deg outwards and lowered, a softer rod: the arc
fit's failure case of issue 11), and a near-straight rod (clamped
horizontally, the grasp 0.488 m along the same axis and 3 cm below it: a
shallow S, where the best arc is nearly straight).

Tracking (``--tracking-only`` runs just this): the model Jacobian's
TrackRodEquilibrium along a grasp path in the loop's steps, its stability
check by the eigenvalue alone (now) against the full decomposition (the
code up to d131958), interleaved in one run: the ratio is the speed-up.

Time. On the same frames' points: `EstimateCentreline` against `FitArc`
(the loop's arc fit, cold start) as the baseline, as a ratio in one run
(absolute times move with the machine's load); and on synthetic tubes of
500 to 3000 points (``perception.centreline.synthetic``), the loop's
range (max_points 3000).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import os
import time

import numpy as np

os.environ.setdefault("LP_NUM_THREADS", "0")

from pydrake.math import RigidTransform, RollPitchYaw  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402

from drake_shapeservo.perception.arc_fit import (  # noqa: E402
    ArcFitError,
    FitArc,
)
from drake_shapeservo.perception.centreline import (  # noqa: E402
    CentrelineError,
    CentrelineParams,
    EstimateCentreline,
)
from drake_shapeservo.perception.centreline.spline import (  # noqa: E402
    ResampleByArcLength,
)
from drake_shapeservo.perception.centreline.synthetic import (  # noqa: E402
    SampleVisibleTube,
)
from drake_shapeservo.robot.ik import Ur3GraspIk  # noqa: E402
from drake_shapeservo.scenario import LoadScenario  # noqa: E402
from drake_shapeservo.sim.station import (  # noqa: E402
    GraspPoseAt,
    MakeSimulatedStation,
)
from drake_shapeservo.targets.shapes import MakeRodCloudExtractor  # noqa: E402


def Shapes() -> dict:
    """name -> scenario (paper_bend with q0, and X_WF where it differs)."""
    base = LoadScenario("paper_bend")
    ik = Ur3GraspIk()
    q0 = np.asarray(base.robot.q0)
    X_WG0 = GraspPoseAt(base, q0)

    def With(q, X_WF=None, box_max=None):
        out = dc.replace(base, robot=dc.replace(base.robot, q0=list(q)))
        if X_WF is not None:
            out = dc.replace(out, X_WF=_Transform(X_WF))
        if box_max is not None:
            # The wrist dips into paper_bend's crop box at these grasps (a
            # large cluster the gripper exclusion does not reach); the box
            # is cut back to the rod's side, as a scenario for the shape
            # would set it.
            out = dc.replace(
                out, perception=dc.replace(out.perception, box_max=box_max)
            )
        return out

    shapes = {
        "paper_bend": With(q0),
        "out_of_plane": With(base.target.q_taught),
    }
    # Inflected: the grasp tilted 70 deg outwards (about +y, away from F)
    # and lowered 8 cm; the rod bends one way out of the clamp and the
    # other way into the gripper. A softer rod (50 MPa): paper_bend's would
    # need 1.2 times wrist 2's rated torque.
    R = RollPitchYaw(0.0, np.radians(70.0), 0.0).ToRotationMatrix()
    X_WG = RigidTransform(
        R.multiply(X_WG0.rotation()), X_WG0.translation() + [0.0, 0.0, -0.08]
    )
    inflected = With(ik.Solve(X_WG, q_seed=q0), box_max=[0.0, 0.5, 0.04])
    shapes["inflected"] = dc.replace(
        inflected, rod=dc.replace(base.rod, youngs_modulus=5e7)
    )
    # Near straight: clamped horizontally (tangent +x), the grasp 0.488 m
    # along that axis and 3 cm below it with the same frame (untwisted,
    # parallel end tangents): a shallow S whose chord is 0.978 L (the
    # station refuses 0.98 L). Its best arc is nearly straight.
    R_WF = RollPitchYaw(0.0, np.pi / 2, 0.0).ToRotationMatrix()
    p_WF = np.array([-0.44, 0.30, -0.10])
    X_WG = RigidTransform(R_WF, p_WF + [0.488, 0.0, -0.03])
    shapes["near_straight"] = With(
        ik.Solve(X_WG, q_seed=q0),
        X_WF=RigidTransform(R_WF, p_WF),
        box_max=[0.15, 0.5, -0.08],
    )
    return shapes


def _Transform(X: RigidTransform):
    from pydrake.common.schema import Transform

    return Transform(X)


@dc.dataclass
class Frame:
    """One rendered frame, its inputs to the estimator and the truth."""

    points: np.ndarray
    X_WF: RigidTransform
    X_WE: RigidTransform
    X_WC: RigidTransform
    nodes: np.ndarray


def RenderFrames(scenario, *, settle: float, frames: int) -> list[Frame]:
    """Frames of the station held at scenario.robot.q0 (see the module
    docstring)."""
    station, _ = MakeSimulatedStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("ur3.position").FixValue(context, scenario.robot.q0)
    extractor = MakeRodCloudExtractor(scenario)
    cfg = scenario.camera.config
    period = 1.0 / cfg.fps
    first = cfg.capture_offset + period * np.ceil(
        (settle - cfg.capture_offset) / period
    )
    out = []
    for k in range(frames):
        # Just after the capture: the held image is this capture's, and the
        # rod (at rest) has moved by one plant step at most.
        simulator.AdvanceTo(first + k * period + 1e-4)
        depth = station.GetOutputPort("camera0.depth_image").Eval(context)
        X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
        q = station.GetOutputPort("ur3.position_measured").Eval(context)
        X_WE = GraspPoseAt(scenario, q)
        nodes = station.GetOutputPort("rod.centerline").Eval(context)
        points = extractor.Extract(np.asarray(depth.data).squeeze(), X_WC, X_WE)
        out.append(
            Frame(
                points=points,
                X_WF=scenario.X_WF.GetDeterministicValue(),
                X_WE=X_WE,
                X_WC=X_WC,
                nodes=np.asarray(nodes).reshape(-1, 3).copy(),
            )
        )
    return out


def TrueCentrelinePoints(nodes: np.ndarray, num_points: int) -> np.ndarray:
    """The true centreline at s = k L / M, k = 1..M (the nodes' polyline)."""
    return ResampleByArcLength(nodes, np.arange(1, num_points + 1) / num_points)


def _Estimate(frame: Frame, scenario, params=None, *, true_end=False):
    # true_end: anchor at the true rod end (the plant's last node, X_WE's
    # orientation) instead of X_WE, to separate the weld's give from the
    # estimator's error.
    X_WG = (
        RigidTransform(frame.X_WE.rotation(), frame.nodes[-1])
        if true_end
        else frame.X_WE
    )
    return EstimateCentreline(
        frame.points,
        X_WF=frame.X_WF,
        X_WG=X_WG,
        X_WC=frame.X_WC,
        length=scenario.rod.length,
        radius=scenario.rod.radius,
        params=params,
    )


def _Ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def Accuracy(shapes: dict, *, settle: float, frames: int) -> dict:
    results = {}
    pooled, pooled_anchored = [], []
    for name, scenario in shapes.items():
        errors, refusals, weld, timing, anchored = [], [], [], [], []
        arc_refusals = 0
        for frame in RenderFrames(scenario, settle=settle, frames=frames):
            weld.append(
                np.linalg.norm(frame.nodes[-1] - frame.X_WE.translation())
            )
            try:
                est = _Estimate(frame, scenario)
            except CentrelineError as e:
                refusals.append(f"{type(e).__name__}: {e}")
                continue
            truth = TrueCentrelinePoints(frame.nodes, len(est.points))
            errors.append(np.linalg.norm(est.points - truth, axis=1))
            at_end = _Estimate(frame, scenario, true_end=True)
            anchored.append(np.linalg.norm(at_end.points - truth, axis=1))
            try:
                FitArc(frame.points, tube_radius=scenario.rod.radius)
                arc_ms = _Ms(
                    lambda f=frame, s=scenario: FitArc(
                        f.points, tube_radius=s.rod.radius
                    ),
                    5,
                )
            except ArcFitError:
                arc_refusals += 1
                arc_ms = float("nan")
            ms = _Ms(lambda f=frame, s=scenario: _Estimate(f, s), 5)
            timing.append((len(frame.points), ms, arc_ms))
        e = np.concatenate(errors) if errors else np.zeros(0)
        pooled.append(e)
        pooled_anchored.extend(anchored)
        results[name] = _Summary(e) | {
            "anchored_at_true_rod_end": _Summary(
                np.concatenate(anchored) if anchored else np.zeros(0)
            ),
            "frames": frames,
            "refused": refusals,
            "arc_fit_refused_frames": arc_refusals,
            "X_WE_to_true_rod_end_mm": 1e3 * float(np.max(weld)),
            "per_point_median_mm": (
                (1e3 * np.median(np.stack(errors), axis=0)).round(3).tolist()
                if errors
                else []
            ),
            "num_points": [t[0] for t in timing],
            "centreline_ms": [round(t[1], 2) for t in timing],
            "arc_fit_ms": [round(t[2], 2) for t in timing],
        }
    results["pooled"] = _Summary(np.concatenate(pooled))
    results["pooled_anchored_at_true_rod_end"] = _Summary(
        np.concatenate(pooled_anchored)
    )
    return results


def _Summary(e: np.ndarray) -> dict:
    if len(e) == 0:
        return {"median_mm": None, "p95_mm": None, "max_mm": None}
    return {
        "median_mm": round(1e3 * float(np.median(e)), 3),
        "p95_mm": round(1e3 * float(np.percentile(e, 95)), 3),
        "max_mm": round(1e3 * float(np.max(e)), 3),
    }


def SyntheticTiming(counts, repeats: int) -> dict:
    """Time per estimate on a paper_bend-like U of N points, against
    FitArc on the same points."""
    phi = np.linspace(np.pi, 2 * np.pi, 2000)
    centre, radius, r = np.array([-0.209, 0.30, 0.0]), 0.159, 0.01
    curve = centre + radius * np.column_stack(
        [np.cos(phi), 0 * phi, np.sin(phi)]
    )
    L = float(np.sum(np.linalg.norm(np.diff(curve, axis=0), axis=1)))
    X_WF = RigidTransform(RollPitchYaw(0, np.pi, 0), curve[0])
    X_WG = RigidTransform(curve[-1])
    X_WC = RigidTransform([-0.21, 0.95, 0.05])
    rng = np.random.default_rng(0)
    dense = SampleVisibleTube(
        curve, radius=r, p_WC=X_WC.translation(), spacing=0.0012,
        noise=9e-4, rng=rng,
    )  # fmt: skip
    dense = dense[np.linalg.norm(dense - curve[0], axis=1) > 0.04]
    out = {}
    for n in counts:
        points = dense[np.sort(rng.choice(len(dense), n, replace=False))]
        ms = _Ms(
            lambda p=points: EstimateCentreline(
                p, X_WF=X_WF, X_WG=X_WG, X_WC=X_WC, length=L, radius=r
            ),
            repeats,
        )
        arc = _Ms(lambda p=points: FitArc(p, tube_radius=r), repeats)
        out[str(n)] = {
            "centreline_ms": round(ms, 2),
            "arc_fit_ms": round(arc, 2),
            "ratio": round(ms / arc, 2),
        }
    return out


def TrackingTiming(steps: int, repeats: int) -> dict:
    """The model Jacobian's rest-shape tracking (TrackRodEquilibrium, once
    per 0.1 s in the loop) along a grasp path of paper_bend's rod, with its
    stability check as it is (the eigenvalue alone, eigvalsh) and as it
    was up to d131958 (the full eigh, its direction dropped): both on the
    same path, interleaved, so the ratio is of one run on one load."""
    import drake_shapeservo.mechanics.rod_statics as rod_statics
    from drake_shapeservo.mechanics.rod_stiffness import (
        CalcConstrainedLowestStiffness,
    )

    scenario = LoadScenario("paper_bend")
    X_WF = scenario.X_WF.GetDeterministicValue()
    X_WG0 = GraspPoseAt(scenario, np.asarray(scenario.robot.q0))
    # The loop's step: 3 mm and 0.01 rad per 0.1 s update.
    path = [
        RigidTransform(
            RollPitchYaw(0.01 * k, 0.0, 0.0).ToRotationMatrix()
            @ X_WG0.rotation(),
            X_WG0.translation() + [0.003 * k, 0.0, 0.001 * k],
        )
        for k in range(steps + 1)
    ]
    start = rod_statics.SolveRodEquilibrium(scenario.rod, X_WF, path[0])

    def Track():
        solution = start
        for X_WG in path[1:]:
            solution = rod_statics.TrackRodEquilibrium(
                scenario.rod, X_WF, solution, X_WG
            )
        return solution

    now = rod_statics.CalcConstrainedLowestStiffnessValue

    def Old(S, J_G):
        return CalcConstrainedLowestStiffness(S, J_G)[0]

    times = {"new": [], "old": []}
    lowest = {}
    for _ in range(repeats):
        for name, fn in (("new", now), ("old", Old)):
            rod_statics.CalcConstrainedLowestStiffnessValue = fn
            t0 = time.perf_counter()
            lowest[name] = Track().lowest_stiffness
            times[name].append((time.perf_counter() - t0) / steps * 1e3)
    rod_statics.CalcConstrainedLowestStiffnessValue = now
    new, old = np.median(times["new"]), np.median(times["old"])
    return {
        "steps": steps,
        "track_ms_per_update": {"new": round(new, 2), "old": round(old, 2)},
        "speed_up": round(old / new, 2),
        "lowest_stiffness_rel_diff": abs(lowest["new"] / lowest["old"] - 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--settle", type=float, default=0.4)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--shapes", nargs="*", default=None)
    parser.add_argument(
        "--tracking-only",
        action="store_true",
        help="only the model Jacobian's tracking, new against old",
    )
    args = parser.parse_args()
    if args.tracking_only:
        print(json.dumps(TrackingTiming(10, 3 if args.quick else 7), indent=1))
        return
    frames = 3 if args.quick else args.frames
    shapes = Shapes()
    if args.shapes:
        shapes = {k: v for k, v in shapes.items() if k in args.shapes}
    results = {
        "params": dc.asdict(CentrelineParams()),
        "accuracy": Accuracy(shapes, settle=args.settle, frames=frames),
        "timing": SyntheticTiming(
            [500, 1000, 2000, 3000], 5 if args.quick else 20
        ),
        "tracking": TrackingTiming(10, 3 if args.quick else 7),
    }
    text = json.dumps(results, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
