"""The robot section of a scenario: the UR3's pose, start and servo gains."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc

import numpy as np
from pydrake.common.schema import Transform

from drake_shapeservo.robot.ur3 import (
    UR3_HOME_Q,
    UR3_JOINT_POSITION_LIMITS,
    UR3_POSITION_KD,
    UR3_POSITION_KP,
)


@dc.dataclass
class RobotConfig:
    """The UR3 and its joint-level position servo.

    The start is given either as joints (``q0``) or as a pose of the
    gripper (``X_WG0``), not both.

    Attributes:
      X_WBase: pose of the UR3 base in the world.
      q0: initial joint positions (6,), rad. Default: UR3_HOME_Q.
      X_WG0: initial pose of the grasp frame G (``grasp``: origin at the
        grasped rod end, +z the rod's tangent there, running from the
        clamped end F along the rod) in the world W; translation in m,
        rotation as in any Drake Transform (e.g. ``!Rpy {deg: [...]}``).
        None (the default): the start is q0. When given, loading solves the
        UR3's inverse kinematics for it (joint limits respected, the
        solution nearest UR3_HOME_Q; collisions are not checked) and the
        loaded scenario holds that q0 and X_WG0 None. Giving it together
        with a q0 other than the default is an error.
      kp: proportional gain of the joint PD servo per joint, N m/rad.
      kd: derivative gain of the joint PD servo per joint, N m s/rad.
      q_lower: software joint limits (6,) the differential IK respects,
        rad; empty means the UR3's own (+-2 pi). Set tighter ones to keep
        the arm in a known safe region.
      q_upper: the upper software joint limits (6,), rad.
    """

    X_WBase: Transform = dc.field(default_factory=Transform)
    q0: list[float] = dc.field(default_factory=lambda: list(UR3_HOME_Q))
    X_WG0: Transform | None = None
    kp: list[float] = dc.field(default_factory=lambda: list(UR3_POSITION_KP))
    kd: list[float] = dc.field(default_factory=lambda: list(UR3_POSITION_KD))
    q_lower: list[float] = dc.field(default_factory=list)
    q_upper: list[float] = dc.field(default_factory=list)

    def JointLimits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint limits for the differential IK, rad."""
        lo, hi = (np.array(v, dtype=float) for v in UR3_JOINT_POSITION_LIMITS)
        if self.q_lower:
            lo = np.maximum(lo, self.q_lower)
        if self.q_upper:
            hi = np.minimum(hi, self.q_upper)
        return lo, hi
