"""The ``drake-shapeservo`` command line.

Usage::

    drake-shapeservo simulate [--scenario NAME | --scenario-file F [--name N]]
                              [--duration S] [--output DIR] [--meshcat]
                              [--hardware [--y-desired R X Y Z NX NY NZ]
                               [--lcm-url URL] [--link-timeout S]]
                              [--quiet] [--json]
    drake-shapeservo identify [scenario options] [--output DIR] [--json]
    drake-shapeservo validate-jacobian [scenario options] [--duration S]
    drake-shapeservo sim-driver [scenario options] [--duration S]
    drake-shapeservo measure [scenario options] [--lcm-url URL] [--frames N]
    drake-shapeservo realsense-publisher [--lcm-url URL] [--channel C]
    drake-shapeservo fit FILE [--tube-radius M] [--loss linear|huber|cauchy]
                              [--ransac [--seed N] [--inlier-threshold M]]
                              [--normal-hint X Y Z] [--json]

Each subcommand is one ``_Add<Name>Arguments(parser)`` function that declares
its options and one ``_Run<Name>(args) -> int`` function that does the work;
both are listed in the ``_SUBCOMMANDS`` table. To add a subcommand, write
those two functions and append a ``_Subcommand`` row.

Exit codes: 0 on success, 2 on a usage error or when the input cannot be
processed (a bad file or scenario, an unfittable cloud, an infeasible
target); the error is one line on stderr naming the file and the problem.
3 when the robot or camera link fails (no driver, link lost).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import drake_shapeservo
from drake_shapeservo.perception.cloud_io import (
    LoadPointCloud,
    PointCloudFileError,
)

PROG = "drake-shapeservo"

#: Exit code for a usage error or unprocessable input (argparse's own code).
EXIT_INPUT_ERROR = 2


class _CliError(Exception):
    """A user-facing failure: printed as one line, exit code 2."""


@dataclasses.dataclass(frozen=True)
class _Subcommand:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _NonNegativeMetres(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a length in metres, got {text!r}"
        ) from None
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(
            f"expected a finite length >= 0 in metres, got {text!r}"
        )
    return value


def _PositiveMetres(text: str) -> float:
    value = _NonNegativeMetres(text)
    if value == 0.0:
        raise argparse.ArgumentTypeError(
            f"expected a length > 0 in metres, got {text!r}"
        )
    return value


def _FiniteFloat(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number, got {text!r}"
        ) from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(
            f"expected a finite number, got {text!r}"
        )
    return value


# ---- fit ------------------------------------------------------------------


def _AddFitArguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file",
        metavar="FILE",
        help="point cloud of the rod: .npy (N,3), .csv/.txt/.xyz, ASCII "
        ".ply or ASCII .pcd",
    )
    parser.add_argument(
        "--tube-radius",
        type=_NonNegativeMetres,
        default=0.0,
        metavar="M",
        help="rod radius in metres; use it when the points lie on the rod's "
        "surface rather than its centreline (default: 0)",
    )
    parser.add_argument(
        "--loss",
        choices=("linear", "huber", "cauchy"),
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
        type=_PositiveMetres,
        default=None,
        metavar="M",
        help="RANSAC inlier cut-off on the point-to-model distance in "
        "metres (default: 3 sigma of a robust noise estimate)",
    )
    parser.add_argument(
        "--normal-hint",
        nargs=3,
        type=_FiniteFloat,
        metavar=("X", "Y", "Z"),
        help="reference direction for the sign of the arc normal n (n is "
        "chosen with n . hint > 0)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object instead of the readable summary",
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


def _Vector(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:+.5f}" for v in values) + "]"


def _FormatFit(result: dict) -> str:
    options = [f"loss {result['loss']}"]
    if result["tube_radius"] > 0.0:
        options.append(f"tube radius {result['tube_radius']:g} m")
    if result["ransac"]:
        options.append(f"RANSAC seed {result['seed']}")
        if result["inlier_threshold"] is not None:
            options.append(f"inlier threshold {result['inlier_threshold']:g} m")
    if result["normal_hint"] is not None:
        options.append(f"normal hint {_Vector(result['normal_hint'])}")
    radius_std = result["radius_std"]
    radius_std = "" if radius_std is None else f" (std {radius_std:.2g} m)"
    lines = [
        f"{result['file']}: {result['num_points']} points",
        f"arc fit ({', '.join(options)})",
        f"  radius  r     {result['radius']:.5f} m{radius_std}",
        f"  centre  p_C   {_Vector(result['center'])} m",
        f"  normal  n     {_Vector(result['normal'])}",
        f"  y = [r, p_C, n] = {_Vector(result['y'])}",
        f"  inliers       {result['num_inliers']} of {result['num_points']}",
        f"  swept angle   {result['swept_angle_deg']:.1f} deg",
        f"  rms distance  {1e3 * result['rms_distance']:.3f} mm",
        f"  residuals     mean {result['residual_mean']:.3g}, "
        f"variance {result['residual_variance']:.3g}",
        f"  iterations    {result['iterations']}",
    ]
    return "\n".join(lines)


def _RunFit(args: argparse.Namespace) -> int:
    # Imported here so that the other subcommands and --help do not pay for
    # (or depend on) the fitting module.
    from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc

    try:
        points = LoadPointCloud(args.file)
    except PointCloudFileError as e:
        raise _CliError(str(e)) from e
    kwargs = dict(tube_radius=args.tube_radius, loss=args.loss)
    if args.normal_hint is not None:
        kwargs["normal_hint"] = np.array(args.normal_hint)
    if args.ransac:
        kwargs.update(
            ransac=True, seed=args.seed, inlier_threshold=args.inlier_threshold
        )
    elif args.inlier_threshold is not None:
        raise _CliError("--inlier-threshold needs --ransac.")
    try:
        fit = FitArc(points, **kwargs)
    except ArcFitError as e:
        raise _CliError(f"{args.file}: cannot fit an arc: {e}") from e
    result = _FitToDict(args, len(points), fit)
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(_FormatFit(result))
    return 0


# ---- scenario-based subcommands ----------------------------------------------


def _AddScenarioArguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--scenario",
        metavar="NAME",
        help="a scenario of the project's models/scenarios.yaml (default "
        "paper_bend)",
    )
    group.add_argument(
        "--scenario-file",
        metavar="FILE",
        help="a YAML file of named scenarios; with --name to pick one",
    )
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="the scenario to use from --scenario-file",
    )


def _LoadScenarioArg(args: argparse.Namespace):
    # Imported here: Drake's import cost is not paid by `fit`.
    from drake_shapeservo.scenario import LoadScenario, ScenarioError

    try:
        if args.scenario_file:
            return LoadScenario(args.name, filename=args.scenario_file)
        return LoadScenario(args.scenario)
    except ScenarioError as e:
        raise _CliError(str(e)) from e


def _PositiveSeconds(text: str) -> float:
    value = _FiniteFloat(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def _AddSimulateArguments(parser: argparse.ArgumentParser) -> None:
    _AddScenarioArguments(parser)
    parser.add_argument(
        "--duration",
        type=_PositiveSeconds,
        metavar="S",
        help="simulated time in seconds (default: the scenario's)",
    )
    parser.add_argument(
        "--output",
        metavar="DIR",
        help="where metrics.json, plots and log.npz go (default "
        "output/SCENARIO)",
    )
    parser.add_argument(
        "--meshcat",
        action="store_true",
        help="show the scene in Meshcat and save DIR/replay.html",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument(
        "--json", action="store_true", help="print metrics.json to stdout"
    )
    hardware = parser.add_argument_group(
        "hardware",
        "Run the controller against drake-ur-driver and a depth camera over "
        "LCM (or against `drake-shapeservo sim-driver`), in real time. The "
        "initial shape and the target come from the camera: targets "
        "'initial' and 'explicit' work as they are; for a 'taught' target "
        "measure y_d with the robot standing at q_taught and pass it with "
        "--y-desired.",
    )
    hardware.add_argument(
        "--hardware",
        action="store_true",
        help="use the LCM hardware station (the scenario's hardware section)",
    )
    hardware.add_argument(
        "--y-desired",
        nargs=7,
        type=_FiniteFloat,
        metavar=("R", "X", "Y", "Z", "NX", "NY", "NZ"),
        help="the target feature [r, p_C, n] in W (m), overriding the "
        "scenario's target (required over hardware for a taught target)",
    )
    hardware.add_argument(
        "--lcm-url",
        metavar="URL",
        help="LCM URL (default: the scenario's hardware.lcm)",
    )
    hardware.add_argument(
        "--link-timeout",
        type=_PositiveSeconds,
        default=None,
        metavar="S",
        help="end the run (exit code 3) when the robot status is older "
        "than S seconds (default: the scenario's "
        "hardware.link_lost_timeout; the station holds from "
        "hardware.status_timeout on)",
    )


#: Exit code when the robot or camera link fails (no driver, link lost).
EXIT_HARDWARE_ERROR = 3


def _HardwareFailure(args: argparse.Namespace, error: Exception) -> int:
    message = " ".join(str(error).split())
    print(f"{PROG} {args.command}: error: {message}", file=sys.stderr)
    return EXIT_HARDWARE_ERROR


def _WithLcmUrl(scenario, url: str | None):
    if url is None:
        return scenario
    lcm = dataclasses.replace(scenario.hardware.lcm, lcm_url=url)
    hardware = dataclasses.replace(scenario.hardware, lcm=lcm)
    return dataclasses.replace(scenario, hardware=hardware)


def _RunSimulate(args: argparse.Namespace) -> int:
    from drake_shapeservo.closed_loop import (
        HardwareLinkLostError,
        RunClosedLoop,
    )
    from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
    from drake_shapeservo.sim.station import StationBuildError
    from drake_shapeservo.targets.shapes import TargetError

    scenario = _LoadScenarioArg(args)
    if not args.hardware:
        for flag in ("lcm_url", "link_timeout"):
            if getattr(args, flag) is not None:
                raise _CliError(f"--{flag.replace('_', '-')} needs --hardware.")
    if args.hardware and args.meshcat:
        raise _CliError("--meshcat shows a simulation; not with --hardware.")
    scenario = _WithLcmUrl(scenario, args.lcm_url)
    output = Path(args.output or Path("output") / scenario.name)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    if args.hardware:
        import logging

        # The station's hold/resume and rejected-message lines are warnings.
        logging.basicConfig(
            level=logging.INFO, format="%(name)s: %(levelname)s: %(message)s"
        )
    try:
        result = RunClosedLoop(
            scenario,
            duration=args.duration,
            output_dir=output,
            meshcat=meshcat,
            progress=not args.quiet,
            y_desired=(
                None if args.y_desired is None else np.array(args.y_desired)
            ),
            hardware=args.hardware,
            # None: the scenario's hardware.link_lost_timeout.
            link_lost_timeout=args.link_timeout,
        )
    except (StationBuildError, TargetError, ValueError) as e:
        raise _CliError(str(e)) from e
    except (HardwareTimeoutError, HardwareLinkLostError) as e:
        return _HardwareFailure(args, e)
    metrics = result.metrics
    if args.json:
        from drake_shapeservo.analysis.tables import MetricsToJson

        print(MetricsToJson(metrics, indent=None))
        return 0
    final = metrics["final_error"]
    conv = metrics["convergence_time_s"]
    print(f"scenario          {scenario.name}")
    print(
        "final error       "
        f"radius {_Mm(final['radius_m'])}, centre {_Mm(final['center_m'])}, "
        f"normal {_Deg(final['normal_deg'])}"
    )
    print(
        "convergence time  "
        + ("never (within the run)" if conv is None else f"{conv:.2f} s")
    )
    print(f"valid fraction    {metrics['valid_fraction']:.3f}")
    print(f"real-time factor  {metrics['real_time_factor']:.2f}")
    print(f"outputs           {output}/")
    return 0


def _Mm(metres) -> str:
    return (
        "n/a"
        if metres is None or not math.isfinite(metres)
        else (f"{metres * 1e3:.2f} mm")
    )


def _Deg(degrees) -> str:
    return (
        "n/a"
        if degrees is None or not math.isfinite(degrees)
        else (f"{degrees:.2f} deg")
    )


# ---- identify ---------------------------------------------------------------


def _AddIdentifyArguments(parser: argparse.ArgumentParser) -> None:
    _AddScenarioArguments(parser)
    parser.add_argument(
        "--output",
        metavar="DIR",
        default=str(Path("output") / "identify"),
        help="where identification.png, table1.md and table1.json go "
        "(default output/identify)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print table1.json to stdout"
    )


def _RunIdentify(args: argparse.Namespace) -> int:
    from drake_shapeservo.analysis.tables import MetricsToJson
    from drake_shapeservo.experiments.identify import (
        FormatTable1,
        IdentificationError,
        RunIdentification,
    )
    from drake_shapeservo.sim.station import StationBuildError

    scenario = _LoadScenarioArg(args)
    try:
        result = RunIdentification(scenario, output_dir=args.output)
    except (StationBuildError, IdentificationError) as e:
        raise _CliError(str(e)) from e
    if args.json:
        print(MetricsToJson(result, indent=None))
        return 0
    print(f"Table 1: arc fits, scenario {scenario.name}")
    print(FormatTable1(result["cases"], markdown=False))
    print(
        "(residual mean/variance: of f1^2 + f2^2, f1 in m, f2 in m^2; "
        "truth: fit of the true centreline)"
    )
    print(f"outputs           {args.output}/")
    return 0


# ---- validate-jacobian ------------------------------------------------------


def _PositiveInt(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer, got {text!r}"
        ) from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected >= 1, got {text!r}")
    return value


def _AddValidateJacobianArguments(parser: argparse.ArgumentParser) -> None:
    _AddScenarioArguments(parser)
    parser.add_argument(
        "--duration",
        type=_PositiveSeconds,
        default=6.0,
        metavar="S",
        help="simulated time of the open-loop motion in seconds (default 6)",
    )
    parser.add_argument(
        "--step",
        type=_PositiveInt,
        default=3,
        metavar="N",
        help="camera frames per pose increment (default 3)",
    )
    parser.add_argument(
        "--output",
        metavar="DIR",
        default=str(Path("output") / "validate_jacobian"),
        help="where jacobian_validation.png and .json go (default "
        "output/validate_jacobian)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print jacobian_validation.json to stdout",
    )


def _RunValidateJacobian(args: argparse.Namespace) -> int:
    from drake_shapeservo.analysis.tables import FormatTable, MetricsToJson
    from drake_shapeservo.experiments.identify import IdentificationError
    from drake_shapeservo.experiments.jacobian_validation import (
        AXES,
        JacobianValidationError,
        RunJacobianValidation,
    )
    from drake_shapeservo.sim.station import StationBuildError

    scenario = _LoadScenarioArg(args)
    try:
        result = RunJacobianValidation(
            scenario,
            duration=args.duration,
            step=args.step,
            output_dir=args.output,
        )
    except (
        StationBuildError,
        IdentificationError,
        JacobianValidationError,
    ) as e:
        raise _CliError(str(e)) from e
    if args.json:
        print(MetricsToJson(result, indent=None))
        return 0
    excited = set(result["excited_axes"])
    rows = [
        [
            axis + (" *" if axis in excited else ""),
            result["exact"]["sign_agreement"][axis],
            result["paper"]["sign_agreement"][axis],
            result["exact"]["correlation"][axis],
            result["paper"]["correlation"][axis],
        ]
        for axis in AXES
    ]
    rows.append(
        [
            "mean *",
            result["exact"]["mean_sign_agreement_excited"],
            result["paper"]["mean_sign_agreement_excited"],
            result["exact"]["mean_correlation_excited"],
            result["paper"]["mean_correlation_excited"],
        ]
    )
    print(
        f"Jacobian validation, scenario {scenario.name}: "
        f"{result['num_increments']} increments over "
        f"{result['step_frames']} frames ({1e3 * result['step_s']:.0f} ms)"
    )
    print(
        FormatTable(
            rows,
            headers=(
                "axis",
                "sign exact",
                "sign paper",
                "corr exact",
                "corr paper",
            ),
            markdown=False,
            float_format=".2f",
        )
    )
    print("(* excited axes the arc observes)")
    print(f"outputs           {args.output}/")
    return 0


# ---- sim-driver -------------------------------------------------------------


def _AddSimDriverArguments(parser: argparse.ArgumentParser) -> None:
    _AddScenarioArguments(parser)
    parser.add_argument(
        "--duration",
        type=_PositiveSeconds,
        metavar="S",
        help="stop after S simulated seconds (default: run until SIGINT or "
        "SIGTERM)",
    )
    parser.add_argument(
        "--lcm-url",
        metavar="URL",
        help="LCM URL (default: the scenario's hardware.lcm)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print how the run ended as one JSON object on stdout",
    )


def _RunSimDriver(args: argparse.Namespace) -> int:
    import logging

    from drake_shapeservo.hardware.sim_driver import RunSimDriver
    from drake_shapeservo.sim.station import StationBuildError

    logging.basicConfig(
        level=logging.INFO, format="%(name)s: %(levelname)s: %(message)s"
    )
    scenario = _LoadScenarioArg(args)
    try:
        result = RunSimDriver(
            scenario, duration=args.duration, lcm_url=args.lcm_url
        )
    except StationBuildError as e:
        raise _CliError(str(e)) from e
    if args.json:
        print(
            json.dumps(
                {
                    "scenario": scenario.name,
                    "sim_time": result.sim_time,
                    "wall_time": result.wall_time,
                    "real_time_factor": result.real_time_factor,
                    "stop_reason": result.stop_reason,
                    "counts": result.counts,
                    "q_final": result.q_final.tolist(),
                }
            ),
            flush=True,
        )
    return 0


# ---- realsense-publisher ----------------------------------------------------


def _AddRealsensePublisherArguments(parser: argparse.ArgumentParser) -> None:
    from drake_shapeservo.hardware.realsense import (
        DEFAULT_IMAGE_CHANNEL,
        DEFAULT_LCM_URL,
    )

    parser.epilog = (
        "Needs a RealSense camera and the [realsense] extra (pip install "
        '"drake_shapeservo[realsense]"). The device part is untested on the '
        "project's CI (no camera); the message conversion is tested."
    )
    parser.add_argument(
        "--lcm-url",
        default=DEFAULT_LCM_URL,
        metavar="URL",
        help=f"LCM URL (default {DEFAULT_LCM_URL})",
    )
    parser.add_argument(
        "--channel",
        default=DEFAULT_IMAGE_CHANNEL,
        metavar="NAME",
        help="image channel, the scenario's hardware.image_channel "
        f"(default {DEFAULT_IMAGE_CHANNEL})",
    )
    parser.add_argument(
        "--width",
        type=_PositiveInt,
        default=848,
        help="depth stream width in pixels (default 848)",
    )
    parser.add_argument(
        "--height",
        type=_PositiveInt,
        default=480,
        help="depth stream height in pixels (default 480)",
    )
    parser.add_argument(
        "--fps",
        type=_PositiveInt,
        default=30,
        help="depth stream rate in Hz (default 30)",
    )
    parser.add_argument(
        "--duration",
        type=_PositiveSeconds,
        metavar="S",
        help="stop after S wall-clock seconds (default: run until Ctrl-C)",
    )


def _RunRealsensePublisher(args: argparse.Namespace) -> int:
    from drake_shapeservo.hardware.realsense import (
        CameraConfigYaml,
        RealsenseDeviceError,
        RealsenseUnavailableError,
        RunRealsensePublisher,
    )

    def on_start(camera_config: dict, depth_scale: float) -> None:
        print(f"depth scale {depth_scale:g} m per unit")
        print("# the intrinsics, to paste into the scenario:")
        print(CameraConfigYaml(camera_config), end="")
        print(f"publishing on {args.channel} ({args.lcm_url}); Ctrl-C stops")
        sys.stdout.flush()

    try:
        result = RunRealsensePublisher(
            lcm_url=args.lcm_url,
            channel=args.channel,
            width=args.width,
            height=args.height,
            fps=args.fps,
            duration=args.duration,
            on_start=on_start,
        )
    except RealsenseUnavailableError as e:
        raise _CliError(str(e)) from e
    except RealsenseDeviceError as e:
        return _HardwareFailure(args, e)
    except KeyboardInterrupt:
        print("stopped")
        return 0
    print(f"published {result.frames} frames")
    return 0


# ---- measure (hardware) ----------------------------------------------------


def _AddMeasureArguments(parser: argparse.ArgumentParser) -> None:
    _AddScenarioArguments(parser)
    parser.add_argument(
        "--lcm-url",
        metavar="URL",
        help="LCM URL (default: the scenario's hardware.lcm)",
    )
    parser.add_argument(
        "--frames",
        type=_PositiveInt,
        default=10,
        metavar="N",
        help="camera frames averaged (default 10)",
    )
    parser.add_argument(
        "--output",
        metavar="FILE",
        help="also write the result as JSON to FILE",
    )
    parser.add_argument(
        "--json", action="store_true", help="print the result as JSON"
    )


def _RunMeasure(args: argparse.Namespace) -> int:
    from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
    from drake_shapeservo.targets.hardware import MeasureShapeOverLcm
    from drake_shapeservo.targets.shapes import TargetError

    scenario = _WithLcmUrl(_LoadScenarioArg(args), args.lcm_url)
    try:
        shape = MeasureShapeOverLcm(scenario, num_frames=args.frames)
    except HardwareTimeoutError as e:
        return _HardwareFailure(args, e)
    except TargetError as e:
        raise _CliError(str(e)) from e
    result = {
        "scenario": scenario.name,
        "frames": args.frames,
        "q": shape.q.tolist(),
        "y": shape.y.tolist(),
        "y_std": shape.y_std.tolist(),
        "num_points": int(len(shape.points)),
    }
    if args.output:
        Path(args.output).write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result))
        return 0
    y = " ".join(f"{v:.5f}" for v in shape.y)
    print(f"scenario     {scenario.name}")
    print(f"robot at q   {_Vector(shape.q)} rad")
    print(f"y            {y}")
    print(f"y std        {_Vector(shape.y_std)}")
    print(f"rod points   {len(shape.points)} (last frame)")
    print(f"as a target  --y-desired {y}")
    return 0


# ---- registration -----------------------------------------------------------

_SUBCOMMANDS = (
    _Subcommand(
        name="fit",
        help="fit a spatial arc to a rod point cloud and print the shape "
        "feature y = [r, p_C, n]",
        add_arguments=_AddFitArguments,
        run=_RunFit,
    ),
    _Subcommand(
        name="simulate",
        help="simulate the closed loop from the initial shape to the target "
        "and write metrics, plots and logs",
        add_arguments=_AddSimulateArguments,
        run=_RunSimulate,
    ),
    _Subcommand(
        name="measure",
        help="measure the rod's arc over LCM with the robot standing still "
        "(e.g. a taught target for simulate --hardware)",
        add_arguments=_AddMeasureArguments,
        run=_RunMeasure,
    ),
    _Subcommand(
        name="sim-driver",
        help="serve the simulated station on LCM in real time the way "
        "drake-ur-driver serves a UR arm (status, position commands, depth "
        "images)",
        add_arguments=_AddSimDriverArguments,
        run=_RunSimDriver,
    ),
    _Subcommand(
        name="identify",
        help="fit arcs to the rod in four configurations: the paper's "
        "Table 1 and a figure of the fitted circles",
        add_arguments=_AddIdentifyArguments,
        run=_RunIdentify,
    ),
    _Subcommand(
        name="validate-jacobian",
        help="move the robot open loop and compare the pose increments "
        "computed by the exact and the paper's Jacobian with the measured "
        "ones",
        add_arguments=_AddValidateJacobianArguments,
        run=_RunValidateJacobian,
    ),
    _Subcommand(
        name="realsense-publisher",
        help="publish a RealSense D4xx depth stream on LCM as the "
        "lcmt_image_array the hardware station reads (needs the [realsense] "
        "extra and a camera)",
        add_arguments=_AddRealsensePublisherArguments,
        run=_RunRealsensePublisher,
    ),
)


def MakeParser() -> argparse.ArgumentParser:
    """Returns the argument parser of the ``drake-shapeservo`` command."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Vision-based shape servoing of elastic rods, built on "
        "Drake.",
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {drake_shapeservo.__version__}",
    )
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", title="commands"
    )
    for subcommand in _SUBCOMMANDS:
        sub = subparsers.add_parser(
            subcommand.name,
            help=subcommand.help,
            description=subcommand.help[0].upper() + subcommand.help[1:] + ".",
        )
        subcommand.add_arguments(sub)
        sub.set_defaults(_run=subcommand.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command line and returns its exit code.

    Args:
        argv: the arguments without the program name; None means
            ``sys.argv[1:]``.

    Returns:
        0 on success, 2 on a usage error or an input that cannot be
        processed (with a one-line message on stderr).
    """
    parser = MakeParser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors
        return e.code if isinstance(e.code, int) else EXIT_INPUT_ERROR
    if getattr(args, "_run", None) is None:
        parser.print_usage(sys.stderr)
        print(f"{PROG}: error: a command is required", file=sys.stderr)
        return EXIT_INPUT_ERROR
    try:
        return args._run(args)
    except _CliError as e:
        message = " ".join(str(e).split())  # always one line
        print(f"{PROG} {args.command}: error: {message}", file=sys.stderr)
        return EXIT_INPUT_ERROR


def ConsoleMain() -> None:
    """Entry point of the ``drake-shapeservo`` script and ``python -m``.

    Like ``sys.exit(main())``, except after a hardware link failure (exit
    code 3): then the process ends at once, skipping the interpreter's
    teardown of pydrake (about 0.25 s here), so a controller whose driver
    died is gone within half a second of the last status.
    """
    code = main()
    if code == EXIT_HARDWARE_ERROR:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
