"""Tests for hardware.sim_driver: the driver's rules, its systems
(memq:// LCM), and the sim-driver process over udpm:// LCM."""

import json
import signal
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
from drake import lcmt_image_array
from pydrake.common.yaml import yaml_dump_typed
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.sim_driver import (
    SimUrDriverCommand,
    SimUrDriverState,
    SimUrStatusPublisher,
    UpdateSimUrDriverState,
)
from drake_shapeservo.hardware.ur_messages import (
    MakeUrCommand,
    WallClockMicroseconds,
)
from drake_shapeservo.robot.ur3 import TOOL0_FRAME_NAME, MakeUr3ControllerPlant
from drake_shapeservo.scenario import LoadScenario, Scenario

URL = "udpm://239.255.76.67:7667?ttl=0"
NOW = 1_700_000_000_000_000
Q0 = np.array([0.1, -1.5, 1.4, -1.6, -1.5, 0.2])


def _Command(q, *, utime=NOW, mode=lcmt_ur_command.kPosition) -> bytes:
    message = lcmt_ur_command()
    message.utime = utime
    message.joint_position = list(q)
    message.control_mode_expected = mode
    return message.encode()


def test_update_rules():
    state = SimUrDriverState(q_desired=Q0)
    q1 = Q0 + 0.01
    dut = UpdateSimUrDriverState
    new, event = dut(state, _Command(q1), now_utime=NOW, q_measured=Q0)
    assert event == "started" and new.commanding and new.accepted == 1
    np.testing.assert_array_equal(new.q_desired, q1)
    again, event = dut(new, _Command(q1), now_utime=NOW, q_measured=Q0)
    assert event == "accepted" and again.missed_cycles == 0

    # Rejections: counted, the target unchanged, and each counts as missed.
    q_bad = Q0 + 0.5
    cases = {
        "rejected_type": b"\x01\x02\x03 not a command",
        "rejected_mode": _Command(q_bad, mode=lcmt_ur_command.kVelocity),
        "rejected_expired": _Command(q_bad, utime=NOW - 100_001),
        "rejected_non_finite": _Command([np.nan] * 6),
    }
    for reason, data in cases.items():
        rejected, event = dut(new, data, now_utime=NOW, q_measured=Q0)
        assert event == reason
        assert getattr(rejected, reason) == 1 and rejected.accepted == 1
        assert rejected.missed_cycles == 1
        np.testing.assert_array_equal(rejected.q_desired, q1)
    # 0.1 s exactly is still accepted, either side.
    for utime in (NOW - 100_000, NOW + 100_000):
        _, event = dut(
            new, _Command(q1, utime=utime), now_utime=NOW, q_measured=Q0
        )
        assert event == "accepted"

    # Five cycles without a valid command stop commanding: hold where the
    # arm is measured, not at the last command.
    q_measured = Q0 + 0.003
    events = []
    for _ in range(6):
        new, event = dut(new, None, now_utime=NOW, q_measured=q_measured)
        events.append(event)
    assert events == [None, None, None, None, "stopped", None]
    assert not new.commanding
    np.testing.assert_array_equal(new.q_desired, q_measured)
    # A fresh command starts commanding again.
    new, event = dut(new, _Command(q1), now_utime=NOW, q_measured=Q0)
    assert event == "started" and new.commanding


def test_command_system_over_memq():
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(Q0))
    dut = builder.AddSystem(SimUrDriverCommand(lcm, channel="CMD"))
    builder.Connect(
        source.get_output_port(), dut.get_position_measured_input_port()
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_mutable_context())
    simulator.Initialize()
    port = dut.get_position_desired_output_port()
    assert port.size() == 6
    np.testing.assert_array_equal(port.Eval(context), Q0)
    q1 = Q0 - 0.02
    command = MakeUrCommand(q=q1, utime=WallClockMicroseconds())
    lcm.Publish(channel="CMD", buffer=command.encode())
    simulator.AdvanceTo(0.012)
    np.testing.assert_array_equal(port.Eval(context), q1)
    state = dut.get_driver_state_output_port().Eval(context)
    assert state.commanding and state.accepted == 1
    # Nothing more arrives: after 5 cycles it holds the measured position.
    simulator.AdvanceTo(0.012 + 5 * 0.008)
    np.testing.assert_array_equal(port.Eval(context), Q0)
    assert not dut.get_driver_state_output_port().Eval(context).commanding


def test_status_message_fields():
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    v = np.linspace(-0.2, 0.3, 6)
    q_d = Q0 + 0.01
    dut = builder.AddSystem(SimUrStatusPublisher(lcm, channel="S"))
    for name, value in [
        ("position_measured", Q0),
        ("velocity_estimated", v),
        ("position_desired", q_d),
    ]:
        src = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(src.get_output_port(), dut.GetInputPort(name))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(1.25)
    received = []
    lcm.Subscribe(channel="S", handler=received.append)
    before = WallClockMicroseconds()
    diagram.ForcedPublish(context)
    lcm.HandleSubscriptions(timeout_millis=0)
    message = lcmt_ur_status.decode(received[0])
    assert before <= message.utime <= WallClockMicroseconds()
    assert message.robot_utime == 1_250_000
    assert message.robot_mode == lcmt_ur_status.kRunning
    np.testing.assert_array_equal(message.joint_position, Q0)
    np.testing.assert_array_equal(message.joint_velocity, v)
    np.testing.assert_array_equal(message.joint_position_desired, q_d)
    # TCP pose and speed of tool0 against the arm plant's kinematics.
    plant = MakeUr3ControllerPlant()
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, Q0)
    tool0 = plant.GetFrameByName(TOOL0_FRAME_NAME)
    X = plant.CalcRelativeTransform(plant_context, plant.world_frame(), tool0)
    np.testing.assert_allclose(message.tcp_pose[:3], X.translation(), atol=1e-9)
    angle_axis = X.rotation().ToAngleAxis()
    np.testing.assert_allclose(
        message.tcp_pose[3:], angle_axis.angle() * angle_axis.axis(), atol=1e-9
    )
    from pydrake.multibody.tree import JacobianWrtVariable

    J = plant.CalcJacobianSpatialVelocity(
        plant_context,
        JacobianWrtVariable.kV,
        tool0,
        [0, 0, 0],
        plant.world_frame(),
        plant.world_frame(),
    )
    V = J @ v  # [w; v]
    np.testing.assert_allclose(message.tcp_speed[:3], V[3:], atol=1e-6)
    np.testing.assert_allclose(message.tcp_speed[3:], V[:3], atol=1e-6)


def test_driver_process(tmp_path):
    prefix = f"TEST_DRV_{uuid.uuid4().hex[:8].upper()}"
    scenario = LoadScenario("paper_bend")
    camera = scenario.camera.config
    camera.width, camera.height, camera.fps = 424, 240, 15.0
    scenario.hardware.lcm.lcm_url = URL
    scenario.hardware.command_channel = f"{prefix}_COMMAND"
    scenario.hardware.status_channel = f"{prefix}_STATUS"
    scenario.hardware.image_channel = f"{prefix}_IMAGES"
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml_dump_typed(scenario, schema=Scenario, child_name="d"))

    lcm = DrakeLcm(URL)
    statuses, images = [], []
    lcm.Subscribe(
        channel=f"{prefix}_STATUS",
        handler=lambda d: statuses.append(lcmt_ur_status.decode(d)),
    )
    lcm.Subscribe(
        channel=f"{prefix}_IMAGES",
        handler=lambda d: images.append(lcmt_image_array.decode(d)),
    )
    driver = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drake_shapeservo",
            "sim-driver",
            "--scenario-file",
            str(path),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err_lines = []
    reader = threading.Thread(
        target=lambda: err_lines.extend(driver.stderr), daemon=True
    )
    reader.start()

    def Pump(seconds, publish=None):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if publish is not None:
                lcm.Publish(channel=f"{prefix}_COMMAND", buffer=publish())
            lcm.HandleSubscriptions(timeout_millis=8)

    try:
        deadline = time.monotonic() + 30
        while not images and time.monotonic() < deadline:
            Pump(0.1)
        assert images, "".join(err_lines)
        Pump(0.3)
        first = statuses[-1]
        q_start = np.array(first.joint_position_desired)
        # Wrong bytes, wrong mode, expired: ignored, nothing commanded.
        q_far = q_start + 0.2
        Pump(0.2, lambda: b"garbage bytes, not a command")
        Pump(
            0.2,
            lambda: _Command(
                q_far,
                utime=WallClockMicroseconds(),
                mode=lcmt_ur_command.kVelocity,
            ),
        )
        Pump(
            0.2,
            lambda: _Command(q_far, utime=WallClockMicroseconds() - 500_000),
        )
        np.testing.assert_array_equal(
            statuses[-1].joint_position_desired, q_start
        )
        # Valid position commands are servoed to.
        q_target = q_start + np.array([0, 0, 0, 0, 0, 0.05])
        Pump(0.3, lambda: _Command(q_target, utime=WallClockMicroseconds()))
        np.testing.assert_array_equal(
            statuses[-1].joint_position_desired, q_target
        )
        # Commands stop: after 5 cycles it holds where the arm is. (Waited
        # for, not timed: under load the driver runs below real time.)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and np.array_equal(
            statuses[-1].joint_position_desired, q_target
        ):
            Pump(0.05)
        last = statuses[-1]
        assert not np.array_equal(last.joint_position_desired, q_target)
        np.testing.assert_allclose(
            last.joint_position_desired, last.joint_position, atol=0.01
        )
        driver.send_signal(signal.SIGTERM)
        # stderr belongs to the reader thread; communicate() would race it.
        driver.wait(timeout=30)
        out = driver.stdout.read()
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    reader.join(timeout=5)
    stderr = "".join(err_lines)
    assert driver.returncode == 0, stderr
    result = json.loads(out)
    assert result["stop_reason"] == "SIGTERM"
    counts = result["counts"]
    assert counts["rejected_type"] > 0
    assert counts["rejected_mode"] > 0
    assert counts["rejected_expired"] > 0
    assert counts["accepted"] > 0
    for text in (
        "not an lcmt_ur_command",
        "not in position mode",
        "more than 0.1 s from the driver's wall clock",
        "stopped commanding",
    ):
        assert text in stderr
    print(f"sim-driver real-time factor {result['real_time_factor']:.2f}")

    # Status: running, wall-clock stamped, 125 Hz in simulated time.
    assert all(s.robot_mode == lcmt_ur_status.kRunning for s in statuses)
    robot_utimes = np.array([s.robot_utime for s in statuses])
    steps = np.diff(robot_utimes)
    assert np.median(steps) == 8000 and np.all(steps % 8000 == 0)
    # Images: compressed depth at the camera's size and rate.
    image = images[-1]
    assert image.num_images == 1
    assert image.images[0].width == 424 and image.images[0].height == 240
    assert image.images[0].compression_method != 0
    image_utimes = np.array([m.header.utime for m in images])
    # UDP may drop a message under load: gaps are whole frame periods.
    frames = np.diff(image_utimes) / (1e6 / 15)
    np.testing.assert_allclose(frames, np.round(frames), atol=1e-4)
    assert np.all(np.round(frames) >= 1) and np.median(np.round(frames)) == 1
