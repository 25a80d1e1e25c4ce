"""Runs the closed loop for a scenario and writes what a user looks at.

A run is four steps, each its own function, so that a caller (a sweep) can
build, simulate and measure without writing anything:

- :func:`BuildClosedLoop` (``build``): measures the initial shape, resolves
  the target (taught, explicit or initial) and builds the Diagram with the
  run's loggers; returns a :class:`ClosedLoop` handle;
- :func:`SimulateClosedLoop` (``simulate``): simulates it with a progress
  line (sim time, real-time factor, the error that decides convergence)
  that ends with the run's outcome; returns the
  :class:`ClosedLoopLog` that Drake's loggers recorded at every camera frame
  (``run_log`` says why those and not a per-frame Python loop);
- :func:`MeasureClosedLoop` (``measure``): the metrics dict, led by the
  run's ``outcome`` (``converged``, ``not_converged``, ``held`` or
  ``link_lost``, defined by ``outcome.RunOutcome``);
- :func:`WriteClosedLoopOutputs` (``outputs``): writes to ``output_dir``

  - ``metrics.json``: ``final_error`` {``radius_m``, ``center_m``,
    ``normal_deg``, per-axis centre errors}, ``convergence_time_s``,
    ``real_time_factor``, ``scenario``, ``valid_fraction`` and more (see
    ``analysis.metrics.RunMetrics``);
  - ``shape_errors.png`` (the paper's six error plots),
    ``shape_features.png``, ``gripper_trajectory.png``;
  - ``log.npz``: the logged arrays (t, y, y_d, valid, p_WE, R_WE, V_WE, q,
    held, saturated, rod centrelines);
  - ``replay.html`` when a Meshcat is given: a standalone Meshcat replay.

:func:`RunClosedLoop` (``run``) does the four in turn.

With ``hardware=True`` the same Diagram runs against the LCM hardware
station (MakeHardwareStation) in real time, and writes the same outputs
(without the rod centrelines, which only a simulation knows). Nothing is
simulated on the controller side then: the initial shape comes from the
camera over LCM (targets.hardware.MeasureShapeOverLcm), with the arm
standing still, and so does the target:

- ``target.kind: initial``: the measured initial shape (regulation);
- ``target.kind: explicit``: ``target.y_desired``, checked for feasibility
  against the arc model identified from the measured initial shape;
- ``target.kind: taught``: ``q_taught`` cannot be visited without moving
  the robot, so the caller must pass ``y_desired`` (measured beforehand
  with the robot standing at ``q_taught``, e.g. by MeasureShapeOverLcm);
  it is used as given, as in simulation. A taught target without
  ``y_desired`` is a TargetError.

The controller builds its arc model from the first valid frame of the run.
A robot status older than ``hardware.status_timeout`` makes the station
hold (it publishes no command); one older than
``hardware.link_lost_timeout`` ends the run with HardwareLinkLostError (the
driver died or stalled). No depth image for ``hardware.image_timeout``
makes the station's image no data: the estimator goes invalid and the
controller holds until images resume (the run goes on).

With ``controller.feature: centerline`` (docs/design.md 2.5, simulation
only) the same four steps servo the rod's M centreline points instead of
the arc: BuildClosedLoop measures the start's and the target's centrelines
through the loop's perception chain (targets.centreline; target kinds
``taught``, ``initial``, ``centreline_file`` and ``sequence``, the last a
CentrelineTargetSequence in the Diagram), keeping a taught target's true
rest shape on ``ClosedLoop.target_centerline``; the log adds the points,
the controller's Jacobian singular values and a sequence's index
(``run_log``); ``centreline_measure.MeasureCentrelineRun`` (through
``run.MeasureRun``) gives the point errors, the true-shape error against
the target's rest shape and the same outcome; and the outputs are
``point_errors.png`` and ``centreline_shapes.png`` in place of the arc's
figures.
"""

from drake_shapeservo.closed_loop.build import BuildClosedLoop, ClosedLoop
from drake_shapeservo.closed_loop.errors import (
    ClosedLoopArgumentError,
    HardwareLinkLostError,
)
from drake_shapeservo.closed_loop.measure import (
    JointLimitFraction,
    MeasureClosedLoop,
)
from drake_shapeservo.closed_loop.outputs import WriteClosedLoopOutputs
from drake_shapeservo.closed_loop.run import ClosedLoopResult, RunClosedLoop
from drake_shapeservo.closed_loop.run_log import ClosedLoopLog
from drake_shapeservo.closed_loop.simulate import (
    DEFAULT_LINK_LOST_TIMEOUT,
    SimulateClosedLoop,
)

__all__ = [
    "DEFAULT_LINK_LOST_TIMEOUT",
    "BuildClosedLoop",
    "ClosedLoop",
    "ClosedLoopArgumentError",
    "ClosedLoopLog",
    "ClosedLoopResult",
    "HardwareLinkLostError",
    "JointLimitFraction",
    "MeasureClosedLoop",
    "RunClosedLoop",
    "SimulateClosedLoop",
    "WriteClosedLoopOutputs",
]
