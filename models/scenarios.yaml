# Named shape-servoing scenarios (drake_shapeservo.scenario.Scenario).
#
# Frames: W is the UR3 base frame. Lengths in metres, angles in radians
# unless a key says deg. Load one with
#   drake_shapeservo.scenario.LoadScenario("paper_bend")
# or run it with
#   drake-shapeservo simulate --scenario paper_bend
#
# The geometry of paper_bend resembles the paper's experiment: a 0.5 m rod
# hangs as a U (a half circle of radius ~0.159 m, as the paper's initial
# arc y0 = [0.159, ...]) in a near-vertical plane in front of the robot,
# clamped at F and held from above at G. The centre sits where this model of
# the UR3 can reach comfortably (the paper's centre is printed as
# [-0.207, 0.444, -0.178]; ours is [-0.209, 0.30, ~0]).

paper_bend: &paper_bend
  seed: 7
  duration: 15.0
  gravity: true
  plant_config:
    # Time step and SAP stay at the schema's defaults (2 ms). Live output
    # ports: nothing in the loop reads the plant's sampled-only outputs
    # (contact results, reaction forces, accelerations), which a sampled
    # plant computes and stores every step anyway. The state, and so every
    # trajectory, is bit-identical; a step costs ~15% less (measured with
    # benchmarks/station_benchmark.py). Reading those ports in live mode
    # would redo the step's contact solve on each evaluation.
    use_sampled_output_ports: false
  robot:
    # Grasp frame at G = (-0.05, 0.30, 0.00), tool pointing down.
    q0: [2.11409, -2.45355, -1.25603, -4.14431, -1.57112, 3.68500]
  rod:
    length: 0.5
    radius: 0.01
    youngs_modulus: 1.0e8
    num_segments: 20
  # F = (-0.368, 0.30, 0.00); the rod leaves the clamp downwards (+z of F is
  # -z of W). F's x axis is -x of W so that the rod's material frame,
  # carried round the U without twist, arrives at G parallel to the grasp
  # frame: the rod is clamped untwisted (a half turn of twist would buckle
  # the U out of its plane).
  X_WF:
    translation: [-0.368, 0.30, 0.0]
    rotation: !Rpy { deg: [0.0, 180.0, 0.0] }
  camera:
    config:
      width: 848
      height: 480
      fps: 30.0
      noise_enabled: true
    look_from: [-0.21, 0.95, 0.05]
    look_at: [-0.21, 0.30, -0.08]
  perception:
    # The rod's workspace: kept clear of the robot's base (y < 0.1) and of
    # the wrist above the gripper (z > 0.04).
    box_min: [-0.60, 0.12, -0.40]
    box_max: [0.20, 0.50, 0.04]
    normal_hint: [0.0, 1.0, 0.0]
    # The crop, exclusions and outlier filter leave a clean cloud, so the
    # plain least-squares fit suffices here: 1 ms a frame warm-started
    # against 7 ms for Huber's reweighting (same final errors).
    loss: linear
    filters:
      fixture_radius: 0.04
      # Drop detached clutter (the wrist dipping into the crop box when the
      # gripper moves down): the rod is one connected cluster.
      cluster_radius: 0.012
  controller:
    gains: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    max_linear_speed: 0.05
    max_angular_speed: 0.5
  target:
    # Taught: G moved 5 cm out of the plane and tilted 30 deg outwards.
    kind: taught
    q_taught: [1.72035, -2.26661, -1.56292, -3.93864, -2.08796, 3.31385]

# The paper's own Jacobian (offset on the left, decoupled blocks) on the
# same task, for comparison.
paper_bend_paper_jacobian:
  <<: *paper_bend
  controller:
    coupling: paper

# A softer, shorter rod bent towards the clamp, seen from above and to the
# side; taught target.
soft_short:
  <<: *paper_bend
  seed: 11
  rod:
    length: 0.42
    radius: 0.008
    youngs_modulus: 6.0e7
    num_segments: 20
  X_WF:
    translation: [-0.318, 0.30, 0.0]
    rotation: !Rpy { deg: [0.0, 180.0, 0.0] }
  camera:
    config:
      noise_enabled: true
    look_from: [-0.05, 0.85, 0.35]
    look_at: [-0.19, 0.30, -0.07]
  target:
    kind: taught
    q_taught: [2.36636, -2.59468, -1.03370, -4.47993, -1.32908, 3.96820]

# A stiffer, longer rod; camera from the other side; an explicit target
# (seven numbers, as a user would give them; these were measured once with
# the robot at q = [1.95, -2.40, -1.30, -3.90, -1.70, 3.55]). F lies 5 mm
# off that arc's plane (the clamped rod is not exactly an arc), hence the
# 1 cm feasibility tolerance.
stiff_long:
  <<: *paper_bend
  seed: 13
  rod:
    length: 0.56
    radius: 0.01
    youngs_modulus: 2.0e8
    num_segments: 20
  X_WF:
    translation: [-0.40, 0.30, 0.0]
    rotation: !Rpy { deg: [0.0, 180.0, 0.0] }
  camera:
    config:
      noise_enabled: true
    look_from: [-0.45, 0.90, -0.05]
    look_at: [-0.22, 0.30, -0.09]
  target:
    kind: explicit
    y_desired: [0.1731, -0.2276, 0.3195, -0.006, -0.1383, 0.9868, 0.0843]
    feasibility_tolerance: 0.01

# Exact vs the paper's Jacobian from a start that is not a half circle (the
# paper's arccos branch is singular at one, so paper_bend_paper_jacobian
# holds from the first frame): G moved 4 cm away from F and tilted 20 deg,
# same taught target as paper_bend.
off_half: &off_half
  <<: *paper_bend
  robot:
    q0: [1.76431, -2.46994, -1.25383, -4.06036, -1.91341, 3.34730]

off_half_paper_jacobian:
  <<: *off_half
  controller:
    coupling: paper
