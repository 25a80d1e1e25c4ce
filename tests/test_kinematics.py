import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.control.kinematics import (
    GripperPoseFromJoints,
    KinematicsConfigurationError,
    NonFiniteJointPositionError,
    ResolveGripperFrame,
)
from drake_shapeservo.robot.ur3 import (
    UR3_HOME_Q,
    MakeUr3ControllerPlant,
    Ur3DhForwardKinematics,
    X_Tool0Grasp,
)

_PLANT = MakeUr3ControllerPlant()


def _ExpectedX_WE(q, X_WBase=None):
    X_WBase = RigidTransform() if X_WBase is None else X_WBase
    return X_WBase @ Ur3DhForwardKinematics(q) @ X_Tool0Grasp()


def _AssertPoseClose(X, X_expected, atol=1e-12):
    np.testing.assert_allclose(
        X.GetAsMatrix4(), X_expected.GetAsMatrix4(), atol=atol
    )


def test_ports():
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    assert dut.num_input_ports() == 1
    assert dut.num_output_ports() == 1
    assert dut.get_input_port(0).get_name() == "ur3.position_measured"
    assert dut.get_input_port(0).size() == 6
    assert dut.get_output_port(0).get_name() == "X_WE"
    assert dut.frame_E().name() == "grasp"
    context = dut.CreateDefaultContext()
    assert context.num_discrete_state_groups() == 0
    assert context.num_abstract_states() == 0


def test_home_pose():
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    context = dut.CreateDefaultContext()
    dut.get_position_measured_input_port().FixValue(context, UR3_HOME_Q)
    X_WE = dut.get_X_WE_output_port().Eval(context)
    _AssertPoseClose(X_WE, _ExpectedX_WE(UR3_HOME_Q))
    # Sanity of the closed form itself: the grasp origin is GRASP_DEPTH along
    # tool0's z, and its z axis is tool0's -z.
    X_BT = Ur3DhForwardKinematics(UR3_HOME_Q)
    R_BT = X_BT.rotation().matrix()
    np.testing.assert_allclose(
        X_WE.translation(), X_BT.translation() + 0.11 * R_BT[:, 2], atol=1e-12
    )
    np.testing.assert_allclose(
        X_WE.rotation().matrix()[:, 2], -R_BT[:, 2], atol=1e-12
    )


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False),
        min_size=6,
        max_size=6,
    )
)
def test_matches_dh_property(q):
    q = np.array(q)
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    context = dut.CreateDefaultContext()
    dut.get_position_measured_input_port().FixValue(context, q)
    _AssertPoseClose(dut.get_X_WE_output_port().Eval(context), _ExpectedX_WE(q))


def test_output_follows_input_changes():
    # Drake caches the output; a new input value must invalidate it.
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    context = dut.CreateDefaultContext()
    port = dut.get_position_measured_input_port()
    for q in (UR3_HOME_Q, UR3_HOME_Q + 0.1, np.zeros(6)):
        port.FixValue(context, q)
        _AssertPoseClose(
            dut.get_X_WE_output_port().Eval(context), _ExpectedX_WE(q)
        )


def test_base_offset_and_other_frame():
    X_WBase = RigidTransform(
        RotationMatrix.MakeZRotation(0.7), [0.1, -0.2, 0.3]
    )
    plant = MakeUr3ControllerPlant(X_WBase=X_WBase)
    dut = GripperPoseFromJoints(controller_plant=plant)
    context = dut.CreateDefaultContext()
    dut.get_position_measured_input_port().FixValue(context, UR3_HOME_Q)
    _AssertPoseClose(
        dut.get_X_WE_output_port().Eval(context),
        _ExpectedX_WE(UR3_HOME_Q, X_WBase),
    )

    dut = GripperPoseFromJoints(controller_plant=_PLANT, frame_E="tool0")
    context = dut.CreateDefaultContext()
    dut.get_position_measured_input_port().FixValue(context, UR3_HOME_Q)
    _AssertPoseClose(
        dut.get_X_WE_output_port().Eval(context),
        Ur3DhForwardKinematics(UR3_HOME_Q),
    )


def test_errors():
    with pytest.raises(KinematicsConfigurationError, match="no frame named"):
        GripperPoseFromJoints(controller_plant=_PLANT, frame_E="nope")
    arm_only = MakeUr3ControllerPlant(with_gripper=False)
    with pytest.raises(KinematicsConfigurationError, match="grasp"):
        ResolveGripperFrame(arm_only)
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    context = dut.CreateDefaultContext()
    q = UR3_HOME_Q.copy()
    q[2] = np.nan
    dut.get_position_measured_input_port().FixValue(context, q)
    with pytest.raises(NonFiniteJointPositionError, match="not finite"):
        dut.get_X_WE_output_port().Eval(context)


def test_plant_context_lives_in_each_context():
    # Two contexts of one system, evaluated alternately, keep their own
    # plant context: a plant context kept on the system would be shared.
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    q = [UR3_HOME_Q, UR3_HOME_Q + 0.2]
    contexts = [dut.CreateDefaultContext() for _ in q]
    for _ in range(2):
        for context, q_i in zip(contexts, q, strict=True):
            dut.get_position_measured_input_port().FixValue(context, q_i)
            _AssertPoseClose(
                dut.get_X_WE_output_port().Eval(context), _ExpectedX_WE(q_i)
            )
    for context, q_i in zip(contexts, q, strict=True):
        np.testing.assert_array_equal(
            _PLANT.GetPositions(dut.EvalPlantContext(context)), q_i
        )
    assert dut.EvalPlantContext(contexts[0]) is not dut.EvalPlantContext(
        contexts[1]
    )


def test_cloned_context_has_its_own_plant_context():
    dut = GripperPoseFromJoints(controller_plant=_PLANT)
    context = dut.CreateDefaultContext()
    dut.get_position_measured_input_port().FixValue(context, UR3_HOME_Q)
    X = dut.get_X_WE_output_port().Eval(context)
    clone = context.Clone()
    _AssertPoseClose(dut.get_X_WE_output_port().Eval(clone), X)
    q = UR3_HOME_Q - 0.3
    dut.get_position_measured_input_port().FixValue(clone, q)
    _AssertPoseClose(dut.get_X_WE_output_port().Eval(clone), _ExpectedX_WE(q))
    np.testing.assert_array_equal(
        _PLANT.GetPositions(dut.EvalPlantContext(context)), UR3_HOME_Q
    )
    _AssertPoseClose(dut.get_X_WE_output_port().Eval(context), X)
