"""The project's exception base.

Every error a user can cause (a bad scenario, an unreadable cloud file, an
infeasible target, a lost hardware link) is a :class:`ShapeServoError`. The
command line turns exactly these into a one-line message and exit code 2;
anything else is a bug and shows its traceback.

Most subclasses also derive from the builtin they refine (``ValueError`` for
bad values, ``RuntimeError`` for failures at run time), so code that catches
the builtin keeps working.
"""


class ShapeServoError(Exception):
    """An error the user can cause and fix; its message says how."""
