"""Tests for drake_shapeservo.robot.ik: joint angles for a grasp pose."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ik import (
    IK_ORIENTATION_TOLERANCE,
    IK_POSITION_TOLERANCE,
    Ur3GraspIk,
    Ur3IkError,
)
from drake_shapeservo.robot.ur3 import (
    UR3_GRASP_REACH,
    UR3_HOME_Q,
    UR3_JOINT_POSITION_LIMITS,
    UR3_SHOULDER_POSITION,
    Ur3ConfigurationError,
    Ur3DhForwardKinematics,
    X_Tool0Grasp,
)

# paper_bend's start and taught joints (models/scenarios.yaml): elbow up.
_Q_START = np.array([2.11409, -2.45355, -1.25603, -4.14431, -1.57112, 3.685])
_Q_TAUGHT = np.array([1.72035, -2.26661, -1.56292, -3.93864, -2.08796, 3.31385])

# The farthest the grasp frame's origin gets from the shoulder: the flange's
# 0.589 m with the wrist folded outwards (robot/ur3.py) plus the gripper.
_MAX_GRASP_DISTANCE = 0.589 + 0.11

_IK = Ur3GraspIk()


def _X_WG_ByDh(q, X_WBase=None) -> RigidTransform:
    # Independent of the plant that the IK uses: the DH product.
    X_WBase = RigidTransform() if X_WBase is None else X_WBase
    return X_WBase @ Ur3DhForwardKinematics(q) @ X_Tool0Grasp()


def _PoseErrors(X_a: RigidTransform, X_b: RigidTransform):
    """(position error m, orientation error rad) between two poses."""
    angle = (
        RotationMatrix(X_a.rotation().inverse() @ X_b.rotation())
        .ToAngleAxis()
        .angle()
    )
    return np.linalg.norm(X_a.translation() - X_b.translation()), abs(angle)


def _AssertAttains(q, X_WG, X_WBase=None):
    position, orientation = _PoseErrors(_X_WG_ByDh(q, X_WBase), X_WG)
    # The task asks for 0.1 mm and 0.01 deg; the IK's own tolerances are
    # tighter (slack for DH versus plant rounding).
    assert position <= min(1e-4, 1.01 * IK_POSITION_TOLERANCE)
    assert orientation <= min(np.deg2rad(0.01), 1.01 * IK_ORIENTATION_TOLERANCE)


def test_forward_kinematics_matches_the_dh_product():
    for q in (UR3_HOME_Q, _Q_START, _Q_TAUGHT):
        position, orientation = _PoseErrors(_IK.CalcX_WG(q), _X_WG_ByDh(q))
        assert position < 1e-12 and orientation < 1e-12


@pytest.mark.parametrize("q", [_Q_START, _Q_TAUGHT, UR3_HOME_Q])
def test_solve_attains_a_reachable_pose(q):
    X_WG = _X_WG_ByDh(q)
    q_solved = _IK.Solve(X_WG, q_seed=q + 0.05)
    _AssertAttains(q_solved, X_WG)
    # The solution near the seed is the configuration the pose came from.
    np.testing.assert_allclose(q_solved, q, atol=1e-6)


def _ElbowFlippedSeed(q):
    # A rough guess at the other elbow: the elbow angle negated, the upper
    # arm turned by it, and wrist 1 making up the sum of the three.
    seed = np.array(q, dtype=float)
    seed[2] = -q[2]
    seed[1] = q[1] + q[2]
    seed[3] = q[3] + q[2]
    return seed


def test_solution_is_the_one_nearest_its_seed():
    X_WG = _X_WG_ByDh(_Q_START)
    seed_a = _Q_START + 0.1
    seed_b = _ElbowFlippedSeed(_Q_START)
    q_a = _IK.Solve(X_WG, q_seed=seed_a)
    q_b = _IK.Solve(X_WG, q_seed=seed_b)
    _AssertAttains(q_a, X_WG)
    _AssertAttains(q_b, X_WG)
    # Two elbow configurations for the same pose.
    assert np.sign(q_a[2]) != np.sign(q_b[2])
    assert abs(abs(q_a[2]) - abs(q_b[2])) < 1e-6
    # Each is the one near its own seed.
    assert np.linalg.norm(q_a - seed_a) < np.linalg.norm(q_b - seed_a)
    assert np.linalg.norm(q_b - seed_b) < np.linalg.norm(q_a - seed_b)
    assert np.linalg.norm(q_b - seed_b) < 0.3


def test_solution_respects_joint_limits():
    # The elbow limited to >= 0 forbids the seed's own elbow (-1.256 rad):
    # the IK must find the other elbow, even from that seed.
    q_lower = np.array(UR3_JOINT_POSITION_LIMITS[0])
    q_lower[2] = 0.0
    dut = Ur3GraspIk(q_lower=q_lower)
    X_WG = _X_WG_ByDh(_Q_START)
    q = dut.Solve(X_WG, q_seed=_Q_START)
    _AssertAttains(q, X_WG)
    assert q[2] >= 0.0
    lo, hi = dut.joint_limits()
    assert np.all(q >= lo) and np.all(q <= hi)


def test_a_pose_outside_the_joint_limits_is_unreachable():
    # Shoulder pan held within +-0.1 rad, the pose needs 2.11 rad (or, with
    # the shoulder flipped, about -1 rad).
    dut = Ur3GraspIk(
        q_lower=[-0.1, *UR3_JOINT_POSITION_LIMITS[0][1:]],
        q_upper=[0.1, *UR3_JOINT_POSITION_LIMITS[1][1:]],
    )
    with pytest.raises(Ur3IkError, match="within the joint limits") as info:
        dut.Solve(_X_WG_ByDh(_Q_START), q_seed=_Q_START)
    best = info.value.best
    assert best.position_error > 0.01
    assert abs(best.q[0]) <= 0.1 + 1e-9


def test_moved_base():
    X_WBase = RigidTransform(RollPitchYaw(0.1, -0.2, 0.7), [0.2, -0.1, 0.05])
    dut = Ur3GraspIk(X_WBase=X_WBase)
    X_WG = _X_WG_ByDh(_Q_TAUGHT, X_WBase)
    q = dut.Solve(X_WG, q_seed=_Q_START)
    _AssertAttains(q, X_WG, X_WBase)
    np.testing.assert_allclose(q, _Q_TAUGHT, atol=1e-6)


def test_a_pose_a_metre_away_is_unreachable_and_says_how_far():
    p_WS = UR3_SHOULDER_POSITION
    X_WG = RigidTransform(p_WS + [1.0, 0.0, 0.0])
    with pytest.raises(Ur3IkError) as info:
        _IK.Solve(X_WG, q_seed=UR3_HOME_Q)
    error = info.value
    assert isinstance(error, ShapeServoError) and isinstance(error, ValueError)
    best = error.best
    # The best attempt gets at least as close as the rated reach, and no
    # closer than the farthest the grasp frame can get.
    assert 1.0 - _MAX_GRASP_DISTANCE <= best.position_error
    assert best.position_error <= 1.0 - UR3_GRASP_REACH
    message = str(error)
    assert f"{best.position_error:.4f} m" in message
    assert f"{np.rad2deg(best.orientation_error):.2f} deg" in message
    assert "1.000 m from the shoulder" in message
    assert f"{UR3_GRASP_REACH:.2f} m" in message
    _AssertBestAttemptIsItsPose(best, X_WG)


def _AssertBestAttemptIsItsPose(best, X_WG):
    position, orientation = _PoseErrors(_X_WG_ByDh(best.q), X_WG)
    assert position == pytest.approx(best.position_error, abs=1e-12)
    assert orientation == pytest.approx(best.orientation_error, abs=1e-9)


_HARD = np.array([0.0, -1.5, 0.0, 0.0, 0.0, 0.0])
"""A stretched-elbow configuration the seeded solve from home misses."""


def test_restarts_only_when_the_seeded_solve_fails(monkeypatch):
    calls = []
    original = Ur3GraspIk._RestartGuesses

    def Counting(self):
        calls.append(1)
        return original(self)

    monkeypatch.setattr(Ur3GraspIk, "_RestartGuesses", Counting)
    _IK.Solve(_X_WG_ByDh(_Q_TAUGHT), q_seed=_Q_START)
    assert calls == []
    X_WG = _X_WG_ByDh(_HARD)
    q = _IK.Solve(X_WG, q_seed=UR3_HOME_Q)
    assert calls == [1]
    _AssertAttains(q, X_WG)


def test_solve_is_deterministic():
    X_WG = _X_WG_ByDh(_HARD)
    first = Ur3GraspIk().Solve(X_WG, q_seed=UR3_HOME_Q)
    second = Ur3GraspIk().Solve(X_WG, q_seed=UR3_HOME_Q)
    np.testing.assert_array_equal(first, second)


def test_bad_arguments_are_refused():
    with pytest.raises(Ur3ConfigurationError, match="q_seed"):
        _IK.Solve(RigidTransform(), q_seed=[0.0] * 5)
    with pytest.raises(Ur3ConfigurationError, match="q_seed"):
        _IK.Solve(RigidTransform(), q_seed=[np.nan] * 6)
    with pytest.raises(Ur3ConfigurationError, match="RigidTransform"):
        _IK.Solve(np.eye(4), q_seed=UR3_HOME_Q)
    with pytest.raises(Ur3ConfigurationError, match="below the upper"):
        Ur3GraspIk(q_lower=[0.0] * 6, q_upper=[0.0] * 6)
    with pytest.raises(Ur3ConfigurationError, match="shape"):
        Ur3GraspIk(q_lower=[0.0] * 2)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    q=arrays(
        np.float64,
        (6,),
        elements=st.floats(
            -2 * np.pi, 2 * np.pi, allow_nan=False, allow_infinity=False
        ),
    )
)
def test_round_trip_through_the_pose(q):
    # FK(q) -> X_WG -> IK (seeded at home, not at q) -> q' with FK(q') the
    # same pose; q' need not be q (another branch or multiple of 2 pi).
    X_WG = _X_WG_ByDh(q)
    q_solved = _IK.Solve(X_WG, q_seed=UR3_HOME_Q)
    _AssertAttains(q_solved, X_WG)
    lo, hi = UR3_JOINT_POSITION_LIMITS
    assert np.all(q_solved >= lo) and np.all(q_solved <= hi)
