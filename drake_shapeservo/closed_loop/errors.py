"""The errors a closed-loop run raises itself (besides its parts' own)."""

from drake_shapeservo.common.errors import ShapeServoError


class ClosedLoopArgumentError(ShapeServoError, ValueError):
    """An argument of a run is out of range (duration, link timeout)."""


class HardwareLinkLostError(ShapeServoError, RuntimeError):
    """The robot status stopped arriving during a hardware run."""
