"""DepthCloudProcessor: depth image -> rod points (docs/design.md 1, step 1).

The LeafSystem wraps
drake_shapeservo.perception.cloud_processing.RodCloudExtractor
(the math and its order of operations are documented there).

Why not Drake's DepthImageToPointCloud (+ PointCloud.Crop): it deprojects
every pixel of the frame into a float32 PointCloud (invalid pixels kept as
+inf/NaN columns), and cropping that full-frame cloud with PointCloud.Crop
was measured at about 40 ms a frame (docs/design.md 3), an order of magnitude
over a 30 Hz budget shared with rendering and fitting. This system crops in
image space first (the workspace box's projection and its depth range), so
only pixels that can see the box are deprojected. The deprojection formula
is the same as DepthImageToPointCloud's; tests/test_depth_cloud_processor.py
checks that both give the same points on a frame, and
benchmarks/cloud_benchmark.py measures both.

Output value type: ``rod_points`` is an AbstractValue holding a plain
float64 numpy array of shape (N, 3), the points in W [m], one per row (N may
be 0). The output is computed on demand from the inputs and cached by the
Context per input change, so one frame is processed once however many
systems read it.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    BasicVector,
    Context,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from drake_shapeservo.perception.cloud_processing import (
    PinholeIntrinsics,
    RodCloudExtractor,
)
from drake_shapeservo.robot.ur3 import UR3_NUM_JOINTS
from drake_shapeservo.scenario.perception import PerceptionConfig


class DepthCloudProcessor(LeafSystem):
    """Extracts the rod's points in W from a depth image.

    .. pydrake_system::
        name: DepthCloudProcessor
        input_ports:
        - depth_image
        - X_WC
        - X_WE
        - ur3.position_measured
        output_ports:
        - rod_points
        - num_points

    Inputs:
        depth_image: ImageDepth32F z-depth [m]; 0 (RealSense no-data and
            Drake too-close), +inf (Drake too-far) and NaN are dropped. An
            empty (0x0) image is no data too: zero points. (It is what
            Drake's LcmImageArrayToImages outputs before its first message,
            and so what a hardware station can hold at start-up.) Any other
            size than camera_info's raises CloudProcessingError.
        X_WC: RigidTransform, pose of the camera frame C in W.
        X_WE: RigidTransform, pose of the gripper frame E in W, as
            GripperPoseFromJoints outputs it (the grasp frame: origin at the
            grasped rod end G, gripper along +z). Must be connected or
            fixed unless the gripper exclusion is disabled
            (``config.filters.gripper_radius == 0``) and the crop box is
            given (the automatic crop follows the grasp every frame).
        ur3.position_measured: (6,) the UR3's measured joint positions
            [rad], the station's port of that name (simulation and
            hardware alike). Read only when the self filter is on
            (``config.SelfFilterOn()``: by default exactly when no crop box
            is given); then it must be connected or fixed, and finite.

    Outputs:
        rod_points: numpy float64 array (N, 3), rod points in W [m].
        num_points: BasicVector (1,), N.

    The system is stateless.
    """

    def __init__(
        self,
        camera_info: CameraInfo,
        config: PerceptionConfig,
        *,
        p_WF: np.ndarray,
        rod_length: float | None = None,
        rod_radius: float = 0.0,
        X_WBase: RigidTransform | None = None,
    ) -> None:
        """Constructs the processor.

        Args:
            camera_info: intrinsics of the depth camera (its image size is
                the only accepted input size).
            config: the scenario's perception section: the crop box
                (``box_min``, ``box_max`` in W [m]) and ``filters``
                (exclusion radii, outlier removal, downsampling and the
                point budget; see CloudFilterParams).
            p_WF: the clamped rod end F in W [m]; points within
                ``config.filters.fixture_radius`` of it (the fixture) are
                dropped; the automatic crop's one fixed focus.
            rod_length: the rod's length [m]: needed by the automatic crop
                (no box in ``config``).
            rod_radius: the rod's radius [m] (the automatic crop's slack).
            X_WBase: the UR3 base's pose in W (the self filter's robot
                model); None means the identity.

        Raises:
            CloudProcessingError: if the box or a parameter is invalid, or
                the automatic crop has no rod length.
        """
        super().__init__()
        self._extractor = RodCloudExtractor(
            PinholeIntrinsics.FromCameraInfo(camera_info),
            config,
            p_WF=p_WF,
            rod_length=rod_length,
            rod_radius=rod_radius,
            X_WBase=X_WBase,
        )
        self._use_grasp = self._extractor.needs_grasp_pose
        self._use_joints = self._extractor.robot is not None
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_image",
            AbstractValue.Make(
                ImageDepth32F(camera_info.width(), camera_info.height())
            ),
        )
        self._X_WC_port = self.DeclareAbstractInputPort(
            "X_WC", AbstractValue.Make(RigidTransform())
        )
        self._X_WE_port = self.DeclareAbstractInputPort(
            "X_WE", AbstractValue.Make(RigidTransform())
        )
        self._q_port = self.DeclareVectorInputPort(
            "ur3.position_measured", UR3_NUM_JOINTS
        )
        self._points_port = self.DeclareAbstractOutputPort(
            "rod_points",
            alloc=lambda: AbstractValue.Make(np.zeros((0, 3))),
            calc=self._CalcRodPoints,
        )
        self._num_points_port = self.DeclareVectorOutputPort(
            "num_points",
            1,
            self._CalcNumPoints,
            prerequisites_of_calc={self._points_port.cache_entry().ticket()},
        )

    @property
    def extractor(self) -> RodCloudExtractor:
        """The pure-math pipeline this system runs."""
        return self._extractor

    def get_depth_image_input_port(self) -> InputPort:
        return self._depth_port

    def get_X_WC_input_port(self) -> InputPort:
        return self._X_WC_port

    def get_X_WE_input_port(self) -> InputPort:
        return self._X_WE_port

    def get_position_measured_input_port(self) -> InputPort:
        return self._q_port

    def get_rod_points_output_port(self) -> OutputPort:
        return self._points_port

    def get_num_points_output_port(self) -> OutputPort:
        return self._num_points_port

    def _CalcRodPoints(self, context: Context, output: AbstractValue) -> None:
        image = self._depth_port.Eval(context)
        if image.width() == 0 or image.height() == 0:
            output.set_value(np.zeros((0, 3)))
            return
        X_WC = self._X_WC_port.Eval(context)
        X_WE = self._X_WE_port.Eval(context) if self._use_grasp else None
        q = self._q_port.Eval(context) if self._use_joints else None
        output.set_value(self._extractor.Extract(image.data, X_WC, X_WE, q))

    def _CalcNumPoints(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, len(self._points_port.Eval(context)))
