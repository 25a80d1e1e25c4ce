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


class ConfigFieldError(ShapeServoError, ValueError):
    """One field of a configuration dataclass cannot be used.

    The message is ``"<ConfigName>.<field>: <problem>"``.

    Attributes:
      field: the name of the offending field, e.g. ``"gains"``.
      problem: what is wrong with it and what to do.
    """

    config_name = "Config"
    """The dataclass's name, set by each subclass."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{self.config_name}.{field}: {problem}")
        self.field = field
        self.problem = problem
