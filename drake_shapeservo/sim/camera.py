"""Simulated Intel RealSense D415-like depth camera (docs/design.md 3).

The camera is Drake's ``RgbdSensor`` built with only a ``DepthRenderCamera``
(the colour image is declared but never evaluated, so never rendered),
followed by a ``DepthNoise`` stage and a ``ZeroOrderHold`` at the camera
rate. Only the hold's periodic sample evaluates the chain, so one depth
render and one noise draw happen per camera frame; everything downstream
reads the held image.

Why not ``CameraConfig`` + ``ApplyCameraConfig``: it needs a plant named
"plant", always wires LCM image publishing, and samples through
``RgbdSensorDiscrete``, which holds (and so renders) the colour image every
frame as well (about 40 ms a frame more, measured here). It also has no
noise stage.

Frames. Drake's camera frame C: origin at the optical centre, +z forward
along the optical axis, +x right, +y down in the image. The sensor body
frame B coincides with C here (``X_BS`` = identity), so the sensor's
``body_pose_in_world`` output is ``X_WC``.

Intrinsics and the 65 x 40 degree FOV. A D415 depth stream is specified as
about 65 x 40 degrees. With square pixels (fx = fy) and the principal point
at the image centre, both angles cannot hold at 848x480: the vertical 40
degrees gives f = 240 / tan(20 deg) = 659.4 px and then a horizontal FOV of
2 atan(424 / 659.4) = 65.5 degrees (the horizontal 65 degrees alone would
give f = 665.5 px, a vertical 39.7 degrees). This module keeps square pixels
and defines f from the vertical FOV (``fov_y_degrees``, default 40), as
Drake's ``CameraInfo(width, height, fov_y)`` does; the horizontal FOV then
follows from the aspect ratio (65.5 deg at 848x480, 65.8 at 1280x720, 51.8
at 640x480, which the real camera also narrows). ``focal_px`` overrides the
FOV with a calibrated focal length.

Depth values. The output image is float32 z-depth in metres with the
RealSense convention 0 = no data (dropped, too close, too far). Drake's
rendered depth uses 0 for "closer than ``z_near``" and +inf for "farther
than ``z_far``" or nothing hit; the noise stage maps both to 0 whether or
not noise is enabled, so simulation and hardware images mean the same.

Renderer threads: a setting for entry points. Without a GPU, VTK renders
through Mesa's llvmpipe, which by default hands every frame to worker
threads. On this project's 2-core machines those workers fight the
simulation for the cores; rasterizing inline in the rendering thread was
measured 10-15 % faster (the station with the camera at 2.3-2.6x instead of
2.0-2.4x real time). Programs that render (the ``drake-shapeservo`` console
script, benchmarks/station_benchmark.py, benchmarks/loop_benchmark.py)
therefore set LP_NUM_THREADS=0 before the first render::

    os.environ.setdefault("LP_NUM_THREADS", "0")

(before the first GL context exists; GPU drivers ignore the variable). This
module never writes ``os.environ``: a library does not change its caller's
process environment.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    DepthRange,
    DepthRenderCamera,
    FrameId,
    FramePoseVector,
    GeometryFrame,
    GeometryId,
    GeometryInstance,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, RgbdSensor

from drake_shapeservo.scenario.camera import (
    DepthCameraConfig,
    DepthCameraConfigError,
    ValidateDepthCameraConfig,
)
from drake_shapeservo.sim.depth_noise import (
    ApplyDepthNoise,
    FrameRng,
    MapInvalidDepthToZero,
)


def CameraIntrinsicsFromConfig(config: DepthCameraConfig) -> CameraInfo:
    """Returns the pinhole intrinsics of ``config``.

    Square pixels, principal point at the image centre
    ``((width - 1) / 2, (height - 1) / 2)`` (Drake's pixel-centre
    convention), ``f = (height / 2) / tan(fov_y / 2)`` unless ``focal_px``
    is set.

    Raises:
        DepthCameraConfigError: if the config is invalid.
    """
    ValidateDepthCameraConfig(config)
    if config.focal_px is not None:
        f = float(config.focal_px)
    else:
        f = 0.5 * config.height / np.tan(0.5 * np.radians(config.fov_y_degrees))
    return CameraInfo(
        width=config.width,
        height=config.height,
        focal_x=f,
        focal_y=f,
        center_x=0.5 * config.width - 0.5,
        center_y=0.5 * config.height - 0.5,
    )


def _ClippingRange(config: DepthCameraConfig) -> ClippingRange:
    # The clipping near plane must lie in front of z_near so that surfaces
    # between them are rendered (and reported too close, i.e. 0) instead of
    # being clipped away, which would expose what lies behind them.
    near = min(0.01, 0.5 * config.z_near)
    return ClippingRange(near=near, far=2.0 * config.z_far)


def _RenderIntrinsics(info: CameraInfo) -> CameraInfo:
    # Measured with pydrake 1.51.1 RenderEngineVtk (tests/test_camera.py,
    # oblique box test): the rendered image has its principal point half a
    # pixel up-left of the CameraInfo it is given, i.e. VTK takes center_x/y
    # from the pixel corner while CameraInfo and DepthImageToPointCloud take
    # them from the pixel centre. Shifting the render intrinsics by +0.5 px
    # makes the image agree with `info`, so deprojecting with `info` puts
    # points on the surfaces (0.5 px is ~0.8 mm at 1 m, 848x480 otherwise).
    return CameraInfo(
        width=info.width(),
        height=info.height(),
        focal_x=info.focal_x(),
        focal_y=info.focal_y(),
        center_x=info.center_x() + 0.5,
        center_y=info.center_y() + 0.5,
    )


def MakeDepthRenderCamera(
    config: DepthCameraConfig, renderer_name: str | None = None
) -> DepthRenderCamera:
    """Returns Drake's depth render camera for ``config``.

    The sensor frame S coincides with the sensor body frame (``X_BS`` =
    identity). The render intrinsics are CameraIntrinsicsFromConfig(config)
    with the principal point shifted by +0.5 px to compensate for
    RenderEngineVtk's pixel-corner convention (see _RenderIntrinsics), so
    images rendered with it agree with CameraIntrinsicsFromConfig(config).

    Args:
        config: the camera model.
        renderer_name: render engine name; defaults to
            ``config.renderer_name``.
    """
    core = RenderCameraCore(
        renderer_name or config.renderer_name,
        _RenderIntrinsics(CameraIntrinsicsFromConfig(config)),
        _ClippingRange(config),
        RigidTransform(),
    )
    return DepthRenderCamera(core, DepthRange(config.z_near, config.z_far))


def FrameIndex(t: float, *, fps: float, capture_offset: float = 0.0) -> int:
    """Returns the index k of the camera frame nearest to time t [s].

    Frame k is captured at ``capture_offset + k / fps``.
    """
    return int(round((t - capture_offset) * fps))


class DepthNoise(LeafSystem):
    """Adds RealSense-like noise and dropout to a rendered depth image.

    .. pydrake_system::
        name: DepthNoise
        input_ports:
        - depth_image
        output_ports:
        - depth_image

    Input ``depth_image``: ImageDepth32F [m] in Drake's conventions (0 too
    close, +inf too far). Output ``depth_image``: ImageDepth32F [m], 0 = no
    data (see drake_shapeservo.sim.depth_noise.ApplyDepthNoise).

    The noise is a pure function of (input image, seed, frame index), the
    frame index being ``FrameIndex(context time)``. The seed is a parameter
    in the Context (its default is the constructor's ``seed``; ``SetSeed``
    changes it in one context), and the system keeps no other memory, so
    Simulator resets, cloned contexts and side-by-side diagrams reproduce
    the same frames, and two contexts of one diagram can draw different
    noise. Evaluate it at the capture times (AddDepthCamera puts it in
    front of a ZeroOrderHold for that).
    """

    def __init__(self, config: DepthCameraConfig, *, seed: int) -> None:
        """Constructs the noise stage.

        Args:
            config: the camera model (size, focal length, noise settings,
                frame rate and offset for the frame index).
            seed: scenario seed, >= 0.

        Raises:
            DepthCameraConfigError: if the config is invalid.
            DepthNoiseError: if the seed or noise parameters are invalid.
        """
        super().__init__()
        self._config = dataclasses.replace(config)
        self._info = CameraIntrinsicsFromConfig(config)
        FrameRng(seed, 0)  # Validates the seed now, not at run time.
        self._seed_index = self.DeclareAbstractParameter(
            AbstractValue.Make(int(seed))
        )
        if config.noise_enabled:
            ApplyDepthNoise(
                np.zeros((1, 1), np.float32),
                focal_px=self._info.focal_x(),
                subpixel=config.subpixel,
                baseline=config.baseline,
                dropout_probability=config.dropout_probability,
                rng=FrameRng(seed, 0),
            )
        model = AbstractValue.Make(
            ImageDepth32F(config.width, config.height, 0.0)
        )
        self._depth_in_port = self.DeclareAbstractInputPort(
            "depth_image", model
        )
        self._depth_out_port = self.DeclareAbstractOutputPort(
            "depth_image",
            alloc=model.Clone,
            calc=self._CalcDepth,
        )

    def get_depth_image_input_port(self) -> InputPort:
        return self._depth_in_port

    def get_depth_image_output_port(self) -> OutputPort:
        return self._depth_out_port

    def GetSeed(self, context: Context) -> int:
        """Returns the noise seed held in ``context``."""
        self.ValidateContext(context)
        return context.get_abstract_parameter(self._seed_index).get_value()

    def SetSeed(self, context: Context, seed: int) -> None:
        """Sets the noise seed of ``context`` (other contexts keep theirs).

        Raises:
            DepthNoiseError: if ``seed`` is not a non-negative integer.
        """
        FrameRng(seed, 0)
        self.ValidateContext(context)
        context.get_mutable_abstract_parameter(self._seed_index).set_value(
            int(seed)
        )

    def _CalcDepth(self, context: Context, output: AbstractValue) -> None:
        image = self._depth_in_port.Eval(context)
        cfg = self._config
        if image.width() != cfg.width or image.height() != cfg.height:
            raise DepthCameraConfigError(
                f"depth image is {image.width()}x{image.height()} but the "
                f"camera config says {cfg.width}x{cfg.height}; build the "
                "noise stage from the sensor's config."
            )
        clean = image.data[:, :, 0]
        out = output.get_mutable_value().mutable_data[:, :, 0]
        if cfg.noise_enabled:
            k = FrameIndex(
                context.get_time(),
                fps=cfg.fps,
                capture_offset=cfg.capture_offset,
            )
            # Written straight into the output image (no copy per frame).
            ApplyDepthNoise(
                clean,
                focal_px=self._info.focal_x(),
                subpixel=cfg.subpixel,
                baseline=cfg.baseline,
                dropout_probability=cfg.dropout_probability,
                rng=FrameRng(self.GetSeed(context), k),
                z_min=cfg.z_near,
                z_max=cfg.z_far,
                out=out,
            )
        else:
            out[:] = MapInvalidDepthToZero(clean)


class PerceptionFramePoses(LeafSystem):
    """The frame poses of a camera's own SceneGraph, from the plant's bodies.

    .. pydrake_system::
        name: PerceptionFramePoses
        input_ports:
        - body_poses
        output_ports:
        - geometry_pose

    Input ``body_poses``: the plant's body poses X_WB (a list indexed by
    BodyIndex). Output ``geometry_pose``: a FramePoseVector, X_WB for each
    frame of the camera's SceneGraph, frame ``frame_ids[k]`` following body
    ``body_indices[k]``. Stateless; evaluated when the camera renders.
    """

    def __init__(self, body_indices, frame_ids):
        super().__init__()
        self._pairs = tuple(
            (int(b), f) for b, f in zip(body_indices, frame_ids, strict=True)
        )
        self._body_poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self.DeclareAbstractOutputPort(
            "geometry_pose",
            alloc=lambda: AbstractValue.Make(FramePoseVector()),
            calc=self._CalcFramePoses,
        )

    def get_body_poses_input_port(self) -> InputPort:
        return self._body_poses_port

    def _CalcFramePoses(self, context: Context, output: AbstractValue):
        poses = self._body_poses_port.Eval(context)
        frame_poses = output.get_mutable_value()
        frame_poses.clear()
        for body, frame in self._pairs:
            frame_poses.set_value(frame, poses[body])


def AddPerceptionSceneGraph(
    builder: DiagramBuilder, plant, scene_graph: SceneGraph, *, name: str
) -> SceneGraph:
    """A SceneGraph for cameras: the plant's geometry, moved by the plant.

    Why: a SceneGraph moves the geometry in every render engine it holds
    whenever its poses are updated, and the plant's SceneGraph updates
    them on every time step (the contact query), so a render engine there
    is moved 500 times a second to render 30 frames (measured: a tenth of
    the closed loop's wall time). This SceneGraph holds a copy of the
    plant's geometry, on frames that follow the plant's bodies
    (PerceptionFramePoses); nothing else reads it, so its poses are
    updated only when a camera renders.

    The images are those of the plant's SceneGraph, bit for bit: every
    geometry with the perception role is copied (shape, pose in its frame,
    perception properties, name) and drawn at the same poses (X_WG =
    X_WB X_BG, the same arithmetic on the same numbers). The draw order
    matters too: where two rod segments overlap at a joint their depths
    tie in the depth buffer and the one drawn last wins (up to 6 um apart
    on a few dozen pixels a frame, enough to move the closed loop's final
    errors). Drake draws in the order of a hash map keyed by GeometryId, so
    the copy gets the same map: every geometry is copied (those without
    the perception role as role-less placeholders), in id order, with the
    same spacing between ids as the originals' (tests/test_loop_speed.py
    compares the images).

    Call after ``plant`` is finalized; later changes to ``scene_graph`` are
    not copied.

    Args:
      builder: the builder holding ``plant`` and ``scene_graph``.
      plant: the finalized MultibodyPlant registered with ``scene_graph``.
      scene_graph: the plant's SceneGraph.
      name: the new SceneGraph's name (its poses system is
        ``{name}_poses``).

    Returns:
      The new SceneGraph (no render engine yet: AddDepthCamera adds one).
    """
    inspector = scene_graph.model_inspector()
    camera_scene = builder.AddNamedSystem(name, SceneGraph())
    source = camera_scene.RegisterSource(f"{plant.get_name()}_perception")
    frames = {}  # plant's frame id -> (body index, the copy's frame id)
    originals = inspector.GetAllGeometryIds()  # In id order.
    first_id = None
    for geometry in originals:
        copy = _CopyGeometry(
            inspector,
            geometry,
            None
            if first_id is None
            else first_id + geometry.get_value() - originals[0].get_value(),
        )
        if first_id is None:
            first_id = copy.id().get_value()
        frame = inspector.GetFrameId(geometry)
        if frame == inspector.world_frame_id():
            camera_scene.RegisterAnchoredGeometry(source, copy)
            continue
        if frame not in frames:
            frames[frame] = (
                plant.GetBodyFromFrameId(frame).index(),
                camera_scene.RegisterFrame(
                    source, GeometryFrame(inspector.GetName(frame))
                ),
            )
        camera_scene.RegisterGeometry(source, frames[frame][1], copy)
    poses = builder.AddNamedSystem(
        f"{name}_poses",
        PerceptionFramePoses(
            [b for b, _ in frames.values()], [f for _, f in frames.values()]
        ),
    )
    builder.Connect(
        plant.get_body_poses_output_port(), poses.get_body_poses_input_port()
    )
    builder.Connect(
        poses.get_output_port(), camera_scene.get_source_pose_port(source)
    )
    return camera_scene


def _CopyGeometry(inspector, geometry, id_value: int | None):
    """A GeometryInstance like ``geometry`` (perception role only), with
    GeometryId ``id_value`` (None: the next one). Ids come from a global
    counter: instances are made until the counter reaches ``id_value``."""

    def Make():
        return GeometryInstance(
            X_PG=inspector.GetPoseInFrame(geometry),
            shape=inspector.GetShape(geometry),
            name=inspector.GetName(geometry),
        )

    copy = Make()
    if id_value is not None and copy.id().get_value() < id_value:
        # Take the ids in between bare, from the same counter (no shape
        # copied for each), then make the copy.
        for _ in range(id_value - copy.id().get_value() - 1):
            GeometryId.get_new_id()
        copy = Make()
    if id_value is not None and copy.id().get_value() != id_value:
        raise RuntimeError(
            f"could not copy geometry {inspector.GetName(geometry)} with id "
            f"{id_value} (got {copy.id().get_value()}): something else took "
            "GeometryIds while the camera's SceneGraph was built."
        )
    properties = inspector.GetPerceptionProperties(geometry)
    if properties is not None:
        copy.set_perception_properties(properties)
    return copy


@dataclasses.dataclass
class DepthCameraPorts:
    """What AddDepthCamera returns.

    Attributes:
        depth_image: held noisy ImageDepth32F [m] (0 = no data), one new
            image per frame.
        X_WC: RigidTransform-valued port, pose of camera frame C in W.
        camera_info: the intrinsics.
        sensor: the RgbdSensor (depth only).
    """

    depth_image: OutputPort
    X_WC: OutputPort
    camera_info: CameraInfo
    sensor: RgbdSensor


def AddDepthCamera(
    builder: DiagramBuilder,
    scene_graph: SceneGraph,
    *,
    config: DepthCameraConfig,
    X_PC: RigidTransform,
    parent_frame_id: FrameId | None = None,
    seed: int,
    name: str = "camera0",
) -> DepthCameraPorts:
    """Adds a depth-only RealSense-like camera to ``builder``.

    Adds the render engine ``config.renderer_name`` (RenderEngineVtk) to
    ``scene_graph`` if missing, then the systems ``{name}_sensor``
    (RgbdSensor, depth camera only), ``{name}_noise`` (DepthNoise) and
    ``{name}_hold`` (ZeroOrderHold at ``config.fps`` with offset
    ``config.capture_offset``). Before the first capture the held image is
    all zeros (no data).

    Args:
        builder: the diagram builder holding ``scene_graph``.
        scene_graph: the SceneGraph to render.
        config: the camera model.
        X_PC: pose of the camera frame C (+z optical axis, +x right, +y
            down) in the parent frame P.
        parent_frame_id: SceneGraph frame P; the world frame by default.
        seed: noise seed from the scenario, >= 0.
        name: camera name, prefix of the subsystem names.

    Returns:
        The held depth image port, the X_WC port, the intrinsics and the
        sensor.

    Raises:
        DepthCameraConfigError: if the config is invalid.
        DepthNoiseError: if the seed or noise parameters are invalid.
    """
    ValidateDepthCameraConfig(config)
    if not scene_graph.HasRenderer(config.renderer_name):
        scene_graph.AddRenderer(
            config.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams())
        )
    if parent_frame_id is None:
        parent_frame_id = scene_graph.world_frame_id()
    sensor = builder.AddNamedSystem(
        f"{name}_sensor",
        RgbdSensor(
            parent_id=parent_frame_id,
            X_PB=X_PC,
            depth_camera=MakeDepthRenderCamera(config),
        ),
    )
    builder.Connect(
        scene_graph.get_query_output_port(), sensor.query_object_input_port()
    )
    noise = builder.AddNamedSystem(
        f"{name}_noise", DepthNoise(config, seed=seed)
    )
    builder.Connect(
        sensor.depth_image_32F_output_port(),
        noise.get_depth_image_input_port(),
    )
    hold = builder.AddNamedSystem(
        f"{name}_hold",
        ZeroOrderHold(
            period_sec=1.0 / config.fps,
            abstract_model_value=AbstractValue.Make(
                ImageDepth32F(config.width, config.height, 0.0)
            ),
            offset_sec=config.capture_offset,
        ),
    )
    builder.Connect(noise.get_depth_image_output_port(), hold.get_input_port())
    return DepthCameraPorts(
        depth_image=hold.get_output_port(),
        X_WC=sensor.body_pose_in_world_output_port(),
        camera_info=CameraIntrinsicsFromConfig(config),
        sensor=sensor,
    )


def DeprojectDepthImage(
    depth: np.ndarray,
    camera_info: CameraInfo,
    X_WC: RigidTransform | None = None,
) -> np.ndarray:
    """Returns the points of the valid pixels of a depth image.

    Pixel (u, v) = (column, row) with z-depth z > 0 and finite maps to
    ``p_C = [(u - cx) z / fx, (v - cy) z / fy, z]`` and then
    ``p_W = X_WC p_C``. Points come in row-major pixel order (the order
    Drake's DepthImageToPointCloud uses, which however keeps invalid pixels
    as NaN columns).

    Args:
        depth: (H, W) or (H, W, 1) z-depth [m]; 0, inf and NaN are skipped.
        camera_info: the intrinsics; sizes must match ``depth``.
        X_WC: camera pose in W; identity (points in C) if None.

    Returns:
        (N, 3) points [m] in W.

    Raises:
        DepthCameraConfigError: if the image size does not match.
    """
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.shape != (camera_info.height(), camera_info.width()):
        raise DepthCameraConfigError(
            f"depth image shape {depth.shape} does not match camera_info "
            f"{camera_info.height()}x{camera_info.width()} (rows x cols)."
        )
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u].astype(float)
    p_C = np.column_stack(
        [
            (u - camera_info.center_x()) * z / camera_info.focal_x(),
            (v - camera_info.center_y()) * z / camera_info.focal_y(),
            z,
        ]
    )
    if X_WC is None:
        return p_C
    return (X_WC.rotation().matrix() @ p_C.T).T + X_WC.translation()
