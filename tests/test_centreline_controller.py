"""Tests of control.centreline.controller.CentrelineServoController: ports,
the law through the ports, the holds, and each Jacobian mode on a rod
whose points move as a known linear map of the grasp displacement."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.control.centreline.broyden import (
    ExplorationDisplacements,
    TwistDisplacement,
)
from drake_shapeservo.control.centreline.controller import (
    PHASE_EXPLORING,
    PHASE_SERVOING,
    CentrelineControllerStatus,
    CentrelineServoController,
    CentrelineServoControllerError,
)
from drake_shapeservo.control.centreline.law import (
    ComputeCentrelineVelocity,
    PointErrors,
    TwistHoldBasis,
)
from drake_shapeservo.control.law import ServoLimits
from drake_shapeservo.control.pose_integrator import IntegratePose
from drake_shapeservo.scenario.controller import (
    ControllerConfig,
    ControllerConfigError,
)

M = 4
L = 0.5
X0 = RigidTransform(RotationMatrix.MakeXRotation(0.3), [-0.05, 0.3, 0.0])


def _Reachable(w_normal, v):
    """A grasp pose reached from X0 by a turn about an axis normal to the
    grasp tangent (so it stays normal to it: the turn is one the law may
    command all the way) and a move."""
    t = X0.rotation().col(2)
    w = np.cross(t, w_normal)
    return IntegratePose(X0, np.concatenate([w, v]), 1.0)


def _Config(jacobian="model", **fields):
    return ControllerConfig(
        feature="centerline", jacobian=jacobian, num_points=M, **fields
    )


def _Plant(seed=0):
    """A rod whose points are s0 + A dx(X0, X): a constant linear map."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3 * M, 6)) * 0.3
    A[:, 3:] += np.tile(np.eye(3), (M, 1))  # points follow the grasp
    s0 = rng.normal(size=3 * M) * 0.1
    return A, s0


def _Points(A, s0, X):
    return s0 + A @ TwistDisplacement(X0, X)


def _Status(t, valid=True, last_valid_time=None):
    return FitStatus(
        valid=valid,
        code=FitStatusCode.OK if valid else FitStatusCode.GAP,
        time=t,
        last_valid_time=t if last_valid_time is None else last_valid_time,
    )


def _Fix(dut, context, *, points, desired, X, status, J=None):
    dut.get_centreline_input_port().FixValue(context, points)
    dut.get_centreline_desired_input_port().FixValue(context, desired)
    dut.get_X_WE_measured_input_port().FixValue(context, X)
    dut.get_centreline_status_input_port().FixValue(context, status)
    if J is not None:
        dut.get_shape_jacobian_input_port().FixValue(context, J.reshape(-1))


def _Step(dut, context):
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetDiscreteState(0, state.get_discrete_state().value(0))
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    return (
        dut.get_V_WE_commanded_output_port().Eval(context).copy(),
        dut.get_controller_status_output_port().Eval(context),
    )


def _StepAt(dut, context, t, **inputs):
    """One forced update at time t with the inputs of _Fix: (V, status)."""
    context.SetTime(t)
    _Fix(dut, context, **inputs)
    return _Step(dut, context)


def _Run(dut, A, s0, desired, *, J_model=None, steps, X=X0, invalid=()):
    """Closes the loop on the linear plant; returns the statuses and X."""
    context = dut.CreateDefaultContext()
    period = dut.period
    statuses = []
    for k in range(steps):
        t = k * period
        context.SetTime(t)
        status = (
            _Status(t, valid=False, last_valid_time=t - period)
            if k in invalid
            else _Status(t)
        )
        _Fix(
            dut,
            context,
            points=_Points(A, s0, X),
            desired=desired,
            X=X,
            status=status,
            J=J_model,
        )
        V, status = _Step(dut, context)
        statuses.append(status)
        X = IntegratePose(X, V, period)
    return statuses, X, context


def test_ports():
    dut = CentrelineServoController(_Config(), length_scale=L)
    names = [dut.get_input_port(i).get_name() for i in range(5)]
    assert names == [
        "centreline",
        "centreline_status",
        "centreline_desired",
        "X_WE_measured",
        "shape_jacobian",
    ]
    assert dut.get_shape_jacobian_input_port().size() == 18 * M
    assert dut.get_centreline_input_port().size() == 3 * M
    assert dut.get_V_WE_commanded_output_port().get_name() == "V_WE_commanded"
    assert dut.get_V_WE_commanded_output_port().size() == 6
    assert not dut.HasAnyDirectFeedthrough()
    broyden = CentrelineServoController(_Config("broyden"), length_scale=L)
    assert broyden.num_input_ports() == 4
    assert broyden.get_shape_jacobian_input_port() is None
    status = broyden.get_controller_status_output_port().Eval(
        broyden.CreateDefaultContext()
    )
    assert isinstance(status, CentrelineControllerStatus)
    assert status.held and status.phase == PHASE_EXPLORING


def test_model_mode_commands_the_law_with_the_model_jacobian():
    config = _Config()
    dut = CentrelineServoController(config, length_scale=L)
    context = dut.CreateDefaultContext()
    A, s0 = _Plant()
    desired = s0 + 0.01
    _Fix(
        dut, context, points=s0, desired=desired, X=X0, status=_Status(0.0), J=A
    )
    V, status = _Step(dut, context)
    expected = ComputeCentrelineVelocity(
        points=s0,
        points_desired=desired,
        J=A,
        tangent_W=X0.rotation().col(2),
        gain=config.centreline_gain,
        damping=config.centreline_damping,
        limits=ServoLimits.FromConfig(config),
    )
    np.testing.assert_array_equal(V, expected.V_WE)
    assert not status.held and status.reason == "ok"
    assert status.mode == "model" and status.phase == PHASE_SERVOING
    assert status.max_point_error == pytest.approx(0.01 * math.sqrt(3))
    assert status.singular_values == tuple(expected.singular_values)
    assert status.V_WE == tuple(V)


@pytest.mark.parametrize(
    "change, reason",
    [
        (dict(status=_Status(0.0, valid=False)), "invalid_estimate"),
        (dict(status=_Status(0.0, last_valid_time=-0.5)), "stale_estimate"),
        (dict(points=np.full(3 * M, np.nan)), "non_finite_input"),
        (dict(J=np.full((3 * M, 6), np.nan)), "jacobian_failed"),
    ],
)
def test_holds_are_exact_zeros(change, reason):
    dut = CentrelineServoController(_Config(), length_scale=L)
    context = dut.CreateDefaultContext()
    A, s0 = _Plant()
    inputs = dict(points=s0, desired=s0 + 0.01, X=X0, status=_Status(0.0), J=A)
    inputs.update(change)
    _Fix(dut, context, **inputs)
    V, status = _Step(dut, context)
    assert np.all(V == 0.0)
    assert status.held and status.reason == reason


def test_model_mode_converges_on_a_plant_its_jacobian_matches():
    A, s0 = _Plant(1)
    # A reachable target (no turn about the tangent).
    desired = _Points(A, s0, _Reachable([0.1, -0.1, 0], [0.02, 0.01, -0.015]))
    dut = CentrelineServoController(_Config(), length_scale=L)
    statuses, _, _ = _Run(dut, A, s0, desired, J_model=A, steps=250)
    first, last = statuses[0].max_point_error, statuses[-1].max_point_error
    assert last < 1e-3 * first


def test_adaptive_mode_learns_what_the_model_gets_wrong():
    A, s0 = _Plant(2)
    wrong = 0.6 * A  # a model 40 % too weak
    target = _Reachable([0.1, 0.05, 0], [0.03, -0.02, 0.01])
    desired = _Points(A, s0, target)
    config = _Config(
        "model_adaptive", broyden_forgetting=1.0, broyden_memory_time=math.inf
    )
    dut = CentrelineServoController(config, length_scale=L)
    statuses, _, context = _Run(dut, A, s0, desired, J_model=wrong, steps=250)
    assert statuses[-1].jacobian_updates > 5
    assert statuses[-1].max_point_error < 1e-3 * statuses[0].max_point_error
    # The correction learned the true map along the way the grasp went
    # (Broyden learns only the directions it sees).
    D = dut.GetLearnedJacobian(context)
    d = TwistDisplacement(X0, target)
    assert np.linalg.norm((wrong + D - A) @ d) < 0.1 * np.linalg.norm(
        (wrong - A) @ d
    )


def test_the_correction_decays_between_updates():
    A, s0 = _Plant(2)
    wrong = 0.6 * A
    target = _Reachable([0.1, 0.05, 0], [0.03, -0.02, 0.01])
    desired = _Points(A, s0, target)
    tau = 0.5
    config = _Config(
        "model_adaptive", broyden_forgetting=1.0, broyden_memory_time=tau
    )
    dut = CentrelineServoController(config, length_scale=L)
    statuses, X, context = _Run(dut, A, s0, desired, J_model=wrong, steps=150)
    # It learned on the way and converged; then no motion, no update.
    assert statuses[-1].jacobian_updates > 5
    assert statuses[-1].max_point_error < 1e-2 * statuses[0].max_point_error
    D = dut.GetLearnedJacobian(context).copy()
    assert np.linalg.norm(D) > 0
    # One more update without motion: D shrinks by exp(-period / tau).
    t = 150 * dut.period
    _, status = _StepAt(
        dut,
        context,
        t,
        points=_Points(A, s0, X),
        desired=desired,
        X=X,
        status=_Status(t),
        J=wrong,
    )
    assert status.jacobian_updates == statuses[-1].jacobian_updates
    np.testing.assert_allclose(
        dut.GetLearnedJacobian(context),
        math.exp(-dut.period / tau) * D,
        rtol=1e-12,
    )


def test_the_correction_decays_through_held_updates_too():
    A, s0 = _Plant(2)
    target = _Reachable([0.1, 0.05, 0], [0.03, -0.02, 0.01])
    desired = _Points(A, s0, target)
    tau = 0.5
    config = _Config(
        "model_adaptive", broyden_forgetting=1.0, broyden_memory_time=tau
    )
    dut = CentrelineServoController(config, length_scale=L)
    # Frames 100-109 invalid: the controller holds, then resumes.
    gap = set(range(100, 110))
    statuses, _, context = _Run(
        dut, A, s0, desired, J_model=0.6 * A, steps=110, invalid=gap
    )
    assert all(statuses[k].held for k in gap)
    held_D = dut.GetLearnedJacobian(context).copy()
    assert np.linalg.norm(held_D) > 0
    # Held updates leave D as the last valid one left it ...
    _, _, before = _Run(dut, A, s0, desired, J_model=0.6 * A, steps=100)
    np.testing.assert_array_equal(dut.GetLearnedJacobian(before), held_D)
    # ... and the next valid update decays it for the whole gap (11
    # periods since the last decay at frame 99), with no Broyden update
    # (the grasp stood still while held).
    statuses, _, after = _Run(
        dut, A, s0, desired, J_model=0.6 * A, steps=111, invalid=gap
    )
    assert statuses[-1].jacobian_updates == statuses[99].jacobian_updates
    np.testing.assert_allclose(
        dut.GetLearnedJacobian(after),
        math.exp(-11 * dut.period / tau) * held_D,
        rtol=1e-12,
    )


@pytest.mark.parametrize("tau", [0.0, -1.0, math.nan])
def test_the_memory_time_is_positive(tau):
    with pytest.raises(ControllerConfigError, match="broyden_memory_time"):
        _Config("model_adaptive", broyden_memory_time=tau).Validate()


def test_small_motions_and_invalid_frames_make_no_update():
    A, s0 = _Plant(3)
    config = _Config("model_adaptive", broyden_min_motion=1.0)
    dut = CentrelineServoController(config, length_scale=L)
    statuses, _, context = _Run(
        dut, A, s0, s0 + 0.01, J_model=0.5 * A, steps=40
    )
    assert statuses[-1].jacobian_updates == 0
    np.testing.assert_array_equal(dut.GetLearnedJacobian(context), 0.0)
    # With every other frame invalid, updates still happen, from valid
    # pairs only, and invalid frames hold.
    dut = CentrelineServoController(_Config("model_adaptive"), length_scale=L)
    invalid = set(range(1, 40, 2))
    statuses, _, _ = _Run(
        dut, A, s0, s0 + 0.01, J_model=0.5 * A, steps=40, invalid=invalid
    )
    assert all(statuses[k].held for k in invalid)
    assert statuses[-1].jacobian_updates > 0


def test_broyden_explores_then_servos_on_its_own_estimate():
    A, s0 = _Plant(4)
    target = _Reachable([-0.08, 0.05, 0], [0.02, 0.03, -0.01])
    desired = _Points(A, s0, target)
    config = _Config("broyden", exploration_settle=0.1)
    dut = CentrelineServoController(config, length_scale=L)
    statuses, X, context = _Run(dut, A, s0, desired, steps=400)
    phases = [s.phase for s in statuses]
    explored = phases.index(PHASE_SERVOING)
    # Five motions of 20 periods (0.1 rad or 1 cm at half the caps) and
    # 0.1 s rests.
    assert 5 * 20 <= explored < 5 * 30
    assert all(s.reason == "exploring" for s in statuses[:explored])
    # No motion beyond half the caps while exploring.
    for s in statuses[:explored]:
        assert np.linalg.norm(s.V_WE[3:]) <= 0.5 * config.max_linear_speed
        assert np.linalg.norm(s.V_WE[:3]) <= 0.5 * config.max_angular_speed
    # The estimate is the map on the commanded twists, to the rotations'
    # curvature.
    N = TwistHoldBasis(X.rotation().col(2))
    J = dut.GetLearnedJacobian(context)
    assert np.abs((J - A) @ N).max() < 0.1 * np.abs(A).max()
    # The plant is linear in the displacement's rotation vector, not in
    # the turns the loop composes: Broyden follows it to about 1 % of the
    # start error in 8 s.
    assert statuses[-1].max_point_error < 0.02 * statuses[0].max_point_error
    assert statuses[-1].jacobian_updates > 3


def test_config_must_be_for_the_centreline():
    with pytest.raises(CentrelineServoControllerError, match="centerline"):
        CentrelineServoController(ControllerConfig(), length_scale=L)
    with pytest.raises(CentrelineServoControllerError, match="length_scale"):
        CentrelineServoController(_Config(), length_scale=0.0)
    with pytest.raises(CentrelineServoControllerError, match="Controller"):
        CentrelineServoController(dc.asdict(_Config()), length_scale=L)


def test_estimates_are_paired_with_the_pose_at_their_own_time():
    """Estimates 0 to 0.9 periods older than the update they arrive at (a
    30 Hz camera seen at 50 Hz) are paired with the pose at their own time
    (interpolated), so a model that is right learns next to no correction;
    paired with the update's pose, the lags would teach it a wrong one."""
    A, s0 = _Plant(5)
    config = _Config(
        "model_adaptive", broyden_forgetting=1.0, broyden_memory_time=math.inf
    )
    dut = CentrelineServoController(config, length_scale=L)
    context = dut.CreateDefaultContext()
    period = dut.period
    X_prev, X, V = X0, X0, np.zeros(6)
    for k in range(120):
        t = k * period
        lag = (k % 3) * 0.45 * period if k else 0.0
        X_e = IntegratePose(X_prev, V, period - lag) if k else X0
        V, status = _StepAt(
            dut,
            context,
            t,
            points=_Points(A, s0, X_e),
            desired=s0 + 0.03,
            X=X,
            status=_Status(t - lag),
            J=A,
        )
        X_prev, X = X, IntegratePose(X, V, period)
    assert status.jacobian_updates > 3
    D = dut.GetLearnedJacobian(context)
    # What is left is the plant's own curvature (it is linear in the
    # displacement's rotation vector, not along the path).
    assert np.abs(D).max() < 1e-3 * np.abs(A).max()


def _Segments(statuses):
    """Runs of moving (V != 0) and resting updates: [(moving, [V...])]."""
    runs = []
    for s in statuses:
        moving = any(s.V_WE)
        if not runs or runs[-1][0] != moving:
            runs.append((moving, []))
        runs[-1][1].append(np.array(s.V_WE))
    return runs


def test_exploration_moves_each_step_exactly_then_rests():
    # Each exploratory motion is exactly the configured step, at no more
    # than half the caps: 0.1 rad at 0.25 rad/s or 1 cm at 0.025 m/s, 20
    # periods of 0.02 s (21 where 1 / (half the caps' factor) rounds up),
    # then a rest of exploration_settle.
    A, s0 = _Plant(6)
    config = _Config("broyden", exploration_settle=0.1)
    dut = CentrelineServoController(config, length_scale=L)
    statuses, _, _ = _Run(dut, A, s0, s0, steps=5 * 30)
    explored = [s.phase for s in statuses].index(PHASE_SERVOING)
    runs = _Segments(statuses[:explored])
    moves = [V for moving, V in runs if moving]
    rests = [V for moving, V in runs if not moving]
    expected = ExplorationDisplacements(
        linear_step=config.exploration_linear_step,
        angular_step=config.exploration_angular_step,
        tangent_W=X0.rotation().col(2),
    )
    assert len(moves) == 5
    for V, step in zip(moves, expected, strict=True):
        assert 20 <= len(V) <= 21
        np.testing.assert_allclose(
            np.sum(V, axis=0) * config.period, step, rtol=1e-12, atol=1e-15
        )
    # The rests between the moves last the settle time (5 or 6 periods
    # of 0.02 s, as the sum of the periods rounds); the held flag says so.
    assert all(5 <= len(V) <= 6 for V in rests[-4:])
    for s in statuses[:explored]:
        assert s.held is (not any(s.V_WE))
        assert s.reason == "exploring"


def test_initial_state_of_each_mode():
    for mode, phase, learned in (
        ("model", PHASE_SERVOING, None),
        ("model_adaptive", PHASE_SERVOING, 0.0),
        ("broyden", PHASE_EXPLORING, None),
    ):
        dut = CentrelineServoController(_Config(mode), length_scale=L)
        assert dut.mode == mode
        context = dut.CreateDefaultContext()
        status = dut.get_controller_status_output_port().Eval(context)
        assert status == CentrelineControllerStatus(mode=mode, phase=phase)
        if learned is None:
            assert dut.GetLearnedJacobian(context) is None
        else:
            np.testing.assert_array_equal(
                dut.GetLearnedJacobian(context), np.zeros((3 * M, 6))
            )
    assert dut.get_controller_status_output_port().get_name() == (
        "controller_status"
    )


def test_first_update_is_at_time_zero_and_x_we_is_a_rigid_transform():
    builder = DiagramBuilder()
    dut = builder.AddSystem(
        CentrelineServoController(_Config(), length_scale=L)
    )
    source = builder.AddSystem(
        ConstantValueSource(AbstractValue.Make(RigidTransform(X0)))
    )
    builder.Connect(
        source.get_output_port(), dut.get_X_WE_measured_input_port()
    )
    for name in (
        "centreline",
        "centreline_status",
        "centreline_desired",
        "shape_jacobian",
    ):
        builder.ExportInput(dut.GetInputPort(name), name)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    A, s0 = _Plant()
    diagram.GetInputPort("centreline").FixValue(context, s0)
    diagram.GetInputPort("centreline_desired").FixValue(context, s0 + 0.01)
    diagram.GetInputPort("centreline_status").FixValue(context, _Status(0.0))
    diagram.GetInputPort("shape_jacobian").FixValue(context, A.reshape(-1))
    simulator.AdvanceTo(0.5 * dut.period)
    status = dut.GetMyContextFromRoot(context)
    status = dut.get_controller_status_output_port().Eval(status)
    assert status.time == 0.0 and not status.held


def test_status_fields_of_commands_and_holds():
    dut = CentrelineServoController(_Config(), length_scale=L)
    context = dut.CreateDefaultContext()
    A, s0 = _Plant()
    context.SetTime(0.25)
    desired = s0 + np.linspace(0.0, 1.0, 3 * M)  # far: saturates
    _Fix(
        dut,
        context,
        points=s0,
        desired=desired,
        X=X0,
        status=_Status(0.25),
        J=A,
    )
    V, status = _Step(dut, context)
    max_error, rms_error = PointErrors(s0, desired)
    assert status.held is False and status.saturated is True
    assert 0.0 < status.scale < 1.0
    assert status.time == 0.25
    assert (status.max_point_error, status.rms_point_error) == (
        max_error,
        rms_error,
    )
    assert max_error > rms_error
    invalid = dc.replace(_Status(0.25, valid=False), message="a gap at 3")
    _Fix(dut, context, points=s0, desired=desired, X=X0, status=invalid, J=A)
    _, status = _Step(dut, context)
    assert status.reason == "invalid_estimate"
    assert status.message == "a gap at 3"
    assert (status.max_point_error, status.rms_point_error) == (
        max_error,
        rms_error,
    )
    _Fix(
        dut,
        context,
        points=s0,
        desired=desired,
        X=X0,
        status=_Status(0.25),
        J=np.full((3 * M, 6), np.inf),
    )
    _, status = _Step(dut, context)
    assert status.reason == "jacobian_failed"
    assert status.message == "the model Jacobian is not finite yet"


def test_adaptive_mode_commands_with_the_model_plus_its_correction():
    A, s0 = _Plant(7)
    wrong = 0.5 * A
    config = _Config(
        "model_adaptive", broyden_forgetting=1.0, broyden_memory_time=math.inf
    )
    dut = CentrelineServoController(config, length_scale=L)
    context = dut.CreateDefaultContext()
    desired = s0 + 0.01
    X1 = IntegratePose(X0, [0, 0, 0, 0.02, 0.0, 0.0], 1.0)
    X2 = IntegratePose(X1, [0, 0, 0, 0.0, 0.02, 0.0], 1.0)
    X3 = IntegratePose(X2, [0, 0, 0, 0.0, 0.0, 0.02], 1.0)
    # t = 0: the first pair; 0.02: a new estimate 2 cm away, one update;
    # 0.04 and 0.06: that estimate again (the camera is slower) while the
    # grasp moves on: no update from a repeated estimate.
    updates = []
    for t, X, estimate_time, X_estimate in (
        (0.0, X0, 0.0, X0),
        (0.02, X1, 0.02, X1),
        (0.04, X2, 0.02, X1),
        (0.06, X3, 0.02, X1),
    ):
        V, status = _StepAt(
            dut,
            context,
            t,
            points=_Points(A, s0, X_estimate),
            desired=desired,
            X=X,
            status=_Status(estimate_time),
            J=wrong,
        )
        updates.append(status.jacobian_updates)
    assert updates == [0, 1, 1, 1]
    D = dut.GetLearnedJacobian(context)
    assert np.abs(D).max() > 0.01
    expected = ComputeCentrelineVelocity(
        points=_Points(A, s0, X1),
        points_desired=desired,
        J=wrong + D,
        tangent_W=X3.rotation().col(2),
        gain=config.centreline_gain,
        damping=config.centreline_damping,
        limits=ServoLimits.FromConfig(config),
    )
    np.testing.assert_allclose(V, expected.V_WE, rtol=1e-12, atol=1e-15)


def test_constructor_messages():
    with pytest.raises(
        CentrelineServoControllerError,
        match=r"^config must be a ControllerConfig, got dict\.$",
    ):
        CentrelineServoController({}, length_scale=L)
    with pytest.raises(
        CentrelineServoControllerError,
        match=r"^length_scale must be finite and > 0 \[m\], got inf\.$",
    ):
        CentrelineServoController(_Config(), length_scale=math.inf)
