"""The faults section of a scenario: what a real cell gets wrong.

A real cell's camera is not quite where its calibration says, its rod clamp
not quite where it was measured, its images arrive late and some never
arrive. The simulated station (``drake_shapeservo.sim``) simulates each of
these; the controller and perception keep believing the scenario's numbers
(``camera.X_WC`` or ``look_from``/``look_at``, ``X_WF``), as they would on a
real cell. The rod's model is the one belief that can also be wrong the
other way round: the centreline controller's model of the rod (its
Young's modulus and length, ``ModelRod``) may be told to differ from the
simulated rod (``scenario.rod``). Every default is "no fault", so a
scenario without a ``faults`` section simulates exactly what it did before
the section existed. The
hardware station ignores the section: a real cell has its own faults.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_shapeservo.scenario.rod import RodConfig

MAX_IMAGE_LATENCY = 0.1
"""Largest ``image_latency`` accepted, s (a slow USB or network link)."""

MAX_DROPPED_FRAME_FRACTION = 0.1
"""Largest ``dropped_frame_fraction`` accepted (a lossy link)."""

MODEL_MODULUS_SCALE_RANGE = (0.5, 2.0)
"""The ``model_youngs_modulus_scale`` accepted: a model's stiffness off by
up to a factor of 2 either way (issue 11's benchmark)."""

MODEL_LENGTH_SCALE_RANGE = (0.97, 1.03)
"""The ``model_length_scale`` accepted: a rod measured up to 3 % off."""


@dc.dataclass
class CellFaultsConfig:
    """The faults of a real cell, simulated in the loop (default: none).

    Frames: W world, C the camera as calibrated (``camera.CalcX_WC()``), Ct
    where the camera truly is, F the clamp as measured (``X_WF``).

    Attributes:
      camera_translation_error: p_CCt, where the true camera's origin lies
        in the calibrated camera frame C (3,), m. The simulated camera
        renders from X_WCt = X_WC X_CCt; ``camera0.X_WC`` and everything
        the controller reads keep the calibrated X_WC.
      camera_rpy_error_deg: R_CCt, the true camera's orientation in C, as
        roll-pitch-yaw (3,), deg.
      clamp_position_error: p_FFt_W, how far the real clamp lies from the
        measured X_WF, in W (3,), m. The simulated rod is clamped there;
        the controller's arc model and perception keep X_WF.
      image_latency: how late each depth image reaches the loop, s, in
        [0, MAX_IMAGE_LATENCY]: the image captured at t is the newest one
        the loop can read from t + image_latency on.
      dropped_frame_fraction: share of camera frames that never reach the
        loop, in [0, MAX_DROPPED_FRAME_FRACTION]; the loop keeps the image
        it had. Which frames drop follows from the scenario's seed.
      model_youngs_modulus_scale: the controller's rod model believes
        Young's modulus is this many times the simulated rod's, in
        MODEL_MODULUS_SCALE_RANGE (the centreline path's model Jacobian,
        ``ModelRod``; the arc path has no stiffness to get wrong).
      model_length_scale: the controller (its rod model and the centreline
        estimator) believes the rod is this many times as long as the
        simulated one, in MODEL_LENGTH_SCALE_RANGE.

    The clamp the controller's rod model uses is the measured ``X_WF``, so
    ``clamp_position_error`` is a model error too.
    """

    camera_translation_error: list[float] = dc.field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    camera_rpy_error_deg: list[float] = dc.field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    clamp_position_error: list[float] = dc.field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    image_latency: float = 0.0
    dropped_frame_fraction: float = 0.0
    model_youngs_modulus_scale: float = 1.0
    model_length_scale: float = 1.0

    def X_CCt(self) -> RigidTransform:
        """The true camera's pose in the calibrated camera frame C."""
        rpy = np.deg2rad(np.asarray(self.camera_rpy_error_deg, dtype=float))
        return RigidTransform(
            RollPitchYaw(rpy),
            np.asarray(self.camera_translation_error, dtype=float),
        )

    def HasCameraPoseError(self) -> bool:
        """Whether the camera is not where its calibration says."""
        return any(self.camera_translation_error) or any(
            self.camera_rpy_error_deg
        )

    def HasImageFaults(self) -> bool:
        """Whether images reach the loop late or not at all."""
        return self.image_latency > 0.0 or self.dropped_frame_fraction > 0.0

    def HasModelMismatch(self) -> bool:
        """Whether the controller's rod model differs from the simulated
        rod in stiffness or length."""
        return (
            self.model_youngs_modulus_scale != 1.0
            or self.model_length_scale != 1.0
        )

    def ModelRod(self, rod: RodConfig) -> RodConfig:
        """The rod the controller believes in: ``rod`` (the simulated one)
        with its Young's modulus and length scaled as the fields say."""
        return dc.replace(
            rod,
            youngs_modulus=rod.youngs_modulus
            * float(self.model_youngs_modulus_scale),
            length=rod.length * float(self.model_length_scale),
        )
