"""CentrelineTargetSequence: a target that steps through shapes in the loop.

A ``sequence`` target (scenario.target) is S shapes of the centreline, M
points each (targets.centreline_sources resolves them). The loop servoes
to the first; once every estimated point has stayed within
``target.sequence_tolerance`` of its target for ``target.sequence_dwell``,
the target steps to the next, and the last is held. The index and the time
the estimate came within tolerance are discrete state, updated once a
camera frame: a Simulator can be reset, a context cloned.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.scenario.target import TargetConfig

# Discrete state: [index of the current shape, time since which the
# estimate is within tolerance of it (NaN: it is not)].
_INDEX, _WITHIN_SINCE = 0, 1

# Frame times are k / fps: a dwell met up to this rounding counts.
_TIME_EPSILON = 1e-9


class CentrelineTargetSequenceError(ShapeServoError, ValueError):
    """The shapes or the update period given to the sequence are unusable."""


def _AsShapes(shapes) -> np.ndarray:
    array = np.asarray(shapes, dtype=float)
    if array.ndim == 2 and array.shape[1] % 3 == 0 and array.shape[1] != 3:
        array = array.reshape(array.shape[0], -1, 3)
    if (
        array.ndim != 3
        or array.shape[0] < 1
        or array.shape[1] < 1
        or array.shape[2] != 3
    ):
        raise CentrelineTargetSequenceError(
            "shapes must be (S, M, 3) points (or (S, 3M) point-major), S, "
            f"M >= 1; got {np.shape(shapes)}."
        )
    if not np.all(np.isfinite(array)):
        raise CentrelineTargetSequenceError("shapes must be finite.")
    return array


def NextSequenceState(
    index: int,
    within_since: float,
    *,
    t: float,
    max_point_error: float,
    valid: bool,
    num_shapes: int,
    tolerance: float,
    dwell: float,
) -> tuple[int, float]:
    """One update of the sequence's state (the rule, as a pure function).

    Args:
      index: the current shape's index.
      within_since: since when the estimate has been within tolerance, s
        (NaN: it is not).
      t: the update's time, s.
      max_point_error: max_j |p_j - p_j_desired| of the estimate against
        the current shape, m (NaN: no estimate).
      valid: whether the estimate is valid (an invalid one restarts the
        dwell: a held, stale estimate says nothing about the rod now).
      num_shapes: S.
      tolerance: m; dwell: s.

    Returns:
      (index, within_since) after the update: a step to index + 1 (and NaN)
      once the estimate has been within tolerance for dwell, unless index is
      the last.
    """
    if not (valid and max_point_error <= tolerance):
        return index, math.nan
    if math.isnan(within_since):
        within_since = t
    if index < num_shapes - 1 and t - within_since >= dwell - _TIME_EPSILON:
        return index + 1, math.nan
    return index, within_since


class CentrelineTargetSequence(LeafSystem):
    """Steps the centreline target through S shapes as the rod reaches them.

    .. pydrake_system::
        name: CentrelineTargetSequence
        input_ports:
        - centreline
        - centreline_status (optional)
        output_ports:
        - centreline_desired
        - centreline_target_index
        - centreline_target_count

    ``centreline`` (3M): the estimated points in W, point-major
    ``[x1 y1 z1 x2 ...]``, m (the estimator's output). ``centreline_status``
    (abstract FitStatus, optional): an invalid estimate restarts the dwell;
    unconnected, every estimate counts as valid. ``centreline_desired``
    (3M): the current shape, same layout. ``centreline_target_index`` (1):
    the current shape's index, 0-based. ``centreline_target_count`` (1):
    S (constant; the run's log needs it to tell the last shape).

    State: discrete [index, within_since] (within_since NaN while the
    estimate is not within tolerance), updated every ``period`` from t = 0
    by NextSequenceState with ``target.sequence_tolerance`` and
    ``target.sequence_dwell``. The outputs depend on the state only.
    """

    def __init__(self, shapes, config: TargetConfig, *, period: float):
        """
        Args:
          shapes: (S, M, 3) (or (S, 3M)) the shapes in order, W, m.
          config: the scenario's target section (its sequence_tolerance and
            sequence_dwell).
          period: the update period, s (the camera's frame period).

        Raises:
          CentrelineTargetSequenceError: malformed shapes or period.
        """
        super().__init__()
        shapes = _AsShapes(shapes)
        if not (math.isfinite(period) and period > 0):
            raise CentrelineTargetSequenceError(
                f"period must be a finite number > 0 s; got {period}."
            )
        self._shapes = shapes.reshape(shapes.shape[0], -1)
        self._tolerance = float(config.sequence_tolerance)
        self._dwell = float(config.sequence_dwell)
        size = self._shapes.shape[1]
        self._centreline_port = self.DeclareVectorInputPort("centreline", size)
        self._status_port = self.DeclareAbstractInputPort(
            "centreline_status", AbstractValue.Make(FitStatus())
        )
        self._state = self.DeclareDiscreteState(BasicVector([0.0, math.nan]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._Update)
        self.DeclareVectorOutputPort(
            "centreline_desired",
            size,
            self._CalcDesired,
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "centreline_target_index",
            1,
            self._CalcIndex,
            prerequisites_of_calc={self.xd_ticket()},
        )

        self.DeclareVectorOutputPort(
            "centreline_target_count",
            1,
            self._CalcCount,
            prerequisites_of_calc={self.nothing_ticket()},
        )

    def num_shapes(self) -> int:
        """S."""
        return self._shapes.shape[0]

    def get_centreline_input_port(self):
        return self._centreline_port

    def get_centreline_status_input_port(self):
        return self._status_port

    def _Index(self, context: Context) -> int:
        return int(context.get_discrete_state(self._state).GetAtIndex(_INDEX))

    def _Update(self, context: Context, discrete_state: DiscreteValues):
        index = self._Index(context)
        within_since = context.get_discrete_state(self._state).GetAtIndex(
            _WITHIN_SINCE
        )
        valid = True
        if self._status_port.HasValue(context):
            valid = bool(self._status_port.Eval(context).valid)
        points = np.asarray(self._centreline_port.Eval(context)).reshape(-1, 3)
        target = self._shapes[index].reshape(-1, 3)
        error = float(np.linalg.norm(points - target, axis=1).max())
        index, within_since = NextSequenceState(
            index,
            within_since,
            t=context.get_time(),
            max_point_error=error,
            valid=valid,
            num_shapes=self.num_shapes(),
            tolerance=self._tolerance,
            dwell=self._dwell,
        )
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [float(index), within_since]
        )
        return EventStatus.Succeeded()

    def _CalcDesired(self, context: Context, output) -> None:
        output.SetFromVector(self._shapes[self._Index(context)])

    def _CalcIndex(self, context: Context, output) -> None:
        output.SetFromVector([float(self._Index(context))])

    def _CalcCount(self, context: Context, output) -> None:
        output.SetFromVector([float(self.num_shapes())])
