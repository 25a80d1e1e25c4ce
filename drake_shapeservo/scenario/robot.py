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

    Attributes:
      X_WBase: pose of the UR3 base in the world.
      q0: initial joint positions (6,), rad.
      kp: proportional gain of the joint PD servo per joint, N m/rad.
      kd: derivative gain of the joint PD servo per joint, N m s/rad.
      q_lower: software joint limits (6,) the differential IK respects,
        rad; empty means the UR3's own (+-2 pi). Set tighter ones to keep
        the arm in a known safe region.
      q_upper: the upper software joint limits (6,), rad.
    """

    X_WBase: Transform = dc.field(default_factory=Transform)
    q0: list[float] = dc.field(default_factory=lambda: list(UR3_HOME_Q))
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
