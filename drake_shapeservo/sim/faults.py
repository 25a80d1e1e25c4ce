"""Fault injection on the camera path, for robustness tests and demos.

``DepthImageFault`` sits between a station's ``camera0.depth_image`` and the
loop. In its active time window it either blanks the image (an occlusion:
every pixel 0, the RealSense "no data" value), or writes NaN into a share of
the pixels (a driver that reports invalid depth as NaN). Outside the window
it passes the image through unchanged.

``WithDepthFault(station, fault)`` wraps a station into a Diagram with the
same ports, so ``BuildShapeServoDiagram(..., station=...)`` runs the real
loop against the faulty camera.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
)
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.common.errors import ShapeServoError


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


def WithDepthFault(station: Diagram, fault: DepthFault, *, width, height):
    """Wraps a station so its ``camera0.depth_image`` goes through a fault.

    Returns:
      A Diagram named ``station`` with the same ports as ``station``.
    """
    builder = DiagramBuilder()
    inner = builder.AddNamedSystem("inner_station", station)
    fault_system = builder.AddNamedSystem(
        "depth_fault", DepthImageFault(fault, width=width, height=height)
    )
    builder.Connect(
        inner.GetOutputPort("camera0.depth_image"),
        fault_system.get_input_port(),
    )
    for i in range(inner.num_input_ports()):
        port = inner.get_input_port(i)
        builder.ExportInput(port, port.get_name())
    for i in range(inner.num_output_ports()):
        port = inner.get_output_port(i)
        if port.get_name() == "camera0.depth_image":
            builder.ExportOutput(
                fault_system.get_output_port(), "camera0.depth_image"
            )
        else:
            builder.ExportOutput(port, port.get_name())
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram
