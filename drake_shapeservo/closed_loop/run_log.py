"""The log of a run: Drake VectorLogSinks on the loop's exported signals.

One mechanism logs a run: a VectorLogSink per signal the metrics and plots
need, publishing at the camera rate inside the simulation. The loop Diagram
(``diagram.BuildShapeServoDiagram``) exports those signals; the abstract
ones (the fit status, the controller status, the pose X_WE) pass through a
:class:`SignalAsVector` first. Drake's loggers were kept, and the former
per-frame Python loop that evaluated ports after each ``AdvanceTo`` was
removed, because the loggers

- keep the record in the Context (no Python-side lists that outlive or
  disagree with a simulation),
- sample at the exact publish times whatever steps the caller advances in
  (a sweep may advance a whole run in one call, a progress line in chunks),
- record a hardware run exactly like a simulated one, and
- give everything the metrics need: the fit's validity and code, the
  controller's held/saturated flags and its reason (as vectors; the reason
  as its index in :data:`CONTROLLER_REASONS`) and, in simulation, the
  true rod centreline.

The loop has one of two features (``controller.feature``). The arc
feature's loop exports ``shape_feature`` and ``fit_status``; the
centreline feature's exports ``centreline`` and ``centreline_desired`` (M
points in W, point-major ``[x1 y1 z1 x2 ...]``, m), ``centreline_status``
(a FitStatus) and a ``controller_status`` of its own type, whose held and
saturated flags, reason and Jacobian singular values
(:data:`CENTRELINE_STATUS_ATTRIBUTES`) are logged; a target sequence adds
``centreline_target_index`` and ``centreline_target_count``.
:func:`AddRunLoggers` logs whichever the loop exports (the arc loop's
loggers are exactly those of before) and :func:`ReadRunLog` puts the
centreline's frames in ``ClosedLoopLog.centreline_run``.

Each logger publishes at ``k / fps`` (k = 0, 1, ...), with the values a
caller sees after ``AdvanceTo(k / fps)`` (before the updates due at that
time); :func:`ReadRunLog` keeps the frames after the start, k >= 1, as the
per-frame loop did.
"""

import dataclasses as dc
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
)
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.control.centreline.controller import REASON_EXPLORING
from drake_shapeservo.control.controller import (
    REASON_JACOBIAN_FAILED,
    REASON_MODEL_INIT_FAILED,
    REASON_NOT_STARTED,
    REASON_STALE_ESTIMATE,
    ShapeServoControllerStatus,
)
from drake_shapeservo.control.law import (
    REASON_INVALID_ESTIMATE,
    REASON_NON_FINITE_INPUT,
    REASON_NON_FINITE_OUTPUT,
    REASON_OK,
)

#: Every ``ShapeServoControllerStatus.reason``, in the order that numbers
#: them in the log (the logged code is the index here).
CONTROLLER_REASONS = (
    REASON_OK,
    REASON_NOT_STARTED,
    REASON_INVALID_ESTIMATE,
    REASON_STALE_ESTIMATE,
    REASON_NON_FINITE_INPUT,
    REASON_MODEL_INIT_FAILED,
    REASON_JACOBIAN_FAILED,
    REASON_NON_FINITE_OUTPUT,
)


#: Every reason the centreline controller's status gives, numbered in the
#: log by its index here: the arc's (the same law, docs/design.md 2.4)
#: and ``exploring`` (broyden's exploratory motions, 2.5). A reason the
#: controller adds must be appended here (the log refuses a reason it
#: cannot number; tests/test_run_log_centreline.py compares the two).
CENTRELINE_CONTROLLER_REASONS = CONTROLLER_REASONS + (REASON_EXPLORING,)

#: The centreline controller status's attributes the log reads: ``held``
#: and ``saturated`` (bools), ``reason`` (a string of
#: CENTRELINE_CONTROLLER_REASONS) and ``singular_values`` (the Jacobian's,
#: at most NUM_TWIST numbers, largest first; empty before the first
#: Jacobian).
CENTRELINE_STATUS_ATTRIBUTES = (
    "held",
    "saturated",
    "reason",
    "singular_values",
)

#: The loop's output port that marks a centreline run.
CENTRELINE_PORT = "centreline"


class SignalAsVector(LeafSystem):
    """An abstract-valued signal written as a vector, for a VectorLogSink.

    Input port ``value`` (abstract, the model value's type); output port
    ``vector`` of a fixed size, ``to_vector(value)``. No state.

    .. code-block:: text

                   ┌────────────────┐
        value ───> │ SignalAsVector │ ───> vector
                   └────────────────┘
    """

    def __init__(
        self,
        model_value,
        size: int,
        to_vector: Callable[[object], np.ndarray],
    ):
        """
        Args:
          model_value: a value of the input's type (sets the port's type).
          size: the output's size.
          to_vector: maps an input value to ``size`` numbers.
        """
        super().__init__()
        self._to_vector = to_vector
        self.DeclareAbstractInputPort("value", AbstractValue.Make(model_value))
        self.DeclareVectorOutputPort("vector", size, self._CalcVector)

    def _CalcVector(self, context: Context, output) -> None:
        value = self.get_input_port().Eval(context)
        output.SetFromVector(self._to_vector(value))


def _FitStatusVector(status: FitStatus) -> np.ndarray:
    return np.array([float(status.valid), float(status.code)])


def _ReasonIndex(reason: str, reasons: tuple, table: str) -> int:
    try:
        return reasons.index(reason)
    except ValueError:
        # A reason added to the controller and not here is a bug of this
        # table (tests/test_run_log.py checks it against the controller).
        raise RuntimeError(
            f"controller reason {reason!r} is not in run_log.{table}"
        ) from None


def _ControllerStatusVector(status: ShapeServoControllerStatus) -> np.ndarray:
    """[held, saturated, reason's index in CONTROLLER_REASONS]."""
    reason = _ReasonIndex(
        status.reason, CONTROLLER_REASONS, "CONTROLLER_REASONS"
    )
    return np.array(
        [float(status.held), float(status.saturated), float(reason)]
    )


def _CentrelineStatusVector(status) -> np.ndarray:
    """[held, saturated, reason's index in CENTRELINE_CONTROLLER_REASONS,
    singular values (NUM_TWIST, NaN-padded)]."""
    missing = [
        a for a in CENTRELINE_STATUS_ATTRIBUTES if not hasattr(status, a)
    ]
    if missing:
        raise RuntimeError(
            f"the centreline controller's status {type(status).__name__} "
            f"has no {missing}: run_log.CENTRELINE_STATUS_ATTRIBUTES names "
            "what the log reads"
        )
    reason = _ReasonIndex(
        status.reason,
        CENTRELINE_CONTROLLER_REASONS,
        "CENTRELINE_CONTROLLER_REASONS",
    )
    sigma = np.asarray(status.singular_values, dtype=float).reshape(-1)
    if sigma.size > NUM_TWIST:
        raise RuntimeError(
            f"the centreline controller reports {sigma.size} singular "
            f"values; a (3M x {NUM_TWIST}) Jacobian has at most {NUM_TWIST}"
        )
    padded = np.full(NUM_TWIST, np.nan)
    padded[: sigma.size] = sigma
    return np.concatenate(
        [[float(status.held), float(status.saturated), float(reason)], padded]
    )


def _PoseVector(X: RigidTransform) -> np.ndarray:
    """[p (3); R (9, row-major)]."""
    return np.concatenate([X.translation(), X.rotation().matrix().ravel()])


# Abstract exported signals and how they are written as vectors.
_ABSTRACT_SIGNALS = {
    "fit_status": (FitStatus(), 2, _FitStatusVector),
    "controller_status": (
        ShapeServoControllerStatus(),
        3,
        _ControllerStatusVector,
    ),
    "X_WE_measured": (RigidTransform(), 12, _PoseVector),
}

# Vector exported signals logged as they are (rod.centerline only when the
# station has it).
_VECTOR_SIGNALS = (
    "shape_feature",
    "V_WE_commanded",
    "ur3.position_measured",
    "ur3.position_commanded",
    "rod.centerline",
)

# A centreline loop's abstract signals (the controller status's type is the
# centreline controller's, taken from the port) and vector signals
# (centreline_target_index only with a target sequence).
_CENTRELINE_ABSTRACT_SIGNALS = {
    "centreline_status": (FitStatus(), 2, _FitStatusVector),
    "controller_status": (None, 3 + NUM_TWIST, _CentrelineStatusVector),
    "X_WE_measured": (RigidTransform(), 12, _PoseVector),
}
_CENTRELINE_VECTOR_SIGNALS = (
    CENTRELINE_PORT,
    "centreline_desired",
    "centreline_target_index",
    "centreline_target_count",
    "V_WE_commanded",
    "ur3.position_measured",
    "ur3.position_commanded",
    "rod.centerline",
)


@dc.dataclass(frozen=True)
class RunLoggers:
    """The run's VectorLogSinks, one per exported signal of the loop.

    Attributes:
      sinks: signal name (the loop Diagram's output port) -> its logger.
    """

    sinks: dict[str, VectorLogSink]


def AddRunLoggers(
    builder: DiagramBuilder, loop: Diagram, period: float
) -> RunLoggers:
    """Logs the loop Diagram's exported signals at ``period`` (s).

    Those of the arc feature, or, when the loop exports ``centreline``,
    those of the centreline feature (see the module docstring).

    Args:
      builder: the builder holding ``loop``.
      loop: the Diagram from BuildShapeServoDiagram (already added).
      period: publish period, s (the camera's frame period).
    """
    sinks = {}
    abstract, vectors = _ABSTRACT_SIGNALS, _VECTOR_SIGNALS
    if loop.HasOutputPort(CENTRELINE_PORT):
        abstract = _CENTRELINE_ABSTRACT_SIGNALS
        vectors = _CENTRELINE_VECTOR_SIGNALS
    for name, (model, size, to_vector) in abstract.items():
        if model is None:
            model = loop.GetOutputPort(name).Allocate().get_value()
        view = builder.AddNamedSystem(
            f"{name}_vector", SignalAsVector(model, size, to_vector)
        )
        builder.Connect(loop.GetOutputPort(name), view.get_input_port())
        sinks[name] = LogVectorOutput(view.get_output_port(), builder, period)
    for name in vectors:
        if loop.HasOutputPort(name):
            sinks[name] = LogVectorOutput(
                loop.GetOutputPort(name), builder, period
            )
    for name, sink in sinks.items():
        sink.set_name(f"{name}_log")
    return RunLoggers(sinks=sinks)


@dc.dataclass(frozen=True)
class CentrelineLog:
    """Per-frame records of a centreline run's own signals (K frames).

    Attributes:
      points: (K, M, 3) estimated centreline points p_WPk in W at
        s_k = k L / M, k = 1..M, m (the estimator's output; it keeps the
        last valid estimate, NaN before the first).
      points_desired: (K, M, 3) the target's points, same layout, m.
      singular_values: (K, NUM_TWIST) the controller Jacobian's singular
        values, largest first (NaN-padded where it had fewer or none).
      target_index: (K,) the index of a target sequence's current shape
        (0-based), or an empty array without a sequence.
      target_count: (K,) the sequence's number of shapes, or an empty
        array without a sequence.
    """

    points: np.ndarray
    points_desired: np.ndarray
    singular_values: np.ndarray
    target_index: np.ndarray
    target_count: np.ndarray

    def Arrays(self) -> dict[str, np.ndarray]:
        """The arrays by their log.npz names (``centreline_`` prefixed)."""
        return {
            f"centreline_{f.name}": getattr(self, f.name)
            for f in dc.fields(self)
        }


@dc.dataclass(frozen=True)
class ClosedLoopLog:
    """Per-frame records of a run (K frames at the camera rate).

    Attributes:
      t: (K,) s.
      y: (K, 7) estimated feature (NaN before the first fit); (K, 0) in a
        centreline run (no arc is fitted).
      valid: (K,) whether the frame's fit (arc or centreline) was valid.
      fit_code: (K,) the estimator's FitStatusCode of the frame.
      p_WE, R_WE: (K, 3), (K, 3, 3) measured grasp pose.
      V_WE: (K, 6) commanded spatial velocity [w; v].
      q: (K, 6) measured joint positions, rad.
      q_commanded: (K, 6) joint positions commanded to the station, rad.
      held, saturated: (K,) controller flags.
      controller_reason: (K,) the controller's reason of the frame (a
        string of CONTROLLER_REASONS: ``ok``, or why it held).
      centerline: (K, N+1, 3) true rod centreline (simulation only; an
        empty array over hardware).
      real_time_factor: simulated seconds per wall-clock second of the run
        (not a per-frame array).
      centreline_run: a centreline run's own records, None in an arc run.
    """

    t: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    fit_code: np.ndarray
    p_WE: np.ndarray
    R_WE: np.ndarray
    V_WE: np.ndarray
    q: np.ndarray
    q_commanded: np.ndarray
    held: np.ndarray
    saturated: np.ndarray
    controller_reason: np.ndarray
    centerline: np.ndarray
    real_time_factor: float
    centreline_run: CentrelineLog | None = None

    @property
    def is_centreline(self) -> bool:
        """True for a run of the centreline feature."""
        return self.centreline_run is not None

    def Arrays(self) -> dict[str, np.ndarray]:
        """The per-frame arrays by name, in field order (as in log.npz),
        then a centreline run's (CentrelineLog.Arrays)."""
        arrays = {
            f.name: getattr(self, f.name)
            for f in dc.fields(self)
            if f.name not in ("real_time_factor", "centreline_run")
        }
        if self.centreline_run is not None:
            arrays.update(self.centreline_run.Arrays())
        return arrays


def ReadRunLog(
    loggers: RunLoggers, root_context: Context, *, real_time_factor: float
) -> ClosedLoopLog:
    """The frames logged after the start time, as per-frame arrays.

    Args:
      loggers: from AddRunLoggers.
      root_context: the simulated root context.
      real_time_factor: stored as given.

    Raises:
      RuntimeError: the loggers disagree on their sample times (a bug).
    """
    times, data = None, {}
    for name, sink in loggers.sinks.items():
        log = sink.FindLog(root_context)
        if times is None:
            times = log.sample_times()
        elif not np.array_equal(log.sample_times(), times):
            raise RuntimeError(f"the {name} logger has other sample times")
        data[name] = log.data().T
    # The sample at t = 0 is the state before the first frame.
    keep = times > 0.0
    rows = {name: values[keep] for name, values in data.items()}
    num_frames = int(keep.sum())
    centreline_run = None
    if CENTRELINE_PORT in rows:
        fit = rows["centreline_status"]  # [valid, code]
        y = np.zeros((num_frames, 0))
        centreline_run = _CentrelineRun(rows, num_frames)
    else:
        fit = rows["fit_status"]  # [valid, code]
        y = rows["shape_feature"]
    ctl = rows["controller_status"]  # [held, saturated, reason, ...]
    X = rows["X_WE_measured"]  # [p (3), R (9, row-major)]
    reasons = (
        CONTROLLER_REASONS
        if centreline_run is None
        else CENTRELINE_CONTROLLER_REASONS
    )
    centerline = rows.get("rod.centerline")
    return ClosedLoopLog(
        t=times[keep],
        y=y,
        valid=fit[:, 0] > 0.5,
        fit_code=fit[:, 1].astype(np.int64),
        p_WE=X[:, :3],
        R_WE=X[:, 3:].reshape(num_frames, 3, 3),
        V_WE=rows["V_WE_commanded"],
        q=rows["ur3.position_measured"],
        q_commanded=rows["ur3.position_commanded"],
        held=ctl[:, 0] > 0.5,
        saturated=ctl[:, 1] > 0.5,
        controller_reason=np.asarray(reasons)[ctl[:, 2].astype(np.int64)],
        centerline=(
            np.asarray([])
            if centerline is None
            else centerline.reshape(num_frames, -1, 3)
        ),
        real_time_factor=float(real_time_factor),
        centreline_run=centreline_run,
    )


def _Counts(values) -> np.ndarray:
    if values is None:
        return np.zeros(0, dtype=np.int64)
    return np.rint(values[:, 0]).astype(np.int64)


def _CentrelineRun(rows: dict, num_frames: int) -> CentrelineLog:
    return CentrelineLog(
        points=rows[CENTRELINE_PORT].reshape(num_frames, -1, 3),
        points_desired=rows["centreline_desired"].reshape(num_frames, -1, 3),
        singular_values=rows["controller_status"][:, 3:],
        target_index=_Counts(rows.get("centreline_target_index")),
        target_count=_Counts(rows.get("centreline_target_count")),
    )
