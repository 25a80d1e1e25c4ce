"""LCM message types for the UR hardware interface.

The ``.lcm`` sources here are wire-compatible with the public drake-ur-driver
(package ``drake_ur_driver``); ``drake_ur_driver/`` holds the Python bindings
lcm-gen generated from them (regenerate with
``python -m drake_shapeservo.hardware.lcmtypes.regenerate``; never edit them
by hand).

    from drake_shapeservo.hardware.lcmtypes.drake_ur_driver import (
        lcmt_ur_command,
    )
"""
