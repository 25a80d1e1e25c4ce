# random-100-paper: random-100 (benchmarks/random-100.yaml) with the
# paper's decoupled Jacobian, controller.coupling: paper, in place of the
# exact one ("full"). Everything else is random-100's, line for line
# (tests/test_random_100.py checks it), and the tasks are the same: each
# sampled key has its own generator (sweep.sampling), so the added key
# changes no other value, and task k of both sweeps is one set-up.
#
#   drake-shapeservo sweep benchmarks/random-100-paper.yaml \
#       --output random-100-paper
#
# What follows is random-100's description.
#
# random-100: the shipped benchmark sweep (issue 10), 100 randomised tasks
# over rods a lab would use, in a cell with the faults a real cell has.
#
#   drake-shapeservo sweep benchmarks/random-100.yaml --output random-100
#
# Every task starts from paper_bend (models/scenarios.yaml): the UR3 holds
# the rod's end G from above, the rod hangs from the clamp F as a U in the
# plane y = 0.30 m in front of the robot, the camera looks at it from the
# front. What each task samples (W is the UR3 base frame; m, s, deg):
#
# - the rod: length L in [0.35, 0.7] m, radius in [4, 12] mm, Young's
#   modulus E in [30, 500] MPa (a soft TPU to a hard nylon), each uniform,
#   drawn again (up to 8 times) while the rod would need more than 5 N m to
#   bend into its start U (pi E I / L; the UR3's wrists are rated 12 N m,
#   and a target bent tighter than the start needs up to about twice the
#   start's moment), so thick stiff rods are left out: about 40% of the box
#   (E = 500 MPa and radius 12 mm would need 23 to 46 N m). Every rod is
#   damped with paper_bend's time constant, 4.8 ms (joint_damping scaled
#   to its stiffness);
# - the start grasp G_s: within 2 cm and 5 deg of paper_bend's grasp
#   (X_G0Gs, solved to robot.q0);
# - the clamp F, placed from G_s in units of L (so that every rod rests as a
#   U, whatever its length): 0.58 L to 0.68 L from G_s along -x of W (a half
#   circle's chord is 2 L / pi = 0.64 L), up to 0.05 L above or below it and
#   0.01 L out of the plane; the rod leaves F downwards (R_WF = Rpy(0, 180,
#   0), untwisted, docs/design.md 6);
# - the target grasp G_t, a taught target: up to 8 cm from G_s (each axis
#   within 4.6 cm, out of the plane included) and tilted up to 35 deg (24
#   deg about G_s's x and y axes, which tilt the rod's tangent out of and
#   in its plane, and 8 deg of twist about its z, the tangent);
# - the camera: on a spherical cap of half-angle 20 deg around the
#   direction from the rod's middle towards paper_bend's camera (in front,
#   11 deg above), 1.2 L to 1.45 L from the middle, looking at it; D415
#   depth noise on (0.08 px subpixel error on a 55 mm baseline, 1% dropped
#   pixels), 848x480 at 30 Hz;
# - the faults (scenario.faults): the camera up to 1 cm and 2 deg from its
#   calibration (each translation component within 1/sqrt(3) cm and each
#   roll-pitch-yaw angle within 2/sqrt(3) deg, so that the norms stay
#   within 1 cm and about 2 deg), the clamp up to 1 cm from where the
#   controller believes it, images 0 to 100 ms late, 0 to 10% of the frames
#   dropped.
#
# Each task runs 25 s, or less: stop_when_converged_for ends a task's
# simulation once it has converged and stayed within half its convergence
# threshold for 3 s (closed_loop.SimulateClosedLoop's early stop), so a
# task that converges in 3 s simulates about 7 s, not 25; its convergence
# time, outcome and final errors are those of the full 25 s run. Tasks
# that do not converge run the whole 25 s. A task's scenario.yaml, rerun
# with `simulate --scenario-file`, runs the full 25 s.
#
# Perception has no box: the automatic crop (docs/design.md 6, "No box"),
# the spheroid a rod clamped at F and held at G can lie in, per frame, and
# the UR3's own shapes dropped at the measured joints. A fixed box around
# every task's rod took in the wrist wherever a tilted target lowered it
# into the box (about 300 of 2300 points in task 10's frames), and the
# fit then jumped between two arcs.
#
# Only targets the loop can reach: every grasp is solved within 90 deg of
# each joint of the start (max_joint_move), on its arm configuration. A
# target the IK reached only with the shoulder and elbow flipped (tasks
# 10, 46, 78 and 81 of the first run: on the start's configuration the
# elbow would have to be straighter than straight) stalled the loop at
# the straight elbow; such a draw is now drawn again.
#
# The controller linearises its Jacobian at the grasp offset it measures
# (controller.track_grasp_offset, docs/design.md 2.4, "The grasp offset"):
# with the start's rigid offset, the loop at the taught target of a short
# stiff rod bent far had an undamped mode (task 43: a 7 s limit cycle) or
# a lightly damped one (57, 59).
#
# Only tasks a UR3 can hold: a task whose start or taught target needs
# more than a joint's rated torque (the arm's weight and the rod's push,
# sim/holding_torque.py) is drawn again, its rod and grasps (holding);
# each task records its largest holding-torque ratio at both.
base_scenario: paper_bend
num_tasks: 100
seed: 100
vary:
  controller.track_grasp_offset: 1
  controller.coupling: paper
  duration: 25.0
  rod.length: !Uniform {min: 0.35, max: 0.7}
  rod.radius: !Uniform {min: 0.004, max: 0.012}
  rod.youngs_modulus: !Uniform {min: 3.0e+7, max: 5.0e+8}
  camera.config.noise_enabled: 1
  camera.config.subpixel: 0.08
  camera.config.baseline: 0.055
  camera.config.dropout_probability: 0.01
  perception.box_min: !DeterministicVector {value: []}
  perception.box_max: !DeterministicVector {value: []}
  faults.camera_translation_error: !UniformVector
    min: [-0.00577, -0.00577, -0.00577]
    max: [0.00577, 0.00577, 0.00577]
  faults.camera_rpy_error_deg: !UniformVector
    min: [-1.154, -1.154, -1.154]
    max: [1.154, 1.154, 1.154]
  faults.clamp_position_error: !UniformVector
    min: [-0.00577, -0.00577, -0.00577]
    max: [0.00577, 0.00577, 0.00577]
  faults.image_latency: !Uniform {min: 0.0, max: 0.1}
  faults.dropped_frame_fraction: !Uniform {min: 0.0, max: 0.1}
start_grasp:
  translation: !UniformVector
    min: [-0.0115, -0.0115, -0.0115]
    max: [0.0115, 0.0115, 0.0115]
  rotation: !Rpy
    deg: !UniformVector {min: [-2.9, -2.9, -2.9], max: [2.9, 2.9, 2.9]}
clamp:
  offset_per_length: !UniformVector
    min: [-0.68, -0.01, -0.05]
    max: [-0.58, 0.01, 0.05]
  rpy_deg: [0.0, 180.0, 0.0]
draws: 8
max_joint_move: 1.5708
# And with the elbow at least 15 deg from straight, the arm's singularity
# at the edge of its reach (min_elbow_bend_deg): at d131958 task 17's
# target was 5.6 deg from it and task 93's 10.4; the loop stalled there.
# Both are drawn again; no other task changes.
min_elbow_bend_deg: 15.0
stop_when_converged_for: 3.0
rod_limits:
  damping_time_constant: 0.0048
  max_bending_moment: 5.0
holding:
  max_torque_ratio: 1.0
target_grasp:
  translation: !UniformVector
    min: [-0.046, -0.046, -0.046]
    max: [0.046, 0.046, 0.046]
  rotation: !Rpy
    deg: !UniformVector {min: [-24.0, -24.0, -8.0], max: [24.0, 24.0, 8.0]}
camera_cap:
  axis: [0.0, 0.98, 0.196]
  max_angle_deg: 20.0
  distance_per_length: !Uniform {min: 1.2, max: 1.45}
