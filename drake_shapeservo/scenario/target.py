"""The target section of a scenario: how the desired shape is given."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc

from pydrake.common.schema import Transform


@dc.dataclass
class TargetConfig:
    """The desired shape.

    Exactly one way of giving it:

    - ``kind: initial`` (default): the shape measured at the start, held
      (regulation; useful to test disturbance rejection).
    - ``kind: explicit`` with ``y_desired`` (7 numbers [r, p_C, n] in W);
      checked for feasibility (F on the arc, arc length realisable).
    - ``kind: taught`` with ``q_taught`` (6 joint positions, rad) or
      ``X_WG`` (a pose of the gripper), not both: the robot is moved there,
      the rod's arc measured, and that becomes y_d, so the target is known
      to be reachable.

    ``X_WG`` is the pose of the grasp frame G (origin at the grasped rod
    end, +z the rod's tangent there, running from the clamped end F along
    the rod) in the world W: translation in m, rotation as in any Drake
    Transform (e.g. ``!Rpy {deg: [...]}``); None (the default) means the
    target is q_taught. When given, loading solves the UR3's inverse
    kinematics for it (joint limits respected, the solution nearest the
    start robot.q0, collisions not checked) and the loaded scenario holds
    that q_taught and X_WG None.
    """

    kind: str = "initial"
    y_desired: list[float] = dc.field(default_factory=list)
    q_taught: list[float] = dc.field(default_factory=list)
    X_WG: Transform | None = None
    feasibility_tolerance: float = 0.005
