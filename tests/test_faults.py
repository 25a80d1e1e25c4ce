"""Tests for drake_shapeservo.sim.faults (depth-image fault injection)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, PassThrough
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.sim.faults import (
    DepthFault,
    DepthImageFault,
    FaultConfigError,
    WithDepthFault,
)

_W, _H = 40, 30


def _Image(value: float = 1.5) -> ImageDepth32F:
    image = ImageDepth32F(_W, _H)
    image.mutable_data[:, :, 0] = value
    return image


def _FixedContext(dut, image=None):
    context = dut.CreateDefaultContext()
    dut.get_input_port().FixValue(context, image or _Image())
    return context


def _Output(dut, context, t):
    context.SetTime(t)
    return np.array(dut.get_output_port().Eval(context).data[:, :, 0])


def test_ports_and_time_window():
    dut = DepthImageFault(
        DepthFault(kind="occlusion", t_start=0.5, t_end=1.0),
        width=_W,
        height=_H,
    )
    assert dut.num_input_ports() == dut.num_output_ports() == 1
    assert dut.get_input_port().get_name() == "depth_image"
    assert dut.get_output_port().get_name() == "depth_image"
    context = _FixedContext(dut)
    np.testing.assert_array_equal(_Output(dut, context, 0.49), 1.5)
    np.testing.assert_array_equal(_Output(dut, context, 0.5), 0.0)
    np.testing.assert_array_equal(_Output(dut, context, 0.99), 0.0)
    np.testing.assert_array_equal(_Output(dut, context, 1.0), 1.5)


def test_nan_fault_spoils_a_fixed_share_of_pixels():
    fault = DepthFault(kind="nan", nan_fraction=0.3, seed=2)
    dut = DepthImageFault(fault, width=_W, height=_H)
    context = _FixedContext(dut)
    a = _Output(dut, context, 0.1)
    b = _Output(dut, context, 2.0)
    # The same pixels for the whole window, about nan_fraction of them,
    # and exactly the context's mask.
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert 0.2 < np.isnan(a).mean() < 0.4
    np.testing.assert_array_equal(np.isnan(a), dut.GetNanMask(context))
    np.testing.assert_array_equal(a[~np.isnan(a)], 1.5)
    # The mask follows from the seed alone.
    again = DepthImageFault(fault, width=_W, height=_H)
    np.testing.assert_array_equal(
        again.GetNanMask(again.CreateDefaultContext()),
        dut.GetNanMask(context),
    )


def test_nan_mask_lives_in_the_context():
    dut = DepthImageFault(
        DepthFault(kind="nan", nan_fraction=0.3, seed=2), width=_W, height=_H
    )
    first = _FixedContext(dut)
    second = _FixedContext(dut)
    default_mask = dut.GetNanMask(first).copy()
    mask = np.zeros((_H, _W), dtype=bool)
    mask[3, 4] = True
    dut.SetNanMask(second, mask)
    # Changing one context's mask leaves the other (and the default) alone.
    np.testing.assert_array_equal(
        np.isnan(_Output(dut, first, 0.0)), default_mask
    )
    np.testing.assert_array_equal(np.isnan(_Output(dut, second, 0.0)), mask)
    # A clone carries its context's mask; a default context the seed's.
    clone = second.Clone()
    np.testing.assert_array_equal(np.isnan(_Output(dut, clone, 0.0)), mask)
    dut.SetDefaultContext(second)
    np.testing.assert_array_equal(dut.GetNanMask(second), default_mask)
    # The caller's array is copied, not held.
    mask[0, 0] = True
    np.testing.assert_array_equal(dut.GetNanMask(clone)[0, 0], False)
    with pytest.raises(FaultConfigError, match=r"shape \(30, 40\)"):
        dut.SetNanMask(first, np.zeros((_W, _H), dtype=bool))
    with pytest.raises(FaultConfigError, match="bool"):
        dut.SetNanMask(first, np.zeros((_H, _W)))


@pytest.mark.parametrize(
    "fields, match",
    [
        (dict(kind="blur"), "kind"),
        (dict(t_start=1.0, t_end=1.0), "t_start < t_end"),
        (dict(nan_fraction=1.5), "nan_fraction"),
        (dict(nan_fraction=float("nan")), "nan_fraction"),
    ],
)
def test_invalid_faults_are_refused(fields, match):
    with pytest.raises(FaultConfigError, match=match):
        DepthImageFault(DepthFault(**fields), width=_W, height=_H)


def test_with_depth_fault_keeps_the_stations_ports():
    builder = DiagramBuilder()
    source = builder.AddNamedSystem(
        "camera", ConstantValueSource(AbstractValue.Make(_Image(2.0)))
    )
    passthrough = builder.AddNamedSystem("ur3", PassThrough(6))
    builder.ExportInput(passthrough.get_input_port(), "ur3.position")
    builder.ExportOutput(passthrough.get_output_port(), "ur3.position_measured")
    builder.ExportOutput(source.get_output_port(), "camera0.depth_image")
    station = builder.Build()
    dut = WithDepthFault(
        station, DepthFault(kind="occlusion", t_start=1.0), width=_W, height=_H
    )
    assert dut.get_name() == "station"
    assert [
        dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())
    ] == ["ur3.position_measured", "camera0.depth_image"]
    assert dut.get_input_port(0).get_name() == "ur3.position"
    context = dut.CreateDefaultContext()
    dut.GetInputPort("ur3.position").FixValue(context, np.arange(6.0))
    np.testing.assert_array_equal(
        dut.GetOutputPort("ur3.position_measured").Eval(context), np.arange(6)
    )
    port = dut.GetOutputPort("camera0.depth_image")
    np.testing.assert_array_equal(port.Eval(context).data, 2.0)
    context.SetTime(1.0)
    np.testing.assert_array_equal(port.Eval(context).data, 0.0)
