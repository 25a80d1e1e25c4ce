# The base scenario of the shape-30*.yaml sweep specs (issue 11):
# paper_bend exactly as models/scenarios.yaml has it (on 2026-12-16), with
# the arc feature; each spec varies controller.feature and
# controller.jacobian together (sweep.spec checks the strings of 'vary' as
# one set, so a centreline Jacobian may come with its feature).

shape30:
  name: shape30
  scene: package://drake_shapeservo/scene/shape_servo.dmd.yaml
  seed: 7
  duration: 15.0
  plant_config:
    time_step: 0.002
    use_sampled_output_ports: false
    penetration_allowance: 0.001
    stiction_tolerance: 0.0001
    contact_model: hydroelastic_with_fallback
    discrete_contact_approximation: sap
    sap_near_rigid_threshold: 1.0
    contact_surface_representation: polygon
    adjacent_bodies_collision_filters: true
  robot:
    X_WBase:
      translation: [0.0, 0.0, 0.0]
      rotation: {}
    q0: [2.11409, -2.45355, -1.25603, -4.14431, -1.57112, 3.685]
    kp: [10000.0, 10000.0, 5000.0, 1000.0, 1000.0, 500.0]
    kd: [200.0, 200.0, 100.0, 10.0, 10.0, 5.0]
    q_lower: []
    q_upper: []
  rod:
    length: 0.5
    radius: 0.01
    youngs_modulus: 100000000.0
    poisson_ratio: 0.45
    density: 1200.0
    num_segments: 20
    joint_damping: 0.15
    diffuse_color: [0.9, 0.45, 0.1, 1.0]
  X_WF:
    translation: [-0.368, 0.3, 0.0]
    rotation: !Rpy
      deg: [0.0, 180.0, 0.0]
  gravity: true
  camera:
    config:
      width: 848
      height: 480
      fov_y_degrees: 40.0
      fps: 30.0
      capture_offset: 0.0
      z_near: 0.16
      z_far: 4.0
      noise_enabled: true
      subpixel: 0.08
      baseline: 0.055
      dropout_probability: 0.01
      renderer_name: vtk
    X_WC:
      translation: [0.0, 0.0, 0.0]
      rotation: {}
    look_from: [-0.21, 0.95, 0.05]
    look_at: [-0.21, 0.3, -0.08]
    up: [0.0, 0.0, 1.0]
  perception:
    box_min: [-0.6, 0.12, -0.4]
    box_max: [0.2, 0.5, 0.04]
    filters:
      z_near: 0.16
      z_far: 4.0
      fixture_radius: 0.04
      gripper_radius: 0.05
      gripper_length: 0.12
      gripper_front: 0.01
      outlier_method: statistical
      outlier_neighbors: 6
      outlier_std_ratio: 2.5
      outlier_radius: 0.01
      pixel_stride: 2
      voxel_size: 0.0
      max_points: 3000
      seed: 0
      cluster_radius: 0.012
      min_cluster_fraction: 0.1
      crop_margin: 0.02
      self_filter: auto
      self_filter_margin: 0.015
    loss: linear
    ransac: false
    normal_hint: [0.0, 1.0, 0.0]
    max_jump: 0.05
    min_points: 30
  controller:
    gains: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    max_linear_speed: 0.05
    max_angular_speed: 0.5
    damping: 0.001
    parametrization: angular_velocity
    coupling: full
    project_admissible: false
    stale_timeout: 0.2
    period: 0.02
    allow_beyond_ur3_limits: false
    feature: arc
    jacobian: arc_exact
    centreline_gain: 2.0
    centreline_damping: 0.01
    num_points: 10
    jacobian_period: 0.1
    broyden_forgetting: 0.98
    broyden_min_motion: 0.01
    exploration_linear_step: 0.01
    exploration_angular_step: 0.1
    exploration_settle: 0.3
  target:
    kind: taught
    y_desired: []
    q_taught: [1.72035, -2.26661, -1.56292, -3.93864, -2.08796, 3.31385]
    feasibility_tolerance: 0.005
    centreline_file: ''
    clamp_tolerance: 0.005
    length_tolerance: 0.02
    sequence: []
    sequence_tolerance: 0.003
    sequence_dwell: 0.5
  hardware:
    lcm:
      lcm_url: udpm://239.255.76.67:7667?ttl=0
      channel_suffix: ''
      defer_initialization: false
    command_channel: UR_ROBOT_COMMAND
    status_channel: UR_ROBOT_STATUS
    image_channel: DRAKE_RGBD_CAMERA_IMAGES
    status_timeout: 0.1
    startup_timeout: 5.0
    max_joint_step: 0.05
    image_timeout: 0.2
    link_lost_timeout: 0.3
  faults:
    camera_translation_error: [0.0, 0.0, 0.0]
    camera_rpy_error_deg: [0.0, 0.0, 0.0]
    clamp_position_error: [0.0, 0.0, 0.0]
    image_latency: 0.0
    dropped_frame_fraction: 0.0
    model_youngs_modulus_scale: 1.0
    model_length_scale: 1.0
