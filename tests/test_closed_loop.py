"""Closed-loop tests: the whole Diagram, simulated, short runs."""

import copy
import dataclasses as dc
import io
import json
import re

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_shapeservo.analysis.tables import MetricsToJson
from drake_shapeservo.closed_loop import (
    BuildClosedLoop,
    HardwareLinkLostError,
    MeasureClosedLoop,
    RunClosedLoop,
    SimulateClosedLoop,
    WriteClosedLoopOutputs,
)
from drake_shapeservo.closed_loop.run import RecordLinkLost
from drake_shapeservo.closed_loop.run_log import ReadRunLog
from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.perception.arc_estimator import (
    ArcEstimator,
    FitStatus,
    FitStatusCode,
)
from drake_shapeservo.scenario import LoadScenario, PerceptionConfig
from drake_shapeservo.scenario.controller import ControllerConfig
from drake_shapeservo.sim.faults import DepthFault, WithDepthFault
from drake_shapeservo.sim.station import MakeSimulatedStation
from drake_shapeservo.targets.shapes import (
    MeasureShape,
    ResolveTarget,
    TargetError,
)


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


@pytest.fixture(scope="module")
def shapes(scenario):
    initial = MeasureShape(scenario, np.asarray(scenario.robot.q0))
    return initial, ResolveTarget(scenario, initial=initial)


def test_closed_loop_cuts_the_shape_error(scenario, tmp_path):
    result = RunClosedLoop(
        scenario, duration=3.0, output_dir=tmp_path, progress=False
    )
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "final_error",
        "convergence_time_s",
        "real_time_factor",
        "scenario",
        "valid_fraction",
    ):
        assert key in metrics
    assert set(metrics["final_error"]) >= {"radius_m", "center_m", "normal_deg"}
    assert metrics["scenario"] == "paper_bend"
    # 3 s is not enough for paper_bend (about 4.6 s): the run says so, and
    # with the numbers that decide it.
    assert list(metrics)[:2] == ["outcome", "outcome_description"]
    assert metrics["outcome"] == "not_converged"
    assert metrics["convergence_time_s"] is None
    assert metrics["outcome_description"].startswith(
        "NOT converged after 3.0 s: normalised error "
    )
    error = metrics["convergence_error"]
    assert error["final"] > error["threshold"] > 0
    assert error["threshold"] == pytest.approx(
        0.05 * metrics["normalised_error"]["initial"]
    )
    assert metrics["run_time_s"] == pytest.approx(3.0)
    # The controller holds only before its first update (not_started).
    log = np.load(tmp_path / "log.npz")
    held = log["held"]
    assert sum(metrics["hold_reasons"].values()) == held.sum()
    assert set(metrics["hold_reasons"]) <= {"not_started"}
    assert set(log["controller_reason"][~held]) == {"ok"}
    assert metrics["valid_fraction"] == 1.0
    assert metrics["joint_limit_fraction"] == 0.0
    # At most 4 admissible shape directions (7 features - |n| = 1 - F on
    # the arc), all of which move the gripper here.
    subspace = metrics["shape_subspace_at_start"]
    assert subspace["admissible_dim"] == 4
    assert subspace["achievable_dim"] == 4
    assert 0.0 < subspace["initial_error_fraction"] <= 1.0
    # In 3 s (K = 2/s) the normalised shape error falls at least 4-fold.
    normalised = metrics["normalised_error"]
    assert normalised["final"] < 0.25 * normalised["initial"]
    # The target is taught, so a small error is achievable; the radius is
    # already within millimetres after 3 s.
    assert metrics["final_error"]["radius_m"] < 0.006
    for name in (
        "shape_errors.png",
        "shape_features.png",
        "gripper_trajectory.png",
        "log.npz",
    ):
        assert (tmp_path / name).stat().st_size > 1000
    assert log["y"].shape == (90, 7)
    np.testing.assert_allclose(log["y_desired"], result.y_desired)


def _PerFrameRecord(loop, num_frames):
    """What the loop Diagram shows after AdvanceTo(k / fps), k = 1..K: the
    way runs were logged before Drake's loggers did it."""
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    context = simulator.get_context()
    inner = loop.shape_servo.GetMyContextFromRoot(context)
    rows = []
    for k in range(1, num_frames + 1):
        simulator.AdvanceTo(k / loop.scenario.camera.config.fps)
        # Copies: Eval may return a reference into the cache.
        rows.append(
            {
                name: copy.copy(
                    loop.shape_servo.GetOutputPort(name).Eval(inner)
                )
                for name in (
                    "shape_feature",
                    "fit_status",
                    "controller_status",
                    "V_WE_commanded",
                    "X_WE_measured",
                    "ur3.position_measured",
                    "ur3.position_commanded",
                    "rod.centerline",
                )
            }
        )
    return rows, ReadRunLog(loop.loggers, context, real_time_factor=1.0)


def test_the_run_log_holds_what_the_loop_showed_at_each_frame(
    scenario, shapes, tmp_path
):
    loop = BuildClosedLoop(scenario, y_desired=shapes[1])
    rows, log = _PerFrameRecord(loop, 15)
    np.testing.assert_array_equal(log.t, np.arange(1, 16) / 30.0)
    for k, row in enumerate(rows):
        status, ctl = row["fit_status"], row["controller_status"]
        X_WE = row["X_WE_measured"]
        np.testing.assert_array_equal(log.y[k], row["shape_feature"])
        assert log.valid[k] == status.valid
        assert log.fit_code[k] == status.code
        assert log.held[k] == ctl.held
        assert log.saturated[k] == ctl.saturated
        assert log.controller_reason[k] == ctl.reason
        np.testing.assert_array_equal(log.p_WE[k], X_WE.translation())
        np.testing.assert_array_equal(log.R_WE[k], X_WE.rotation().matrix())
        np.testing.assert_array_equal(log.V_WE[k], row["V_WE_commanded"])
        np.testing.assert_array_equal(log.q[k], row["ur3.position_measured"])
        np.testing.assert_array_equal(
            log.q_commanded[k], row["ur3.position_commanded"]
        )
        np.testing.assert_array_equal(
            log.centerline[k], np.reshape(row["rod.centerline"], (-1, 3))
        )
    # The loop moves (the log is not one frame repeated).
    assert log.valid.all() and not log.held[2:].any()
    assert np.ptp(log.q_commanded[:, 0]) > 0
    # SimulateClosedLoop advances in progress chunks, not frame by frame:
    # the same log. The handle simulates afresh each time.
    stream = io.StringIO()
    for _ in range(2):
        simulated = SimulateClosedLoop(
            loop, duration=0.5, progress=True, progress_stream=stream
        )
        for name, value in log.Arrays().items():
            np.testing.assert_array_equal(
                simulated.Arrays()[name], value, err_msg=name
            )
    # Per run: the quantity's definition, the first and the last frame,
    # the outcome (the same both times, but for the real-time factor).
    lines = re.sub(r"rtf [0-9.]+", "rtf -", stream.getvalue()).splitlines()
    assert len(lines) == 8 and lines[:4] == lines[4:]
    assert lines[0].startswith("progress: normalised error = sqrt(")
    assert "L = 0.5 m" in lines[0]
    assert lines[2].startswith("[" + "#" * 20 + "]")
    assert "t =   0.5/0.5 s" in lines[2]
    assert "normalised error" in lines[2] and "converges <" in lines[2]
    assert lines[3] == "outcome: NOT converged [not_converged]"
    # Build, simulate and measure write nothing; the write step does.
    metrics = MeasureClosedLoop(loop, simulated)
    assert metrics["num_frames"] == 15
    assert metrics["real_time_factor"] == simulated.real_time_factor
    np.testing.assert_array_equal(metrics["y_desired"], shapes[1])
    assert not list(tmp_path.iterdir())
    # Over hardware, a run ended by a lost link is measured up to the loss
    # and its metrics.json written (no figures: the process should end).
    lost = HardwareLinkLostError("no robot status", log=simulated)
    RecordLinkLost(loop, lost, tmp_path / "lost")
    assert [f.name for f in (tmp_path / "lost").iterdir()] == ["metrics.json"]
    recorded = json.loads((tmp_path / "lost" / "metrics.json").read_text())
    assert recorded == json.loads(MetricsToJson(lost.metrics))
    assert recorded["outcome"] == "link_lost"
    assert recorded["outcome_description"].startswith(
        "NOT converged: robot link lost after 0.5 s"
    )
    assert recorded["num_frames"] == 15
    files = WriteClosedLoopOutputs(tmp_path / "out", loop, simulated, metrics)
    assert [f.name for f in files] == [
        "metrics.json",
        "shape_errors.png",
        "shape_features.png",
        "gripper_trajectory.png",
        "log.npz",
    ]
    written = np.load(tmp_path / "out" / "log.npz")
    assert list(written) == ["y_desired", *simulated.Arrays()]


def test_controller_side_never_reads_analysis_ports(scenario, shapes):
    diagram, systems = BuildShapeServoDiagram(scenario, shapes[1])
    station = systems.station
    analysis = station.GetOutputPort("rod.centerline")
    for (dst, _), (src, src_port) in diagram.connection_map().items():
        if src is station:
            assert src_port != analysis.get_index(), dst.get_name()


def _RunWithFault(scenario, y_d, fault, duration, *, scenario_edit=None):
    if scenario_edit:
        scenario = scenario_edit(scenario)
    station, _ = MakeSimulatedStation(scenario)
    cfg = scenario.camera.config
    faulty = WithDepthFault(station, fault, width=cfg.width, height=cfg.height)
    diagram, systems = BuildShapeServoDiagram(scenario, y_d, station=faulty)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    est = systems.estimator.GetMyContextFromRoot(context)
    ctl = systems.controller.GetMyContextFromRoot(context)
    st = systems.station.GetMyContextFromRoot(context)
    rows = []
    for k in range(1, int(duration * cfg.fps) + 1):
        simulator.AdvanceTo(k / cfg.fps)
        status = systems.estimator.GetOutputPort("fit_status").Eval(est)
        ctl_status = systems.controller.GetOutputPort("controller_status").Eval(
            ctl
        )
        rows.append(
            dict(
                t=k / cfg.fps,
                valid=status.valid,
                code=status.code,
                held=ctl_status.held,
                reason=ctl_status.reason,
                V=np.array(
                    systems.controller.GetOutputPort("V_WE_commanded").Eval(ctl)
                ),
                q_cmd=np.array(
                    systems.station.GetInputPort("ur3.position").Eval(st)
                ),
                q=np.array(
                    systems.station.GetOutputPort("ur3.position_measured").Eval(
                        st
                    )
                ),
            )
        )
    return rows


def test_occlusion_holds_then_recovers(scenario, shapes):
    fault = DepthFault(kind="occlusion", t_start=0.5, t_end=1.0)
    rows = _RunWithFault(scenario, shapes[1], fault, 1.5)
    # Two frame periods of slack for the capture, fit and control delays.
    during = [r for r in rows if 0.6 <= r["t"] < 1.0]
    after = [r for r in rows if r["t"] >= 1.1]
    before = [r for r in rows if 0.1 <= r["t"] < 0.5]
    assert all(r["valid"] and not r["held"] for r in before)
    assert all(not r["valid"] for r in during)
    assert all(r["code"] == FitStatusCode.TOO_FEW_POINTS for r in during)
    assert all(r["held"] for r in during)
    assert {r["reason"] for r in during} <= {
        "invalid_estimate",
        "stale_estimate",
    }
    # A hold is an exact zero, and the joints are not commanded to move.
    assert all(np.all(r["V"] == 0.0) for r in during)
    q_cmd = np.array([r["q_cmd"] for r in during])
    assert np.max(np.abs(q_cmd - q_cmd[0])) < 1e-9
    assert all(r["valid"] for r in after)
    assert any(not r["held"] for r in after)


def test_nan_pixels_are_dropped_and_the_loop_keeps_going(scenario, shapes):
    fault = DepthFault(kind="nan", t_start=0.0, nan_fraction=0.3, seed=2)
    rows = _RunWithFault(scenario, shapes[1], fault, 1.0)
    assert all(r["valid"] for r in rows[1:])
    assert not any(r["held"] for r in rows[2:])


def test_joint_limits_saturate_and_are_never_exceeded(scenario, shapes):
    # The taught target needs the base joint to turn by about 0.4 rad;
    # software limits allow 0.02 rad.
    q0 = np.asarray(scenario.robot.q0)
    lower = list(q0 - [0.02, 7, 7, 7, 7, 7])
    upper = list(q0 + [0.02, 7, 7, 7, 7, 7])

    def edit(s):
        return dc.replace(
            s, robot=dc.replace(s.robot, q_lower=lower, q_upper=upper)
        )

    limited = edit(scenario)
    lo, hi = limited.robot.JointLimits()
    rows = _RunWithFault(
        scenario,
        shapes[1],
        DepthFault(t_start=99, t_end=100),
        2.0,
        scenario_edit=edit,
    )
    q_cmd = np.array([r["q_cmd"] for r in rows])
    q = np.array([r["q"] for r in rows])
    assert np.all(q_cmd >= lo - 1e-9) and np.all(q_cmd <= hi + 1e-9)
    # The PD servo tracks the (limited) command within a few mrad.
    assert np.all(q >= lo - 0.005) and np.all(q <= hi + 0.005)
    # The base joint is driven to its limit and stays there.
    assert np.isclose(q_cmd[-1, 0], lo[0], atol=1e-6) or np.isclose(
        q_cmd[-1, 0], hi[0], atol=1e-6
    )
    # And the run's metrics say so.
    metrics = RunClosedLoop(
        limited, duration=1.5, progress=False, y_desired=shapes[1]
    ).metrics
    assert metrics["joint_limit_fraction"] > 0.5


def test_unreachable_explicit_target_is_refused(scenario, shapes):
    initial, _ = shapes
    y_bad = initial.y.copy()
    y_bad[1] += 0.10  # the centre moved 10 cm: F is no longer on the arc
    explicit = dc.replace(
        scenario,
        target=dc.replace(
            scenario.target, kind="explicit", y_desired=list(y_bad)
        ),
    )
    with pytest.raises(TargetError, match="not a shape this rod can take"):
        ResolveTarget(explicit, initial=initial)
    # A feasible explicit target (the measured initial shape) is accepted.
    ok = dc.replace(
        explicit,
        target=dc.replace(explicit.target, y_desired=list(initial.y)),
    )
    np.testing.assert_allclose(ResolveTarget(ok, initial=initial), initial.y)


def test_straight_rod_gives_an_invalid_estimate_and_a_hold(shapes):
    initial, y_d = shapes
    estimator = ArcEstimator(
        PerceptionConfig(), tube_radius=0.01, period=1 / 30, seed=0
    )
    context = estimator.CreateDefaultContext()
    s = np.linspace(0, 0.5, 400)[:, None]
    rng = np.random.default_rng(0)
    line = np.array([-0.4, 0.3, 0.0]) + s * [1.0, 0.0, 0.0]
    line = line + 1e-3 * rng.standard_normal(line.shape)
    estimator.GetInputPort("rod_points").FixValue(context, line)
    state = context.Clone().get_mutable_state()
    estimator.CalcForcedUnrestrictedUpdate(context, state)
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    status = estimator.GetOutputPort("fit_status").Eval(context)
    assert not status.valid
    assert status.code == FitStatusCode.FIT_FAILED
    assert "straight" in status.message

    controller = ShapeServoController(
        ControllerConfig(period=0.01), p_WF=np.array([-0.368, 0.3, 0.0])
    )
    ctx = controller.CreateDefaultContext()
    controller.GetInputPort("shape_feature").FixValue(ctx, initial.y)
    controller.GetInputPort("fit_status").FixValue(ctx, status)
    controller.GetInputPort("rod_points").FixValue(ctx, initial.points)
    controller.GetInputPort("shape_feature_desired").FixValue(ctx, y_d)
    controller.GetInputPort("shape_feature_rate_desired").FixValue(
        ctx, np.zeros(7)
    )
    controller.GetInputPort("X_WE_measured").FixValue(ctx, initial.X_WE)
    state = ctx.Clone().get_mutable_state()
    controller.CalcForcedUnrestrictedUpdate(ctx, state)
    assert isinstance(status, FitStatus)
    assert np.all(state.get_discrete_state().value(0) == 0.0)
    ctx.SetDiscreteState(0, state.get_discrete_state().value(0))
    ctx.SetAbstractState(0, state.get_abstract_state(0).get_value())
    ctl_status = controller.GetOutputPort("controller_status").Eval(ctx)
    assert ctl_status.held and ctl_status.reason == "invalid_estimate"


def test_diagram_resolves_the_target_and_exports_what_a_run_logs(
    scenario, shapes
):
    diagram, systems = BuildShapeServoDiagram(scenario)
    y_d = diagram.GetSubsystemByName("shape_feature_desired")
    context = diagram.CreateDefaultContext()
    np.testing.assert_allclose(
        y_d.get_output_port().Eval(y_d.GetMyContextFromRoot(context)),
        shapes[1],
        atol=2e-3,
    )
    assert diagram.num_input_ports() == 0
    assert [
        diagram.get_output_port(i).get_name()
        for i in range(diagram.num_output_ports())
    ] == [
        "shape_feature",
        "fit_status",
        "controller_status",
        "V_WE_commanded",
        "X_WE_measured",
        "ur3.position_measured",
        "ur3.position_commanded",
        "rod.centerline",
    ]
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.2)
    context = simulator.get_context()
    estimator = systems.estimator.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(
        diagram.GetOutputPort("shape_feature").Eval(context),
        systems.estimator.GetOutputPort("shape_feature").Eval(estimator),
    )
    assert diagram.GetOutputPort("fit_status").Eval(context).valid
    station = systems.station.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(
        diagram.GetOutputPort("ur3.position_commanded").Eval(context),
        systems.station.GetInputPort("ur3.position").Eval(station),
    )
    with pytest.raises(ValueError, match="needs y_desired"):
        BuildShapeServoDiagram(scenario, hardware=True)


def test_joint_limit_fraction():
    from drake_shapeservo.closed_loop import JointLimitFraction

    lower, upper = np.full(6, -1.0), np.full(6, 1.0)
    q = np.zeros((4, 6))
    q[1, 2] = 1.0
    q[3, 0] = -1.0
    assert JointLimitFraction(q, lower, upper) == 0.5
    assert np.isnan(JointLimitFraction(np.zeros((0, 6)), lower, upper))


def test_the_loop_runs_on_the_station_its_start_was_measured_on(
    scenario, shapes, monkeypatch
):
    """BuildClosedLoop builds one station for an explicit target (issue
    10: set-up under 2 s): the start is measured on it and the loop runs
    it; the shape measured there is the one a station of its own gives."""
    import drake_shapeservo.closed_loop.build as build

    built = []

    def Counting(*args, **kwargs):
        built.append(MakeSimulatedStation(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(build, "MakeSimulatedStation", Counting)
    initial, y_desired = shapes
    loop = BuildClosedLoop(scenario)
    assert len(built) == 1
    assert loop.systems.station is built[0][0]
    # The same start and target as measured on a station of their own.
    np.testing.assert_array_equal(loop.initial.y, initial.y)
    np.testing.assert_array_equal(loop.y_desired, y_desired)


def test_a_station_built_elsewhere_is_refused_for_a_measurement(scenario):
    station = MakeSimulatedStation(scenario)
    q = np.asarray(scenario.robot.q0) + 0.01
    with pytest.raises(TargetError, match="was built at robot.q0"):
        MeasureShape(scenario, q, station=station)


def test_measured_frames_are_the_stations_own_frames(scenario):
    """RenderRodFrames renders the still scene once and draws each frame's
    noise on it: the frames are bit for bit the station's noise stage at
    t = k / fps, and distinct (one noise draw a frame)."""
    from drake_shapeservo.targets.shapes import RenderRodFrames

    station, parts = MakeSimulatedStation(scenario)
    q0 = np.asarray(scenario.robot.q0)
    frames = RenderRodFrames(
        scenario, q0, num_frames=3, station=(station, parts)
    )
    context = station.CreateDefaultContext()
    noise = station.GetSubsystemByName("camera0_noise")
    for k, depth in enumerate(frames.depths):
        context.SetTime(k / scenario.camera.config.fps)
        image = noise.get_output_port().Eval(
            noise.GetMyContextFromRoot(context)
        )
        np.testing.assert_array_equal(depth, np.asarray(image.data).squeeze())
    assert len({depth.tobytes() for depth in frames.depths}) == 3
