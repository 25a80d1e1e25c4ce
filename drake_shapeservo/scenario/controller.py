"""The controller section of a scenario: gains, limits and the Jacobian."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc


@dc.dataclass
class ControllerConfig:
    """The shape-servo controller (docs/design.md 2.4).

    Attributes:
      gains: diagonal of K (7,), 1/s, one per feature [r, p_C, n].
      max_linear_speed: cap on the commanded tool speed, m/s.
      max_angular_speed: cap on the commanded tool angular speed, rad/s.
      damping: damped-least-squares factor of the Jacobian's pseudo-inverse.
      parametrization: "angular_velocity" (default) or "zyz" (the paper's).
      coupling: "full" (exact) or "paper" (the paper's decoupled form).
      project_admissible: project the commanded shape velocity onto the
        admissible directions (|n| = 1, F on the arc) before J_S. Off by
        default: a clamped rod is an elastica, not an arc, so its reachable
        shapes differ from the arc model's and the projected loop stalls
        where the projected error vanishes (measured on paper_bend: 3.5 mm
        radius and centre error left, gripper 30 mm from the taught pose);
        the least-squares J_S on the full error reaches the taught shape.
      stale_timeout: an estimate older than this (s) makes the controller
        hold.
      period: update period of the controller, the pose integrator and the
        differential IK, s (50 Hz: the estimate changes at the camera's
        30 Hz, so faster updates only cost time).
    """

    gains: list[float] = dc.field(
        default_factory=lambda: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    )
    max_linear_speed: float = 0.05
    max_angular_speed: float = 0.5
    damping: float = 1e-3
    parametrization: str = "angular_velocity"
    coupling: str = "full"
    project_admissible: bool = False
    stale_timeout: float = 0.2
    period: float = 0.02
