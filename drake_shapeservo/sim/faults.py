"""Fault injection on the camera path and a real cell's (docs/design.md 3).

Depth-image faults, for robustness tests and demos. ``DepthImageFault`` sits
between a station's ``camera0.depth_image`` and the loop. In its active time
window it either blanks the image (an occlusion: every pixel 0, the
RealSense "no data" value), or writes NaN into a share of the pixels (a
driver that reports invalid depth as NaN). Outside the window it passes the
image through unchanged. ``WithDepthFault(station, fault)`` wraps a station
into a Diagram with the same ports, so ``BuildShapeServoDiagram(...,
station=...)`` runs the real loop against the faulty camera.

A real cell's faults (``scenario.faults``, a CellFaultsConfig):

- where the camera and the clamp truly are (``TrueCameraPose``,
  ``TrueClampPose``): the simulated station renders from and clamps the rod
  at these, while the controller keeps the scenario's calibrated poses;
- images that arrive late (``ImageLatency``) or never (``FrameDrops``):
  ``WithImageFaults`` routes the station's image through both, and
  ``diagram.MakeShapeServoStation`` does so when the scenario has them.

Both image systems hold their memory in the Context (abstract state) and
update with the camera: at its frame times, the times its ZeroOrderHold
samples. In that event both read the image held before the frame, so they
know every image by its frame index without a second clock.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
)
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import DepthCameraConfig, Scenario
from drake_shapeservo.scenario.faults import CellFaultsConfig

_IMAGE_PORT = "camera0.depth_image"

# Slack of the arrival test "captured + latency <= t", s: keeps an image
# that arrives exactly at a frame time from missing it by rounding.
_TIME_SLACK = 1e-9

# Entropy that sets the drop decisions apart from the depth noise, whose
# generators are seeded with [seed, frame] (depth_noise.FrameRng).
_DROP_STREAM = 0x44524F50


class FaultConfigError(ShapeServoError, ValueError):
    """A fault's parameters are invalid."""


@dc.dataclass(frozen=True)
class DepthFault:
    """What goes wrong with the depth image, and when.

    Attributes:
      kind: "occlusion" (all pixels 0) or "nan" (a share of pixels NaN).
      t_start: start of the fault, s.
      t_end: end of the fault, s (exclusive).
      nan_fraction: share of pixels set to NaN for kind "nan".
      seed: which pixels are NaN (fixed for the whole window).
    """

    kind: str = "occlusion"
    t_start: float = 0.0
    t_end: float = float("inf")
    nan_fraction: float = 0.2
    seed: int = 0

    def Validate(self) -> None:
        if self.kind not in ("occlusion", "nan"):
            raise FaultConfigError(
                f"DepthFault.kind '{self.kind}' is not 'occlusion' or 'nan'."
            )
        if not self.t_start < self.t_end:
            raise FaultConfigError(
                f"DepthFault needs t_start < t_end; got {self.t_start} and "
                f"{self.t_end}."
            )
        if not 0.0 <= self.nan_fraction <= 1.0:
            raise FaultConfigError(
                "DepthFault.nan_fraction must lie in [0, 1]; got "
                f"{self.nan_fraction}."
            )


class DepthImageFault(LeafSystem):
    """Corrupts a depth image during a time window.

    .. pydrake_system::
        name: DepthImageFault
        input_ports:
        - depth_image
        output_ports:
        - depth_image

    The output is a function of the input, the time and the NaN mask. The
    mask (which pixels a "nan" fault spoils, (height, width) bool) is a
    parameter in the Context, drawn from ``fault.seed`` by default;
    ``SetNanMask`` changes it in one context. The system keeps no other
    memory, so cloned contexts and Simulator resets behave alike.
    """

    def __init__(self, fault: DepthFault, *, width: int, height: int):
        super().__init__()
        fault.Validate()
        self._fault = fault
        model = AbstractValue.Make(ImageDepth32F(width, height, 0.0))
        self._input = self.DeclareAbstractInputPort("depth_image", model)
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: model.Clone(), self._Calc
        )
        rng = np.random.default_rng(fault.seed)
        self._nan_mask_index = self.DeclareAbstractParameter(
            AbstractValue.Make(rng.random((height, width)) < fault.nan_fraction)
        )

    def GetNanMask(self, context: Context) -> np.ndarray:
        """Returns the (height, width) bool NaN mask held in ``context``."""
        self.ValidateContext(context)
        return context.get_abstract_parameter(self._nan_mask_index).get_value()

    def SetNanMask(self, context: Context, mask: np.ndarray) -> None:
        """Sets the NaN mask of ``context`` (other contexts keep theirs).

        Raises:
            FaultConfigError: if ``mask`` is not a bool array of the
                default mask's shape (height, width).
        """
        mask = np.asarray(mask)
        shape = self.GetNanMask(context).shape
        if mask.dtype != bool or mask.shape != shape:
            raise FaultConfigError(
                f"the NaN mask must be a bool array of shape {shape} "
                f"(height, width); got {mask.dtype} {mask.shape}."
            )
        context.get_mutable_abstract_parameter(self._nan_mask_index).set_value(
            np.array(mask, copy=True)
        )

    def _Calc(self, context, output):
        image = self._input.Eval(context)
        t = context.get_time()
        out = output.get_mutable_value()
        out.resize(image.width(), image.height())
        data = np.array(image.data, copy=True)
        if self._fault.t_start <= t < self._fault.t_end:
            if self._fault.kind == "occlusion":
                data[:] = 0.0
            else:
                data[self.GetNanMask(context)] = np.nan
        out.mutable_data[:] = data


def TrueCameraPose(scenario: Scenario) -> RigidTransform:
    """X_WCt: where the camera truly is (its calibration moved by the fault).

    X_WCt = X_WC X_CCt, X_WC the calibrated pose (``camera.CalcX_WC()``) and
    X_CCt from ``faults.camera_translation_error`` and
    ``camera_rpy_error_deg``; X_WC itself without a camera fault.
    """
    X_WC = scenario.camera.CalcX_WC()
    if not scenario.faults.HasCameraPoseError():
        return X_WC
    return X_WC.multiply(scenario.faults.X_CCt())


def TrueClampPose(scenario: Scenario) -> RigidTransform:
    """X_WFt: where the clamp truly is (X_WF moved by the position fault)."""
    X_WF = scenario.X_WF.GetDeterministicValue()
    p_FFt_W = np.asarray(scenario.faults.clamp_position_error, dtype=float)
    return RigidTransform(X_WF.rotation(), X_WF.translation() + p_FFt_W)


def IsFrameDropped(seed: int, frame_index: int, fraction: float) -> bool:
    """Whether frame ``frame_index`` (0: the first capture) never arrives.

    A pure function of (seed, frame index): a uniform draw from a generator
    seeded with both, below ``fraction``.
    """
    if fraction <= 0.0:
        return False
    rng = np.random.default_rng([int(seed), int(frame_index), _DROP_STREAM])
    return bool(rng.random() < fraction)


def _Pixels(image: ImageDepth32F) -> bytes:
    # Immutable bytes: cloning a context (a deep copy of the state) shares
    # them instead of copying every image.
    return np.ascontiguousarray(image.data[:, :, 0], dtype=np.float32).tobytes()


def _WriteImage(output, width: int, height: int, pixels) -> None:
    out = output.get_mutable_value()
    out.resize(width, height)
    if isinstance(pixels, bytes):
        pixels = np.frombuffer(pixels, np.float32).reshape(height, width)
    out.mutable_data[:, :, 0] = pixels


def _DeclareImagePorts(
    system: LeafSystem,
    config: DepthCameraConfig,
    calc,
    *,
    state_index,
    uses_time: bool,
):
    """Declares the ``depth_image`` ports; returns the input port.

    The output depends on the input, the abstract state ``state_index`` and
    (if ``uses_time``) the time, and on nothing else: downstream caches (the
    cloud processor's) stay valid between frames when time does not count.
    """
    model = AbstractValue.Make(ImageDepth32F(config.width, config.height, 0.0))
    input_port = system.DeclareAbstractInputPort("depth_image", model)
    prerequisites = {
        system.input_port_ticket(input_port.get_index()),
        system.abstract_state_ticket(state_index),
    }
    if uses_time:
        prerequisites.add(system.time_ticket())
    system.DeclareAbstractOutputPort(
        "depth_image",
        model.Clone,
        calc,
        prerequisites_of_calc=prerequisites,
    )
    return input_port


@dc.dataclass(frozen=True)
class _Ring:
    # ImageLatency's abstract state: how many frame events have passed
    # (the input then holds frame count - 1), and frame j's pixels in slot
    # j % len(frames) for the len(frames) frames before it (None: none yet).
    count: int
    frames: tuple


class ImageLatency(LeafSystem):
    """Delays the camera's depth images: each reaches the loop late.

    .. pydrake_system::
        name: ImageLatency
        input_ports:
        - depth_image
        output_ports:
        - depth_image

    The input must be an image held between the camera's frame times
    capture_offset + j / fps (the station's ``camera0.depth_image``). The
    output at time t is frame j, the newest with capture_offset + j / fps +
    latency <= t: the input itself when that is the frame it holds, else a
    past frame from the abstract state, a ring buffer of the last
    ceil(latency fps) + 1 frames; an image of zeros (no data) until the
    first frame arrives. Latency 0 passes the input through at every time.

    Args:
      latency: how late each image arrives, s (>= 0, finite).
      camera: the camera model (image size, frame rate and offset).
    """

    def __init__(self, latency: float, *, camera: DepthCameraConfig):
        super().__init__()
        if not (math.isfinite(latency) and latency >= 0.0):
            raise FaultConfigError(
                f"ImageLatency needs a finite latency >= 0 s; got {latency}."
            )
        self._latency = float(latency)
        self._size = (camera.width, camera.height)
        self._period = 1.0 / camera.fps
        self._offset = camera.capture_offset
        capacity = math.ceil(self._latency / self._period - 1e-9) + 1
        self._ring_index = self.DeclareAbstractState(
            AbstractValue.Make(_Ring(count=0, frames=(None,) * capacity))
        )
        self._input = _DeclareImagePorts(
            self,
            camera,
            self._CalcImage,
            state_index=self._ring_index,
            # Without latency the output is the input at every time.
            uses_time=self._latency > 0.0,
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._period, self._offset, self._Store
        )

    def GetRing(self, context: Context) -> _Ring:
        """The ring buffer held in ``context`` (count and frames)."""
        self.ValidateContext(context)
        return context.get_abstract_state(self._ring_index).get_value()

    def _Store(self, context, state):
        # This event is the camera's frame time: the input still holds the
        # frame before it, count - 1.
        ring = self.GetRing(context)
        frames = list(ring.frames)
        held = ring.count - 1
        if held >= 0:
            frames[held % len(frames)] = _Pixels(self._input.Eval(context))
        state.get_mutable_abstract_state(self._ring_index).set_value(
            _Ring(count=ring.count + 1, frames=tuple(frames))
        )

    def _CalcImage(self, context, output):
        ring = self.GetRing(context)
        held = ring.count - 1
        t = context.get_time() + _TIME_SLACK
        arrived = math.floor((t - self._latency - self._offset) / self._period)
        if held < 0 or arrived >= held:
            pixels = self._input.Eval(context).data[:, :, 0]
        elif arrived < 0 or held - arrived > len(ring.frames):
            pixels = 0.0
        else:
            pixels = ring.frames[arrived % len(ring.frames)]
        _WriteImage(output, *self._size, pixels)


@dc.dataclass(frozen=True)
class _Delivery:
    # FrameDrops' abstract state: how many frame events have passed (the
    # input then holds frame count - 1), and the pixels of the last frame
    # delivered before it.
    count: int
    held: bytes


class FrameDrops(LeafSystem):
    """Drops camera frames: a dropped frame never reaches the loop.

    .. pydrake_system::
        name: FrameDrops
        input_ports:
        - depth_image
        output_ports:
        - depth_image

    The input must be an image held between the camera's frame times (the
    station's ``camera0.depth_image``). Frame j is dropped when
    ``IsFrameDropped(seed, j, fraction)``; while the input holds a dropped
    frame the output is the last frame delivered before it (held in the
    abstract state), else the input. Fraction 0 passes the input through.

    Args:
      fraction: the share of frames dropped, in [0, 1).
      seed: which frames drop (the scenario's seed, >= 0).
      camera: the camera model (image size, frame rate and offset).
    """

    def __init__(
        self, fraction: float, *, seed: int, camera: DepthCameraConfig
    ):
        super().__init__()
        if not 0.0 <= fraction < 1.0:
            raise FaultConfigError(
                f"FrameDrops needs a fraction in [0, 1); got {fraction}."
            )
        if int(seed) != seed or seed < 0:
            raise FaultConfigError(
                f"FrameDrops needs a seed >= 0 (the scenario's); got {seed}."
            )
        self._fraction = float(fraction)
        self._seed = int(seed)
        self._size = (camera.width, camera.height)
        no_data = np.zeros((camera.height, camera.width), np.float32)
        self._delivery_index = self.DeclareAbstractState(
            AbstractValue.Make(_Delivery(count=0, held=no_data.tobytes()))
        )
        self._input = _DeclareImagePorts(
            self,
            camera,
            self._CalcImage,
            state_index=self._delivery_index,
            uses_time=False,
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            1.0 / camera.fps, camera.capture_offset, self._Deliver
        )

    def IsDropped(self, frame_index: int) -> bool:
        """Whether frame ``frame_index`` (0: the first capture) drops."""
        if frame_index < 0:  # the image before the first capture
            return False
        return IsFrameDropped(self._seed, frame_index, self._fraction)

    def GetDelivery(self, context: Context) -> _Delivery:
        """The state held in ``context`` (count and last delivered image)."""
        self.ValidateContext(context)
        return context.get_abstract_state(self._delivery_index).get_value()

    def _Deliver(self, context, state):
        # This event is the camera's frame time: the input still holds the
        # frame before it, count - 1.
        delivery = self.GetDelivery(context)
        held = delivery.held
        if not self.IsDropped(delivery.count - 1):
            held = _Pixels(self._input.Eval(context))
        state.get_mutable_abstract_state(self._delivery_index).set_value(
            _Delivery(count=delivery.count + 1, held=held)
        )

    def _CalcImage(self, context, output):
        delivery = self.GetDelivery(context)
        if self.IsDropped(delivery.count - 1):
            pixels = delivery.held
        else:
            pixels = self._input.Eval(context).data[:, :, 0]
        _WriteImage(output, *self._size, pixels)


def WithImageFaults(
    station: Diagram,
    faults: CellFaultsConfig,
    *,
    camera: DepthCameraConfig,
    seed: int,
) -> Diagram:
    """Wraps a station so its images arrive late, or not at all.

    ``camera0.depth_image`` goes through FrameDrops (``faults.
    dropped_frame_fraction``, seeded with ``seed``), then ImageLatency
    (``faults.image_latency``), in that order: a frame is lost at the
    camera's end of the link, and what is not lost arrives late.

    Args:
      station: a simulated station (its image held at ``camera``'s rate).
      faults: the scenario's faults (the image ones apply).
      camera: the station's camera model.
      seed: the scenario's seed.

    Returns:
      A Diagram named ``station`` with the same ports as ``station``.
    """
    return _WithImageStages(
        station,
        [
            (
                "frame_drops",
                FrameDrops(
                    faults.dropped_frame_fraction, seed=seed, camera=camera
                ),
            ),
            (
                "image_latency",
                ImageLatency(faults.image_latency, camera=camera),
            ),
        ],
    )


def WithDepthFault(station: Diagram, fault: DepthFault, *, width, height):
    """Wraps a station so its ``camera0.depth_image`` goes through a fault.

    Returns:
      A Diagram named ``station`` with the same ports as ``station``.
    """
    return _WithImageStages(
        station,
        [("depth_fault", DepthImageFault(fault, width=width, height=height))],
    )


def _WithImageStages(station: Diagram, stages: list) -> Diagram:
    """Routes ``camera0.depth_image`` through ``stages`` [(name, system)].

    Each system has one input and one output port; the first reads the
    station's image, the last one's output is exported in its place.

    Returns:
      A Diagram named ``station`` with the same ports as ``station``, the
      station inside it named ``inner_station``.
    """
    builder = DiagramBuilder()
    inner = builder.AddNamedSystem("inner_station", station)
    image = inner.GetOutputPort(_IMAGE_PORT)
    for name, system in stages:
        builder.AddNamedSystem(name, system)
        builder.Connect(image, system.get_input_port())
        image = system.get_output_port()
    for i in range(inner.num_input_ports()):
        port = inner.get_input_port(i)
        builder.ExportInput(port, port.get_name())
    for i in range(inner.num_output_ports()):
        port = inner.get_output_port(i)
        name = port.get_name()
        builder.ExportOutput(image if name == _IMAGE_PORT else port, name)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram
