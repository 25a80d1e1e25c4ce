"""drake_shapeservo: vision-based shape servoing of elastic rods in Drake.

A depth camera watches an elastic rod clamped at one end (F) and held by a
UR3 at the other (G). Every frame the rod's points are fitted with a spatial
arc ``y = [r, p_C, n]`` (radius, centre, unit plane normal, world frame W),
and an exact pose-shape Jacobian turns the shape error into a gripper
velocity.

The subpackages follow the loop's data flow (docs/design.md 1), lowest
layer last; pyproject.toml's import-linter contract enforces the order:

  cli            the drake-shapeservo command, one module per subcommand
  sweep          randomised benchmarks over many tasks, local or on Dask
  experiments    the paper's identification and Jacobian validation
  closed_loop    RunClosedLoop: build, run, measure, write
  diagram        BuildShapeServoDiagram: station + loop in one Diagram
  targets        desired shapes: explicit, taught, measured over LCM
  hardware       the station's ports over LCM (the only layer with LCM)
  sim            the simulated station: UR3, rod, depth camera, faults
  control        Jacobian, control law, controller, pose integrator, IK
  perception     depth image -> rod points -> arc or centreline
                 (independent of control)
  analysis       metrics, statistics, tables, plots (independent of both)
  mechanics      the rod's statics and its rest-shape Jacobian (pure math)
  scenario       the scenario dataclasses: every default, once
  robot          the UR3 model and its constants
  common         errors, checks, the models package, the estimate status,
                 the periodic memory of the sampled systems
"""

__version__ = "0.1.0"
