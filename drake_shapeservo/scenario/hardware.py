"""The hardware section of a scenario: LCM URL, channels and timeouts.

Plain data: only ``drake_shapeservo.hardware`` talks LCM, and it turns
:class:`LcmConfig` into Drake's ``DrakeLcmParams``.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc


@dc.dataclass
class LcmConfig:
    """Where LCM traffic goes; the same keys as Drake's DrakeLcmParams.

    Attributes:
      lcm_url: the LCM URL, e.g. ``udpm://239.255.76.67:7667?ttl=0``
        (multicast on this host only) or ``memq://`` (in process).
      channel_suffix: appended to every channel name.
      defer_initialization: open the socket on the first publish or
        subscription rather than at construction.
    """

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    channel_suffix: str = ""
    defer_initialization: bool = False


@dc.dataclass
class HardwareConfig:
    """LCM channels and URL of the hardware interface (drake-ur-driver).

    Attributes:
      lcm: the LCM URL (and suffix) shared by the driver and the camera.
      command_channel, status_channel: drake-ur-driver's channels.
      image_channel: the depth camera's ``lcmt_image_array`` channel.
      status_timeout: a robot status older than this (wall clock) makes the
        station hold (publish no command), s.
      startup_timeout: how long to wait for the first status (and, when
        measuring the initial shape, for each image), s.
      max_joint_step: largest commanded |q - q_measured| per joint, rad.
      image_timeout: no new depth image for longer than this (wall clock)
        makes the station's ``camera0.depth_image`` an all-zero (no data)
        image, so the estimator goes invalid and the controller holds, s
        (> the camera's frame period; the default is 3 periods at 15 Hz).
      link_lost_timeout: a robot status older than this ends a hardware run
        (HardwareLinkLostError), s (> 0; RunClosedLoop also needs it above
        status_timeout, checked there since ``--link-timeout`` overrides it).
    """

    lcm: LcmConfig = dc.field(default_factory=LcmConfig)
    command_channel: str = "UR_ROBOT_COMMAND"
    status_channel: str = "UR_ROBOT_STATUS"
    image_channel: str = "DRAKE_RGBD_CAMERA_IMAGES"
    status_timeout: float = 0.1
    startup_timeout: float = 5.0
    max_joint_step: float = 0.05
    image_timeout: float = 0.2
    link_lost_timeout: float = 0.3
