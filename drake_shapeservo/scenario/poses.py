"""Gripper poses in a scenario, resolved to the joint angles the loop uses.

A user may give the start as ``robot.X_WG0`` and a taught target as
``target.X_WG`` (poses of the grasp frame G in the world W) instead of
``robot.q0`` and ``target.q_taught``. :func:`ResolveGripperPoses` solves the
UR3's inverse kinematics (:class:`drake_shapeservo.robot.ik.Ur3GraspIk`,
within ``robot.JointLimits()``) for each pose and returns a scenario holding
only joints, so everything downstream (station, targets, hardware) reads
q0 and q_taught as before. LoadScenario and LoadScenarioFromString call it.

Seeds: X_WG0 is solved nearest the default q0 (UR3_HOME_Q, elbow up); X_WG
nearest the start q0, so that the taught configuration is the one the arm
reaches from its start without changing branch.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform

from drake_shapeservo.robot.ik import Ur3GraspIk, Ur3IkError
from drake_shapeservo.robot.ur3 import UR3_HOME_Q
from drake_shapeservo.scenario.schema import Scenario, ScenarioError


def ResolveGripperPoses(scenario: Scenario) -> Scenario:
    """Returns a copy of ``scenario`` with its gripper poses turned into joints.

    ``robot.X_WG0`` becomes ``robot.q0`` and ``target.X_WG`` becomes
    ``target.q_taught``; both poses are None in the copy, so resolving it
    again changes nothing. A scenario without poses is returned unchanged
    (the same object).

    Args:
      scenario: a scenario as loaded, before ValidateScenario.

    Returns:
      The scenario with joints only.

    Raises:
      ScenarioError: a pose is given together with the joints for the same
        thing (q0 other than its default, or any q_taught), X_WG with a
        target kind other than ``taught``, a pose is not a fixed transform
        in the world frame, the joint limits are malformed, or the UR3
        cannot reach a pose (the message says how far its best attempt stays
        off, in m and deg, and how far the UR3 reaches).
    """
    robot, target = scenario.robot, scenario.target
    if robot.X_WG0 is None and target.X_WG is None:
        return scenario

    def fail(keys: str, msg: str) -> ScenarioError:
        return ScenarioError(f"scenario '{scenario.name}': {keys}: {msg}")

    if robot.X_WG0 is not None and not np.array_equal(robot.q0, UR3_HOME_Q):
        raise fail(
            "robot.X_WG0 and robot.q0",
            "both give the start; keep one (the pose X_WG0 or the joints q0).",
        )
    if target.X_WG is not None:
        if len(target.q_taught) != 0:
            raise fail(
                "target.X_WG and target.q_taught",
                "both give the taught target; keep one (the pose X_WG or "
                "the joints q_taught).",
            )
        if target.kind != "taught":
            raise fail(
                "target.X_WG and target.kind",
                f"a gripper pose is a taught target, but target.kind is "
                f"'{target.kind}'; set kind: taught or remove X_WG.",
            )
    try:
        q_lower, q_upper = robot.JointLimits()
        ik = Ur3GraspIk(
            X_WBase=robot.X_WBase.GetDeterministicValue(),
            q_lower=q_lower,
            q_upper=q_upper,
        )
    except ValueError as e:
        raise fail("robot.q_lower and robot.q_upper", str(e)) from e

    q0 = robot.q0
    if robot.X_WG0 is not None:
        q0 = _Solve(ik, robot.X_WG0, UR3_HOME_Q, "robot.X_WG0", fail)
        robot = dc.replace(robot, q0=q0, X_WG0=None)
    if target.X_WG is not None:
        q_taught = _Solve(ik, target.X_WG, q0, "target.X_WG", fail)
        target = dc.replace(target, q_taught=q_taught, X_WG=None)
    return dc.replace(scenario, robot=robot, target=target)


def _Solve(ik: Ur3GraspIk, X: Transform, q_seed, key: str, fail) -> list:
    X_WG = _FixedWorldPose(X, key, fail)
    try:
        q = ik.Solve(X_WG, q_seed=q_seed)
    except Ur3IkError as e:
        raise fail(key, str(e)) from e
    return [float(v) for v in q]


def _FixedWorldPose(X: Transform, key: str, fail) -> RigidTransform:
    if X.base_frame not in (None, "", "world"):
        raise fail(
            key,
            f"base_frame '{X.base_frame}' is not supported; give the pose in "
            "the world frame (omit base_frame).",
        )
    if not X.IsDeterministic():
        raise fail(
            key,
            "must be a fixed pose, not a random distribution; give a "
            "translation and a rotation.",
        )
    return X.GetDeterministicValue()
