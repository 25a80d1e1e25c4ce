# What is in a shape-servoing scene. Where each piece is comes from the
# scenario (robot.X_WBase, X_WF, camera.X_WC): the station welds the
# models' frames below to the world at those poses. The rod is built in
# code (drake_shapeservo.rod), clamped at rod_clamp::F and welded to
# ur3::grasp.
directives:
- add_model:
    name: ur3
    file: package://drake_shapeservo/ur3/ur3_with_gripper.sdf
- add_model:
    name: rod_clamp
    file: package://drake_shapeservo/scene/rod_clamp.sdf
- add_model:
    name: camera0_mount
    file: package://drake_shapeservo/scene/camera_mount.sdf
