"""The errors a closed-loop run raises itself (besides its parts' own)."""

from drake_shapeservo.common.errors import ShapeServoError


class ClosedLoopArgumentError(ShapeServoError, ValueError):
    """An argument of a run is out of range (duration, link timeout)."""


class HardwareLinkLostError(ShapeServoError, RuntimeError):
    """The robot status stopped arriving during a hardware run.

    Attributes:
      log: the frames logged up to the loss (a ``run_log.ClosedLoopLog``),
        or None.
      metrics: the run's metrics up to the loss (outcome ``link_lost``) once
        RunClosedLoop measured them, or None.
    """

    def __init__(self, message: str, *, log=None):
        super().__init__(message)
        self.log = log
        self.metrics = None
