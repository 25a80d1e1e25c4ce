"""The target section of a scenario: how the desired shape is given."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc


@dc.dataclass
class TargetConfig:
    """The desired shape.

    Exactly one way of giving it:

    - ``kind: initial`` (default): the shape measured at the start, held
      (regulation; useful to test disturbance rejection).
    - ``kind: explicit`` with ``y_desired`` (7 numbers [r, p_C, n] in W);
      checked for feasibility (F on the arc, arc length realisable).
    - ``kind: taught`` with ``q_taught`` (6 joint positions, rad): the robot
      is moved there, the rod's arc measured, and that becomes y_d, so the
      target is known to be reachable.
    """

    kind: str = "initial"
    y_desired: list[float] = dc.field(default_factory=list)
    q_taught: list[float] = dc.field(default_factory=list)
    feasibility_tolerance: float = 0.005
