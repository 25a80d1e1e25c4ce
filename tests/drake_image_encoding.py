"""Test helper: depth images encoded by Drake's own ImageToLcmImageArrayT.

Shared by the tests of the image decoder and of the hardware station, so
both feed the project's receiver exactly the bytes Drake publishes.
"""

from drake import lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import (
    ImageDepth32F,
    ImageToLcmImageArrayT,
    PixelType,
)

_CHANNEL = "DRAKE_IMAGE_ENCODING"


def DrakeEncodedDepth(image, *, do_compress: bool) -> bytes:
    """The lcmt_image_array bytes Drake sends for an ImageDepth32F or
    ImageDepth16U (frame name "camera0")."""
    pixel_type = (
        PixelType.kDepth32F
        if isinstance(image, ImageDepth32F)
        else PixelType.kDepth16U
    )
    lcm = DrakeLcm("memq://")
    raw = []
    lcm.Subscribe(channel=_CHANNEL, handler=raw.append)
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(image)))
    to_lcm = builder.AddSystem(ImageToLcmImageArrayT(do_compress=do_compress))
    port = to_lcm.DeclareImageInputPort[pixel_type]("camera0")
    builder.Connect(source.get_output_port(), port)
    publisher = builder.AddSystem(
        LcmPublisherSystem.Make(
            channel=_CHANNEL,
            lcm_type=lcmt_image_array,
            lcm=lcm,
            use_cpp_serializer=True,
        )
    )
    builder.Connect(
        to_lcm.image_array_t_msg_output_port(), publisher.get_input_port()
    )
    sender = builder.Build()
    sender.ForcedPublish(sender.CreateDefaultContext())
    assert lcm.HandleSubscriptions(timeout_millis=0) == 1
    return raw[0]
