"""The centreline servo (docs/design.md 2.5): M points along the rod, a
(3 M x 6) Jacobian, the same tool caps and holds as the arc's.

Pure math in functions, systems thin:

- ``law``: ``ComputeCentrelineVelocity``, damped least squares over the
  twists without a turn about the grasp tangent (held), with the caps;
- ``broyden``: the online Jacobian updates (Broyden, model-anchored) and
  the finite-difference start from exploratory motions;
- ``model_jacobian``: ``ModelShapeJacobian``, the rod model's IFT Jacobian
  at the measured grasp (mechanics.shape_jacobian), as a LeafSystem;
- ``controller``: ``CentrelineServoController``, the law, the holds and the
  Jacobian modes (model, model_adaptive, broyden) as a LeafSystem.
"""
