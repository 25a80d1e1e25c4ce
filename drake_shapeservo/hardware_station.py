"""The hardware station: the simulated station's ports, served over LCM.

The diagram talks to drake-ur-driver on the scenario's command and status
channels and receives depth images as Drake ``lcmt_image_array`` messages
on the image channel (DESIGN.md 4). It holds no plant: the calibrated
camera pose is a constant from the scenario. A camera that stops
publishing reads as no data (ImageFreshnessGuard), as a robot status that
stops makes the command sender hold.
"""

import dataclasses
import logging

from drake import lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm, DrakeLcmInterface
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    EventStatus,
    InputPort,
    LeafSystem,
    OutputPort,
    State,
)
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import ImageDepth32F, LcmImageArrayToImages

from drake_shapeservo.lcm_messages import WallClockMicroseconds
from drake_shapeservo.scenario import Scenario, ScenarioError
from drake_shapeservo.ur_lcm_interface import (
    UR_STATUS_PERIOD,
    HardwareTimeoutError,  # noqa: F401 (re-exported for station users)
    UrCommandSender,
    UrStatusReceiver,
)

_logger = logging.getLogger(__name__)

CAMERA_NAME = "camera0"
"""The camera instance name in port names."""

# Every LCM message starts with its type's 8-byte fingerprint.
_IMAGE_ARRAY_FINGERPRINT = lcmt_image_array._get_packed_fingerprint()


@dataclasses.dataclass(frozen=True)
class ImageLinkStatus:
    """What ImageFreshnessGuard knows about the image stream.

    Attributes:
        flag: ``"waiting"`` (no image yet, started at most image_timeout
            ago), ``"missing"`` (no image yet, for longer), ``"ok"``
            (the latest image is at most image_timeout old) or ``"stale"``
            (older). Only ``"ok"`` passes the image through.
        receive_utime: Wall-clock time [µs since the Unix epoch] at which
            the latest image message was received here (0 before the
            first).
        start_utime: Wall-clock time [µs] of initialization (0 if the
            context was not initialized).
        message_count: Image messages received so far.
        rejected_count: Messages on the image channel that are not an
            ``lcmt_image_array`` (they do not count as images).
    """

    flag: str = "waiting"
    receive_utime: int = 0
    start_utime: int = 0
    message_count: int = 0
    rejected_count: int = 0


class _Arrivals:
    """The only Python-side state: when the latest image arrived, and
    counts (the bytes themselves go to the LcmSubscriberSystem)."""

    __slots__ = ("image_count", "other_count", "receive_utime")

    def __init__(self) -> None:
        self.image_count = 0
        self.other_count = 0
        self.receive_utime = 0

    def __call__(self, data: bytes) -> None:
        if bytes(data[:8]) == _IMAGE_ARRAY_FINGERPRINT:
            self.receive_utime = WallClockMicroseconds()
            self.image_count += 1
        else:
            self.other_count += 1


class ImageFreshnessGuard(LeafSystem):
    """Replaces a depth image that stopped arriving by a no-data image.

    .. pydrake_system::
        name: ImageFreshnessGuard
        input_ports:
        - depth_image
        output_ports:
        - depth_image
        - status

    The output ``depth_image`` is the input ImageDepth32F [m] while the
    latest ``lcmt_image_array`` message on ``channel`` is at most
    ``image_timeout`` old (wall clock, as the robot status's staleness is
    judged); otherwise (before the first message, or once the camera
    stopped) it is an all-zero ``width`` x ``height`` image: no data, so a
    DepthCloudProcessor gives no points, the ArcEstimator reports
    TOO_FEW_POINTS and the controller holds. ``status`` is an
    ImageLinkStatus.

    State: one abstract ImageLinkStatus, updated every ``update_period``
    from the arrival times an LCM callback records (the LcmSubscriberSystem
    that decodes the images has its own subscription on the same LCM), and
    at initialization. Transitions to "stale" / "missing" are logged as
    warnings, back to "ok" as info. The guard does not pump the LCM: the
    station's LcmInterfaceSystem does.
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        channel: str,
        width: int,
        height: int,
        image_timeout: float,
        update_period: float = UR_STATUS_PERIOD,
    ) -> None:
        """
        Args:
            lcm: The LCM the images arrive on.
            channel: The image channel.
            width, height: Size of the no-data image [pixels] (the
                camera's configured size).
            image_timeout: An image older than this is stale, s (> 0).
            update_period: Period of the freshness check, s (> 0).

        Raises:
            ValueError: for a non-positive timeout, period or size.
        """
        super().__init__()
        for name, value in (
            ("image_timeout", image_timeout),
            ("update_period", update_period),
        ):
            if not value > 0:
                raise ValueError(
                    f"ImageFreshnessGuard: {name} must be > 0 s, got {value}."
                )
        if not (width > 0 and height > 0):
            raise ValueError(
                f"ImageFreshnessGuard: the image size must be positive, got "
                f"{width}x{height}."
            )
        self._channel = channel
        self._image_timeout = float(image_timeout)
        self._no_data = ImageDepth32F(int(width), int(height), 0.0)
        self._arrivals = _Arrivals()
        lcm.Subscribe(channel=channel, handler=self._arrivals)

        self._image_input_port = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F())
        )
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(ImageLinkStatus())
        )
        self._image_output_port = self.DeclareAbstractOutputPort(
            "depth_image",
            alloc=lambda: AbstractValue.Make(ImageDepth32F()),
            calc=self._CalcImage,
        )
        self._status_port = self.DeclareStateOutputPort(
            "status", self._state_index
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            update_period, 0.0, self._Update
        )

    def get_depth_image_input_port(self) -> InputPort:
        return self._image_input_port

    def get_depth_image_output_port(self) -> OutputPort:
        return self._image_output_port

    def get_status_output_port(self) -> OutputPort:
        return self._status_port

    def _CalcImage(self, context: Context, output: AbstractValue) -> None:
        link = context.get_abstract_state(self._state_index).get_value()
        if link.flag == "ok":
            output.set_value(self._image_input_port.Eval(context))
        else:
            output.set_value(self._no_data)

    def _Absorb(self, link: ImageLinkStatus, now: int) -> ImageLinkStatus:
        """Returns ``link`` updated with the latest arrival, as of ``now``."""
        arrivals = self._arrivals
        if arrivals.image_count != link.message_count:
            link = dataclasses.replace(
                link,
                receive_utime=arrivals.receive_utime,
                message_count=arrivals.image_count,
            )
        if arrivals.other_count != link.rejected_count:
            link = dataclasses.replace(
                link, rejected_count=arrivals.other_count
            )
        if link.message_count == 0:
            waited = (now - link.start_utime) * 1e-6
            flag = "waiting" if waited <= self._image_timeout else "missing"
        else:
            age = (now - link.receive_utime) * 1e-6
            flag = "ok" if age <= self._image_timeout else "stale"
        if flag != link.flag:
            self._LogTransition(link, flag, now)
            link = dataclasses.replace(link, flag=flag)
        return link

    def _LogTransition(self, link: ImageLinkStatus, flag: str, now: int):
        if flag == "stale":
            _logger.warning(
                "no depth image on %s for %.3f s (> %.3f s): no data, the "
                "controller holds until images resume",
                self._channel,
                (now - link.receive_utime) * 1e-6,
                self._image_timeout,
            )
        elif flag == "missing":
            _logger.warning(
                "no depth image on %s within %.3f s of start (%d messages "
                "of another type ignored): no data, the controller holds; "
                "is the camera publisher running on this channel?",
                self._channel,
                self._image_timeout,
                link.rejected_count,
            )
        elif flag == "ok" and link.flag in ("stale", "missing"):
            _logger.info("depth images on %s are fresh again", self._channel)

    def _Initialize(self, context: Context, state: State) -> EventStatus:
        now = WallClockMicroseconds()
        link = context.get_abstract_state(self._state_index).get_value()
        link = self._Absorb(dataclasses.replace(link, start_utime=now), now)
        state.get_mutable_abstract_state(self._state_index).set_value(link)
        return EventStatus.Succeeded()

    def _Update(self, context: Context, state: State) -> EventStatus:
        link = context.get_abstract_state(self._state_index).get_value()
        new = self._Absorb(link, WallClockMicroseconds())
        if new == link:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()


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
      ``hardware.status_timeout`` (see ur_lcm_interface).
    - output ``ur3.position_measured`` (6,) [rad] and
      ``ur3.velocity_estimated`` (6,) [rad/s] from the latest status (NaN
      before the first).
    - output ``ur3.status``: a UrLinkStatus (latest UrStatus, its receive
      wall time, counts, and ``flag`` "waiting" / "ok" / "stale").
    - output ``camera0.depth_image``: the latest ImageDepth32F [m] from
      the image channel while it is at most ``hardware.image_timeout`` old
      (wall clock); before the first image and once images stop, an
      all-zero (no data) image of ``camera.config``'s size, so the
      estimator goes invalid and the controller holds
      (ImageFreshnessGuard).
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
    hardware = scenario.hardware
    if lcm is None:
        lcm = DrakeLcm(hardware.lcm)
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))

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

    # LcmImageArrayToImages takes the C++ lcmt_image_array, hence the C++
    # serializer. Publishers must compress depth (do_compress=True): Drake
    # 1.51.1 corrupts uncompressed depth images on decode.
    image_subscriber = builder.AddNamedSystem(
        f"{CAMERA_NAME}.image_subscriber",
        LcmSubscriberSystem.Make(
            channel=hardware.image_channel,
            lcm_type=lcmt_image_array,
            lcm=lcm,
            use_cpp_serializer=True,
        ),
    )
    to_images = builder.AddNamedSystem(
        f"{CAMERA_NAME}.image_decoder", LcmImageArrayToImages()
    )
    builder.Connect(
        image_subscriber.get_output_port(),
        to_images.image_array_t_input_port(),
    )
    config = scenario.camera.config
    guard = builder.AddNamedSystem(
        f"{CAMERA_NAME}.freshness_guard",
        ImageFreshnessGuard(
            lcm,
            channel=hardware.image_channel,
            width=config.width,
            height=config.height,
            image_timeout=hardware.image_timeout,
        ),
    )
    builder.Connect(
        to_images.depth_image_output_port(),
        guard.get_depth_image_input_port(),
    )
    builder.ExportOutput(
        guard.get_depth_image_output_port(), f"{CAMERA_NAME}.depth_image"
    )

    base_frame = scenario.camera.X_WC.base_frame
    if not scenario.camera.look_at and base_frame not in (None, "", "world"):
        raise ScenarioError(
            f"scenario '{scenario.name}': camera.X_WC: base_frame "
            f"'{base_frame}' needs a plant to resolve; the hardware station "
            "has none. Give the calibrated pose in the world frame."
        )
    X_WC = scenario.camera.CalcX_WC()
    pose = builder.AddNamedSystem(
        f"{CAMERA_NAME}.calibration",
        ConstantValueSource(AbstractValue.Make(X_WC)),
    )
    builder.ExportOutput(pose.get_output_port(), f"{CAMERA_NAME}.X_WC")

    diagram = builder.Build()
    diagram.set_name("station")
    return diagram
