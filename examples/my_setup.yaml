# A user's own set-up: the README's example scenario. Run it with
#   drake-shapeservo simulate --scenario-file examples/my_setup.yaml
my_setup:
  seed: 1
  robot: {q0: [2.114, -2.454, -1.256, -4.144, -1.571, 3.685]}
  rod: {length: 0.5, radius: 0.01, youngs_modulus: 1.0e8}
  X_WF: {translation: [-0.368, 0.30, 0.0], rotation: !Rpy {deg: [0, 180, 0]}}
  camera: {look_from: [-0.21, 0.95, 0.05], look_at: [-0.21, 0.30, -0.08]}
  # Taught: the robot is placed at q_taught and the rod's arc measured there.
  target:
    kind: taught
    q_taught: [1.720, -2.267, -1.563, -3.939, -2.088, 3.314]
