"""drake_shapeservo: vision-based shape servoing of elastic rods in Drake.

A depth camera watches an elastic rod clamped at one end (F) and held by a
UR3 at the other (G). Every frame the rod's points are fitted with a spatial
arc ``y = [r, p_C, n]`` (radius, centre, unit plane normal, world frame W),
and an exact pose-shape Jacobian turns the shape error into a gripper
velocity.

The math (no Drake systems):
  features.arc        FitArc: the arc fit, tube-corrected, robust.
  jacobian            Implicit shape models, ArcShapeModel, the branch.
  control             The control law with speed caps and holds.
  elastica            Planar Kirchhoff rod (reference for the rod model).
  cloud_processing    Depth image -> rod points, as pure functions.
  analysis, plots     Metrics and figures of runs.

The systems (one LeafSystem per concept):
  depth_cloud_processor, arc_estimator, shape_servo_controller,
  pose_integrator, kinematics, camera (depth camera + noise), faults.

The plant and its stand-in:
  ur3, rod, models     The UR3 model, the discretized rod, models/.
  station              MakeShapeServoStation(scenario, hardware=False).
  hardware_station     The same ports over LCM (ur_lcm_interface,
                       lcm_images, lcm_messages, lcmtypes).
  sim_driver           The simulated station served like drake-ur-driver.
  realsense            D4xx depth frames to LCM ([realsense] extra).

Putting it together:
  scenario             Scenario dataclasses, loaded with yaml_load_typed.
  targets, hardware_targets   Desired shapes, measured or explicit.
  diagram              BuildShapeServoDiagram: station + loop in one Diagram.
  closed_loop          RunClosedLoop: runs, logs, metrics, plots.
  experiments          The paper's identification and Jacobian validation.
  cli                  The drake-shapeservo command.
"""

__version__ = "0.1.0"
