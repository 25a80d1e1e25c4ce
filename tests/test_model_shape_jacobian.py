"""Tests of control.centreline.model_jacobian.ModelShapeJacobian (ports,
the first solve, tracking, the fallback and failures)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from drake_shapeservo.control.centreline.model_jacobian import (
    METHOD_SOLVED,
    METHOD_TRACKED,
    ModelJacobianStatus,
    ModelShapeJacobian,
    ModelShapeJacobianError,
)
from drake_shapeservo.mechanics.rod_statics import SolveRodEquilibrium
from drake_shapeservo.mechanics.shape_jacobian import CalcRodShapeJacobian
from drake_shapeservo.scenario.rod import RodConfig

# paper_bend's U: F at the clamp pointing down, G above at the other end.
ROD = RodConfig(length=0.5, radius=0.01, youngs_modulus=1e8, num_segments=12)
X_WF = RigidTransform(RollPitchYaw(0.0, np.pi, 0.0), [-0.368, 0.30, 0.0])
X_WG = RigidTransform(RotationMatrix(), [-0.05, 0.30, 0.0])
M = 6


def _Dut(**kwargs):
    args = dict(rod=ROD, X_WF=X_WF, gravity=True, num_points=M, period=0.1)
    args.update(kwargs)
    return ModelShapeJacobian(**args)


def _Update(dut, context, X_WG, t):
    context.SetTime(t)
    dut.get_X_WG_measured_input_port().FixValue(context, X_WG)
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    J = np.array(dut.get_shape_jacobian_output_port().Eval(context))
    points = np.array(dut.get_model_centreline_output_port().Eval(context))
    status = dut.get_jacobian_status_output_port().Eval(context)
    return J.reshape(3 * M, 6), points, status


def _Expected(X_WG):
    solution = SolveRodEquilibrium(ROD, X_WF, X_WG)
    return CalcRodShapeJacobian(ROD, X_WF, solution, num_points=M)


def test_ports():
    dut = _Dut()
    assert dut.num_input_ports() == 1
    assert dut.get_X_WG_measured_input_port().get_name() == "X_WG_measured"
    assert dut.get_shape_jacobian_output_port().size() == 18 * M
    assert dut.get_model_centreline_output_port().size() == 3 * M
    assert not dut.HasAnyDirectFeedthrough()
    context = dut.CreateDefaultContext()
    assert np.all(np.isnan(dut.get_shape_jacobian_output_port().Eval(context)))
    status = dut.get_jacobian_status_output_port().Eval(context)
    assert isinstance(status, ModelJacobianStatus) and not status.valid


def test_first_update_solves_then_tracks_the_measured_grasp():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    J, points, status = _Update(dut, context, X_WG, 0.0)
    expected = _Expected(X_WG)
    assert status.valid and status.method == METHOD_SOLVED
    np.testing.assert_allclose(J, expected.J, atol=1e-6)
    np.testing.assert_allclose(points, expected.p_WP.reshape(-1), atol=1e-7)
    # Row-major layout: G is the last point, its rows are [0 I].
    np.testing.assert_allclose(
        J[-3:], np.hstack([np.zeros((3, 3)), np.eye(3)]), atol=1e-9
    )
    # A small grasp motion is tracked by Newton steps, to the same rest
    # shape a fresh solve finds.
    moved = RigidTransform(
        RotationMatrix.MakeXRotation(0.02), [-0.047, 0.302, -0.003]
    )
    J, points, status = _Update(dut, context, moved, 0.1)
    expected = _Expected(moved)
    assert status.valid and status.method == METHOD_TRACKED
    assert status.last_valid_time == 0.1
    np.testing.assert_allclose(J, expected.J, atol=1e-5)
    np.testing.assert_allclose(points, expected.p_WP.reshape(-1), atol=1e-6)
    np.testing.assert_allclose(
        dut.GetRestShape(context).X_WG.GetAsMatrix4(),
        moved.GetAsMatrix4(),
        atol=1e-9,
    )


def test_a_far_jump_falls_back_to_a_full_solve():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    _Update(dut, context, X_WG, 0.0)
    # Too far for 8 Newton steps from the U.
    far = RigidTransform(
        RotationMatrix.MakeYRotation(-1.2), [-0.2, 0.36, -0.25]
    )
    J, _, status = _Update(dut, context, far, 0.1)
    assert status.valid and status.method == METHOD_SOLVED
    assert "tracking failed" in status.message
    np.testing.assert_allclose(J, _Expected(far).J, atol=1e-5)


def test_unreachable_grasp_keeps_the_last_jacobian():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    J0, points0, _ = _Update(dut, context, X_WG, 0.0)
    away = RigidTransform(RotationMatrix(), [0.3, 0.3, 0.0])  # beyond L
    J, points, status = _Update(dut, context, away, 0.1)
    assert not status.valid and status.message
    assert status.last_valid_time == 0.0 and status.time == 0.1
    np.testing.assert_array_equal(J, J0)
    np.testing.assert_array_equal(points, points0)
    # And recovers from the kept rest shape.
    _, _, status = _Update(dut, context, X_WG, 0.2)
    assert status.valid and status.method == METHOD_TRACKED


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(rod=None), "rod"),
        (dict(X_WF=np.eye(4)), "X_WF"),
        (dict(num_points=0), "num_points"),
        (dict(period=-1.0), "period"),
        (dict(offset=0.1), "offset"),
    ],
)
def test_bad_arguments_are_refused(change, match):
    with pytest.raises(ModelShapeJacobianError, match=match):
        _Dut(**change)


def test_argument_boundaries_and_messages():
    # One point, offset 0 and an offset just below the period are valid.
    assert _Dut(num_points=1).num_points == 1
    assert _Dut(offset=0.0).period == 0.1
    _Dut(offset=0.0999)
    for change, message in (
        (dict(rod="rod"), r"^rod must be a RodConfig, got str\.$"),
        (
            dict(X_WF=np.eye(4)),
            r"^X_WF must be a RigidTransform, got ndarray\.$",
        ),
        (
            dict(num_points=True),
            r"^num_points must be an integer >= 1, got True\.$",
        ),
        (
            dict(num_points=2.0),
            r"^num_points must be an integer >= 1, got 2\.0\.$",
        ),
        (dict(num_points=0), r"^num_points must be an integer >= 1, got 0\.$"),
        (dict(period=0.0), r"^period must be > 0 \[s\], got 0\.0\.$"),
        (dict(period=np.inf), r"^period must be > 0 \[s\], got inf\.$"),
        (dict(period=np.nan), r"^period must be > 0 \[s\], got nan\.$"),
        (
            dict(offset=-0.01),
            r"^offset must lie in \[0, period\) \[s\], got -0\.01\.$",
        ),
        (dict(offset=np.nan), r"^offset must lie in \[0, period\)"),
        (dict(offset=0.1), r"^offset must lie in \[0, period\)"),
    ):
        with pytest.raises(ModelShapeJacobianError, match=message):
            _Dut(**change)


def test_a_non_finite_grasp_is_refused_and_keeps_the_outputs():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    J0, points0, _ = _Update(dut, context, X_WG, 0.0)
    bad = RigidTransform(RotationMatrix(), [np.nan, 0.3, 0.0])
    J, points, status = _Update(dut, context, bad, 0.1)
    assert status == ModelJacobianStatus(
        valid=False,
        method="none",
        message="the measured grasp is not finite",
        time=0.1,
        last_valid_time=0.0,
    )
    np.testing.assert_array_equal(J, J0)
    np.testing.assert_array_equal(points, points0)


def test_output_names_and_their_values_before_any_update():
    dut = _Dut()
    assert [dut.get_output_port(i).get_name() for i in range(3)] == [
        "shape_jacobian",
        "model_centreline",
        "jacobian_status",
    ]
    assert dut.get_shape_jacobian_output_port().get_name() == "shape_jacobian"
    assert (
        dut.get_model_centreline_output_port().get_name() == "model_centreline"
    )
    assert dut.get_jacobian_status_output_port().get_name() == "jacobian_status"
    context = dut.CreateDefaultContext()
    points = dut.get_model_centreline_output_port().Eval(context)
    assert points.shape == (3 * M,) and np.all(np.isnan(points))
    assert (
        dut.get_jacobian_status_output_port().Eval(context)
        == ModelJacobianStatus()
    )


def test_grasp_input_connects_to_a_rigid_transform_output():
    # In the loop X_WG_measured comes from GripperPoseFromJoints, a
    # RigidTransform output: the input must be declared with that type.
    builder = DiagramBuilder()
    source = builder.AddSystem(
        ConstantValueSource(AbstractValue.Make(RigidTransform(X_WG)))
    )
    dut = builder.AddSystem(_Dut())
    builder.Connect(
        source.get_output_port(), dut.get_X_WG_measured_input_port()
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sub = dut.GetMyContextFromRoot(context)
    assert dut.get_X_WG_measured_input_port().Eval(sub).IsExactlyEqualTo(X_WG)


def test_without_gravity_solves_and_tracks_the_weightless_rod():
    dut = _Dut(gravity=False)
    context = dut.CreateDefaultContext()
    J, points, status = _Update(dut, context, X_WG, 0.0)
    solution = SolveRodEquilibrium(ROD, X_WF, X_WG, gravity=False)
    expected = CalcRodShapeJacobian(
        ROD, X_WF, solution, gravity=False, num_points=M
    )
    # Gravity moves this stiff rod's points by 2e-5 m and its Jacobian's
    # entries by 5e-4: more than 10 times the tolerances below.
    assert np.abs(_Expected(X_WG).p_WP - expected.p_WP).max() > 1e-5
    assert np.abs(_Expected(X_WG).J - expected.J).max() > 1e-4
    assert status == ModelJacobianStatus(
        valid=True,
        method=METHOD_SOLVED,
        message="",
        time=0.0,
        last_valid_time=0.0,
    )
    np.testing.assert_allclose(J, expected.J, atol=1e-6)
    np.testing.assert_allclose(points, expected.p_WP.reshape(-1), atol=1e-7)
    moved = RigidTransform(
        RotationMatrix.MakeXRotation(0.02), [-0.047, 0.302, -0.003]
    )
    J, points, status = _Update(dut, context, moved, 0.1)
    solution = SolveRodEquilibrium(ROD, X_WF, moved, gravity=False)
    expected = CalcRodShapeJacobian(
        ROD, X_WF, solution, gravity=False, num_points=M
    )
    assert status == ModelJacobianStatus(
        valid=True,
        method=METHOD_TRACKED,
        message="",
        time=0.1,
        last_valid_time=0.1,
    )
    np.testing.assert_allclose(J, expected.J, atol=1e-5)
    np.testing.assert_allclose(points, expected.p_WP.reshape(-1), atol=1e-6)
