"""The paper's experiments, reproducible from a scenario.

- :mod:`drake_shapeservo.experiments.identify`: arcs fitted to four rod
  shapes and the paper's Table 1 (``RunIdentification``).
- :mod:`drake_shapeservo.experiments.jacobian_validation`: an open-loop
  robot motion; pose increments computed by the pose-shape Jacobian against
  the measured ones (``RunJacobianValidation``).

The closed-loop experiment is
:func:`drake_shapeservo.closed_loop.RunClosedLoop`.
"""
