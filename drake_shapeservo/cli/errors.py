"""Exit codes of the command line and the errors its subcommands raise.

Exit codes (``simulate --help`` lists them in its epilog):

- 0 (:data:`EXIT_SUCCESS`): done; for ``simulate``, the run converged.
- 2 (:data:`EXIT_INPUT_ERROR`): a usage error or an error the user can fix.
- 3 (:data:`EXIT_HARDWARE_ERROR`): the robot or camera link failed.
- 4 (:data:`EXIT_NOT_CONVERGED`): ``simulate`` ran to the end and did not
  converge (outcome ``not_converged`` or ``held`` in metrics.json); the
  outputs are written as for a converged run.

The command line maps errors to exit codes in one place (``app.main``):

- :class:`LinkFailureError`: the robot or camera link failed (no driver,
  link lost): exit :data:`EXIT_HARDWARE_ERROR`.
- any other :class:`~drake_shapeservo.common.errors.ShapeServoError` (a bad
  file, scenario or option, an unfittable cloud, an infeasible target):
  exit :data:`EXIT_INPUT_ERROR`.

Both print one line on stderr, ``drake-shapeservo COMMAND: error: ...``.
Every other exception is a bug and propagates with its traceback.
"""

from __future__ import annotations

import sys

from drake_shapeservo.common.errors import ShapeServoError

PROG = "drake-shapeservo"

#: Exit code of a command that did its job (``simulate``: converged).
EXIT_SUCCESS = 0

#: Exit code for a usage error or unprocessable input (argparse's own code).
EXIT_INPUT_ERROR = 2

#: Exit code when the robot or camera link fails (no driver, link lost).
EXIT_HARDWARE_ERROR = 3

#: Exit code of ``simulate`` when the run ended without converging (outcome
#: ``not_converged`` or ``held``).
EXIT_NOT_CONVERGED = 4


class CommandLineError(ShapeServoError, ValueError):
    """Options that do not go together, or input a subcommand cannot use."""


class LinkFailureError(ShapeServoError, RuntimeError):
    """The robot or camera link failed; the command exits with code 3.

    A subcommand raises it ``from`` the library's own error
    (HardwareTimeoutError, HardwareLinkLostError, RealsenseDeviceError),
    whose message it repeats.
    """


def PrintError(command: str | None, error: BaseException | str) -> None:
    """Prints ``error`` as one line on stderr, naming the subcommand.

    Args:
      command: the subcommand's name, or None before one is chosen.
      error: the error; its message's line breaks become spaces.
    """
    message = " ".join(str(error).split())
    where = PROG if command is None else f"{PROG} {command}"
    print(f"{where}: error: {message}", file=sys.stderr)
