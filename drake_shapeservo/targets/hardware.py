"""Shapes and targets measured over LCM, on the real robot or the sim driver.

The hardware counterpart of targets.py: ``MeasureShapeOverLcm`` fits the
rod seen by the camera with the arm standing still, commanding nothing, and
``ResolveHardwareTarget`` decides y_d without moving the robot (a taught
target cannot be visited: it must be measured beforehand and given).
"""

import logging
import time

import numpy as np
from pydrake.lcm import DrakeLcmInterface

from drake_shapeservo.hardware.image_decoding import (
    DecodeLcmImageArray,
    DepthImageFromLcmImageArray,
    LcmImageError,
)
from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
from drake_shapeservo.hardware.ur_messages import (
    DecodeUrStatus,
    LatestLcmBytes,
    UrMessageError,
)
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.targets.shapes import (
    FitRodFrame,
    MakeRodCloudExtractor,
    MeasuredShape,
    ResolveTarget,
    TargetError,
)

_logger = logging.getLogger(__name__)


def MeasureShapeOverLcm(
    scenario: Scenario,
    *,
    lcm: DrakeLcmInterface | None = None,
    num_frames: int = 5,
    timeout: float | None = None,
) -> MeasuredShape:
    """Measures the rod's arc from the camera over LCM, commanding nothing.

    Listens on ``scenario.hardware``'s status and image channels: the grasp
    pose X_WE comes from the latest robot status (forward kinematics of
    ``joint_position``), the points from each new depth image (the loop's
    own rod-cloud pipeline), and y is the mean of ``num_frames`` arc fits.
    Use it with the arm standing still: at the start of a hardware run (the
    initial shape) or, for a taught target, with the robot held at
    ``q_taught`` by its own means (teach pendant).

    Args:
        scenario: The set-up (hardware section, camera, perception).
        lcm: The LCM to listen on; default a DrakeLcm from
            ``scenario.hardware.lcm``.
        num_frames: Frames averaged (>= 1).
        timeout: Wall-clock limit, s, for the status and for each frame;
            default ``hardware.startup_timeout``.

    Returns:
        The shape; ``q`` the measured joint positions, ``centerline`` empty
        (0, 3) (no ground truth on hardware).

    Raises:
        HardwareTimeoutError: no robot status or no depth image in time.
        TargetError: a frame cannot be fitted.
    """
    # Imported here: the simulated path does not need the hardware station.
    from drake_shapeservo.sim.station import GraspPoseAt

    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1; got {num_frames}.")
    hardware = scenario.hardware
    timeout = hardware.startup_timeout if timeout is None else float(timeout)
    if lcm is None:
        lcm = MakeDrakeLcm(hardware.lcm)
    status_bytes, image_bytes = LatestLcmBytes(), LatestLcmBytes()
    lcm.Subscribe(channel=hardware.status_channel, handler=status_bytes)
    lcm.Subscribe(channel=hardware.image_channel, handler=image_bytes)
    extractor = MakeRodCloudExtractor(scenario)
    X_WC = scenario.camera.CalcX_WC()
    config = scenario.camera.config
    rejected = {"status": 0, "image": 0}
    seen = {"status": 0, "image": image_bytes.sequence}
    status = None
    fits, points, X_WE = [], None, None

    def WaitFor(what: str, channel: str, deadline: float) -> None:
        source = status_bytes if what == "status" else image_bytes
        while source.sequence == seen[what]:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HardwareTimeoutError(
                    f"no {what} message on channel '{channel}' (LCM URL "
                    f"'{lcm.get_lcm_url()}') within {timeout} s "
                    f"({rejected[what]} messages of another type ignored); "
                    "start drake-ur-driver and the camera publisher (or "
                    "`drake-shapeservo sim-driver`) with the scenario's "
                    "hardware channels and LCM URL, or raise "
                    "hardware.startup_timeout."
                )
            lcm.HandleSubscriptions(
                timeout_millis=max(1, min(50, int(remaining * 1000)))
            )
        seen[what] = source.sequence

    # One deadline for the first valid status, however many messages of
    # another type arrive on its channel meanwhile.
    deadline = time.monotonic() + timeout
    while status is None:
        WaitFor("status", hardware.status_channel, deadline)
        try:
            status = DecodeUrStatus(status_bytes.data)
        except UrMessageError as e:
            rejected["status"] += 1
            _logger.warning("ignoring a message: %s", e)
    # Each frame has its own deadline, which unusable messages on the image
    # channel do not extend.
    frame_deadline = time.monotonic() + timeout
    while len(fits) < num_frames:
        WaitFor("image", hardware.image_channel, frame_deadline)
        try:
            image = DepthImageFromLcmImageArray(
                DecodeLcmImageArray(image_bytes.data),
                width=config.width,
                height=config.height,
            )
        except LcmImageError as e:
            rejected["image"] += 1
            _logger.warning(
                "ignoring a message on %s: %s", hardware.image_channel, e
            )
            continue
        # The newest status: the arm should not move, but take it anyway.
        try:
            status = DecodeUrStatus(status_bytes.data)
        except UrMessageError:
            pass
        X_WE = GraspPoseAt(scenario, status.joint_position)
        fit, points = FitRodFrame(
            scenario,
            extractor,
            np.array(image.data).squeeze(),
            X_WC,
            X_WE,
            where=f"the image on '{hardware.image_channel}' (robot at q = "
            f"{np.round(status.joint_position, 4)})",
        )
        fits.append(fit.y)
        frame_deadline = time.monotonic() + timeout
    fits = np.array(fits)
    return MeasuredShape(
        q=np.array(status.joint_position),
        y=fits.mean(axis=0),
        y_std=fits.std(axis=0),
        points=points,
        X_WE=X_WE,
        centerline=np.zeros((0, 3)),
    )


def ResolveHardwareTarget(
    scenario: Scenario, initial: MeasuredShape, y_desired
) -> np.ndarray:
    """The target y_d over hardware: never found by moving the robot.

    A given ``y_desired`` is used as it is; otherwise ``explicit`` and
    ``initial`` targets resolve as in simulation, and a ``taught`` one is
    an error that says how to measure it.

    Raises:
      TargetError: a taught target without y_desired, or a malformed one.
    """
    target = scenario.target
    if y_desired is None and target.kind == "taught":
        raise TargetError(
            f"scenario '{scenario.name}': target.kind is 'taught', but over "
            "hardware the robot cannot be sent to q_taught to measure it. "
            "Measure y_d beforehand with the robot standing at q_taught "
            "(MeasureShapeOverLcm) and pass it (--y-desired R X Y Z NX NY "
            "NZ), or use target.kind 'explicit' or 'initial'."
        )
    if y_desired is not None:
        # As in simulation: a given target is used as it is (a taught shape
        # measured on the rod is reachable even where the arc model's
        # feasibility check, which assumes an arc, would reject it).
        y_desired = np.asarray(y_desired, dtype=float)
        if y_desired.shape != (7,) or not np.all(np.isfinite(y_desired)):
            raise TargetError(
                f"y_desired needs 7 finite numbers [r, p_C, n]; got "
                f"{y_desired.tolist()}."
            )
        return y_desired
    return ResolveTarget(scenario, initial=initial)
