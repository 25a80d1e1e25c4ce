"""``drake-shapeservo realsense-publisher``: a RealSense depth stream on LCM.

Publishes a RealSense D4xx depth stream as the ``lcmt_image_array`` the
hardware station reads (``hardware.realsense.RunRealsensePublisher``) and
first prints the camera's intrinsics as scenario YAML. Without the
``[realsense]`` extra it exits with code 2; a camera that fails, with 3.
"""

from __future__ import annotations

import argparse
import sys

from drake_shapeservo.cli.errors import LinkFailureError
from drake_shapeservo.cli.options import (
    AddDurationArgument,
    AddLcmUrlArgument,
    PositiveInt,
    Subcommand,
)


def _AddArguments(parser: argparse.ArgumentParser) -> None:
    from drake_shapeservo.hardware.realsense import (
        DEFAULT_IMAGE_CHANNEL,
        DEFAULT_LCM_URL,
    )

    parser.epilog = (
        "Needs a RealSense camera and the [realsense] extra (pip install "
        '"drake_shapeservo[realsense]"). The device part is untested on the '
        "project's CI (no camera); the message conversion is tested."
    )
    AddLcmUrlArgument(
        parser,
        default=DEFAULT_LCM_URL,
        help=f"LCM URL (default {DEFAULT_LCM_URL})",
    )
    parser.add_argument(
        "--channel",
        default=DEFAULT_IMAGE_CHANNEL,
        metavar="NAME",
        help="image channel, the scenario's hardware.image_channel "
        f"(default {DEFAULT_IMAGE_CHANNEL})",
    )
    for flag, default, what in (
        ("--width", 848, "depth stream width in pixels"),
        ("--height", 480, "depth stream height in pixels"),
        ("--fps", 30, "depth stream rate in Hz"),
    ):
        parser.add_argument(
            flag,
            type=PositiveInt,
            default=default,
            help=f"{what} (default {default})",
        )
    AddDurationArgument(
        parser,
        help="stop after S wall-clock seconds (default: run until Ctrl-C)",
    )


def _Run(args: argparse.Namespace) -> int:
    from drake_shapeservo.hardware.realsense import (
        CameraConfigYaml,
        RealsenseDeviceError,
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
    except RealsenseDeviceError as e:
        raise LinkFailureError(str(e)) from e
    except KeyboardInterrupt:
        print("stopped")
        return 0
    print(f"published {result.frames} frames")
    return 0


COMMAND = Subcommand(
    name="realsense-publisher",
    help="publish a RealSense D4xx depth stream on LCM as the "
    "lcmt_image_array the hardware station reads (needs the [realsense] "
    "extra and a camera)",
    add_arguments=_AddArguments,
    run=_Run,
)
