"""``drake-shapeservo fit``: the arc fit of a point-cloud file.

Prints the shape feature y = [r, p_C, n] (in the cloud's frame) and the
fit's statistics, readable or as one JSON object (``--json``).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from drake_shapeservo.cli.errors import CommandLineError
from drake_shapeservo.cli.options import (
    AddJsonArgument,
    FiniteFloat,
    FormatVector,
    NonNegativeMetres,
    PositiveMetres,
    Subcommand,
)
from drake_shapeservo.common.choices import ARC_FIT_LOSSES


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file",
        metavar="FILE",
        help="point cloud of the rod: .npy (N,3), .csv/.txt/.xyz, ASCII "
        ".ply or ASCII .pcd",
    )
    parser.add_argument(
        "--tube-radius",
        type=NonNegativeMetres,
        default=0.0,
        metavar="M",
        help="rod radius in metres; use it when the points lie on the rod's "
        "surface rather than its centreline (default: 0)",
    )
    parser.add_argument(
        "--loss",
        choices=ARC_FIT_LOSSES,
        default="linear",
        help="residual loss: linear (least squares), huber or cauchy "
        "(robust to moderate outliers) (default: linear)",
    )
    parser.add_argument(
        "--ransac",
        action="store_true",
        help="find inliers by RANSAC on 3-point circles before refining "
        "(for clutter and gross outliers)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the RANSAC sampling, so runs are repeatable (default: 0)",
    )
    parser.add_argument(
        "--inlier-threshold",
        type=PositiveMetres,
        default=None,
        metavar="M",
        help="RANSAC inlier cut-off on the point-to-model distance in "
        "metres (default: 3 sigma of a robust noise estimate)",
    )
    parser.add_argument(
        "--normal-hint",
        nargs=3,
        type=FiniteFloat,
        metavar=("X", "Y", "Z"),
        help="reference direction for the sign of the arc normal n (n is "
        "chosen with n . hint > 0)",
    )
    AddJsonArgument(
        parser, help="print one JSON object instead of the readable summary"
    )


def _FloatOrNone(value: float) -> float | None:
    # JSON has no NaN; an undefined statistic is null.
    value = float(value)
    return value if math.isfinite(value) else None


def _FitToDict(args: argparse.Namespace, num_points: int, fit) -> dict:
    inliers = np.asarray(fit.inliers, dtype=bool)
    return {
        "file": args.file,
        "num_points": int(num_points),
        "num_inliers": int(np.count_nonzero(inliers)),
        "swept_angle_deg": float(np.rad2deg(fit.swept_angle)),
        "radius_std": _FloatOrNone(fit.radius_std),
        "y": [float(v) for v in fit.y],
        "radius": float(fit.radius),
        "center": [float(v) for v in fit.center],
        "normal": [float(v) for v in fit.normal],
        "residual_mean": float(fit.residual_mean),
        "residual_variance": float(fit.residual_variance),
        "rms_distance": float(fit.rms_distance),
        "iterations": int(fit.iterations),
        "tube_radius": float(args.tube_radius),
        "loss": args.loss,
        "ransac": bool(args.ransac),
        "seed": int(args.seed) if args.ransac else None,
        "inlier_threshold": args.inlier_threshold if args.ransac else None,
        "normal_hint": (
            None if args.normal_hint is None else list(args.normal_hint)
        ),
    }


def _FormatOptions(result: dict) -> str:
    options = [f"loss {result['loss']}"]
    if result["tube_radius"] > 0.0:
        options.append(f"tube radius {result['tube_radius']:g} m")
    if result["ransac"]:
        options.append(f"RANSAC seed {result['seed']}")
        if result["inlier_threshold"] is not None:
            options.append(f"inlier threshold {result['inlier_threshold']:g} m")
    if result["normal_hint"] is not None:
        options.append(f"normal hint {FormatVector(result['normal_hint'])}")
    return ", ".join(options)


def _FormatFit(result: dict) -> str:
    radius_std = result["radius_std"]
    radius_std = "" if radius_std is None else f" (std {radius_std:.2g} m)"
    lines = [
        f"{result['file']}: {result['num_points']} points",
        f"arc fit ({_FormatOptions(result)})",
        f"  radius  r     {result['radius']:.5f} m{radius_std}",
        f"  centre  p_C   {FormatVector(result['center'])} m",
        f"  normal  n     {FormatVector(result['normal'])}",
        f"  y = [r, p_C, n] = {FormatVector(result['y'])}",
        f"  inliers       {result['num_inliers']} of {result['num_points']}",
        f"  swept angle   {result['swept_angle_deg']:.1f} deg",
        f"  rms distance  {1e3 * result['rms_distance']:.3f} mm",
        f"  residuals     mean {result['residual_mean']:.3g}, "
        f"variance {result['residual_variance']:.3g}",
        f"  iterations    {result['iterations']}",
    ]
    return "\n".join(lines)


def _FitArcOptions(args: argparse.Namespace) -> dict:
    options = dict(tube_radius=args.tube_radius, loss=args.loss)
    if args.normal_hint is not None:
        options["normal_hint"] = np.array(args.normal_hint)
    if args.ransac:
        options.update(
            ransac=True, seed=args.seed, inlier_threshold=args.inlier_threshold
        )
    elif args.inlier_threshold is not None:
        raise CommandLineError("--inlier-threshold needs --ransac.")
    return options


def _Run(args: argparse.Namespace) -> int:
    # Imported here so that the other subcommands and --help do not pay for
    # (or depend on) the fitting module.
    from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
    from drake_shapeservo.perception.cloud_io import LoadPointCloud

    points = LoadPointCloud(args.file)  # PointCloudFileError names the file
    options = _FitArcOptions(args)
    try:
        fit = FitArc(points, **options)
    except ArcFitError as e:
        raise CommandLineError(f"{args.file}: cannot fit an arc: {e}") from e
    result = _FitToDict(args, len(points), fit)
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(_FormatFit(result))
    return 0


COMMAND = Subcommand(
    name="fit",
    help="fit a spatial arc to a rod point cloud and print the shape "
    "feature y = [r, p_C, n]",
    add_arguments=_AddArguments,
    run=_Run,
)
