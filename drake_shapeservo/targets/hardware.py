"""Shapes and targets measured over LCM, on the real robot or the sim driver.

The hardware counterpart of shapes.py: ``MeasureShapeOverLcm`` fits the
rod seen by the camera with the arm standing still, commanding nothing, and
``ResolveHardwareTarget`` decides y_d without moving the robot (a taught
target cannot be visited: it must be measured beforehand and given).

The status and the images are received as the hardware station receives
them (the readers of ur_interface and image_decoding, lcm_receiver's
decoding and start-up wait), and frames are fitted as everywhere else
(shapes.FitRodFrame).
"""

import numpy as np
from pydrake.lcm import DrakeLcmInterface

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.hardware.image_decoding import MakeDepthImageReader
from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.hardware.lcm_receiver import LcmLinkStatus
from drake_shapeservo.hardware.ur_interface import MakeUrStatusReader
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.station import GraspPoseAt
from drake_shapeservo.targets.shapes import (
    FitRodFrame,
    MakeRodCloudExtractor,
    MeasuredShape,
    ResolveTarget,
    TargetError,
)

_MEASURE_HINT = (
    "start drake-ur-driver and the camera publisher (or `drake-shapeservo "
    "sim-driver`) with the scenario's hardware channels and LCM URL, or "
    "raise hardware.startup_timeout."
)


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
    ``q_taught`` by its own means (teach pendant). Unusable messages on
    either channel are logged and ignored; they do not extend a wait.

    Args:
        scenario: The set-up (hardware section, camera, perception).
        lcm: The LCM to listen on; default a DrakeLcm from
            ``scenario.hardware.lcm``.
        num_frames: Frames averaged (>= 1).
        timeout: Wall-clock limit, s, for the first status and for each
            frame; default ``hardware.startup_timeout``.

    Returns:
        The shape; ``q`` the measured joint positions, ``centerline`` empty
        (0, 3) (no ground truth on hardware).

    Raises:
        HardwareTimeoutError: no robot status or no depth image in time.
        TargetError: num_frames < 1, or a frame cannot be fitted.
    """
    if num_frames < 1:
        raise TargetError(f"num_frames must be >= 1; got {num_frames}.")
    hardware = scenario.hardware
    timeout = hardware.startup_timeout if timeout is None else float(timeout)
    if lcm is None:
        lcm = MakeDrakeLcm(hardware.lcm)
    config = scenario.camera.config
    statuses = MakeUrStatusReader(lcm, channel=hardware.status_channel)
    images = MakeDepthImageReader(
        lcm,
        channel=hardware.image_channel,
        width=config.width,
        height=config.height,
    )
    status_link, status = statuses.WaitForMessage(
        LcmLinkStatus(timeout=timeout), timeout=timeout, hint=_MEASURE_HINT
    )
    image_link = LcmLinkStatus(timeout=timeout)
    extractor = MakeRodCloudExtractor(scenario)
    X_WC = scenario.camera.CalcX_WC()
    fits = []
    for _ in range(num_frames):
        image_link, depth = images.WaitForMessage(
            image_link, timeout=timeout, hint=_MEASURE_HINT
        )
        # The newest status: the arm should not move, but take it anyway.
        status_link, newer = statuses.Absorb(status_link)
        if newer is not None:
            status = newer
        X_WE = GraspPoseAt(scenario, status.joint_position)
        fit, points = FitRodFrame(
            scenario,
            extractor,
            np.array(depth.image.data).squeeze(),
            X_WC,
            X_WE,
            where=f"the image on '{hardware.image_channel}' (robot at q = "
            f"{np.round(status.joint_position, 4)})",
            q=np.asarray(status.joint_position),
        )
        fits.append(fit.y)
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
        if y_desired.shape != (NUM_ARC_FEATURES,) or not np.all(
            np.isfinite(y_desired)
        ):
            raise TargetError(
                f"y_desired needs {NUM_ARC_FEATURES} finite numbers "
                f"[r, p_C, n]; got {y_desired.tolist()}."
            )
        return y_desired
    return ResolveTarget(scenario, initial=initial)
