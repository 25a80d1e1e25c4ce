"""control.law.ReadOnlyArray: both laws' commands hold read-only float
copies of their arrays."""

import numpy as np
import pytest

from drake_shapeservo.control.centreline.law import CentrelineCommand
from drake_shapeservo.control.law import ReadOnlyArray, ServoCommand


def test_read_only_array_is_a_float_copy_that_cannot_be_written():
    source = np.array([1, 2, 3])
    array = ReadOnlyArray(source)
    assert array.dtype == float
    source[0] = 7
    assert array[0] == 1.0
    with pytest.raises(ValueError):
        array[0] = 2.0


def test_servo_command_arrays_are_read_only():
    command = ServoCommand(
        V_WE=[0.0] * 6,
        held=False,
        reason="ok",
        saturated=False,
        shape_velocity_command=[0.0] * 7,
    )
    for array in (command.V_WE, command.shape_velocity_command):
        assert not array.flags.writeable


def test_centreline_command_arrays_are_read_only():
    command = CentrelineCommand(
        V_WE=[0.0] * 6,
        held=False,
        reason="ok",
        saturated=False,
        scale=1.0,
        singular_values=[1.0] * 5,
        max_point_error=0.0,
        rms_point_error=0.0,
    )
    for array in (command.V_WE, command.singular_values):
        assert not array.flags.writeable
