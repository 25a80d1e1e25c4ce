import json
import logging
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest
from drake_image_encoding import DrakeEncodedDepth
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import (
    ImageDepth32F,
)

from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.station import (
    MakeHardwareStation,
)
from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
from drake_shapeservo.hardware.ur_messages import (
    UR_STATUS_PERIOD,
    MakeUrCommand,
    WallClockMicroseconds,
)
from drake_shapeservo.scenario import LoadScenarioFromString, ScenarioError

_SCENARIO = """
test:
  target: {{kind: taught, q_taught: [0, -1.57, 1.57, -1.57, -1.57, 0]}}
  camera:
    config: {{width: 32, height: 24}}
    X_WC:
      translation: [0.4, -0.1, 0.6]
      rotation: !Rpy {{deg: [-120, 5, 30]}}
  hardware:
    lcm: {{lcm_url: "{url}"}}
    command_channel: {prefix}_COMMAND
    status_channel: {prefix}_STATUS
    image_channel: {prefix}_IMAGES
    status_timeout: {status_timeout}
    startup_timeout: {startup_timeout}
    max_joint_step: 0.05
    image_timeout: {image_timeout}
"""


def _Scenario(
    *,
    url="memq://",
    prefix="T",
    status_timeout=1.0,
    startup_timeout=0.3,
    image_timeout=0.2,
):
    text = _SCENARIO.format(
        url=url,
        prefix=prefix,
        status_timeout=status_timeout,
        startup_timeout=startup_timeout,
        image_timeout=image_timeout,
    )
    return LoadScenarioFromString(text, "test")


def _StatusBytes(q, v=None) -> bytes:
    message = lcmt_ur_status()
    message.utime = WallClockMicroseconds()
    message.robot_mode = lcmt_ur_status.kRunning
    message.joint_position = list(q)
    if v is not None:
        message.joint_velocity = list(v)
    return message.encode()


def _PublishDepth(lcm, channel, depth):
    """Publishes depth (h, w) as a compressed Drake lcmt_image_array."""
    height, width = depth.shape
    image = ImageDepth32F(width, height)
    image.mutable_data[:, :, 0] = depth
    lcm.Publish(
        channel=channel, buffer=DrakeEncodedDepth(image, do_compress=True)
    )


class _Rig:
    """A station on memq:// and a listener for its commands."""

    def __init__(self, **kwargs):
        self.scenario = _Scenario(**kwargs)
        self.lcm = DrakeLcm("memq://")
        self.dut = MakeHardwareStation(self.scenario, lcm=self.lcm)
        self.commands = []
        self.lcm.Subscribe(
            channel="T_COMMAND",
            handler=lambda d: self.commands.append(lcmt_ur_command.decode(d)),
        )
        self.simulator = Simulator(self.dut)
        self.context = self.simulator.get_mutable_context()

    def PublishStatus(self, q, v=None):
        self.lcm.Publish(channel="T_STATUS", buffer=_StatusBytes(q, v))

    def Advance(self, cycles=1):
        # To mid-cycle, so that no event sits on a rounding edge.
        period = UR_STATUS_PERIOD
        now = round((self.context.get_time() + period / 2) / period)
        self.simulator.AdvanceTo((now + cycles - 0.5) * period)
        # Deliver what the station published to our listener.
        self.lcm.HandleSubscriptions(timeout_millis=0)

    def Eval(self, name):
        return self.dut.GetOutputPort(name).Eval(self.context)

    def ImageLink(self):
        camera = self.dut.GetSubsystemByName("camera0.image_receiver")
        return camera.get_status_output_port().Eval(
            camera.GetMyContextFromRoot(self.context)
        )

    def KeepStatusComingFor(self, seconds):
        """Publishes a status every cycle (the robot is fine) meanwhile."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.PublishStatus(np.zeros(6))
            self.Advance()
            time.sleep(UR_STATUS_PERIOD)


def _AssertNoData(image):
    # All-zero (RealSense no-data) at the configured 32x24.
    assert (image.width(), image.height()) == (32, 24)
    np.testing.assert_array_equal(image.data, np.zeros((24, 32, 1)))


def test_ports():
    rig = _Rig()
    dut = rig.dut
    assert dut.get_name() == "station"
    inputs = [dut.get_input_port(i) for i in range(dut.num_input_ports())]
    assert [(p.get_name(), p.size()) for p in inputs] == [("ur3.position", 6)]
    outputs = {
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    }
    assert outputs == {
        "ur3.position_measured",
        "ur3.velocity_estimated",
        "ur3.status",
        "camera0.depth_image",
        "camera0.X_WC",
    }
    assert dut.GetOutputPort("ur3.position_measured").size() == 6
    assert dut.GetOutputPort("ur3.velocity_estimated").size() == 6
    # The calibration, from the YAML numbers (independently composed).
    X_WC = rig.Eval("camera0.X_WC")
    expected = RigidTransform(
        RollPitchYaw(np.deg2rad([-120.0, 5.0, 30.0])), [0.4, -0.1, 0.6]
    )
    np.testing.assert_allclose(
        X_WC.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-12
    )
    assert isinstance(rig.Eval("camera0.depth_image"), ImageDepth32F)


def test_status_image_and_commands():
    rig = _Rig()
    q0 = np.array([0.1, -1.5, 1.4, -1.6, -1.5, 0.2])
    v0 = np.linspace(-0.3, 0.3, 6)
    offsets = np.array([0.3, -0.3, 0.01, 0.0, -0.02, 0.05])
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, q0 + offsets)
    rig.PublishStatus(q0, v0)
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.2, 1.5, size=(24, 32)).astype(np.float32)
    depth[0, 0] = np.inf
    _PublishDepth(rig.lcm, "T_IMAGES", depth)

    before = WallClockMicroseconds()
    rig.simulator.Initialize()
    for _ in range(5):
        rig.PublishStatus(q0, v0)
        rig.Advance()
    after = WallClockMicroseconds()

    np.testing.assert_array_equal(rig.Eval("ur3.position_measured"), q0)
    np.testing.assert_array_equal(rig.Eval("ur3.velocity_estimated"), v0)
    link = rig.Eval("ur3.status")
    assert link.flag == "ok" and link.message_count == 6
    image = rig.Eval("camera0.depth_image")
    assert (image.width(), image.height()) == (32, 24)
    np.testing.assert_array_equal(image.data[:, :, 0], depth)

    # One command per cycle (UR_STATUS_PERIOD) after the first status.
    assert len(rig.commands) == 5
    expected = q0 + [0.05, -0.05, 0.01, 0.0, -0.02, 0.05]
    for command in rig.commands:
        assert command.control_mode_expected == lcmt_ur_command.kPosition
        assert before <= command.utime <= after
        np.testing.assert_allclose(
            command.joint_position, expected, rtol=0, atol=1e-15
        )
    utimes = [c.utime for c in rig.commands]
    assert utimes == sorted(utimes)


def test_no_command_before_first_status():
    rig = _Rig(startup_timeout=0.2)
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, np.zeros(6))
    with pytest.raises(HardwareTimeoutError, match="T_STATUS"):
        rig.simulator.Initialize()
    rig.lcm.HandleSubscriptions(timeout_millis=0)
    assert rig.commands == []
    # A context that skipped initialization still commands nothing.
    rig.dut.ForcedPublish(rig.context)
    rig.lcm.HandleSubscriptions(timeout_millis=0)
    assert rig.commands == []
    assert np.all(np.isnan(rig.Eval("ur3.position_measured")))
    assert rig.Eval("ur3.status").flag == "waiting"


def test_stale_status_holds_then_resumes(caplog):
    rig = _Rig(status_timeout=0.1)
    q0 = np.full(6, 0.2)
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, q0)
    rig.PublishStatus(q0)
    rig.simulator.Initialize()  # Publishes the t = 0 command.
    rig.lcm.HandleSubscriptions(timeout_millis=0)
    rig.commands.clear()
    # The driver goes quiet for longer than status_timeout.
    time.sleep(0.3)
    with caplog.at_level(logging.WARNING):
        rig.Advance(5)
    assert rig.commands == []
    assert rig.Eval("ur3.status").flag == "stale"
    assert "holding" in caplog.text
    # The last measurement stays on the port; the flag says it is old.
    np.testing.assert_array_equal(rig.Eval("ur3.position_measured"), q0)
    # It comes back: commanding resumes.
    rig.PublishStatus(q0)
    rig.Advance()
    assert rig.Eval("ur3.status").flag == "ok"
    # Drake runs a time's publish events before its update events, so the
    # sender sees the receiver's new state one cycle later.
    rig.Advance()
    assert len(rig.commands) == 1


def test_wrong_type_on_status_channel(caplog):
    rig = _Rig(startup_timeout=0.2)
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, np.zeros(6))
    wrong = MakeUrCommand(q=np.ones(6), utime=WallClockMicroseconds())
    rig.lcm.Publish(channel="T_STATUS", buffer=wrong.encode())
    with caplog.at_level(logging.WARNING):
        with pytest.raises(HardwareTimeoutError, match="1 messages on it"):
            rig.simulator.Initialize()
    assert "not an lcmt_ur_status" in caplog.text
    rig.lcm.HandleSubscriptions(timeout_millis=0)
    assert rig.commands == []


def test_camera_pose_looking_at():
    scenario = _Scenario()
    scenario.camera.look_from = [0.5, 0.5, 0.8]
    scenario.camera.look_at = [0.3, 0.0, 0.2]
    dut = MakeHardwareStation(scenario, lcm=DrakeLcm("memq://"))
    X_WC = dut.GetOutputPort("camera0.X_WC").Eval(dut.CreateDefaultContext())
    np.testing.assert_allclose(X_WC.translation(), [0.5, 0.5, 0.8])
    # Drake's camera convention: +z (optical axis) towards the target.
    direction = np.array([0.3, 0.0, 0.2]) - [0.5, 0.5, 0.8]
    np.testing.assert_allclose(
        X_WC.rotation().matrix()[:, 2],
        direction / np.linalg.norm(direction),
        atol=1e-12,
    )


def test_camera_pose_needs_world_frame():
    scenario = _Scenario()
    scenario.camera.X_WC.base_frame = "ur3::tool0"
    with pytest.raises(ScenarioError, match="base_frame"):
        MakeHardwareStation(scenario, lcm=DrakeLcm("memq://"))


# A stand-in driver in another process: publishes status at 125 Hz and
# reports the commands it receives.
_DRIVER = r"""
import json, sys, time
import numpy as np
from pydrake.lcm import DrakeLcm
from drake_shapeservo.hardware.ur_messages import WallClockMicroseconds
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command, lcmt_ur_status)
url, prefix, q = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
lcm = DrakeLcm(url)
commands = []
lcm.Subscribe(channel=prefix + "_COMMAND",
              handler=lambda d: commands.append(lcmt_ur_command.decode(d)))
status = lcmt_ur_status()
status.robot_mode = lcmt_ur_status.kRunning
status.joint_position = q
deadline = time.monotonic() + 20.0
while len(commands) < 20 and time.monotonic() < deadline:
    status.utime = WallClockMicroseconds()
    lcm.Publish(channel=prefix + "_STATUS", buffer=status.encode())
    lcm.HandleSubscriptions(timeout_millis=8)
print(json.dumps([
    dict(utime=c.utime, mode=c.control_mode_expected,
         q=list(c.joint_position), now=WallClockMicroseconds())
    for c in commands]))
"""


def test_udpm_between_processes():
    url = "udpm://239.255.76.67:7667?ttl=0"
    prefix = f"TEST_HW_{uuid.uuid4().hex[:8].upper()}"
    q0 = [0.3, -1.2, 1.1, -1.5, -1.6, 0.1]
    driver = subprocess.Popen(
        [sys.executable, "-c", _DRIVER, url, prefix, json.dumps(q0)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        scenario = _Scenario(url=url, prefix=prefix, startup_timeout=20.0)
        dut = MakeHardwareStation(scenario)  # Its own DrakeLcm on udpm.
        simulator = Simulator(dut)
        simulator.set_target_realtime_rate(1.0)
        context = simulator.get_mutable_context()
        q_commanded = np.array(q0) + 0.2
        dut.GetInputPort("ur3.position").FixValue(context, q_commanded)
        simulator.Initialize()
        while driver.poll() is None and context.get_time() < 20.0:
            simulator.AdvanceTo(context.get_time() + 0.05)
        np.testing.assert_array_equal(
            dut.GetOutputPort("ur3.position_measured").Eval(context), q0
        )
        out, _ = driver.communicate(timeout=20)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    assert driver.returncode == 0
    received = json.loads(out)
    assert len(received) == 20
    for command in received:
        assert command["mode"] == lcmt_ur_command.kPosition
        # What the real driver checks: stamped within its expiry window
        # of its own clock (here, that of the receiving process).
        assert abs(command["now"] - command["utime"]) < 5_000_000
        np.testing.assert_allclose(
            command["q"], np.array(q0) + 0.05, rtol=0, atol=1e-15
        )


def _RandomDepth(seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.2, 1.5, size=(24, 32)).astype(np.float32)


def test_frozen_camera_reads_as_no_data_then_resumes(caplog):
    rig = _Rig(image_timeout=0.3)
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, np.zeros(6))
    rig.PublishStatus(np.zeros(6))
    first = _RandomDepth(1)
    _PublishDepth(rig.lcm, "T_IMAGES", first)
    rig.simulator.Initialize()
    rig.Advance(2)
    assert rig.ImageLink().flag == "ok"
    np.testing.assert_array_equal(
        rig.Eval("camera0.depth_image").data[:, :, 0], first
    )
    # The camera freezes while the robot status keeps coming.
    with caplog.at_level(logging.INFO):
        rig.KeepStatusComingFor(0.45)
        assert rig.Eval("ur3.status").flag == "ok"
        link = rig.ImageLink()
        assert link.flag == "stale" and link.message_count == 1
        _AssertNoData(rig.Eval("camera0.depth_image"))
        assert "no depth image on T_IMAGES" in caplog.text
        assert "holds" in caplog.text
        # A new frame: the port follows the camera again.
        second = _RandomDepth(2)
        _PublishDepth(rig.lcm, "T_IMAGES", second)
        rig.Advance(2)
    assert rig.ImageLink().flag == "ok"
    np.testing.assert_array_equal(
        rig.Eval("camera0.depth_image").data[:, :, 0], second
    )
    assert "fresh again" in caplog.text


def test_no_image_yet_is_no_data_of_the_configured_size(caplog):
    rig = _Rig(image_timeout=0.1)
    rig.dut.GetInputPort("ur3.position").FixValue(rig.context, np.zeros(6))
    # Before initialization (and before any image): no data, never 0x0.
    _AssertNoData(rig.Eval("camera0.depth_image"))
    rig.PublishStatus(np.zeros(6))
    rig.simulator.Initialize()
    rig.Advance()
    _AssertNoData(rig.Eval("camera0.depth_image"))
    with caplog.at_level(logging.WARNING):
        rig.KeepStatusComingFor(0.2)
    assert rig.ImageLink().flag == "missing"
    _AssertNoData(rig.Eval("camera0.depth_image"))
    assert "no depth image on T_IMAGES within 0.100 s of start" in (caplog.text)
    depth = _RandomDepth(3)
    _PublishDepth(rig.lcm, "T_IMAGES", depth)
    rig.Advance(2)
    np.testing.assert_array_equal(
        rig.Eval("camera0.depth_image").data[:, :, 0], depth
    )


@pytest.mark.parametrize(
    "body, field",
    [
        ("image_timeout: 0", "hardware.image_timeout"),
        # Below the frame period (30 fps): every frame would be stale.
        ("image_timeout: 0.02", "hardware.image_timeout"),
        ("link_lost_timeout: -1", "hardware.link_lost_timeout"),
    ],
)
def test_invalid_hardware_timeouts_name_the_field(body, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        LoadScenarioFromString(f"s: {{hardware: {{{body}}}}}", "s")


# Runs the station in a child process: Drake's C++ image subscriber (which
# the station used to have) ends the process on such bytes, which would
# take the test run down with it.
_BAD_IMAGES = r"""
import json, sys, zlib
import numpy as np
from drake import lcmt_image, lcmt_image_array
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from drake_shapeservo.hardware.station import MakeHardwareStation
from drake_shapeservo.hardware.ur_messages import MakeUrCommand
from drake_shapeservo.hardware.ur_messages import WallClockMicroseconds
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import lcmt_ur_status
from drake_shapeservo.scenario import LoadScenarioFromString
lcm = DrakeLcm("memq://")
dut = MakeHardwareStation(LoadScenarioFromString(sys.argv[1], "test"), lcm=lcm)
simulator = Simulator(dut)
context = simulator.get_mutable_context()
dut.GetInputPort("ur3.position").FixValue(context, np.zeros(6))

def Status():
    status = lcmt_ur_status()
    status.utime = WallClockMicroseconds()
    lcm.Publish(channel="T_STATUS", buffer=status.encode())

depth = np.arange(24 * 32, dtype=np.float32).reshape(24, 32) * 1e-3 + 0.2
image = lcmt_image()
image.width, image.height, image.row_stride = 32, 24, 128
image.pixel_format = lcmt_image.PIXEL_FORMAT_DEPTH
image.channel_type = lcmt_image.CHANNEL_TYPE_FLOAT32
image.data = depth.astype("<f4").tobytes()  # Uncompressed.
image.size = len(image.data)
message = lcmt_image_array()
message.num_images, message.images = 1, [image]
good = message.encode()
wrong = MakeUrCommand(q=np.ones(6), utime=1).encode()
Status()
simulator.Initialize()
results = []
for data in (wrong, good[:-7], good[:9], good):
    lcm.Publish(channel="T_IMAGES", buffer=data)
    Status()
    simulator.AdvanceTo(context.get_time() + 0.02)
    camera = dut.GetSubsystemByName("camera0.image_receiver")
    link = camera.get_status_output_port().Eval(
        camera.GetMyContextFromRoot(context))
    pixels = dut.GetOutputPort("camera0.depth_image").Eval(context).data
    results.append(dict(
        flag=link.flag, images=link.message_count,
        rejected=link.rejected_count, reason=link.last_rejection,
        exact=bool(np.array_equal(pixels[:, :, 0], depth)),
        zero=bool(not pixels.any())))
print(json.dumps(results))
"""


def test_bad_bytes_on_the_image_channel_are_survived():
    text = _SCENARIO.format(
        url="memq://",
        prefix="T",
        status_timeout=1.0,
        startup_timeout=1.0,
        image_timeout=0.5,
    )
    child = subprocess.run(
        [sys.executable, "-c", _BAD_IMAGES, text],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert child.returncode == 0, child.stderr
    results = json.loads(child.stdout)
    # Wrong type, truncated at the end, truncated in the header: ignored,
    # counted and logged; the port stays no data.
    for count, step in enumerate(results[:3], start=1):
        assert step["rejected"] == count and step["images"] == 0
        assert step["zero"] and step["flag"] == "waiting"
    assert "not an lcmt_image_array" in results[0]["reason"]
    assert "truncated" in results[1]["reason"]
    assert "truncated" in results[2]["reason"]
    assert "ignoring a message on T_IMAGES (1 so far)" in child.stderr
    assert "ignoring a message on T_IMAGES (3 so far)" in child.stderr
    # Then an uncompressed float32 image (which Drake 1.51.1's decoder
    # would corrupt) comes through pixel for pixel.
    last = results[-1]
    assert last["flag"] == "ok" and last["images"] == 1 and last["exact"]
