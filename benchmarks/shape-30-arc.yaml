# shape-30-arc: issue 11's shape-servo benchmark, variant "arc": 30 seeded
# random taught targets on paper_bend's rod with model mismatch per task.
# The four shape-30*.yaml specs differ only in the controller block (same
# seed, so every variant gets the same tasks; tests/test_shape_benchmark.py
# checks the sampled parameters agree):
#
#   shape-30-arc.yaml             controller.feature arc, jacobian arc_exact
#   shape-30-model.yaml           centerline, model
#   shape-30-model-adaptive.yaml  centerline, model_adaptive
#   shape-30-broyden.yaml         centerline, broyden
#
#   drake-shapeservo sweep benchmarks/shape-30-arc.yaml --output shape-30/arc
#   python benchmarks/shape_servo_table.py shape-30/arc shape-30/model ...
#
# The rod is paper_bend's (L 0.5 m, E 100 MPa) at a 6 mm radius, damped
# with random-100's 4.8 ms time constant: paper_bend's 10 mm rod is too
# stiff for the UR3 to hold pulled near straight (HoldingTorqueError on
# 14 of the 30 targets). Each task samples (W the UR3 base frame; m, deg):
# - the start grasp within about 1 cm and 3 deg of paper_bend's;
# - the clamp F as random-100 places it (0.58-0.68 L from the start grasp);
# - the target grasp up to about 12 cm from the start (x from -4 to +12 cm:
#   +x pulls the U towards straight, so near-straight rods are in the set)
#   and tilted up to 50 deg about the grasp's x and y axes (out of plane,
#   and pitched back well past paper_bend's 30 deg: inflected rods) and 8
#   deg of twist;
# - the camera on random-100's cap; D415 depth noise on;
# - model mismatch (scenario.faults): the controller's Young's modulus
#   0.5x to 2x the rod's (uniform: Drake's distributions have no
#   log-uniform), its length 0.97 to 1.03 of it, the clamp up to 1 cm from
#   where the controller believes it (each axis within 1/sqrt(3) cm).
# Duration 20 s; a converged task stops 3 s after converging.
# The controller block: controller.feature and controller.jacobian, varied
# together on the one base scenario (shape-30-scenarios.yaml, paper_bend).
scenarios_file: shape-30-scenarios.yaml
base_scenario: shape30
num_tasks: 30
seed: 1100
vary:
  duration: 20.0
  rod.radius: 0.006
  controller.feature: arc
  controller.jacobian: arc_exact
  camera.config.noise_enabled: 1
  camera.config.subpixel: 0.08
  camera.config.baseline: 0.055
  camera.config.dropout_probability: 0.01
  perception.box_min: !DeterministicVector {value: [-0.75, 0.12, -0.60]}
  perception.box_max: !DeterministicVector {value: [0.20, 0.50, 0.04]}
  faults.model_youngs_modulus_scale: !Uniform {min: 0.5, max: 2.0}
  faults.model_length_scale: !Uniform {min: 0.97, max: 1.03}
  faults.clamp_position_error: !UniformVector
    min: [-0.00577, -0.00577, -0.00577]
    max: [0.00577, 0.00577, 0.00577]
start_grasp:
  translation: !UniformVector
    min: [-0.0058, -0.0058, -0.0058]
    max: [0.0058, 0.0058, 0.0058]
  rotation: !Rpy
    deg: !UniformVector {min: [-1.7, -1.7, -1.7], max: [1.7, 1.7, 1.7]}
clamp:
  offset_per_length: !UniformVector
    min: [-0.68, -0.01, -0.05]
    max: [-0.58, 0.01, 0.05]
  rpy_deg: [0.0, 180.0, 0.0]
draws: 8
# Targets on the start's arm configuration only (as random-100): the first
# run at 1923c2b drew 6 targets the IK reached only with the elbow flipped
# (joint moves of 4 to 7.4 rad), which no continuous motion from the start
# reaches; they stalled at the straight elbow. Such draws are now redrawn.
max_joint_move: 1.5708
holding:
  max_torque_ratio: 1.0
rod_limits:
  damping_time_constant: 0.0048
  max_bending_moment: 5.0
stop_when_converged_for: 3.0
target_grasp:
  translation: !UniformVector
    min: [-0.04, -0.04, -0.05]
    max: [0.12, 0.04, 0.05]
  rotation: !Rpy
    deg: !UniformVector {min: [-50.0, -50.0, -8.0], max: [50.0, 50.0, 8.0]}
camera_cap:
  axis: [0.0, 0.98, 0.196]
  max_angle_deg: 20.0
  distance_per_length: !Uniform {min: 1.2, max: 1.45}
