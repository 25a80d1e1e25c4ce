"""Arc-fit benchmark: FitArc against generic least squares, two baselines.

Run by hand (not part of CI):

    python benchmarks/fit_benchmark.py [--json out.json] [--quick]

On identical seeded clouds in one run it measures

* time per fit and RMS errors of FitArc and of two baselines, both scipy
  ``least_squares`` on the paper's Eq. 1 residuals ``f1 = n.(s - C)``,
  ``f2 = |s - C|^2 - r^2`` over ``y = [r, C, n]`` (7 parameters; n is
  normalised inside f1, otherwise n -> 0 zeroes f1):
  - "paper-like": what the paper describes, from a generic start
    (centroid, mean distance to it, scatter-matrix normal) with scipy's
    default method ("trf");
  - "careful": what a careful user would write, from FitArc's own
    closed-form start (scatter-plane + Taubin circle, arc_fit.start) with
    ``method="lm"`` (MINPACK's Levenberg-Marquardt).
  The headline speed-up is against the faster of the two (``speedup``);
  ``speedup_vs_paper`` is against the paper-like one; both compare with
  FitArc's median time on the same clouds (``fit_paired_ms``);
* the Cramer-Rao bound of radius and centre from the Fisher information of
  the orthogonal-distance model, ``sigma^2 (J^T J)^-1`` at the true circle
  and the sampled true points, averaged over the trials, and the ratio
  RMS error / sqrt(CRB) (1.0 is efficient);
* the same ratio with 20 % uniform outliers (``ransac=True``);
* the centre bias of a 1 cm radius rod seen from one side (surface points on
  the camera-facing half only): plain fit, tube fit, and tube fit with
  ``noise_correction`` (the second-order noise bias, ~0.64 sigma^2 / rho,
  see the arc module's docstring), with standard errors.

``--quick`` takes well under a minute, the full run a few minutes.

``--against DIR`` instead compares the per-frame fit of the closed loop
with an older implementation, in one process (the machine's speed swings
by 2x from hour to hour; interleaving frame by frame cancels that): FitArc
of the checkout at DIR (default /tmp/fitbase, the pinned commit b89472a
before the fit was made faster: ``git worktree add --detach /tmp/fitbase
b89472a``) and of this checkout, each on the same frames, alternating
which runs first, timed by process CPU time. The frames are a loop-like
sequence (tube surface points of a rod of radius 1 cm bending from
r = 0.25 m to 0.17 m over 120 frames, 150 degrees seen, 2 mm noise, 2000
points, each frame warm-started from the previous fit, as ArcEstimator
does), or ``--frames FILE``: a pickle of a list of dicts with ``points``
(N, 3), ``tube_radius`` and ``previous`` (an ArcFit or None), as
``--record FILE`` writes them from a run of the closed loop (default
paper_bend, 4 s: its 120 frames, each fit's points, tube radius and
warm start). It reports ms per frame of both, their
ratio, and how far the two fits are apart (max |y_new - y_old| and
frames whose iteration counts or refusals differ).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.perception.arc_fit.start import (
    CentredScatter,
    ClosedFormStart,
)

RADIUS = 0.2
SIGMA = 0.002
# Direction towards the (orthographic) camera in the arc frame, oblique to
# the arc plane.
_CAM = np.array([0.3, 0.2, 1.0]) / math.sqrt(1.13)


def _Pose(rng):
    R = Rotation.random(random_state=rng).as_matrix()
    C = rng.uniform(-0.3, 0.3, 3) + np.array([0.0, 0.0, 0.5])
    return R, C


def _CleanArc(rng, n, sweep_deg, R, C, radius=RADIUS):
    th = rng.uniform(0.0, math.radians(sweep_deg), n)
    local = np.stack((radius * np.cos(th), radius * np.sin(th), 0 * th), 1)
    return local @ R.T + C


def _OrthoResiduals(x, R0, P):
    """(z, rho - r) of points P to the circle x = [r, C, phi1, phi2]; the
    normal is R0 e_z tilted by the angles phi (tangent-space chart)."""
    r, C, phi = x[0], x[1:4], x[4:6]
    n = R0 @ Rotation.from_rotvec([phi[0], phi[1], 0.0]).apply([0, 0, 1.0])
    W = P - C
    z = W @ n
    rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", W, W) - z * z, 0.0))
    return np.concatenate((z, rho - r))


def _Crb(P_true, R, C, radius=RADIUS, sigma=SIGMA):
    """CRB (variance of r, total variance of C) by central differences."""
    x0 = np.concatenate(([radius], C, [0.0, 0.0]))
    J = np.empty((2 * P_true.shape[0], 6))
    h = 1e-6
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = h
        rp = _OrthoResiduals(x0 + dx, R, P_true)
        rm = _OrthoResiduals(x0 - dx, R, P_true)
        J[:, i] = (rp - rm) / (2 * h)
    cov = sigma**2 * np.linalg.inv(J.T @ J)
    return cov[0, 0], float(np.trace(cov[1:4, 1:4]))


def _Eq1Residuals(P):
    """The paper's Eq. 1 residuals of points P (N, 3) as a function of
    y = [r, C, n] (n normalised inside)."""

    def F(y):
        S = P - y[1:4]
        n = y[4:7] / np.linalg.norm(y[4:7])
        return np.concatenate((S @ n, np.einsum("ij,ij->i", S, S) - y[0] ** 2))

    return F


def _Baseline(P):
    """The paper's fit: least_squares on Eq. 1 over y = [r, C, n], from
    a generic start, scipy's default method (trf)."""
    c0 = P.mean(axis=0)
    Q = P - c0
    r0 = float(np.mean(np.linalg.norm(Q, axis=1)))
    n0 = np.linalg.eigh(Q.T @ Q)[1][:, 0]
    sol = least_squares(_Eq1Residuals(P), np.concatenate(([r0], c0, n0)))
    return sol.x[0], sol.x[1:4]


def _CarefulBaseline(P):
    """A careful user's fit: FitArc's closed-form start (scatter plane,
    Taubin circle), then least_squares(method="lm") on the same Eq. 1
    residuals. The start is timed with the solve."""
    PT, origin, evals, evecs = CentredScatter(P)
    start = ClosedFormStart(PT, evals, evecs)
    y0 = np.concatenate(
        ([1.0 / abs(start.k)], origin + start.Center(), start.Normal())
    )
    sol = least_squares(_Eq1Residuals(P), y0, method="lm")
    return abs(sol.x[0]), sol.x[1:4]


def _Time(fn, reps):
    t = time.perf_counter()
    for _ in range(reps):
        out = fn()
    return (time.perf_counter() - t) / reps, out


def _GaussianRow(rng, n, sweep, trials, base_trials):
    """One row of the Gaussian-noise table: FitArc on ``trials`` clouds,
    both baselines on the first ``base_trials`` of them."""
    er, ec, crb_r, crb_c, t_fit = [], [], [], [], []
    base = {m: dict(er=[], ec=[], t=[]) for m in ("base", "careful")}
    for i in range(trials):
        R, C = _Pose(rng)
        Pt = _CleanArc(rng, n, sweep, R, C)
        P = Pt + SIGMA * rng.standard_normal(Pt.shape)
        dt, fit = _Time(lambda P=P: FitArc(P), 1)
        t_fit.append(dt)
        er.append(fit.radius - RADIUS)
        ec.append(np.sum((fit.center - C) ** 2))
        cr, cc = _Crb(Pt, R, C)
        crb_r.append(cr)
        crb_c.append(cc)
        if i >= base_trials:
            continue
        for mode, fn in (("base", _Baseline), ("careful", _CarefulBaseline)):
            dt, (rb, cb) = _Time(lambda P=P, fn=fn: fn(P), 1)
            base[mode]["t"].append(dt)
            base[mode]["er"].append(rb - RADIUS)
            base[mode]["ec"].append(np.sum((cb - C) ** 2))
    row = dict(
        n=n,
        sweep_deg=sweep,
        trials=trials,
        fit_ms=1e3 * float(np.median(t_fit)),
        r_rms_mm=1e3 * math.sqrt(np.mean(np.square(er))),
        c_rms_mm=1e3 * math.sqrt(np.mean(ec)),
        r_crb_ratio=math.sqrt(np.mean(np.square(er)) / np.mean(crb_r)),
        c_crb_ratio=math.sqrt(np.mean(ec) / np.mean(crb_c)),
    )
    for mode, b in base.items():
        row[f"{mode}_ms"] = 1e3 * float(np.median(b["t"]))
        row[f"{mode}_r_rms_mm"] = 1e3 * math.sqrt(np.mean(np.square(b["er"])))
        row[f"{mode}_c_rms_mm"] = 1e3 * math.sqrt(np.mean(b["ec"]))
    # Speed-ups against FitArc on the same clouds as the baselines, timed
    # next to them (the load of the machine then cancels).
    row["fit_paired_ms"] = 1e3 * float(np.median(t_fit[:base_trials]))
    fastest = min(row["base_ms"], row["careful_ms"])
    row["speedup"] = fastest / row["fit_paired_ms"]
    row["speedup_vs_paper"] = row["base_ms"] / row["fit_paired_ms"]
    return row


def _GaussianTable(rng, q):
    """Gaussian noise: FitArc, both baselines and the CRB; q divides the
    trial counts."""
    rows = []
    print(
        "Gaussian noise sigma = 2 mm, r = 0.2 m. Times per fit (median); "
        "errors RMS over trials; ratio = RMS / sqrt(CRB). Baselines: trf = "
        "paper-like (centroid start, trf), lm = careful (FitArc's closed-"
        "form start, lm), both on Eq. 1, on the first trials only; speedup "
        "= against the faster of the two, vs trf = against the paper-like "
        "one, both with FitArc's time on those same trials."
    )
    hdr = (
        f"{'N':>6} {'sweep':>5} {'trials':>6} | {'FitArc ms':>9} "
        f"{'trf ms':>8} {'lm ms':>8} {'speedup':>7} {'vs trf':>6} | "
        f"{'r RMS mm':>8} {'r/CRB':>6} {'C RMS mm':>8} {'C/CRB':>6} | "
        f"{'trf r mm':>8} {'trf C mm':>8} {'lm r mm':>8} {'lm C mm':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    trial_counts = {200: 1000, 2000: 600, 20000: 150}
    base_counts = {200: 30, 2000: 6, 20000: 2}
    for n in (200, 2000, 20000):
        for sweep in (60, 120, 180):
            trials = max(trial_counts[n] // q, 20)
            row = _GaussianRow(rng, n, sweep, trials, base_counts[n])
            rows.append(row)
            print(
                f"{n:>6} {sweep:>5} {trials:>6} | {row['fit_ms']:>9.3f} "
                f"{row['base_ms']:>8.2f} {row['careful_ms']:>8.2f} "
                f"{row['speedup']:>7.1f} {row['speedup_vs_paper']:>6.1f} | "
                f"{row['r_rms_mm']:>8.3f} {row['r_crb_ratio']:>6.3f} "
                f"{row['c_rms_mm']:>8.3f} {row['c_crb_ratio']:>6.3f} | "
                f"{row['base_r_rms_mm']:>8.3f} {row['base_c_rms_mm']:>8.3f} "
                f"{row['careful_r_rms_mm']:>8.3f} "
                f"{row['careful_c_rms_mm']:>8.3f}"
            )
    return rows


def _OutlierTable(rng, q):
    """20 % outliers: RANSAC and Cauchy against the CRB."""
    rows = []
    print("\n20 % uniform outliers (box around the arc + 5 cm), N = 2000:")
    hdr = (
        f"{'sweep':>5} {'trials':>6} | {'mode':>12} {'ms':>7} "
        f"{'r/CRB':>6} {'C/CRB':>6} {'outl. kept':>10}"
    )
    print(hdr)
    print("-" * len(hdr))
    for sweep in (60, 120, 180):
        trials = max(200 // q, 20)
        n_in, n_out = 1600, 400
        stats = {
            m: dict(er=[], ec=[], t=[], kept=[]) for m in ("ransac", "cauchy")
        }
        crb_r, crb_c = [], []
        for _ in range(trials):
            R, C = _Pose(rng)
            Pt = _CleanArc(rng, n_in, sweep, R, C)
            P_in = Pt + SIGMA * rng.standard_normal(Pt.shape)
            lo, hi = P_in.min(0) - 0.05, P_in.max(0) + 0.05
            P_out = rng.uniform(lo, hi, (n_out, 3))
            P = np.concatenate((P_in, P_out))
            cr, cc = _Crb(Pt, R, C)
            crb_r.append(cr)
            crb_c.append(cc)
            for mode, kw in (
                ("ransac", dict(ransac=True, seed=1)),
                ("cauchy", dict(loss="cauchy")),
            ):
                dt, fit = _Time(lambda P=P, kw=kw: FitArc(P, **kw), 1)
                s = stats[mode]
                s["t"].append(dt)
                s["er"].append(fit.radius - RADIUS)
                s["ec"].append(np.sum((fit.center - C) ** 2))
                s["kept"].append(np.mean(fit.inliers[n_in:]))
        for mode, s in stats.items():
            row = dict(
                sweep_deg=sweep,
                trials=trials,
                mode=mode,
                fit_ms=1e3 * float(np.median(s["t"])),
                r_crb_ratio=math.sqrt(
                    np.mean(np.square(s["er"])) / np.mean(crb_r)
                ),
                c_crb_ratio=math.sqrt(np.mean(s["ec"]) / np.mean(crb_c)),
                outliers_kept=float(np.mean(s["kept"])),
            )
            rows.append(row)
            print(
                f"{sweep:>5} {trials:>6} | {mode:>12} {row['fit_ms']:>7.2f} "
                f"{row['r_crb_ratio']:>6.3f} {row['c_crb_ratio']:>6.3f} "
                f"{row['outliers_kept']:>10.3f}"
            )
    return rows


def _TubeTable(rng, quick):
    """The tube fit's centre bias, with and without the noise correction."""
    rows = []
    print(
        "\nTube: rod radius 1 cm, r = 0.2 m, surface points on the camera-"
        "facing half, N = 2000. Centre bias (mean error, arc frame): |plain| "
        "(no tube), along the camera direction +- standard error for the "
        "tube fit and the noise-corrected tube fit, predicted (4 / pi) "
        "sigma^2 / (2 rho):"
    )
    hdr = (
        f"{'sweep':>5} {'sigma mm':>8} {'trials':>6} | {'|plain| mm':>10} "
        f"{'tube mm':>15} {'|tube|':>6} {'corrected mm':>15} {'|corr|':>6} "
        f"{'pred mm':>7} | {'tube C RMS':>10}"
    )
    print(hdr)
    print("-" * len(hdr))
    rho = 0.01
    for sweep in (60, 120, 180):
        for sigma in (0.0005, 0.002):
            trials = 100 if quick else 1000
            errs = {m: [] for m in ("plain", "tube", "corrected")}
            for _ in range(trials):
                R, C = _Pose(rng)
                P = _TubeSurface(rng, 2000, sweep, R, C, rho, sigma)
                # Arc frame: the bias direction is fixed there.
                for mode, kw in (
                    ("plain", {}),
                    ("tube", dict(tube_radius=rho)),
                    ("corrected", dict(tube_radius=rho, noise_correction=True)),
                ):
                    errs[mode].append(R.T @ (FitArc(P, **kw).center - C))
            e = {m: 1e3 * np.array(v) for m, v in errs.items()}
            row = dict(sweep_deg=sweep, sigma_mm=1e3 * sigma, trials=trials)
            for m in e:
                along = e[m] @ _CAM
                row[f"{m}_bias_mm"] = float(np.linalg.norm(e[m].mean(0)))
                row[f"{m}_bias_cam_mm"] = float(along.mean())
                row[f"{m}_bias_cam_se_mm"] = float(
                    along.std() / math.sqrt(trials)
                )
            row["predicted_bias_mm"] = 1e3 * 4 / math.pi * sigma**2 / (2 * rho)
            row["tube_c_rms_mm"] = math.sqrt(
                float(np.mean(np.sum(e["tube"] ** 2, 1)))
            )
            rows.append(row)
            print(
                f"{sweep:>5} {1e3 * sigma:>8.1f} {trials:>6} | "
                f"{row['plain_bias_mm']:>10.3f} "
                f"{row['tube_bias_cam_mm']:>7.3f} +- "
                f"{row['tube_bias_cam_se_mm']:<5.3f}"
                f"{row['tube_bias_mm']:>6.3f} "
                f"{row['corrected_bias_cam_mm']:>7.3f} +- "
                f"{row['corrected_bias_cam_se_mm']:<5.3f}"
                f"{row['corrected_bias_mm']:>6.3f} "
                f"{row['predicted_bias_mm']:>7.3f} | "
                f"{row['tube_c_rms_mm']:>10.3f}"
            )
    return rows


def _Headline(rows):
    """The speed-up per cloud size against the stronger baseline."""
    print("\nSpeed-up of FitArc (median over sweeps):")
    for n in sorted({r["n"] for r in rows}):
        at_n = [r for r in rows if r["n"] == n]
        strong = np.median([r["speedup"] for r in at_n])
        paper = np.median([r["speedup_vs_paper"] for r in at_n])
        lm_vs_trf = np.median([r["base_ms"] / r["careful_ms"] for r in at_n])
        print(
            f"  N = {n:>5}: {strong:5.1f}x against the stronger baseline, "
            f"{paper:5.1f}x against the paper-like one (careful lm is "
            f"{lm_vs_trf:.1f}x faster than paper-like trf)"
        )


def _LoadFitArc(root: Path):
    """FitArc of the checkout at ``root``: imported with ``root`` first on
    sys.path, then every drake_shapeservo module is forgotten, so that the
    next import loads another checkout; the function keeps its own
    modules."""
    for name in [m for m in sys.modules if m.split(".")[0] == _PACKAGE]:
        del sys.modules[name]
    sys.path.insert(0, str(root))
    try:
        module = importlib.import_module(f"{_PACKAGE}.perception.arc_fit")
    finally:
        sys.path.remove(str(root))
    for name in [m for m in sys.modules if m.split(".")[0] == _PACKAGE]:
        del sys.modules[name]
    return module.FitArc, Path(module.__file__)


_PACKAGE = "drake_shapeservo"


def _LoopFrames(rng, count=120, n=2000):
    """Point clouds (N, 3) of a loop-like sequence: a tube of radius 1 cm
    about an arc bending from r = 0.25 to 0.17 m, 150 degrees seen from
    one side, 2 mm noise, its pose drifting a little per frame."""
    R0, C0 = _Pose(rng)
    frames = []
    for i in range(count):
        s = i / max(count - 1, 1)
        radius = 0.25 - 0.08 * s
        R = R0 @ Rotation.from_rotvec([0.0, 0.2 * s, 0.1 * s]).as_matrix()
        C = C0 + np.array([0.02, -0.01, 0.03]) * s
        local = _TubeSurface(rng, n, 150, np.eye(3), np.zeros(3), 0.01, 0.0)
        # Scale the arc (not the tube) to the frame's radius.
        rho_in = np.hypot(local[:, 0], local[:, 1])
        local[:, :2] *= ((rho_in - RADIUS + radius) / rho_in)[:, None]
        P = local @ R.T + C + 0.002 * rng.standard_normal((n, 3))
        frames.append(dict(points=P, tube_radius=0.01, previous=None))
    return frames


def _FitFrame(fit_arc, frame, previous):
    """One loop frame's fit (FitRodPoints's call with the default
    PerceptionConfig): the fit, or the ArcFitError's message."""
    try:
        return fit_arc(
            frame["points"],
            tube_radius=frame["tube_radius"],
            normal_hint=None if previous is None else previous.normal,
            initial=previous,
            seed=0,
        )
    except ValueError as error:
        return str(error)


def RecordLoopFrames(path: str, scenario_name: str, duration: float) -> int:
    """Runs the closed loop and pickles every frame's fit input (the
    points, tube radius and previous fit FitRodPoints hands FitArc) to
    ``path``, for --frames; returns the number of frames."""
    os.environ.setdefault("LP_NUM_THREADS", "0")
    import drake_shapeservo.perception.rod_fit as rod_fit
    from drake_shapeservo.closed_loop.build import BuildClosedLoop
    from drake_shapeservo.closed_loop.simulate import SimulateClosedLoop
    from drake_shapeservo.scenario import LoadScenario

    frames = []
    fit_arc = rod_fit.FitArc

    def Recording(points, *, tube_radius, initial=None, **kwargs):
        frames.append(
            dict(
                points=np.array(points),
                tube_radius=tube_radius,
                previous=initial,
            )
        )
        return fit_arc(
            points, tube_radius=tube_radius, initial=initial, **kwargs
        )

    loop = BuildClosedLoop(LoadScenario(scenario_name))
    rod_fit.FitArc = Recording
    try:
        SimulateClosedLoop(loop, duration=duration, progress=False)
    finally:
        rod_fit.FitArc = fit_arc
    with open(path, "wb") as f:
        pickle.dump(frames, f)
    return len(frames)


def _AgainstBase(base: Path, frames_file: str | None, repeats: int):
    """Per-frame fit time, this checkout against ``base``, in one run."""
    old, old_file = _LoadFitArc(base)
    new, new_file = _LoadFitArc(Path(__file__).resolve().parent.parent)
    if frames_file is None:
        frames = _LoopFrames(np.random.default_rng(20240611))
        chained = True
    else:
        with open(frames_file, "rb") as f:
            frames = pickle.load(f)
        chained = False
    print(f"old: {old_file}\nnew: {new_file}\n{len(frames)} frames")
    times = {"old": [], "new": []}
    worst, iter_diff, refusal_diff = 0.0, 0, 0
    for rep in range(repeats):
        prev = {"old": None, "new": None}
        for i, frame in enumerate(frames):
            order = ("old", "new") if (i + rep) % 2 else ("new", "old")
            fits = {}
            for name in order:
                fit_arc = old if name == "old" else new
                previous = prev[name] if chained else frame["previous"]
                t0 = time.process_time()
                fits[name] = _FitFrame(fit_arc, frame, previous)
                times[name].append(time.process_time() - t0)
                if chained and not isinstance(fits[name], str):
                    prev[name] = fits[name]
            a, b = fits["old"], fits["new"]
            if isinstance(a, str) or isinstance(b, str):
                refusal_diff += a != b
                continue
            worst = max(worst, float(np.abs(a.y - b.y).max()))
            iter_diff += a.iterations != b.iterations
    t_old = 1e3 * float(np.mean(times["old"]))
    t_new = 1e3 * float(np.mean(times["new"]))
    result = dict(
        frames=len(frames),
        repeats=repeats,
        old_ms_per_frame=t_old,
        new_ms_per_frame=t_new,
        ratio=t_new / t_old,
        max_abs_dy=worst,
        frames_iterations_differ=iter_diff,
        frames_refusals_differ=refusal_diff,
    )
    print(
        f"ms per frame (CPU): old {t_old:.3f}, new {t_new:.3f}, new / old "
        f"{t_new / t_old:.3f}; max |y_new - y_old| {worst:.3g}; frames "
        f"with other iteration counts {iter_diff}, other refusals "
        f"{refusal_diff}"
    )
    return result


def Main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the results to this file")
    parser.add_argument("--quick", action="store_true", help="fewer trials")
    parser.add_argument(
        "--against",
        nargs="?",
        const="/tmp/fitbase",
        help="compare the loop's per-frame fit with the checkout at this "
        "path (default /tmp/fitbase) instead",
    )
    parser.add_argument("--frames", help="pickled frames for --against")
    parser.add_argument(
        "--record",
        metavar="FILE",
        help="run the closed loop (--scenario, --duration) and pickle its "
        "frames' fit inputs to FILE, for --frames",
    )
    parser.add_argument("--scenario", default="paper_bend")
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.record:
        n = RecordLoopFrames(args.record, args.scenario, args.duration)
        print(f"{n} frames of {args.scenario} recorded to {args.record}")
        return
    if args.against is not None:
        result = _AgainstBase(Path(args.against), args.frames, args.repeats)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(result, f, indent=2)
        return
    q = 5 if args.quick else 1
    rng = np.random.default_rng(20240611)
    results = {"gaussian": _GaussianTable(rng, q)}
    results["outliers"] = _OutlierTable(rng, q)
    results["tube"] = _TubeTable(rng, args.quick)
    _Headline(results["gaussian"])
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


def _TubeSurface(rng, n, sweep_deg, R, C, rho, sigma):
    """Surface points of a tube about the arc, visible from one direction.

    The camera direction (towards the camera, arc frame) is fixed, oblique
    to the arc plane: points whose outward surface normal faces it are kept
    (orthographic visibility, the camera-facing half of the tube).
    """
    cam = _CAM
    out = []
    count = 0
    while count < n:
        m = 2 * n
        th = rng.uniform(0.0, math.radians(sweep_deg), m)
        ph = rng.uniform(0.0, 2 * math.pi, m)
        radial = np.stack((np.cos(th), np.sin(th), 0 * th), 1)
        ez = np.array([0.0, 0.0, 1.0])
        nu = np.cos(ph)[:, None] * radial + np.sin(ph)[:, None] * ez
        keep = nu @ cam > 0.0
        pts = (RADIUS * radial + rho * nu)[keep]
        out.append(pts)
        count += len(pts)
    local = np.concatenate(out)[:n]
    return local @ R.T + C + sigma * rng.standard_normal((n, 3))


if __name__ == "__main__":
    Main()
