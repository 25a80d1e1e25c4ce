"""Control: shape error -> gripper velocity -> joint commands.

The loop's last three boxes (docs/design.md 1, 2.3, 2.4):

- ``jacobian``: implicit shape models and the exact pose-shape Jacobian;
- ``law``: the control law with its speed caps and holds, as a pure function;
- ``controller``: the law as a LeafSystem (``ShapeServoController``);
- ``pose_integrator``: commanded twist -> desired gripper pose -> joints by
  Drake's differential IK;
- ``kinematics``: the gripper pose from measured joints
  (``GripperPoseFromJoints``).

Control never imports perception; the estimate's validity reaches it as a
``common.fit_status.FitStatus``.
"""
