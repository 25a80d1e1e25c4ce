"""drake_shapeservo: vision-based shape servoing of elastic rods in Drake.

A depth camera watches an elastic rod clamped at one end (F) and held by a
UR3 at the other (G). Every frame the rod's points are fitted with a spatial
arc ``y = [r, p_C, n]`` (radius, centre, unit plane normal, world frame W),
and an exact pose-shape Jacobian turns the shape error into a gripper
velocity.

Modules:
  features.arc      Arc fitting (FitArc).
  jacobian          Implicit shape models and the pose-shape Jacobian.
  control           The shape-servo control law as a pure function.
"""

__version__ = "0.1.0"
