"""The ``drake-shapeservo`` command line.

Usage::

    drake-shapeservo simulate [--scenario NAME | --scenario-file F [--name N]]
                              [--duration S] [--output DIR] [--meshcat]
                              [--hardware [--y-desired R X Y Z NX NY NZ]
                               [--lcm-url URL] [--link-timeout S]]
                              [--quiet] [--json]
    drake-shapeservo identify [scenario options] [--output DIR] [--json]
    drake-shapeservo validate-jacobian [scenario options] [--duration S]
    drake-shapeservo sim-driver [scenario options] [--duration S]
    drake-shapeservo measure [scenario options] [--lcm-url URL] [--frames N]
    drake-shapeservo realsense-publisher [--lcm-url URL] [--channel C]
    drake-shapeservo fit FILE [--tube-radius M] [--loss linear|huber|cauchy]
                              [--ransac [--seed N] [--inlier-threshold M]]
                              [--normal-hint X Y Z] [--json]

Modules: one per subcommand (``fit``, ``simulate``, ``identify``,
``validate_jacobian``, ``sim_driver``, ``measure``,
``realsense_publisher``), each declaring its options and its work in one
``COMMAND`` row; ``options`` (the row's type and the options several
subcommands take), ``errors`` (exit codes and the command line's own
errors) and ``app`` (the top-level parser, dispatch, the entry point). To
add a subcommand, write its module and list its ``COMMAND`` in
``app.SUBCOMMANDS``.

Exit codes: 0 on success; 2 on a usage error or any ShapeServoError (a bad
file, scenario or option, an unfittable cloud, an infeasible target), with
one line on stderr naming the subcommand and the problem; 3 when the robot
or camera link fails (no driver, link lost); 4 when ``simulate`` ran and did
not converge (``errors`` lists them). Any other exception is a bug and
keeps its traceback.
"""

from drake_shapeservo.cli.app import (
    SUBCOMMANDS,
    ConsoleMain,
    MakeArgumentParser,
    main,
)
from drake_shapeservo.cli.errors import (
    EXIT_HARDWARE_ERROR,
    EXIT_INPUT_ERROR,
    EXIT_NOT_CONVERGED,
    EXIT_SUCCESS,
    PROG,
    CommandLineError,
    LinkFailureError,
)

__all__ = [
    "EXIT_HARDWARE_ERROR",
    "EXIT_INPUT_ERROR",
    "EXIT_NOT_CONVERGED",
    "EXIT_SUCCESS",
    "PROG",
    "SUBCOMMANDS",
    "CommandLineError",
    "ConsoleMain",
    "LinkFailureError",
    "MakeArgumentParser",
    "main",
]
