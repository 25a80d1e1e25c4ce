"""Tests of drake_shapeservo.perception.arc_estimator.ArcEstimator."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.perception.arc_estimator import (
    ArcEstimator,
    ArcEstimatorError,
    FitStatus,
    FitStatusCode,
)
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.scenario.perception import (
    PerceptionConfig,
    PerceptionConfigError,
)

RHO = 0.005
PERIOD = 1.0 / 30.0


def _Arc(
    r=0.15, p_C=(0.4, 0.0, 0.3), n=(0.0, 1.0, 0.0), m=400, noise=0.0, seed=7
):
    """Surface points of a tube arc, the arc's y and its normal."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.1:
        e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    rng = np.random.default_rng(seed)
    phi = np.linspace(0.0, np.radians(150.0), m)
    psi = rng.uniform(-np.pi / 2, np.pi / 2, m)  # the visible half
    d = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    p = np.asarray(p_C) + r * d
    p += RHO * (np.cos(psi)[:, None] * d + np.sin(psi)[:, None] * n)
    p += noise * rng.standard_normal(p.shape)
    return p, np.concatenate([[r], p_C, n])


def _Step(dut, context, points, t):
    context.SetTime(t)
    dut.get_rod_points_input_port().FixValue(context, points)
    scratch = context.Clone()
    state = scratch.get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    y = dut.get_shape_feature_output_port().Eval(context)
    status = dut.get_fit_status_output_port().Eval(context)
    return np.array(y), status


def _Dut(*, period=PERIOD, offset=0.0, **config):
    """An estimator with PerceptionConfig's defaults but for ``config``."""
    return ArcEstimator(
        PerceptionConfig(**config),
        tube_radius=RHO,
        period=period,
        seed=0,
        offset=offset,
    )


def test_ports():
    dut = _Dut()
    assert dut.num_input_ports() == 1
    assert dut.get_rod_points_input_port().get_name() == "rod_points"
    assert dut.get_shape_feature_output_port().get_name() == "shape_feature"
    assert dut.get_shape_feature_output_port().size() == 7
    assert dut.get_fit_status_output_port().get_name() == "fit_status"
    # Outputs depend on the state only.
    assert not dut.HasAnyDirectFeedthrough()


def test_before_any_fit_nan_and_invalid():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    y = dut.get_shape_feature_output_port().Eval(context)
    assert np.all(np.isnan(y))
    status = dut.get_fit_status_output_port().Eval(context)
    assert isinstance(status, FitStatus)
    assert not status.valid
    assert status.code == FitStatusCode.NO_FIT_YET
    assert status.last_valid_time == -math.inf


def test_clean_arc_gives_true_y():
    points, y_true = _Arc()
    dut = _Dut(normal_hint=[0.0, 1.0, 0.0])
    y, status = _Step(dut, dut.CreateDefaultContext(), points, 0.5)
    assert status.valid and status.code == FitStatusCode.OK
    assert status.last_valid_time == 0.5 and status.num_points == len(points)
    np.testing.assert_allclose(y, y_true, atol=1e-8)
    assert status.rms_distance < 1e-8


def test_occlusion_keeps_last_valid_y():
    points, y_true = _Arc()
    dut = _Dut()
    context = dut.CreateDefaultContext()
    y0, _ = _Step(dut, context, points, 0.0)
    for t, cloud in [(PERIOD, np.zeros((0, 3))), (2 * PERIOD, points[:5])]:
        y, status = _Step(dut, context, cloud, t)
        assert not status.valid
        assert status.code == FitStatusCode.TOO_FEW_POINTS
        assert "occlusion" in status.message
        assert status.last_valid_time == 0.0 and status.time == t
        np.testing.assert_array_equal(y, y0)
    # And it recovers.
    _, status = _Step(dut, context, points, 3 * PERIOD)
    assert status.valid and status.last_valid_time == 3 * PERIOD


def test_degenerate_cloud_fit_failed():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    line = np.column_stack([np.linspace(0, 0.3, 100), np.zeros((100, 2))])
    y, status = _Step(dut, context, line, 0.0)
    assert status.code == FitStatusCode.FIT_FAILED and not status.valid
    assert status.message  # FitArc's explanation
    assert np.all(np.isnan(y))


def test_normal_hint_and_continuity():
    points, y_true = _Arc()
    # The plane turns 10 deg a frame, more than the default jump guard.
    dut = _Dut(normal_hint=[0.0, -1.0, 0.2], max_jump=math.inf)
    context = dut.CreateDefaultContext()
    y, _ = _Step(dut, context, points, 0.0)
    np.testing.assert_allclose(y[4:], -y_true[4:], atol=1e-8)
    # Later frames follow the previous normal, even as the plane tilts past
    # where a fixed hint would flip it: [0, -1, 0.2] . n < 0 at the end.
    n_prev = y[4:]
    for k, tilt in enumerate(np.radians(np.arange(10.0, 110.0, 10.0))):
        n = [0.0, np.cos(tilt), np.sin(tilt)]
        y, status = _Step(dut, context, _Arc(n=n)[0], (k + 1) * PERIOD)
        assert status.valid
        assert np.dot(y[4:], n_prev) > 0
        np.testing.assert_allclose(np.abs(y[4:] @ n), 1.0, atol=1e-8)
        n_prev = y[4:]
    assert np.dot(n_prev, [0.0, -1.0, 0.2]) < 0


def test_warm_start_takes_fewer_iterations():
    # The next frame of a resting rod: new noise, new samples.
    points, _ = _Arc(noise=2e-4)
    moved, _ = _Arc(noise=2e-4, seed=8)
    dut = _Dut()
    context = dut.CreateDefaultContext()
    _Step(dut, context, points, 0.0)
    _, status = _Step(dut, context, moved, PERIOD)
    cold = FitArc(moved, tube_radius=RHO, loss=dut.config.loss)
    assert status.valid
    assert status.iterations < cold.iterations
    # The warm-started fit converged to the same optimum.
    y = dut.get_shape_feature_output_port().Eval(context)
    np.testing.assert_allclose(
        y,
        cold.y * np.sign(cold.normal @ y[4:]) ** [0, 0, 0, 0, 1, 1, 1],
        atol=1e-7,
    )


def test_jump_guard_rejects_then_recovers():
    dut = _Dut(max_jump=0.01)
    context = dut.CreateDefaultContext()
    y0, _ = _Step(dut, context, _Arc()[0], 0.0)
    far, _ = _Arc(p_C=(0.43, 0.0, 0.3))  # 3 cm away
    y, status = _Step(dut, context, far, PERIOD)
    assert status.code == FitStatusCode.JUMP and not status.valid
    np.testing.assert_array_equal(y, y0)
    assert status.last_valid_time == 0.0
    assert np.isfinite(status.rms_distance)  # the rejected fit's quality
    _, status = _Step(dut, context, far, 2 * PERIOD)  # allowance 2 cm
    assert status.code == FitStatusCode.JUMP
    y, status = _Step(dut, context, far, 3 * PERIOD)  # allowance 3 cm
    assert status.valid
    assert y[1] == pytest.approx(0.43, abs=1e-8)


def test_set_initial_fit():
    points, y_true = _Arc()
    fit = FitArc(points, tube_radius=RHO, normal_hint=[0, -1, 0])
    # The config's normal_hint fixes the initial fit's sign.
    flipping = _Dut(normal_hint=[0.0, 1.0, 0.0])
    context = flipping.CreateDefaultContext()
    flipping.SetInitialFit(context, fit)
    np.testing.assert_allclose(
        flipping.get_shape_feature_output_port().Eval(context)[4:],
        -fit.normal,
    )
    dut = _Dut(normal_hint=[0.2, -1.0, 0.0])
    context = dut.CreateDefaultContext()
    context.SetTime(1.0)
    dut.SetInitialFit(context, fit)
    status = dut.get_fit_status_output_port().Eval(context)
    assert status.valid and status.last_valid_time == 1.0
    np.testing.assert_allclose(
        dut.get_shape_feature_output_port().Eval(context), fit.y
    )
    assert dut.GetLastValidFit(context) is not None
    # The next fit keeps the initial fit's normal sign and warm-starts.
    y, status = _Step(dut, context, points, 1.0 + PERIOD)
    np.testing.assert_allclose(y[4:], [0.0, -1.0, 0.0], atol=1e-8)
    assert status.iterations <= 2


def test_simulator_updates_at_period_and_context_holds_state():
    points, y_true = _Arc()
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("arc_estimator", _Dut())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    dut_context = dut.GetMyContextFromRoot(context)
    dut.get_rod_points_input_port().FixValue(dut_context, points)
    simulator.AdvanceTo(0.11)  # updates at 0, 1/30, 2/30, 3/30
    status = dut.get_fit_status_output_port().Eval(dut_context)
    assert status.valid
    assert status.last_valid_time == pytest.approx(3 * PERIOD)
    np.testing.assert_allclose(
        np.abs(dut.get_shape_feature_output_port().Eval(dut_context)),
        np.abs(y_true),
        atol=1e-8,
    )
    # A fresh context of the same system is untouched.
    fresh = dut.CreateDefaultContext()
    assert not dut.get_fit_status_output_port().Eval(fresh).valid


def test_bad_arguments():
    with pytest.raises(ArcEstimatorError, match="period"):
        _Dut(period=0.0)
    with pytest.raises(ArcEstimatorError, match="offset"):
        _Dut(offset=PERIOD)
    with pytest.raises(PerceptionConfigError, match="min_points"):
        _Dut(min_points=5)
    with pytest.raises(PerceptionConfigError, match="normal_hint"):
        _Dut(normal_hint=[0.0, 0.0, 0.0])
    with pytest.raises(PerceptionConfigError, match="loss"):
        _Dut(loss="l1")
    with pytest.raises(PerceptionConfigError, match="max_jump"):
        _Dut(max_jump=0.0)
    _Dut(min_points=6)  # the smallest allowed


def test_config_defaults_are_the_scenarios():
    # One default per option: the estimator built without overrides
    # applies PerceptionConfig's own values, and keeps a copy.
    config = PerceptionConfig()
    dut = ArcEstimator(config, tube_radius=RHO, period=PERIOD, seed=0)
    assert dut.config == config
    config.loss = "cauchy"
    assert dut.config.loss == PerceptionConfig().loss
    # min_points counts: one point fewer than the config's gives
    # TOO_FEW_POINTS, exactly that many fits.
    points, _ = _Arc()
    context = dut.CreateDefaultContext()
    n = PerceptionConfig().min_points
    _, status = _Step(dut, context, points[: n - 1], 0.0)
    assert status.code == FitStatusCode.TOO_FEW_POINTS
    _, status = _Step(dut, context, points[::8][:n], PERIOD)
    assert status.valid, status.message
    # The loss counts: the estimator's y is the config's loss's fit.
    noisy, _ = _Arc(noise=1e-3)
    for loss in ("linear", "huber", "cauchy"):
        dut = _Dut(loss=loss)
        y, status = _Step(dut, dut.CreateDefaultContext(), noisy, 0.0)
        expected = FitArc(
            noisy, tube_radius=RHO, loss=loss, normal_hint=[0.0, 1.0, 0.0]
        )
        np.testing.assert_array_equal(y, expected.y)
