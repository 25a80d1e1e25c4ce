"""Shape-Jacobian benchmark: the implicit-function-theorem Jacobian of the
rod's rest shape (mechanics/shape_jacobian.py) against finite differences
of the static solve.

Run by hand (not part of CI):

    python benchmarks/shape_jacobian_benchmark.py [--json out.json]
        [--repeats 50] [--arc-repeats 500]

At paper_bend's taught rest shape (20 segments, M = 10 points) it measures

* ``ift_ms``: one `CalcRodShapeJacobian` (forward kinematics, the loaded
  stiffness, the 69 x 69 KKT solve for the six unit twists, the points'
  Jacobian), median (and ``ift_min_ms``, the fastest) over ``--repeats``
  calls;
* ``fd_ms``: the baseline a careful user would write without the IFT:
  central differences of `SolveRodEquilibrium` (12 solves, each
  warm-started from the rest shape, step 1e-3 rad or m), median over 3;
* ``ratio`` = fd_ms / ift_ms, and the largest column-wise relative
  difference between the two Jacobians (``max_column_difference``; the
  baseline's own error, SLSQP's floor over the step plus its truncation,
  is of order 1e-5: tests/test_shape_jacobian.py compares against polished
  solves to 1e-5);
* ``track_ms``: one `TrackRodEquilibrium` to a grasp 2 mm and 0.02 rad
  away (Newton steps and the verification), what a controller needs per
  frame before the Jacobian;
* the same for the cheapest finite differences, the warm-started SLSQP
  minimisation alone, without SolveRodEquilibrium's verification and
  stability check (``fd_slsqp_only_ms``, ``ratio_slsqp_only``).

It also measures the arc model's pose-shape Jacobian, what the arc
controller evaluates every update (docs/design.md 2.3), at the arc
through paper_bend's taught rest shape (the circle through F, the
middle and G; the model from FromInitialState at that state, the
controller's default damping), the two derivative paths interleaved
call by call in one run:

* ``arc_closed_form_ms``, ``arc_autodiff_ms``: one
  ``ArcShapeModel.PoseShapeJacobian`` with ``derivatives="closed_form"``
  (the default) and ``"autodiff"`` (EvalWithGradients, the reference),
  median over ``--arc-repeats`` calls, and ``arc_ratio`` =
  autodiff / closed form (``arc_min_ratio``: of the fastest calls);
* ``arc_jacobians_closed_form_ms``, ``arc_jacobians_autodiff_ms``,
  ``arc_jacobians_ratio``: the same for ``CalcJacobians`` alone (J1, J2,
  without the pseudo-inverse both paths share);
* ``arc_max_relative_difference``: the largest entry of the J_S
  difference over the largest entry of J_S (rounding: ~1e-16).

Absolute times move with the machine's load (``load_average``, the
1-minute load when the run ends); the ratio is within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.mechanics.rod_kinematics import (
    CalcCenterlinePoints,
    CalcRodKinematics,
)
from drake_shapeservo.mechanics.rod_statics import (
    TrackRodEquilibrium,
    _Minimizer,
    _RodStatics,
)
from drake_shapeservo.mechanics.shape_jacobian import CalcRodShapeJacobian
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.controller import ControllerConfig
from drake_shapeservo.sim.rod import SolveRodEquilibrium
from drake_shapeservo.sim.station import GraspPoseAt


def _Moved(X_WG, V, eps):
    w = eps * V[:3]
    angle = np.linalg.norm(w)
    R = X_WG.rotation()
    if angle > 0.0:
        R = RotationMatrix(AngleAxis(angle, w / angle)) @ R
    return RigidTransform(R, X_WG.translation() + eps * V[3:])


def FiniteDifferenceJacobian(config, X_WF, X_WG, solution, s, eps=1e-3):
    """(3 M, 6) central differences of the rest shape's points at arc
    lengths s, each side a warm-started SolveRodEquilibrium."""
    columns = []
    for V in np.eye(6):
        points = []
        for sign in (1.0, -1.0):
            q = SolveRodEquilibrium(
                config,
                X_WF,
                _Moved(X_WG, V, sign * eps),
                q_guess=solution.q,
            ).q
            kinematics = CalcRodKinematics(config, X_WF, q)
            points.append(CalcCenterlinePoints(config, kinematics, s))
        columns.append(((points[0] - points[1]) / (2 * eps)).reshape(-1))
    return np.column_stack(columns)


def RawSlsqpJacobian(config, X_WF, X_WG, solution, s, eps=1e-3):
    """As FiniteDifferenceJacobian, but each side only the warm-started
    SLSQP minimisation inside SolveRodEquilibrium (no verification, no
    stability check): the cheapest finite differences of the solve."""
    statics = _RodStatics(config, X_WF, True)
    columns = []
    for V in np.eye(6):
        points = []
        for sign in (1.0, -1.0):
            minimize = _Minimizer(statics, _Moved(X_WG, V, sign * eps))
            q = minimize(solution.q).x
            kinematics = CalcRodKinematics(config, X_WF, q)
            points.append(CalcCenterlinePoints(config, kinematics, s))
        columns.append(((points[0] - points[1]) / (2 * eps)).reshape(-1))
    return np.column_stack(columns)


def _Times(function, repeats):
    """(times [ms], the last result)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return 1e3 * np.array(times), result


def _MedianMs(function, repeats):
    times, result = _Times(function, repeats)
    return float(np.median(times)), result


def _CircleThrough(a, b, c):
    """The arc feature [r, p_C, n] of the circle through three points."""
    u, v = b - a, c - a
    w = np.cross(u, v)
    p_C = a + (np.cross(w, u) * (v @ v) + np.cross(v, w) * (u @ u)) / (
        2.0 * (w @ w)
    )
    return np.concatenate(
        [[np.linalg.norm(a - p_C)], p_C, w / np.linalg.norm(w)]
    )


def ArcJacobianNumbers(config, X_WF, X_WG, solution, repeats):
    """The arc model's J_S, closed form against autodiff (module doc)."""
    kinematics = CalcRodKinematics(config, X_WF, solution.q)
    points = CalcCenterlinePoints(
        config, kinematics, np.linspace(0.0, config.length, 41)
    )
    y = _CircleThrough(points[0], points[20], points[-1])
    model = ArcShapeModel.FromInitialState(points, y, X_WG, points[0])
    damping = ControllerConfig().damping
    paths = {
        "closed_form": lambda: model.PoseShapeJacobian(
            y, X_WG, damping=damping
        ),
        "autodiff": lambda: model.PoseShapeJacobian(
            y, X_WG, damping=damping, derivatives="autodiff"
        ),
        "jacobians_closed_form": lambda: model.CalcJacobians(y, X_WG),
        "jacobians_autodiff": lambda: model.CalcJacobians(
            y, X_WG, derivatives="autodiff"
        ),
    }
    times = {name: [] for name in paths}
    for _ in range(repeats):  # Interleaved: the load moves both alike.
        for name, function in paths.items():
            start = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - start)
    ms = {name: 1e3 * np.array(t) for name, t in times.items()}
    median = {name: float(np.median(t)) for name, t in ms.items()}
    J_closed, J_autodiff = paths["closed_form"](), paths["autodiff"]()
    return {
        "arc_closed_form_ms": median["closed_form"],
        "arc_autodiff_ms": median["autodiff"],
        "arc_ratio": median["autodiff"] / median["closed_form"],
        "arc_min_ratio": float(ms["autodiff"].min() / ms["closed_form"].min()),
        "arc_jacobians_closed_form_ms": median["jacobians_closed_form"],
        "arc_jacobians_autodiff_ms": median["jacobians_autodiff"],
        "arc_jacobians_ratio": median["jacobians_autodiff"]
        / median["jacobians_closed_form"],
        "arc_max_relative_difference": float(
            np.abs(J_closed - J_autodiff).max() / np.abs(J_autodiff).max()
        ),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", help="write the numbers to this file")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--arc-repeats", type=int, default=500)
    args = parser.parse_args()
    scenario = LoadScenario("paper_bend")
    config = scenario.rod
    X_WF = scenario.X_WF.GetDeterministicValue()
    X_WG = GraspPoseAt(scenario, np.asarray(scenario.target.q_taught))
    solution = SolveRodEquilibrium(config, X_WF, X_WG)
    ift_times, ift = _Times(
        lambda: CalcRodShapeJacobian(config, X_WF, solution), args.repeats
    )
    ift_ms = float(np.median(ift_times))
    fd_ms, fd = _MedianMs(
        lambda: FiniteDifferenceJacobian(
            config, X_WF, X_WG, solution, ift.arc_lengths
        ),
        3,
    )
    # A controller's frame: follow the rest shape to a grasp 2 mm and
    # 0.02 rad away, then take the Jacobian there.
    V = np.array([0.5, -0.5, 0.7, 0.6, 0.0, 0.8])
    X_next = _Moved(X_WG, V / np.linalg.norm(V), 2e-3 * np.sqrt(2))
    track_ms, _ = _MedianMs(
        lambda: TrackRodEquilibrium(config, X_WF, solution, X_next),
        args.repeats,
    )
    raw_ms, raw = _MedianMs(
        lambda: RawSlsqpJacobian(config, X_WF, X_WG, solution, ift.arc_lengths),
        3,
    )

    def Difference(J):
        errors = np.linalg.norm(ift.J - J, axis=0) / np.linalg.norm(J, axis=0)
        return float(errors.max())

    numbers = {
        "num_segments": config.num_segments,
        "num_points": len(ift.arc_lengths),
        "load_average": os.getloadavg()[0],
        "ift_ms": ift_ms,
        "ift_min_ms": float(ift_times.min()),
        "fd_ms": fd_ms,
        "ratio": fd_ms / ift_ms,
        "max_column_difference": Difference(fd),
        "track_ms": track_ms,
        "fd_slsqp_only_ms": raw_ms,
        "ratio_slsqp_only": raw_ms / ift_ms,
        "max_column_difference_slsqp_only": Difference(raw),
    }
    numbers.update(
        ArcJacobianNumbers(config, X_WF, X_WG, solution, args.arc_repeats)
    )
    for key, value in numbers.items():
        print(f"{key:34s} {value:.4g}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(numbers, f, indent=2)


if __name__ == "__main__":
    main()
