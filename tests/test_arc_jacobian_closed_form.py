"""The arc model's closed-form Jacobians against the autodiff reference.

docs/design.md 2.3: ArcImplicitJacobians (J1 = dh/dy, J2 = dh/dx) and
SignedSweptAngleGradient are the default derivatives of ArcShapeModel's
"full" coupling; EvalWithGradients on ArcShapeModel.h stays the reference.
"""

import math
import warnings

import numpy as np
import pytest
from arc_states import FeedArcController, RandomArcModel
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.autodiffutils import InitializeAutoDiff
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    RADIUS,
)
from drake_shapeservo.control import controller as controller_module
from drake_shapeservo.control.jacobian import arc_model
from drake_shapeservo.control.jacobian.arc_model import (
    NUM_ARC_EQUATIONS,
    ArcImplicitJacobians,
)
from drake_shapeservo.control.jacobian.branch import (
    SignedSweptAngle,
    SignedSweptAngleGradient,
)
from drake_shapeservo.control.jacobian.implicit import (
    EulerSingularityError,
    EulerSingularityWarning,
    EvalWithGradients,
    ImplicitModelError,
    SolvePoseShapeJacobian,
    ZyzColumnsFromAngular,
    ZyzFromRotationMatrix,
)
from drake_shapeservo.scenario.controller import ControllerConfig

_RTOL = 1e-10


def _Arc(seed, sweep, s):
    """A feasible shape y, its model and pose (arc_states.RandomArcModel,
    as test_arc_model builds them)."""
    model, y, rng = RandomArcModel(seed, sweep, s)
    return model, y, model.PoseFromShape(y), rng


def _Perturbed(y, X_WE, rng, size):
    """(y, X_WE) moved off the manifold h = 0, as a measured sample is: y
    by size (relative, normal not renormalised), X_WE by size rad and
    size * r m."""
    r = y[RADIUS]
    y = y + size * np.abs(y).max() * rng.normal(size=y.size)
    y[RADIUS] = max(y[RADIUS], 0.5 * r)
    w = size * rng.normal(size=3)
    R = RotationMatrix(AngleAxis(np.linalg.norm(w), w / np.linalg.norm(w)))
    p = X_WE.translation() + size * r * rng.normal(size=3)
    return y, RigidTransform(R @ X_WE.rotation(), p)


def _AssertClose(actual, reference):
    """Equal to _RTOL relative to the reference's largest entry."""
    scale = np.abs(reference).max()
    np.testing.assert_allclose(actual, reference, rtol=0, atol=_RTOL * scale)


def _CheckAgainstAutodiff(model, y, X_WE, parametrization):
    J1_ad, J2_ad = model.CalcJacobians(
        y, X_WE, parametrization=parametrization, derivatives="autodiff"
    )
    J1, J2 = model.CalcJacobians(y, X_WE, parametrization=parametrization)
    assert J1.shape == (NUM_ARC_EQUATIONS, NUM_ARC_FEATURES)
    assert J2.shape == (NUM_ARC_EQUATIONS, 6)
    _AssertClose(J1, J1_ad)
    _AssertClose(J2, J2_ad)
    for damping in (0.0, 1e-3):
        J_S_ad = model.PoseShapeJacobian(
            y,
            X_WE,
            parametrization=parametrization,
            damping=damping,
            derivatives="autodiff",
        )
        J_S = model.PoseShapeJacobian(
            y, X_WE, parametrization=parametrization, damping=damping
        )
        _AssertClose(J_S, J_S_ad)


_sweeps = st.floats(0.1, 2 * np.pi - 0.1)
_dirs = st.sampled_from([1, -1])
_HALF = math.pi


@given(
    seed=st.integers(0, 2**31),
    sweep=_sweeps,
    s=_dirs,
    off=st.sampled_from([0.0, 1e-3, 0.05]),
)
@example(seed=0, sweep=_HALF, s=1, off=0.0)
@example(seed=1, sweep=_HALF, s=-1, off=0.0)
@example(seed=2, sweep=_HALF - 1e-7, s=1, off=0.0)
@example(seed=3, sweep=_HALF + 1e-7, s=-1, off=0.0)
@example(seed=4, sweep=_HALF - 1e-3, s=-1, off=1e-3)
@example(seed=5, sweep=_HALF + 1e-3, s=1, off=1e-3)
@settings(max_examples=200, deadline=None)
def test_closed_form_equals_autodiff(seed, sweep, s, off):
    """J1, J2 and J_S (undamped and damped) of the default path equal the
    autodiff reference on and off h = 0, both directions, half circles."""
    model, y, X_WE, rng = _Arc(seed, sweep, s)
    if off > 0.0:
        y, X_WE = _Perturbed(y, X_WE, rng, off)
    _CheckAgainstAutodiff(model, y, X_WE, "angular_velocity")


@given(seed=st.integers(0, 2**31), sweep=_sweeps, s=_dirs)
@example(seed=0, sweep=_HALF, s=1)
@example(seed=1, sweep=_HALF, s=-1)
@settings(max_examples=100, deadline=None)
def test_closed_form_equals_autodiff_zyz(seed, sweep, s):
    """The Z-Y-Z columns (angular columns times E(x)) equal autodiff's."""
    model, y, X_WE, rng = _Arc(seed, sweep, s)
    y, X_WE = _Perturbed(y, X_WE, rng, 1e-3)
    x = ZyzFromRotationMatrix(X_WE.rotation())
    if np.sin(x[1]) < 0.05:
        return  # Near the singularity: see the singular test below.
    _CheckAgainstAutodiff(model, y, X_WE, "zyz")


def test_closed_form_keeps_the_zyz_singularity_checks():
    model, y, X_WE, _ = _Arc(7, 2.0, 1)
    p = X_WE.translation()
    down = RigidTransform(RotationMatrix.MakeXRotation(np.pi), p)
    with pytest.raises(EulerSingularityError):
        model.CalcJacobians(y, down, parametrization="zyz")
    with pytest.raises(EulerSingularityError):
        model.PoseShapeJacobian(y, down, parametrization="zyz")
    near = RigidTransform(RotationMatrix.MakeXRotation(np.pi - 0.01), p)
    with pytest.warns(EulerSingularityWarning):
        model.PoseShapeJacobian(y, near, parametrization="zyz")
    J2 = np.arange(54.0).reshape(9, 6)
    with pytest.raises(EulerSingularityError):
        ZyzColumnsFromAngular(J2, down.rotation())


def test_closed_form_is_a_pure_function_of_its_arguments():
    """ArcImplicitJacobians with the model's data equals the method; the
    model's R_BE, not the identity, enters the orientation columns."""
    model, y, X_WE, rng = _Arc(21, 2.5, -1)
    y, X_WE = _Perturbed(y, X_WE, rng, 0.01)
    kwargs = dict(
        p_WF=model.p_WF(),
        arc_length=model.arc_length(),
        direction=model.direction(),
    )
    R_WE, p_WE = X_WE.rotation().matrix(), X_WE.translation()
    J1, J2 = ArcImplicitJacobians(
        y, R_WE, p_WE, R_BE=model.R_BE().matrix(), **kwargs
    )
    J1_m, J2_m = model.CalcJacobians(y, X_WE)
    np.testing.assert_array_equal(J1, J1_m)
    np.testing.assert_array_equal(J2, J2_m)
    _, J2_I = ArcImplicitJacobians(y, R_WE, p_WE, R_BE=np.eye(3), **kwargs)
    assert not np.allclose(J2_I[:6, :3], J2[:6, :3], atol=1e-3)
    # The orientation columns of h_P are zero, as h_P has no R_WE.
    np.testing.assert_array_equal(J2[6:, :3], 0.0)


@given(seed=st.integers(0, 2**31), sweep=st.floats(0.05, 2 * np.pi - 0.05))
@example(seed=0, sweep=_HALF)
@example(seed=1, sweep=_HALF - 1e-9)
@settings(max_examples=100, deadline=None)
def test_signed_angle_gradient_equals_autodiff(seed, sweep):
    """dtheta/dy, dtheta/dp_G in closed form vs autodiff, with a non-unit
    normal and G off the circle."""
    model, y, X_WE, rng = _Arc(seed, sweep, 1)
    y = y.copy()
    y[NORMAL] *= rng.uniform(0.5, 2.0)
    p_G = X_WE.translation() + 0.01 * rng.normal(size=3)
    p_F = model.p_WF()
    v = InitializeAutoDiff(np.concatenate([y, p_G])).reshape(-1)
    m = NUM_ARC_FEATURES
    reference = SignedSweptAngle(v[:m], v[m:], p_WF=p_F).derivatives()
    grad_y, grad_G = SignedSweptAngleGradient(y, p_G, p_WF=p_F)
    assert grad_y.shape == (NUM_ARC_FEATURES,) and grad_G.shape == (3,)
    _AssertClose(np.concatenate([grad_y, grad_G]), reference)


class _Counting:
    """Wraps a function and counts its calls."""

    def __init__(self, function):
        self.function = function
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.function(*args, **kwargs)


@pytest.fixture
def counted(monkeypatch):
    """(the autodiff entry point, the closed form), counted, as
    arc_model sees them."""
    autodiff = _Counting(EvalWithGradients)
    closed = _Counting(ArcImplicitJacobians)
    monkeypatch.setattr(arc_model, "EvalWithGradients", autodiff)
    monkeypatch.setattr(arc_model, "ArcImplicitJacobians", closed)
    return autodiff, closed


def test_default_path_runs_the_closed_form(counted):
    """The default J_S comes from ArcImplicitJacobians, never autodiff;
    the reference and the paper coupling still run autodiff."""
    autodiff, closed = counted
    model, y, X_WE, _ = _Arc(5, 2.0, -1)
    model.PoseShapeJacobian(y, X_WE)
    model.PoseShapeJacobian(y, X_WE, damping=1e-3)
    model.CalcJacobians(y, X_WE)
    assert (autodiff.calls, closed.calls) == (0, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EulerSingularityWarning)
        model.PoseShapeJacobian(y, X_WE, parametrization="zyz")
    assert (autodiff.calls, closed.calls) == (0, 4)
    model.PoseShapeJacobian(y, X_WE, derivatives="autodiff")
    assert (autodiff.calls, closed.calls) == (1, 4)
    model.PoseShapeJacobian(y, X_WE, coupling="paper")
    assert (autodiff.calls, closed.calls) == (3, 4)


def test_default_controller_update_runs_the_closed_form(counted):
    """The closed loop's controller, at its default config, does not fall
    back to autodiff."""
    autodiff, closed = counted
    model, y, X_WE, _ = _Arc(6, 2.0, 1)
    dut = controller_module.ShapeServoController(
        ControllerConfig(), model=model
    )
    context = dut.CreateDefaultContext()
    FeedArcController(dut, context, y=y, y_d=y + 1e-3, X_WE=X_WE)
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    status = state.get_abstract_state(0).get_value().status
    assert status.reason == "ok"
    assert (autodiff.calls, closed.calls) == (0, 1)


def test_unknown_derivatives_are_refused():
    model, y, X_WE, _ = _Arc(8, 2.0, 1)
    for call in (model.CalcJacobians, model.PoseShapeJacobian):
        with pytest.raises(ImplicitModelError, match="closed_form"):
            call(y, X_WE, derivatives="finite_differences")


def test_closed_form_solves_to_the_same_pose_shape_jacobian():
    """PoseShapeJacobian is SolvePoseShapeJacobian of CalcJacobians."""
    model, y, X_WE, rng = _Arc(9, 1.0, 1)
    y, X_WE = _Perturbed(y, X_WE, rng, 0.01)
    J1, J2 = model.CalcJacobians(y, X_WE)
    np.testing.assert_array_equal(
        model.PoseShapeJacobian(y, X_WE, damping=1e-3),
        SolvePoseShapeJacobian(J1, J2, damping=1e-3),
    )


def test_signed_angle_gradient_is_nan_where_theta_is_undefined():
    """G at the centre: atan2(0, 0) has no derivative; NaN, silently, as
    autodiff gives, rather than a ZeroDivisionError or a warning."""
    model, y, _, _ = _Arc(10, 2.0, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grad_y, grad_G = SignedSweptAngleGradient(
            y, y[CENTER], p_WF=model.p_WF()
        )
    assert np.isnan(grad_y).all() and np.isnan(grad_G).all()
