"""The arc controller's grasp offset re-measured every update
(controller.track_grasp_offset, ArcShapeModel.WithGraspOffsetAt;
docs/design.md 2.4, "The grasp offset")."""

import numpy as np
from arc_states import FeedArcController
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.control.controller import ShapeServoController
from drake_shapeservo.control.jacobian import ArcShapeModel
from drake_shapeservo.control.law import (
    ComputeServoVelocity,
    ServoGains,
    ServoLimits,
)
from drake_shapeservo.scenario.controller import ControllerConfig

_AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
_R_BE = RotationMatrix(AngleAxis(0.7, _AXIS))


def _Model():
    """An arc from F about n, swept 2 rad, with a generic grasp offset."""
    r, p_C = 0.2, np.array([0.3, -0.2, 0.3])
    n = np.array([0.2, -0.3, 0.9]) / np.linalg.norm([0.2, -0.3, 0.9])
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    model = ArcShapeModel(
        p_WF=p_C + r * u, arc_length=2.0 * r, direction=1, R_BE=_R_BE
    )
    y = np.concatenate([[r], p_C, n])
    return model, y


def _Turned(X_WE: RigidTransform, angle: float) -> RigidTransform:
    """X_WE turned by angle about a fixed axis through G (the rod's end
    frame no longer where the start's offset puts it)."""
    R = RotationMatrix(AngleAxis(angle, np.array([0.6, 0.0, 0.8])))
    return RigidTransform(R @ X_WE.rotation(), X_WE.translation())


def test_the_offset_is_re_measured_and_nothing_else_changes():
    model, y = _Model()
    X_WE = model.PoseFromShape(y)
    # At a state the model holds, the offset is the model's own.
    same = model.WithGraspOffsetAt(y, X_WE)
    np.testing.assert_allclose(same.R_BE().matrix(), _R_BE.matrix(), atol=1e-12)
    # Turned 25 deg: the start's offset leaves h_O far from zero, the
    # re-measured one satisfies it; h_P, L, s and F are the model's.
    X_turned = _Turned(X_WE, np.radians(25.0))
    R, p = X_turned.rotation().matrix(), X_turned.translation()
    assert np.linalg.norm(model.h_orientation(y, R, p)) > 0.3
    tracked = model.WithGraspOffsetAt(y, X_turned)
    np.testing.assert_allclose(
        tracked.h_orientation(y, R, p), np.zeros(6), atol=1e-12
    )
    np.testing.assert_array_equal(
        tracked.h_position(y, R, p), model.h_position(y, R, p)
    )
    assert tracked.arc_length() == model.arc_length()
    assert tracked.direction() == model.direction()
    np.testing.assert_array_equal(tracked.p_WF(), model.p_WF())
    # The model itself is not changed (it lives in the controller's state).
    np.testing.assert_array_equal(model.R_BE().matrix(), _R_BE.matrix())


def _Command(model, y, X_WE, **config_fields):
    config = ControllerConfig(
        damping=0.0, stale_timeout=0.5, period=0.1, **config_fields
    )
    dut = ShapeServoController(config, model=model)
    context = dut.CreateDefaultContext()
    y_d = y + 0.01 * np.arange(1, NUM_ARC_FEATURES + 1) / NUM_ARC_FEATURES
    FeedArcController(dut, context, y=y, y_d=y_d, X_WE=X_WE)
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetDiscreteState(0, state.get_discrete_state().value(0))
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    V = dut.get_V_WE_commanded_output_port().Eval(context).copy()
    expected = {
        key: ComputeServoVelocity(
            y=y,
            y_desired=y_d,
            ydot_desired=np.zeros(NUM_ARC_FEATURES),
            J_S=m.PoseShapeJacobian(y, X_WE),
            gains=ServoGains.FromConfig(config),
            limits=ServoLimits.FromConfig(config),
        ).V_WE
        for key, m in (
            ("start", model),
            ("tracked", model.WithGraspOffsetAt(y, X_WE)),
        )
    }
    return V, expected


def test_the_controller_linearises_at_the_measured_offset_when_asked():
    model, y = _Model()
    X_WE = _Turned(model.PoseFromShape(y), np.radians(25.0))
    V, expected = _Command(model, y, X_WE, track_grasp_offset=True)
    np.testing.assert_allclose(V, expected["tracked"], rtol=1e-9, atol=1e-14)
    # Not the start's offset: the two commands differ.
    gap = np.linalg.norm(expected["tracked"] - expected["start"])
    assert gap > 0.05 * np.linalg.norm(expected["start"])
    # By default the start's offset is kept (the paper's rigid grasp).
    assert not ControllerConfig().track_grasp_offset
    V, expected = _Command(model, y, X_WE)
    np.testing.assert_allclose(V, expected["start"], rtol=1e-9, atol=1e-14)
