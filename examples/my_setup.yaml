# A user's own set-up: the README's example scenario. Run it with
#   drake-shapeservo simulate --scenario-file examples/my_setup.yaml
# Poses are of the grasp frame G in the world W (the UR3's base frame), m
# and deg; the UR3's inverse kinematics turns them into joint angles.
my_setup:
  seed: 1
  robot: {X_WG0: {translation: [-0.05, 0.30, 0.0]}}
  rod: {length: 0.5, radius: 0.01, youngs_modulus: 1.0e8}
  X_WF: {translation: [-0.368, 0.30, 0.0], rotation: !Rpy {deg: [0, 180, 0]}}
  camera: {look_from: [-0.21, 0.95, 0.05], look_at: [-0.21, 0.30, -0.08]}
  # Taught: the robot moves G here and the rod's arc is measured there.
  target:
    kind: taught
    X_WG: {translation: [-0.02, 0.25, 0.03], rotation: !Rpy {deg: [0, 30, 0]}}
