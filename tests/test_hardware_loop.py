"""The controller's hardware path against the simulated driver, over LCM.

Two processes on ``udpm://239.255.76.67:7667?ttl=0`` (loopback): ``python
-m drake_shapeservo sim-driver`` serves the simulated station; ``python -m
drake_shapeservo simulate --hardware`` runs the controller. The test process
listens on the same channels (and, for the fault tests, stops the driver or
publishes bytes of the wrong type). Every test uses its own channel names.

The scenario is paper_bend with the camera reduced to 424x240 at 15 Hz
(pixel_stride 1, so the rod gets about as many points as at 848x480 with
stride 2): at the full 848x480 and 30 Hz both processes fell behind real
time on this 2-core machine (driver 0.43, controller 0.77) while sharing
it with other work.
"""

import json
import re
import signal
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.lcm import DrakeLcm

from drake_shapeservo.closed_loop import RunClosedLoop
from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
    lcmt_ur_command,
    lcmt_ur_status,
)
from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
from drake_shapeservo.hardware.ur_messages import (
    MakeUrCommand,
    WallClockMicroseconds,
)
from drake_shapeservo.scenario import LoadScenario, Scenario
from drake_shapeservo.targets.shapes import MeasureShape

URL = "udpm://239.255.76.67:7667?ttl=0"
NAME = "hw_loop"
# Final shape error allowed over LCM (max over the last second of an 8 s
# run). Measured on this variant: single process (RunClosedLoop in
# simulation) radius 1.03 mm, centre 1.39 mm, normal 0.34 deg; two
# processes over LCM radius 1.48 mm, centre 1.97 mm, normal 0.20 deg.
TOLERANCE_M = 0.005
TOLERANCE_DEG = 3.0


def _Prefix() -> str:
    return f"TEST_LOOP_{uuid.uuid4().hex[:8].upper()}"


def _Scenario(
    prefix: str, *, startup_timeout: float = 10.0, loaded_machine: bool = False
) -> Scenario:
    """paper_bend over LCM on the test's channels, at 424 x 240 pixels.

    Args:
      prefix: the channel prefix (unique per test).
      startup_timeout: [s] how long the controller waits for the driver.
      loaded_machine: widen the image and link-loss timeouts (0.2 -> 0.5 s,
        0.3 -> 2 s): a test that needs the loop to converge runs the
        simulated driver (it renders every frame) beside the controller on
        a shared CI machine, where a busy minute delays frames past the
        defaults and the safety holds, correctly, stop the run. The
        timeouts' own behaviour is tested with the defaults.
    """
    scenario = LoadScenario("paper_bend")
    camera = scenario.camera.config
    camera.width, camera.height, camera.fps = 424, 240, 15.0
    scenario.perception.filters.pixel_stride = 1
    hardware = scenario.hardware
    hardware.lcm.lcm_url = URL
    hardware.command_channel = f"{prefix}_COMMAND"
    hardware.status_channel = f"{prefix}_STATUS"
    hardware.image_channel = f"{prefix}_IMAGES"
    hardware.startup_timeout = startup_timeout
    if loaded_machine:
        hardware.image_timeout = 0.5
        hardware.link_lost_timeout = 2.0
    return scenario


def _WriteScenario(tmp_path, scenario: Scenario):
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml_dump_typed(scenario, schema=Scenario, child_name=NAME))
    return path


class _Listener:
    """Records (receive wall time [s], message) on the test's channels."""

    def __init__(self, prefix: str):
        self.lcm = DrakeLcm(URL)
        self.commands, self.statuses = [], []
        self.lcm.Subscribe(
            channel=f"{prefix}_COMMAND",
            handler=lambda d: self.commands.append(
                (time.time(), lcmt_ur_command.decode(d))
            ),
        )
        self.lcm.Subscribe(
            channel=f"{prefix}_STATUS",
            handler=lambda d: self._Status(d),
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._Run, daemon=True)
        self._thread.start()

    def _Status(self, data):
        try:
            self.statuses.append((time.time(), lcmt_ur_status.decode(data)))
        except ValueError:
            pass  # The test's own wrong-type bytes.

    def _Run(self):
        while not self._stop.is_set():
            self.lcm.HandleSubscriptions(timeout_millis=10)

    def Close(self):
        self._stop.set()
        self._thread.join(timeout=5)


class _Process:
    """A subprocess whose stderr lines are collected with receive times."""

    def __init__(self, args):
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "drake_shapeservo", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines = []
        self._thread = threading.Thread(target=self._Read, daemon=True)
        self._thread.start()

    def _Read(self):
        for line in self.popen.stderr:
            self.lines.append((time.time(), line.rstrip("\n")))

    @property
    def stderr(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def Wait(self, timeout: float = 60.0) -> int:
        self.popen.wait(timeout=timeout)
        self._thread.join(timeout=5)
        return self.popen.returncode

    def Stop(self):
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()


def _Driver(path):
    return _Process(["sim-driver", "--scenario-file", str(path)])


def _Controller(path, tmp_path, *extra):
    return _Process(
        [
            "simulate",
            "--hardware",
            "--scenario-file",
            str(path),
            "--output",
            str(tmp_path / "out"),
            "--json",
            *extra,
        ]
    )


def _YDesiredArgs(scenario: Scenario) -> list[str]:
    # The taught target, measured beforehand with the robot at q_taught
    # (here in simulation), as a user of real hardware would.
    y = MeasureShape(scenario, np.asarray(scenario.target.q_taught)).y
    return ["--y-desired", *map(repr, y.tolist())]


def _Errors(y, y_d):
    n, n_d = y[4:] / np.linalg.norm(y[4:]), y_d[4:] / np.linalg.norm(y_d[4:])
    return (
        abs(y[0] - y_d[0]),
        np.linalg.norm(y[1:4] - y_d[1:4]),
        np.rad2deg(np.arccos(np.clip(n @ n_d, -1, 1))),
    )


def test_closed_loop_converges(tmp_path):
    prefix = _Prefix()
    scenario = _Scenario(prefix, loaded_machine=True)
    path = _WriteScenario(tmp_path, scenario)
    y_args = _YDesiredArgs(scenario)
    listener = _Listener(prefix)
    driver = _Driver(path)
    try:
        controller = _Controller(path, tmp_path, "--duration", "8", *y_args)
        # 0 converged; 4 ran to the end without meeting the convergence
        # criterion within 8 s (slow machines: the two processes then run
        # below real time). The final errors below are the test.
        code = controller.Wait(timeout=120)
        assert code in (0, 4), controller.stderr
        out = controller.popen.stdout.read()
    finally:
        driver.Stop()
        controller.Stop()
        listener.Close()
    metrics = json.loads(out)
    assert metrics["outcome"] == ("converged" if code == 0 else "not_converged")
    log = np.load(tmp_path / "out" / "log.npz")
    y_d = log["y_desired"]
    # The loop started far from the target ...
    r0, c0, n0 = _Errors(np.asarray(metrics["y_initial"]), y_d)
    assert c0 > 0.02 and n0 > 5.0
    # ... and got there over LCM (independently of metrics.json: from the
    # logged features of the last second).
    y_last = log["y"][log["t"] > log["t"][-1] - 1.0]
    errors = np.array([_Errors(y, y_d) for y in y_last])
    print(
        "two-process final error: radius "
        f"{1e3 * errors[:, 0].max():.2f} mm, centre "
        f"{1e3 * errors[:, 1].max():.2f} mm, normal "
        f"{errors[:, 2].max():.2f} deg; real-time factor "
        f"{metrics['real_time_factor']:.2f}; valid fraction "
        f"{metrics['valid_fraction']:.3f}, holds {metrics['hold_reasons']}"
    )
    assert errors[:, 0].max() < TOLERANCE_M
    assert errors[:, 1].max() < TOLERANCE_M
    assert errors[:, 2].max() < TOLERANCE_DEG
    assert metrics["hardware"]["status_channel"] == f"{prefix}_STATUS"
    assert metrics["valid_fraction"] > 0.9
    assert (tmp_path / "out" / "shape_errors.png").is_file()
    # Every command the controller sent was in position mode, within the
    # station's step clamp of a measured position.
    assert len(listener.commands) > 100
    assert all(
        c.control_mode_expected == lcmt_ur_command.kPosition
        for _, c in listener.commands
    )


def _RunUntil(controller, t: float, timeout: float = 60.0):
    """Waits until the controller's progress line reports time >= t."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and controller.popen.poll() is None:
        times = [
            float(m.group(1))
            for _, line in list(controller.lines)
            if (m := re.search(r"t = +([0-9.]+)/", line))
        ]
        if times and max(times) >= t:
            return
        time.sleep(0.02)
    raise AssertionError(f"the run did not reach t = {t}:\n{controller.stderr}")


def test_driver_killed_mid_run(tmp_path):
    prefix = _Prefix()
    scenario = _Scenario(prefix)
    scenario.target.kind = "initial"
    path = _WriteScenario(tmp_path, scenario)
    listener = _Listener(prefix)
    driver = _Driver(path)
    controller = _Controller(path, tmp_path, "--duration", "30")
    try:
        _RunUntil(controller, 1.0)
        killed = time.time()
        driver.popen.send_signal(signal.SIGKILL)
        rc = controller.Wait(timeout=30)
        exited = time.time()
    finally:
        driver.Stop()
        controller.Stop()
        listener.Close()
    assert rc == 3, controller.stderr
    match = re.search(
        r"no robot status on '\w+' for ([0-9.]+) s", controller.stderr
    )
    assert match, controller.stderr
    assert "held" in controller.stderr
    # The controller's own measure of how long it went without status.
    assert float(match.group(1)) < 0.5
    message_time = next(
        stamp for stamp, line in controller.lines if "no robot status" in line
    )
    print(
        f"driver killed: message after {message_time - killed:.3f} s, "
        f"process exited after {exited - killed:.3f} s"
    )
    # Hold: nothing was commanded once the status was older than the
    # station's status_timeout (0.1 s; 0.2 s of slack for delivery here).
    last_status = max(stamp for stamp, _ in listener.statuses)
    late = [s for s, _ in listener.commands if s > last_status + 0.3]
    assert late == []


def test_stalled_driver_holds_and_resumes(tmp_path):
    prefix = _Prefix()
    scenario = _Scenario(prefix)
    scenario.target.kind = "initial"
    path = _WriteScenario(tmp_path, scenario)
    listener = _Listener(prefix)
    driver = _Driver(path)
    controller = _Controller(
        path, tmp_path, "--duration", "3", "--link-timeout", "3"
    )
    try:
        _RunUntil(controller, 1.0)
        driver.popen.send_signal(signal.SIGSTOP)
        stopped = time.time()
        time.sleep(0.8)
        resumed = time.time()
        driver.popen.send_signal(signal.SIGCONT)
        rc = controller.Wait(timeout=60)
    finally:
        driver.popen.send_signal(signal.SIGCONT)
        driver.Stop()
        controller.Stop()
        listener.Close()
    assert rc == 0, controller.stderr
    assert re.search(
        r"no status on \w+ for [0-9.]+ s .*holding", controller.stderr
    )
    assert "fresh again" in controller.stderr
    commands = np.array([s for s, _ in listener.commands])
    # Held during the stall, commanding before and after it.
    assert not np.any((commands > stopped + 0.3) & (commands < resumed))
    assert np.any(commands < stopped)
    assert np.any(commands > resumed)


def test_no_driver_and_wrong_bytes_on_status(tmp_path):
    prefix = _Prefix()
    scenario = _Scenario(prefix, startup_timeout=1.5)
    path = _WriteScenario(tmp_path, scenario)
    listener = _Listener(prefix)
    publisher = DrakeLcm(URL)
    controller = _Controller(path, tmp_path, "--duration", "5")
    wrong = MakeUrCommand(q=np.zeros(6), utime=WallClockMicroseconds())
    try:
        while controller.popen.poll() is None:
            # A command where the status belongs: not an lcmt_ur_status.
            publisher.Publish(channel=f"{prefix}_STATUS", buffer=wrong.encode())
            time.sleep(0.05)
        rc = controller.Wait(timeout=30)
    finally:
        controller.Stop()
        listener.Close()
    assert rc == 3, controller.stderr
    assert f"no status message on channel '{prefix}_STATUS'" in (
        controller.stderr
    )
    match = re.search(
        r"\((\d+) messages on it ignored; the last: \d+ bytes are not an "
        r"lcmt_ur_status",
        controller.stderr,
    )
    assert match and int(match.group(1)) > 0
    assert "not an lcmt_ur_status" in controller.stderr
    assert listener.commands == []


def test_no_driver_at_start(tmp_path):
    prefix = _Prefix()
    scenario = _Scenario(prefix, startup_timeout=1.0)
    path = _WriteScenario(tmp_path, scenario)
    controller = _Controller(path, tmp_path, "--duration", "5")
    try:
        rc = controller.Wait(timeout=30)
    finally:
        controller.Stop()
    assert rc == 3
    assert "(0 messages on it ignored)" in controller.stderr
    assert "start drake-ur-driver" in controller.stderr


def test_link_lost_timeout_from_the_scenario_and_its_override():
    # In process, over memq:// and with nobody publishing: the check of the
    # timeout comes before any LCM traffic, the override after it.
    scenario = _Scenario(_Prefix(), startup_timeout=0.2)
    scenario.hardware.lcm.lcm_url = "memq://"
    scenario.hardware.link_lost_timeout = 0.05  # below status_timeout 0.1
    with pytest.raises(ValueError, match=r"hardware\.link_lost_timeout"):
        RunClosedLoop(scenario, hardware=True, progress=False)
    # The argument (the CLI's --link-timeout) overrides the scenario: the
    # run gets as far as waiting for the robot.
    with pytest.raises(HardwareTimeoutError, match="no status message"):
        RunClosedLoop(
            scenario, hardware=True, progress=False, link_lost_timeout=0.5
        )


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v", "-s"]))


def test_measure_a_shape_from_the_driver(tmp_path):
    # The taught-target workflow over hardware: the robot stands still (at
    # q0 here) and `measure` fits the rod the camera sees over LCM.
    prefix = _Prefix()
    scenario = _Scenario(prefix)
    path = _WriteScenario(tmp_path, scenario)
    driver = _Driver(path)
    out = tmp_path / "measured.json"
    measure = _Process(
        [
            "measure",
            "--scenario-file",
            str(path),
            "--frames",
            "3",
            "--output",
            str(out),
        ]
    )
    try:
        rc = measure.Wait(timeout=60)
        printed = measure.popen.stdout.read()
    finally:
        measure.Stop()
        driver.Stop()
    assert rc == 0, measure.stderr
    assert "--y-desired" in printed
    result = json.loads(out.read_text())
    np.testing.assert_allclose(result["q"], scenario.robot.q0, atol=0.02)
    # The hanging U of paper_bend: r ~ L / pi, normal along +y.
    assert result["y"][0] == pytest.approx(0.5 / np.pi, rel=0.05)
    assert result["y"][5] > 0.99


def test_measure_without_a_driver_exits_3(tmp_path):
    scenario = _Scenario(_Prefix(), startup_timeout=0.5)
    path = _WriteScenario(tmp_path, scenario)
    measure = _Process(["measure", "--scenario-file", str(path)])
    try:
        rc = measure.Wait(timeout=30)
    finally:
        measure.Stop()
    assert rc == 3
    assert "no status message" in measure.stderr
