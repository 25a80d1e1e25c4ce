"""The hardware station: the simulated station's ports, served over LCM.

The diagram talks to drake-ur-driver on the scenario's command and status
channels and receives depth images as Drake ``lcmt_image_array`` messages
on the image channel (docs/design.md 4), decoded in Python by
LcmDepthImageReceiver (image_decoding.py), which ignores and logs anything
that is not a usable depth image. It holds no plant: the calibrated camera pose
is a constant from the scenario. A camera that stops publishing reads as no
data, as a robot status that stops makes the command sender hold.
"""

from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem
from pydrake.systems.primitives import ConstantValueSource

from drake_shapeservo.hardware.image_decoding import (  # noqa: F401 (re-exported)
    ImageLinkStatus,
    LcmDepthImageReceiver,
)
from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.hardware.ur_interface import (
    HardwareTimeoutError,  # noqa: F401 (re-exported for station users)
    UrCommandSender,
    UrStatusReceiver,
)
from drake_shapeservo.scenario import HardwareConfig, Scenario, ScenarioError

CAMERA_NAME = "camera0"
"""The camera instance name in port names."""


def MakeHardwareStation(
    scenario: Scenario, *, lcm: DrakeLcmInterface | None = None
) -> Diagram:
    """Builds the station that drives the real UR3 and camera over LCM.

    Ports (the simulated station's controller-facing ports):

    - input ``ur3.position`` (6,): commanded joint positions [rad], base to
      wrist 3. Published at 125 Hz in position mode (``kPosition``),
      stamped with wall-clock µs, clamped to within
      ``hardware.max_joint_step`` of the measured position; nothing is
      published before the first status or while the status is older than
      ``hardware.status_timeout`` (see ur_interface).
    - output ``ur3.position_measured`` (6,) [rad] and
      ``ur3.velocity_estimated`` (6,) [rad/s] from the latest status (NaN
      before the first).
    - output ``ur3.status``: a UrLinkStatus (latest UrStatus, its receive
      wall time, counts, and ``flag`` "waiting" / "ok" / "stale"; see
      lcm_receiver.LcmLinkStatus).
    - output ``camera0.depth_image``: the latest usable ImageDepth32F [m]
      from the image channel (float32 metres or uint16 millimetres,
      compressed or not, of ``camera.config``'s size) while it is at most
      ``hardware.image_timeout`` old (wall clock); before the first image
      and once images stop, an all-zero (no data) image of that size, so
      the estimator goes invalid and the controller holds. Messages that
      are not such an image are ignored and logged; the subsystem
      ``camera0.image_receiver`` (LcmDepthImageReceiver) reports the
      stream on its ``status`` port (an ImageLinkStatus).
    - output ``camera0.X_WC``: RigidTransform, the calibrated camera pose
      ``scenario.camera.CalcX_WC()`` (``X_WC``, or ``look_from`` /
      ``look_at`` / ``up``).

    Initializing a Simulator on the station waits (at most
    ``hardware.startup_timeout``) for the first robot status and raises
    HardwareTimeoutError if none comes. Run it with
    ``target_realtime_rate = 1``: staleness is judged on the wall clock.

    Args:
        scenario: Its ``hardware`` section gives the LCM URL, channels and
            safety limits; ``camera`` the camera pose.
        lcm: The LCM to use; default a DrakeLcm from
            ``scenario.hardware.lcm``. The station pumps it with an
            LcmInterfaceSystem.

    Returns:
        The diagram, named "station".
    """
    if lcm is None:
        lcm = MakeDrakeLcm(scenario.hardware.lcm)
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    _AddUrInterface(builder, lcm, scenario.hardware)
    _AddCamera(builder, lcm, scenario)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def _AddUrInterface(
    builder: DiagramBuilder, lcm: DrakeLcmInterface, hardware: HardwareConfig
) -> None:
    """The ``ur3.*`` ports: status receiver and command sender."""
    receiver = builder.AddNamedSystem(
        "ur3.status_receiver",
        UrStatusReceiver(
            lcm,
            channel=hardware.status_channel,
            status_timeout=hardware.status_timeout,
            startup_timeout=hardware.startup_timeout,
        ),
    )
    sender = builder.AddNamedSystem(
        "ur3.command_sender",
        UrCommandSender(
            lcm,
            channel=hardware.command_channel,
            max_joint_step=hardware.max_joint_step,
        ),
    )
    builder.Connect(
        receiver.get_status_output_port(), sender.get_status_input_port()
    )
    builder.ExportInput(sender.get_position_input_port(), "ur3.position")
    builder.ExportOutput(
        receiver.get_position_measured_output_port(), "ur3.position_measured"
    )
    builder.ExportOutput(
        receiver.get_velocity_estimated_output_port(),
        "ur3.velocity_estimated",
    )
    builder.ExportOutput(receiver.get_status_output_port(), "ur3.status")


def _AddCamera(
    builder: DiagramBuilder, lcm: DrakeLcmInterface, scenario: Scenario
) -> None:
    """The ``camera0.*`` ports: image receiver and calibrated pose."""
    # Not Drake's LcmSubscriberSystem + LcmImageArrayToImages: bytes of
    # another type abort the process in the C++ subscriber, and Drake
    # 1.51.1 decodes uncompressed float32 depth wrong (image_decoding.py).
    config = scenario.camera.config
    camera = builder.AddNamedSystem(
        f"{CAMERA_NAME}.image_receiver",
        LcmDepthImageReceiver(
            lcm,
            channel=scenario.hardware.image_channel,
            width=config.width,
            height=config.height,
            image_timeout=scenario.hardware.image_timeout,
        ),
    )
    builder.ExportOutput(
        camera.get_depth_image_output_port(), f"{CAMERA_NAME}.depth_image"
    )
    base_frame = scenario.camera.X_WC.base_frame
    if not scenario.camera.look_at and base_frame not in (None, "", "world"):
        raise ScenarioError(
            f"scenario '{scenario.name}': camera.X_WC: base_frame "
            f"'{base_frame}' needs a plant to resolve; the hardware station "
            "has none. Give the calibrated pose in the world frame."
        )
    pose = builder.AddNamedSystem(
        f"{CAMERA_NAME}.calibration",
        ConstantValueSource(AbstractValue.Make(scenario.camera.CalcX_WC())),
    )
    builder.ExportOutput(pose.get_output_port(), f"{CAMERA_NAME}.X_WC")
