import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.control.controller import (
    REASON_JACOBIAN_FAILED,
    REASON_MODEL_INIT_FAILED,
    REASON_NOT_STARTED,
    CheckEstimateInputs,
    HoldError,
    ShapeServoController,
    ShapeServoControllerError,
    ShapeServoControllerStatus,
)
from drake_shapeservo.control.jacobian import (
    ArcShapeModel,
    ZyzFromRotationMatrix,
)
from drake_shapeservo.control.law import (
    ComputeServoVelocity,
    ServoGains,
    ServoLimits,
)
from drake_shapeservo.scenario.controller import (
    ControllerConfig,
    ControllerConfigError,
)

_GAINS = ServoGains(K=(0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1))
# Generous caps so the law is not saturated unless a test wants it.
_LIMITS = ServoLimits(max_linear_speed=10.0, max_angular_speed=100.0)
# The tests' controller: projection on, no damping, a 0.5 s timeout; the
# generous caps are beyond the UR3's, hence the override.
_CONFIG = ControllerConfig(
    gains=list(_GAINS.K),
    max_linear_speed=_LIMITS.max_linear_speed,
    max_angular_speed=_LIMITS.max_angular_speed,
    allow_beyond_ur3_limits=True,
    damping=0.0,
    project_admissible=True,
    stale_timeout=0.5,
    period=0.1,
)


class _Scene:
    """A rod bent on a circular arc from F to G, its points and the pose."""

    def __init__(self, *, sweep=2.0, s=1, seed=3):
        rng = np.random.default_rng(seed)
        self.r = 0.2
        p_C = np.array([0.3, -0.2, 0.3])
        n = np.array([0.2, -0.3, 0.9])
        n /= np.linalg.norm(n)
        u = np.cross(n, [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        self.p_WF = p_C + self.r * u
        self.y = np.concatenate([[self.r], p_C, n])
        self.sweep, self.s = sweep, s
        q = rng.normal(size=4)
        self.R_BE = RotationMatrix(Quaternion(q / np.linalg.norm(q)))
        self.model = ArcShapeModel(
            p_WF=self.p_WF,
            arc_length=self.r * sweep,
            direction=s,
            R_BE=self.R_BE,
        )
        self.X_WE = self.model.PoseFromShape(self.y)
        phi = s * np.linspace(0.0, sweep, 60)
        v = np.cross(n, u)
        self.points = p_C + self.r * (
            np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
        )
        P = self.model.AdmissibleProjector(self.y)
        self.y_d = self.y + P @ (0.01 * rng.normal(size=7))
        self.ydot_d = 0.003 * rng.normal(size=7)


def _Status(valid=True, last_valid_time=0.0):
    return FitStatus(
        valid=valid,
        code=FitStatusCode.OK if valid else FitStatusCode.TOO_FEW_POINTS,
        message="" if valid else "too few",
        time=last_valid_time,
        last_valid_time=last_valid_time if valid else -math.inf,
        num_points=60,
    )


def _MakeDut(scene, *, model=None, **config_fields):
    """The controller with _CONFIG's fields, some replaced."""
    return ShapeServoController(
        dc.replace(_CONFIG, **config_fields),
        p_WF=None if model is not None else scene.p_WF,
        model=model,
    )


def _FixInputs(
    dut, context, scene, *, y=None, y_d=None, ydot_d=None, X_WE=None, **st
):
    dut.get_shape_feature_input_port().FixValue(
        context, scene.y if y is None else y
    )
    dut.get_fit_status_input_port().FixValue(context, _Status(**st))
    dut.get_rod_points_input_port().FixValue(context, scene.points)
    dut.get_shape_feature_desired_input_port().FixValue(
        context, scene.y_d if y_d is None else y_d
    )
    dut.get_shape_feature_rate_desired_input_port().FixValue(
        context, scene.ydot_d if ydot_d is None else ydot_d
    )
    dut.get_X_WE_measured_input_port().FixValue(
        context, scene.X_WE if X_WE is None else X_WE
    )


def _Step(dut, context):
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetDiscreteState(0, state.get_discrete_state().value(0))
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    return (
        dut.get_V_WE_commanded_output_port().Eval(context).copy(),
        dut.get_controller_status_output_port().Eval(context),
    )


def _Expected(scene, *, model=None, **kwargs):
    model = scene.model if model is None else model
    return ComputeServoVelocity(
        y=scene.y,
        y_desired=scene.y_d,
        ydot_desired=scene.ydot_d,
        J_S=model.PoseShapeJacobian(scene.y, scene.X_WE, **kwargs),
        projector=model.AdmissibleProjector(scene.y),
        gains=_GAINS,
        limits=_LIMITS,
    )


def test_ports_and_default_output():
    scene = _Scene()
    dut = _MakeDut(scene)
    names = [dut.get_input_port(i).get_name() for i in range(6)]
    assert names == [
        "shape_feature",
        "fit_status",
        "rod_points",
        "shape_feature_desired",
        "shape_feature_rate_desired",
        "X_WE_measured",
    ]
    assert dut.get_shape_feature_input_port().size() == 7
    assert dut.get_shape_feature_desired_input_port().size() == 7
    assert dut.get_shape_feature_rate_desired_input_port().size() == 7
    assert dut.get_output_port(0).get_name() == "V_WE_commanded"
    assert dut.get_output_port(0).size() == 6
    assert dut.get_output_port(1).get_name() == "controller_status"
    context = dut.CreateDefaultContext()
    np.testing.assert_array_equal(dut.get_output_port(0).Eval(context), 0.0)
    status = dut.get_output_port(1).Eval(context)
    assert status.held and status.reason == REASON_NOT_STARTED
    assert status.model_initialized is False
    assert dut.GetModel(context) is None
    # Abstract ports carry their types (a RigidTransform port connects only
    # to RigidTransform outputs).
    assert isinstance(
        dut.get_fit_status_input_port().Allocate().get_value(), FitStatus
    )
    assert dut.get_rod_points_input_port().Allocate().get_value().shape == (
        0,
        3,
    )
    assert isinstance(
        dut.get_X_WE_measured_input_port().Allocate().get_value(),
        RigidTransform,
    )
    assert isinstance(
        dut.get_controller_status_output_port().Allocate().get_value(),
        ShapeServoControllerStatus,
    )
    # Both outputs read only the state: no direct feedthrough, so the
    # controller never closes an algebraic loop.
    for i in range(dut.num_input_ports()):
        for j in range(dut.num_output_ports()):
            assert not dut.HasDirectFeedthrough(i, j)
    # A fixed model is there from the start.
    fixed = _MakeDut(scene, model=scene.model)
    status = fixed.GetStatus(fixed.CreateDefaultContext())
    assert status.model_initialized is True and status.held


def test_initialises_model_from_first_valid_frame_and_commands():
    scene = _Scene(sweep=2.0, s=-1)
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, status = _Step(dut, context)
    model = dut.GetModel(context)
    assert model is not None and status.model_initialized
    assert model.direction() == -1
    assert model.arc_length() == pytest.approx(scene.r * scene.sweep, 1e-9)
    np.testing.assert_allclose(
        model.R_BE().matrix(), scene.R_BE.matrix(), atol=1e-9
    )
    expected = _Expected(scene)
    assert status.held is False and status.reason == "ok"
    assert np.linalg.norm(expected.V_WE) > 1e-4
    np.testing.assert_allclose(V, expected.V_WE, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(status.V_WE, V)
    assert status.shape_error_norm == pytest.approx(
        np.linalg.norm(scene.y - scene.y_d)
    )
    assert status.radius_error == pytest.approx(abs(scene.y[0] - scene.y_d[0]))
    assert status.center_error == pytest.approx(
        np.linalg.norm(scene.y[1:4] - scene.y_d[1:4])
    )
    assert status.time == 0.0 and status.message == ""
    assert status.scale == 1.0 and not status.saturated
    n, n_d = scene.y[4:], scene.y_d[4:]
    angle = np.arccos(n @ n_d / np.linalg.norm(n) / np.linalg.norm(n_d))
    assert status.normal_angle_error == pytest.approx(angle, abs=1e-7)


def test_zero_order_hold_between_updates():
    scene = _Scene()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, _ = _Step(dut, context)
    # New inputs without an update do not change the output.
    _FixInputs(dut, context, scene, y_d=scene.y)
    np.testing.assert_array_equal(
        dut.get_V_WE_commanded_output_port().Eval(context), V
    )
    # The next update sees them: y = y_d leaves only the feedforward term.
    V2, _ = _Step(dut, context)
    assert not np.allclose(V2, V)


@pytest.mark.parametrize(
    "kwargs, reason",
    [
        (dict(valid=False), "invalid_estimate"),
        (dict(last_valid_time=-0.51), "stale_estimate"),
        (dict(last_valid_time=math.nan), "stale_estimate"),
        (dict(y=np.full(7, np.nan)), "non_finite_input"),
        (dict(y_d=np.r_[np.inf, np.zeros(6)]), "non_finite_input"),
        (dict(ydot_d=np.r_[np.zeros(6), -np.inf]), "non_finite_input"),
    ],
)
def test_holds(kwargs, reason):
    scene = _Scene()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, _ = _Step(dut, context)
    assert np.linalg.norm(V) > 0.0
    _FixInputs(dut, context, scene, **kwargs)
    V, status = _Step(dut, context)
    np.testing.assert_array_equal(V, 0.0)
    assert status.held and status.reason == reason
    assert status.model_initialized  # The model survives a hold.
    assert status.scale == 0.0 and not status.saturated
    assert status.V_WE == (0.0,) * 6
    if reason == "stale_estimate":
        assert "s old (timeout 0.5 s)" in status.message
    else:
        assert status.message == ""


def test_stale_boundary_and_nan_pose():
    scene = _Scene()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    context.SetTime(1.0)
    _FixInputs(dut, context, scene, last_valid_time=0.5)
    _, status = _Step(dut, context)
    assert not status.held  # Exactly at the timeout is still fresh.
    _FixInputs(dut, context, scene, last_valid_time=0.49)
    _, status = _Step(dut, context)
    assert status.reason == "stale_estimate"
    X = RigidTransform(scene.X_WE.rotation(), [np.nan, 0.0, 0.0])
    _FixInputs(dut, context, scene, X_WE=X, last_valid_time=1.0)
    V, status = _Step(dut, context)
    assert status.reason == "non_finite_input"
    np.testing.assert_array_equal(V, 0.0)


def test_no_model_before_a_valid_frame():
    scene = _Scene()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene, valid=False)
    V, status = _Step(dut, context)
    assert status.held and not status.model_initialized
    assert dut.GetModel(context) is None
    # An initial frame whose G is off the fitted circle (by more than the
    # tolerance: 5 cm at the scene's r = 0.2 m) is refused.
    X_off = RigidTransform(
        scene.X_WE.rotation(), scene.X_WE.translation() + [0.0, 0.0, 0.06]
    )
    _FixInputs(dut, context, scene, X_WE=X_off)
    V, status = _Step(dut, context)
    assert status.reason == REASON_MODEL_INIT_FAILED
    assert "G is" in status.message
    np.testing.assert_array_equal(V, 0.0)
    assert dut.GetModel(context) is None
    # The next consistent frame initialises it.
    _FixInputs(dut, context, scene)
    V, status = _Step(dut, context)
    assert status.model_initialized and not status.held


def test_fixed_model_needs_no_rod_points():
    scene = _Scene()
    dut = _MakeDut(scene, model=scene.model)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    # Replace the points with garbage: a fixed model never reads them.
    dut.get_rod_points_input_port().FixValue(context, np.zeros((0, 3)))
    V, status = _Step(dut, context)
    assert dut.GetModel(context).arc_length() == scene.model.arc_length()
    assert status.model_initialized and not status.held
    np.testing.assert_allclose(V, _Expected(scene).V_WE, rtol=1e-9)


def test_zyz_gives_same_spatial_velocity():
    scene = _Scene()
    x = ZyzFromRotationMatrix(scene.X_WE.rotation())
    assert np.sin(x[1]) > 0.3  # Far from the Euler singularity.
    V = {}
    for parametrization in ("angular_velocity", "zyz"):
        dut = _MakeDut(scene, parametrization=parametrization)
        context = dut.CreateDefaultContext()
        _FixInputs(dut, context, scene)
        V[parametrization], status = _Step(dut, context)
        assert not status.held
    np.testing.assert_allclose(
        V["zyz"], V["angular_velocity"], rtol=1e-8, atol=1e-12
    )
    # The Euler-rate Jacobian itself is different: the conversion mattered.
    J_zyz = scene.model.PoseShapeJacobian(
        scene.y, scene.X_WE, parametrization="zyz"
    )
    J_w = scene.model.PoseShapeJacobian(scene.y, scene.X_WE)
    assert not np.allclose(J_zyz[:3], J_w[:3])


def test_zyz_holds_at_singularity():
    scene = _Scene()
    dut = _MakeDut(scene, parametrization="zyz", model=scene.model)
    context = dut.CreateDefaultContext()
    # Tool z-axis along world z: sin(x2) = 0.
    X = RigidTransform(RotationMatrix(), scene.X_WE.translation())
    _FixInputs(dut, context, scene, X_WE=X)
    V, status = _Step(dut, context)
    assert status.reason == REASON_JACOBIAN_FAILED
    assert "singular" in status.message
    np.testing.assert_array_equal(V, 0.0)


def test_paper_coupling_and_damping_options():
    scene = _Scene(sweep=2.0)
    V = {}
    for key, kwargs in (
        ("paper", dict(coupling="paper")),
        ("damped", dict(damping=0.05)),
        ("zyz_paper", dict(coupling="paper", parametrization="zyz")),
    ):
        dut = _MakeDut(scene, model=scene.model, **kwargs)
        context = dut.CreateDefaultContext()
        _FixInputs(dut, context, scene)
        V[key], status = _Step(dut, context)
        assert not status.held
    for key, kwargs in (
        ("paper", dict(coupling="paper")),
        ("damped", dict(damping=0.05)),
    ):
        np.testing.assert_allclose(
            V[key], _Expected(scene, **kwargs).V_WE, rtol=1e-9, atol=1e-14
        )
    # The paper's coupling is not the exact Jacobian.
    exact = _Expected(scene).V_WE
    assert np.linalg.norm(V["paper"] - exact) > 1e-3 * np.linalg.norm(exact)
    # Its position rows do not depend on the orientation parametrisation.
    np.testing.assert_allclose(V["zyz_paper"][3:], V["paper"][3:], rtol=1e-8)


def test_saturation_and_no_projection():
    scene = _Scene()
    limits = ServoLimits(max_linear_speed=1e-4, max_angular_speed=100.0)
    dut = _MakeDut(
        scene,
        max_linear_speed=1e-4,
        max_angular_speed=100.0,
        project_admissible=False,
    )
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, status = _Step(dut, context)
    assert status.saturated and 0.0 < status.scale < 1.0
    assert np.linalg.norm(V[3:]) == pytest.approx(1e-4)
    expected = ComputeServoVelocity(
        y=scene.y,
        y_desired=scene.y_d,
        ydot_desired=scene.ydot_d,
        J_S=scene.model.PoseShapeJacobian(scene.y, scene.X_WE),
        gains=_GAINS,
        limits=limits,
    )
    np.testing.assert_allclose(V, expected.V_WE, rtol=1e-9)


def test_periodic_update_in_simulator():
    scene = _Scene()
    dut = _MakeDut(scene, period=0.1, stale_timeout=10.0)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, scene)
    simulator.AdvanceTo(0.25)
    status = dut.get_controller_status_output_port().Eval(context)
    assert status.time == pytest.approx(0.2)
    assert not status.held
    # Cloned contexts carry the model and can be run independently.
    clone = context.Clone()
    assert dut.GetModel(clone) is not None
    assert isinstance(status, ShapeServoControllerStatus)


def test_constructor_errors():
    scene = _Scene()
    with pytest.raises(
        ShapeServoControllerError,
        match=r"^Pass p_WF \(the clamped end in W\) so the arc model can be "
        r"initialised, or a fixed model=\.$",
    ):
        ShapeServoController(_CONFIG)
    with pytest.raises(ShapeServoControllerError, match="finite 3-vector"):
        ShapeServoController(_CONFIG, p_WF=[np.nan, 0.0, 0.0])
    with pytest.raises(ShapeServoControllerError, match="finite 3-vector"):
        ShapeServoController(_CONFIG, p_WF=scene.p_WF.reshape(3, 1))
    with pytest.raises(ShapeServoControllerError, match="differs"):
        ShapeServoController(_CONFIG, p_WF=scene.p_WF + 0.1, model=scene.model)
    with pytest.raises(
        ShapeServoControllerError, match="ArcShapeModel, got str"
    ):
        ShapeServoController(_CONFIG, model="arc")
    with pytest.raises(
        ShapeServoControllerError, match="ControllerConfig, got dict"
    ):
        ShapeServoController({"period": 0.1}, p_WF=scene.p_WF)
    for field, value in (
        ("period", 0.0),
        ("stale_timeout", -1.0),
        ("parametrization", "xyz"),
        ("coupling", "half"),
        ("damping", -1.0),
        ("gains", [1.0] * 6),
    ):
        with pytest.raises(ControllerConfigError, match=field):
            _MakeDut(scene, **{field: value})


def test_hold_status_reports_time_and_errors():
    scene = _Scene()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    context.SetTime(0.3)
    _FixInputs(dut, context, scene, valid=False)
    _, status = _Step(dut, context)
    assert status.held and status.time == 0.3
    assert status.radius_error == pytest.approx(abs(scene.y[0] - scene.y_d[0]))
    assert status.center_error == pytest.approx(
        np.linalg.norm(scene.y[1:4] - scene.y_d[1:4])
    )
    assert status.shape_error_norm == pytest.approx(
        np.linalg.norm(scene.y - scene.y_d)
    )
    # An unusable feature leaves the errors NaN rather than wrong.
    _FixInputs(dut, context, scene, y=np.full(7, np.nan))
    _, status = _Step(dut, context)
    assert math.isnan(status.shape_error_norm)
    assert math.isnan(status.center_error)


@pytest.mark.parametrize("name", ["y_d", "ydot_d"])
def test_non_finite_input_is_reported_before_a_jacobian_failure(name):
    # At the Z-Y-Z singularity the Jacobian fails; a NaN target must still
    # be reported as what it is (and no Jacobian be attempted for it).
    scene = _Scene()
    dut = _MakeDut(scene, parametrization="zyz", model=scene.model)
    context = dut.CreateDefaultContext()
    X = RigidTransform(RotationMatrix(), scene.X_WE.translation())
    _FixInputs(dut, context, scene, X_WE=X, **{name: np.full(7, np.nan)})
    V, status = _Step(dut, context)
    assert status.reason == "non_finite_input"
    np.testing.assert_array_equal(V, 0.0)


def test_loop_defaults_are_controller_config_defaults():
    # ControllerConfig() is the only source of the loop's defaults: 50 Hz,
    # no projection, damping 1e-3, K = 2, 0.05 m/s and 0.5 rad/s, 0.2 s.
    scene = _Scene()
    config = ControllerConfig()
    dut = ShapeServoController(config, model=scene.model)
    assert dut.period == 0.02
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, status = _Step(dut, context)
    expected = ComputeServoVelocity(
        y=scene.y,
        y_desired=scene.y_d,
        ydot_desired=scene.ydot_d,
        J_S=scene.model.PoseShapeJacobian(scene.y, scene.X_WE, damping=1e-3),
        gains=ServoGains.Uniform(2.0),
        limits=ServoLimits(max_linear_speed=0.05, max_angular_speed=0.5),
    )
    assert status.reason == "ok"
    np.testing.assert_allclose(V, expected.V_WE, rtol=1e-9, atol=1e-15)
    assert status.saturated == expected.saturated
    # The 0.2 s staleness timeout: 0.25 s is stale, 0.1875 s fresh.
    context.SetTime(10.0)
    _FixInputs(dut, context, scene, last_valid_time=9.75)
    _, status = _Step(dut, context)
    assert status.reason == "stale_estimate"
    _FixInputs(dut, context, scene, last_valid_time=9.8125)
    _, status = _Step(dut, context)  # 10 - 9.8125 = 0.1875 < 0.2.
    assert not status.held


def test_config_is_copied_at_construction():
    scene = _Scene()
    config = dc.replace(_CONFIG, gains=list(_CONFIG.gains))
    dut = _MakeDut(scene)
    changed = ShapeServoController(config, p_WF=scene.p_WF)
    config.gains[0] = 100.0
    config.stale_timeout = 1e-6
    config.project_admissible = False
    results = []
    for system in (dut, changed):
        context = system.CreateDefaultContext()
        _FixInputs(system, context, scene)
        results.append(_Step(system, context))
    np.testing.assert_array_equal(results[1][0], results[0][0])
    assert results[1][1] == results[0][1]


def _TwoScenes():
    a = _Scene(sweep=2.0, s=1, seed=3)
    b = _Scene(sweep=2.5, s=-1, seed=4)
    return a, b


def test_two_contexts_of_one_system_are_independent():
    # One system, two contexts stepped alternately, must give exactly what
    # two separate systems give: no memory may live on the system.
    scenes = _TwoScenes()
    dut = _MakeDut(scenes[0])  # Same p_WF for both scenes.
    contexts = [dut.CreateDefaultContext() for _ in scenes]
    references = [_MakeDut(scenes[0]) for _ in scenes]
    reference_contexts = [r.CreateDefaultContext() for r in references]
    for k in range(3):
        for i, scene in enumerate(scenes):
            for system, context in (
                (dut, contexts[i]),
                (references[i], reference_contexts[i]),
            ):
                context.SetTime(0.1 * k)
                _FixInputs(system, context, scene, last_valid_time=0.1 * k)
            V, status = _Step(dut, contexts[i])
            V_ref, status_ref = _Step(references[i], reference_contexts[i])
            np.testing.assert_array_equal(V, V_ref)
            assert status == status_ref and not status.held
    assert dut.GetModel(contexts[0]).direction() == 1
    assert dut.GetModel(contexts[1]).direction() == -1


def test_cloned_context_after_a_step_is_independent():
    scene, other = _TwoScenes()
    dut = _MakeDut(scene)
    context = dut.CreateDefaultContext()
    _FixInputs(dut, context, scene)
    V, status = _Step(dut, context)
    clone = context.Clone()
    np.testing.assert_array_equal(
        dut.get_V_WE_commanded_output_port().Eval(clone), V
    )
    assert dut.get_controller_status_output_port().Eval(clone) == status
    # Stepping the clone on other inputs leaves the original untouched.
    _FixInputs(dut, clone, other, valid=False)
    _Step(dut, clone)
    np.testing.assert_array_equal(
        dut.get_V_WE_commanded_output_port().Eval(context), V
    )
    assert dut.GetStatus(context) == status
    assert dut.GetStatus(clone).reason == "invalid_estimate"
    # And the same step on both gives the same result.
    twin = context.Clone()
    V1, status1 = _Step(dut, context)
    V2, status2 = _Step(dut, twin)
    np.testing.assert_array_equal(V1, V2)
    assert status1 == status2


def test_check_estimate_inputs_reasons_and_messages():
    # The shared hold checks called directly: the invalid estimate's
    # message is the caller's (the centreline controller passes its
    # estimator's), the other reasons have their own or none.
    scene = _Scene()
    vectors = (scene.y, scene.y_d)
    with pytest.raises(HoldError) as hold:
        CheckEstimateInputs(
            _Status(valid=False),
            0.0,
            stale_timeout=0.5,
            vectors=vectors,
            X_WE=scene.X_WE,
            invalid_message="only 3 points",
        )
    assert hold.value.reason == "invalid_estimate"
    assert hold.value.message == "only 3 points"
    with pytest.raises(HoldError) as hold:
        CheckEstimateInputs(
            _Status(valid=False),
            0.0,
            stale_timeout=0.5,
            vectors=vectors,
            X_WE=scene.X_WE,
        )
    assert hold.value.message == ""
    with pytest.raises(HoldError) as hold:
        CheckEstimateInputs(
            _Status(last_valid_time=0.25),
            1.0,
            stale_timeout=0.5,
            vectors=vectors,
            X_WE=scene.X_WE,
        )
    assert hold.value.reason == "stale_estimate"
    assert hold.value.message == (
        "last valid estimate is 0.750 s old (timeout 0.5 s)"
    )
    with pytest.raises(HoldError) as hold:
        CheckEstimateInputs(
            _Status(),
            0.0,
            stale_timeout=0.5,
            vectors=(scene.y, np.r_[scene.y_d[:6], np.nan]),
            X_WE=scene.X_WE,
        )
    assert hold.value.reason == "non_finite_input"
    assert hold.value.message == ""
    # Fresh and finite: no hold.
    CheckEstimateInputs(
        _Status(last_valid_time=0.5),
        1.0,
        stale_timeout=0.5,
        vectors=vectors,
        X_WE=scene.X_WE,
    )


def test_clamped_end_may_be_an_object_array():
    # p_WF is converted to floats before it is checked: an object array of
    # floats (what numpy makes of mixed Python inputs) gives the same
    # controller as the float array.
    scene = _Scene()
    results = []
    for p_WF in (scene.p_WF, np.array(list(scene.p_WF), dtype=object)):
        dut = ShapeServoController(_CONFIG, p_WF=p_WF)
        context = dut.CreateDefaultContext()
        _FixInputs(dut, context, scene)
        results.append(_Step(dut, context))
        np.testing.assert_array_equal(dut.GetModel(context).p_WF(), scene.p_WF)
    assert not results[0][1].held
    np.testing.assert_array_equal(results[1][0], results[0][0])
    assert results[1][1] == results[0][1]
