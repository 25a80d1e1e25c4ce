"""Tests of shape measurement and target resolution over LCM (memq://)."""

import threading

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import lcmt_ur_status
from drake_shapeservo.hardware.realsense import DepthFrameToImageArray
from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
from drake_shapeservo.hardware.ur_messages import (
    MakeUrStatus,
    UrStatus,
    WallClockMicroseconds,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.targets.hardware import (
    MeasureShapeOverLcm,
    ResolveHardwareTarget,
)
from drake_shapeservo.targets.shapes import MeasureShape, TargetError


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


@pytest.fixture(scope="module")
def simulated(scenario):
    return MeasureShape(scenario, np.asarray(scenario.robot.q0), num_frames=1)


def _Status(q):
    zeros = np.zeros(6)
    return MakeUrStatus(
        UrStatus(
            utime=WallClockMicroseconds(),
            robot_utime=0,
            robot_mode=lcmt_ur_status.kRunning,
            joint_position=np.asarray(q),
            joint_position_desired=np.asarray(q),
            joint_velocity=zeros,
            joint_velocity_desired=zeros,
            joint_acceleration_desired=zeros,
            joint_current=zeros,
            joint_current_desired=zeros,
            tcp_pose=zeros,
            tcp_speed=zeros,
            tcp_force=zeros,
            tcp_pose_desired=zeros,
            tcp_speed_desired=zeros,
        )
    ).encode()


def _RenderedDepthMm(scenario):
    """The simulated camera's frame at q0, as a RealSense z16 frame."""
    from drake_shapeservo.sim.station import MakeSimulatedStation

    station, _ = MakeSimulatedStation(scenario)
    context = station.CreateDefaultContext()
    noise = station.GetSubsystemByName("camera0_noise")
    image = noise.get_output_port().Eval(noise.GetMyContextFromRoot(context))
    depth = np.asarray(image.data).squeeze()
    return np.round(depth * 1000.0).astype(np.uint16)


class _Publisher:
    """Publishes status, junk and an uncompressed image until stopped."""

    def __init__(self, lcm, scenario, depth_mm, *, images=True, status=True):
        hw = scenario.hardware
        self._stop = threading.Event()
        status = _Status(scenario.robot.q0) if status else b"not a status"
        image = DepthFrameToImageArray(
            depth_mm, depth_scale=0.001, utime=0, compress=False
        ).encode()

        def Run():
            while not self._stop.is_set():
                lcm.Publish(hw.status_channel, status)
                lcm.Publish(hw.image_channel, b"not an image array")
                if images:
                    lcm.Publish(hw.image_channel, image)
                self._stop.wait(0.02)

        self._thread = threading.Thread(target=Run, daemon=True)
        self._thread.start()

    def Stop(self):
        self._stop.set()
        self._thread.join()


def test_measures_the_same_shape_as_the_simulated_camera(scenario, simulated):
    lcm = DrakeLcm("memq://")
    publisher = _Publisher(lcm, scenario, _RenderedDepthMm(scenario))
    try:
        dut = MeasureShapeOverLcm(scenario, lcm=lcm, num_frames=2, timeout=5)
    finally:
        publisher.Stop()
    np.testing.assert_allclose(dut.q, scenario.robot.q0)
    # Same frame, rounded to millimetres: the fits agree to well under 1 mm.
    np.testing.assert_allclose(dut.y[:4], simulated.y[:4], atol=5e-4)
    np.testing.assert_allclose(dut.y[4:], simulated.y[4:], atol=5e-3)
    assert dut.centerline.shape == (0, 3)


def test_no_image_times_out_naming_the_channel(scenario):
    lcm = DrakeLcm("memq://")
    depth = np.zeros((480, 848), np.uint16)
    publisher = _Publisher(lcm, scenario, depth, images=False)
    try:
        with pytest.raises(HardwareTimeoutError, match="image message"):
            MeasureShapeOverLcm(scenario, lcm=lcm, timeout=0.3)
    finally:
        publisher.Stop()


def test_wrong_sized_images_are_not_measured(scenario):
    # A camera streaming at another size than the scenario's: its frames
    # would be deprojected with the wrong intrinsics, so none is used.
    lcm = DrakeLcm("memq://")
    config = scenario.camera.config
    depth = np.full((config.height // 2, config.width // 2), 500, np.uint16)
    publisher = _Publisher(lcm, scenario, depth)
    try:
        with pytest.raises(HardwareTimeoutError) as info:
            MeasureShapeOverLcm(scenario, lcm=lcm, timeout=0.3)
    finally:
        publisher.Stop()
    message = str(info.value)
    assert f"'{scenario.hardware.image_channel}'" in message
    assert "configured as" in message


def test_no_status_times_out_naming_the_channel(scenario, caplog):
    lcm = DrakeLcm("memq://")
    depth = np.zeros((480, 848), np.uint16)
    publisher = _Publisher(lcm, scenario, depth, status=False)
    try:
        with pytest.raises(HardwareTimeoutError) as info:
            MeasureShapeOverLcm(scenario, lcm=lcm, timeout=0.3)
    finally:
        publisher.Stop()
    message = str(info.value)
    channel = scenario.hardware.status_channel
    assert f"no status message on channel '{channel}'" in message
    assert "not an lcmt_ur_status" in message
    assert "start drake-ur-driver" in message
    # Logged once (then every LOG_EVERY-th), not once per message.
    logged = [r for r in caplog.records if "ignoring a message" in r.message]
    assert len(logged) == 1


def test_num_frames_must_be_positive(scenario):
    with pytest.raises(TargetError, match="num_frames"):
        MeasureShapeOverLcm(scenario, lcm=DrakeLcm("memq://"), num_frames=0)


def test_hardware_targets(scenario, simulated):
    with pytest.raises(TargetError, match="cannot be sent to q_taught"):
        ResolveHardwareTarget(scenario, simulated, None)
    given = simulated.y + 0.001
    np.testing.assert_array_equal(
        ResolveHardwareTarget(scenario, simulated, given), given
    )
    with pytest.raises(TargetError, match="7 finite numbers"):
        ResolveHardwareTarget(scenario, simulated, [1.0, 2.0])
