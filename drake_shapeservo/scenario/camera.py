"""The depth camera's section of a scenario: intrinsics, rate, noise, pose.

Frames: W world, C the camera (Drake's convention: +z along the optical axis,
+x right, +y down in the image).
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses
import dataclasses as dc
import numbers

import numpy as np
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.common.errors import ShapeServoError


class DepthCameraConfigError(ShapeServoError, ValueError):
    """Raised for an invalid DepthCameraConfig or camera geometry."""


@dataclasses.dataclass
class DepthCameraConfig:
    """Depth camera model; loadable with ``yaml_load_typed``.

    Defaults are an Intel RealSense D415 depth stream at 848x480, 30 Hz.

    Attributes:
        width: image width [pixels] (D415 modes: 1280, 848, 640).
        height: image height [pixels] (720, 480, 480).
        fov_y_degrees: vertical field of view [deg]; with square pixels it
            sets the focal length (see the module docstring).
        focal_px: focal length [pixels]; when set it overrides
            ``fov_y_degrees`` (e.g. from a calibration).
        fps: frame rate [Hz].
        capture_offset: time of the first frame [s], >= 0.
        z_near: smallest measurable depth [m]; closer surfaces give 0.
        z_far: largest reported depth [m]; farther surfaces give 0.
        noise_enabled: whether to add stereo depth noise and dropout; when
            False the image is only mapped to the 0 = no-data convention.
        subpixel: RMS disparity matching error [pixels].
        baseline: stereo baseline [m].
        dropout_probability: probability that a valid pixel reads 0.
        renderer_name: SceneGraph render engine to use (added as a
            ``RenderEngineVtk`` if the SceneGraph does not have it).
    """

    width: int = 848
    height: int = 480
    fov_y_degrees: float = 40.0
    focal_px: float | None = None
    fps: float = 30.0
    capture_offset: float = 0.0
    z_near: float = 0.16
    z_far: float = 4.0
    noise_enabled: bool = True
    subpixel: float = 0.08
    baseline: float = 0.055
    dropout_probability: float = 0.01
    renderer_name: str = "vtk"


def _CameraFieldError(name: str, rule: str, value) -> DepthCameraConfigError:
    return DepthCameraConfigError(
        f"DepthCameraConfig.{name} must be {rule}; got {value!r}."
    )


def _IsPositiveInteger(value) -> bool:
    return (
        isinstance(value, numbers.Integral)
        and not isinstance(value, bool)
        and value > 0
    )


def _IsPositiveFinite(value) -> bool:
    return bool(np.isfinite(value) and value > 0.0)


def ValidateDepthCameraConfig(config: DepthCameraConfig) -> None:
    """Checks the ranges of a camera config's fields.

    Raises:
        DepthCameraConfigError: naming the first field out of range as
            ``DepthCameraConfig.<field>`` and the range it must lie in.
    """
    for name in ("width", "height"):
        value = getattr(config, name)
        if not _IsPositiveInteger(value):
            raise _CameraFieldError(name, "a positive integer [pixels]", value)
    if config.focal_px is None:
        # NaN fails both comparisons and is refused with the rest.
        if not 0.0 < config.fov_y_degrees < 180.0:
            raise _CameraFieldError(
                "fov_y_degrees", "in (0, 180) [deg]", config.fov_y_degrees
            )
    elif not _IsPositiveFinite(config.focal_px):
        raise _CameraFieldError(
            "focal_px", "finite and > 0 [pixels], or None", config.focal_px
        )
    if not _IsPositiveFinite(config.fps):
        raise _CameraFieldError("fps", "finite and > 0 [Hz]", config.fps)
    if not (np.isfinite(config.capture_offset) and config.capture_offset >= 0):
        raise _CameraFieldError(
            "capture_offset", "finite and >= 0 [s]", config.capture_offset
        )
    for name in ("z_near", "z_far"):
        value = getattr(config, name)
        if not _IsPositiveFinite(value):
            raise _CameraFieldError(name, "finite and > 0 [m]", value)
    if not config.z_near < config.z_far:
        raise _CameraFieldError(
            "z_near",
            f"below z_far ({config.z_far!r} m), the farthest reported depth",
            config.z_near,
        )


def CameraPoseLookingAt(
    p_W_eye: np.ndarray,
    p_W_target: np.ndarray,
    up_W: np.ndarray = (0.0, 0.0, 1.0),
) -> RigidTransform:
    """Returns X_WC of a camera at ``p_W_eye`` looking at ``p_W_target``.

    Drake's camera convention: +z_C along the line of sight, +x_C to the
    right in the image, +y_C down; ``up_W`` points up in the image (it
    need not be perpendicular to the line of sight).

    Args:
        p_W_eye: camera position in W [m], (3,).
        p_W_target: point the optical axis passes through, in W [m], (3,).
        up_W: approximate image-up direction in W, (3,).

    Raises:
        DepthCameraConfigError: if eye and target coincide or up_W is
            parallel to the line of sight.
    """
    p_W_eye = np.asarray(p_W_eye, dtype=float).reshape(3)
    sight = np.asarray(p_W_target, dtype=float).reshape(3) - p_W_eye
    if np.linalg.norm(sight) < 1e-9:
        raise DepthCameraConfigError(
            "p_W_eye and p_W_target coincide; the camera needs a direction "
            "to look in."
        )
    z = sight / np.linalg.norm(sight)
    x = np.cross(z, np.asarray(up_W, dtype=float).reshape(3))
    if np.linalg.norm(x) < 1e-9 * max(1.0, np.linalg.norm(up_W)):
        raise DepthCameraConfigError(
            f"up_W {np.asarray(up_W).tolist()} is parallel to the line of "
            "sight; pick an up direction across it."
        )
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), p_W_eye)


@dc.dataclass
class CameraSection:
    """The depth camera and where it is (its calibration, on hardware).

    Give the pose either as ``X_WC`` or, more readably, as an eye point and
    a target point (``look_from``, ``look_at``, optional ``up``), which
    override ``X_WC`` when given.

    Attributes:
      config: intrinsics, rate and noise model.
      X_WC: pose of the camera frame C in W (Drake's convention: +z along
        the optical axis, +x right, +y down in the image).
      look_from: camera position in W (3,), m.
      look_at: point in W the optical axis goes through (3,), m.
      up: direction in W that appears up in the image.
    """

    config: DepthCameraConfig = dc.field(default_factory=DepthCameraConfig)
    X_WC: Transform = dc.field(default_factory=Transform)
    look_from: list[float] = dc.field(default_factory=list)
    look_at: list[float] = dc.field(default_factory=list)
    up: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])

    def CalcX_WC(self) -> RigidTransform:
        """The camera pose X_WC in W."""
        if self.look_at:
            return CameraPoseLookingAt(
                np.asarray(self.look_from, dtype=float),
                np.asarray(self.look_at, dtype=float),
                np.asarray(self.up, dtype=float),
            )
        return self.X_WC.GetDeterministicValue()
