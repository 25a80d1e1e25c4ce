"""Closed-loop tests: the whole Diagram, simulated, short runs."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_shapeservo.closed_loop import RunClosedLoop
from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.diagram import BuildShapeServoDiagram
from drake_shapeservo.perception.arc_estimator import (
    ArcEstimator,
    FitStatus,
    FitStatusCode,
)
from drake_shapeservo.scenario import LoadScenario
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
    log = np.load(tmp_path / "log.npz")
    assert log["y"].shape == (90, 7)
    np.testing.assert_allclose(log["y_desired"], result.y_desired)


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
    estimator = ArcEstimator(tube_radius=0.01, period=1 / 30, min_points=20)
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


def test_diagram_resolves_the_target_and_logs(scenario, shapes):
    diagram, systems = BuildShapeServoDiagram(scenario)
    y_d = diagram.GetSubsystemByName("shape_feature_desired")
    context = diagram.CreateDefaultContext()
    np.testing.assert_allclose(
        y_d.get_output_port().Eval(y_d.GetMyContextFromRoot(context)),
        shapes[1],
        atol=2e-3,
    )
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.2)
    log = diagram.GetSubsystemByName("shape_feature_log")
    data = log.FindLog(simulator.get_context()).data()
    assert data.shape[0] == 7
    assert data.shape[1] >= 6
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
