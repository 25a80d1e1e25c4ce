"""The centreline servo controller as a LeafSystem (docs/design.md 2.5).

:class:`CentrelineServoController` samples the estimated centreline, its
status, the target and the measured gripper pose every ``config.period``
and stores the commanded twist (``law.ComputeCentrelineVelocity``) in its
discrete state, as ShapeServoController does for the arc, with the same
holds. Its Jacobian comes from ``config.jacobian``:

- ``model``: the rod model's (input ``shape_jacobian``, ModelShapeJacobian);
- ``model_adaptive``: the model's plus a correction D that Broyden's update
  learns from the measured point motions and forgets towards the model
  (``broyden.AdaptiveUpdate``);
- ``broyden``: model-free: five exploratory motions (turns about the two
  axes normal to the grasp tangent and a move along each axis of W, each
  at half the speed caps and followed by a rest) give J0 by finite
  differences of the measured points (zero on the turn about the tangent,
  which is never commanded), then Broyden's update
  (``broyden.BroydenUpdate``) keeps it current.

An update pairs the latest valid estimate with the gripper pose read when
the controller first sees it, against the pair of the previous update; it
is skipped while the grasp has moved less than ``broyden_min_motion``
since (the motions accumulate), and no pair is ever made from an invalid
frame.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.common.memory import ImmutableMemory
from drake_shapeservo.control.centreline.broyden import (
    AdaptiveUpdate,
    BroydenInputError,
    BroydenUpdate,
    ExplorationDisplacements,
    FiniteDifferenceJacobian,
    InterpolatePose,
    MotionNorm,
    TwistDisplacement,
)
from drake_shapeservo.control.centreline.law import (
    ComputeCentrelineVelocity,
    PointErrors,
)
from drake_shapeservo.control.controller import (
    REASON_JACOBIAN_FAILED,
    REASON_NOT_STARTED,
    CheckEstimateInputs,
    HoldError,
)
from drake_shapeservo.control.law import (
    ServoLimits,
    SpeedLimitScale,
)
from drake_shapeservo.scenario.controller import ControllerConfig

#: Status reason while the model-free Jacobian's exploratory motions run.
REASON_EXPLORING = "exploring"
#: CentrelineControllerStatus.phase values.
PHASE_EXPLORING = "exploring"
PHASE_SERVOING = "servoing"

#: The Jacobian modes that read a model Jacobian on ``shape_jacobian``.
MODEL_JACOBIANS = ("model", "model_adaptive")


class CentrelineServoControllerError(ShapeServoError, ValueError):
    """Invalid CentrelineServoController construction arguments."""


@dataclasses.dataclass(frozen=True)
class CentrelineControllerStatus:
    """The ``controller_status`` output of the centreline controller.

    Attributes:
        held: True if the command is an exact zero velocity.
        reason: ``"ok"``, ``"not_started"``, ``"invalid_estimate"``,
            ``"stale_estimate"``, ``"non_finite_input"``,
            ``"jacobian_failed"`` (no finite Jacobian yet),
            ``"non_finite_output"`` or ``"exploring"``.
        message: detail for a hold, "" otherwise.
        time: context time of the latest update [s] (-inf before any).
        mode: the Jacobian's source (``ControllerConfig.jacobian``).
        phase: ``"exploring"`` (broyden's exploratory motions) or
            ``"servoing"``.
        saturated: True if a tool speed cap scaled the command down.
        scale: the caps' factor in (0, 1] (0 when held).
        max_point_error: max_k |p_k - p_dk| [m] (NaN if not finite).
        rms_point_error: RMS of |p_k - p_dk| over the M points [m].
        singular_values: the five singular values of the Jacobian
            restricted to the commanded twists (m/rad, m/m), largest first;
            () when none was computed.
        jacobian_updates: Broyden updates applied so far.
        V_WE: the commanded [w_WE (rad/s); v_WE (m/s)] in W, a tuple.
    """

    held: bool = True
    reason: str = REASON_NOT_STARTED
    message: str = ""
    time: float = -math.inf
    mode: str = ""
    phase: str = PHASE_SERVOING
    saturated: bool = False
    scale: float = 0.0
    max_point_error: float = math.nan
    rms_point_error: float = math.nan
    singular_values: tuple[float, ...] = ()
    jacobian_updates: int = 0
    V_WE: tuple[float, ...] = (0.0,) * NUM_TWIST


@dataclasses.dataclass(frozen=True)
class _Pair:
    # A valid estimate and the gripper pose paired with it.
    points: np.ndarray
    X_WE: RigidTransform
    time: float


@dataclasses.dataclass(frozen=True)
class _Exploration:
    # Progress of broyden's exploratory motions: the motion under way
    # (0..4: the two turns normal to the grasp tangent at the start, then
    # the three moves), "wait" (for the first estimate), "move" (periods
    # of the constant twist done) or "settle" (until an estimate taken at
    # or after ready_time), the pair at the start of this motion, the
    # tangent the motions are normal to, and the motions measured so far.
    axis: int = 0
    stage: str = "wait"
    periods_done: int = 0
    ready_time: float = -math.inf
    start: _Pair | None = None
    tangent: tuple = (0.0, 0.0, 1.0)
    displacements: tuple = ()
    point_changes: tuple = ()


@dataclasses.dataclass(frozen=True)
class _Memory(ImmutableMemory):
    # The abstract state: the learned Jacobian (broyden) or correction
    # (model_adaptive), None for model or before broyden's start; the pair
    # of the last Jacobian update; the exploration (None once done or not
    # needed); the updates applied; the latest status.
    learned: np.ndarray | None
    reference: _Pair | None
    exploration: _Exploration | None
    updates: int
    status: CentrelineControllerStatus
    # The previous update's (time, X_WE), to pair an estimate with the
    # pose at its own time.
    last_pose: tuple | None = None
    # model_adaptive: when the correction was last decayed, s (held
    # updates do not decay it; the next one decays it for the whole gap).
    decayed_at: float | None = None


@dataclasses.dataclass(frozen=True)
class _Sample:
    t: float
    points: np.ndarray
    points_desired: np.ndarray
    estimate_status: Any
    X_WE: RigidTransform
    J_model: np.ndarray | None


class CentrelineServoController(LeafSystem):
    """Centreline error -> commanded gripper twist, sampled.

    .. pydrake_system::
        name: CentrelineServoController
        input_ports:
        - centreline
        - centreline_status
        - centreline_desired
        - X_WE_measured
        - shape_jacobian (model and model_adaptive only)
        output_ports:
        - V_WE_commanded
        - controller_status

    Ports: ``centreline`` and ``centreline_desired`` (3 M,) point-major in
    W [m]; ``centreline_status`` a FitStatus (``valid``,
    ``last_valid_time``, ``time``); ``X_WE_measured`` the gripper frame E
    (= G) in W; ``shape_jacobian`` (18 M,) the model's (3 M x 6) Jacobian,
    row-major (ModelShapeJacobian). ``V_WE_commanded`` (6,)
    ``[w_WE (rad/s); v_WE (m/s)]`` in W, the port ShapeServoController
    has, so the pose integrator and the differential IK are the same;
    ``controller_status`` a :class:`CentrelineControllerStatus`.

    The command is an exact zero when the estimate is invalid, older than
    ``config.stale_timeout``, or an input is not finite (the arc
    controller's holds), or no finite Jacobian exists yet. The twist about
    the grasp tangent (E's +z) is never commanded (law).

    State: discrete (6,) the held command; abstract: the learned Jacobian
    or correction, the last update's pair, the exploration's progress and
    the status. Nothing on the Python side.

    Args:
        config: the controller section; ``feature`` must be "centerline".
        length_scale: l [m] weighting turns against moves in the Broyden
            updates and the motion guard (the believed rod length).

    Raises:
        ControllerConfigError: a field of ``config`` is invalid.
        CentrelineServoControllerError: config is not for the centreline,
            or length_scale is not positive.
    """

    def __init__(self, config: ControllerConfig, *, length_scale: float):
        super().__init__()
        if not isinstance(config, ControllerConfig):
            raise CentrelineServoControllerError(
                "config must be a ControllerConfig, got "
                f"{type(config).__name__}."
            )
        config.Validate()
        if config.feature != "centerline":
            raise CentrelineServoControllerError(
                f"config.feature is {config.feature!r}: the centreline "
                "controller needs feature 'centerline' (the arc's is "
                "ShapeServoController)."
            )
        if not (math.isfinite(length_scale) and length_scale > 0):
            raise CentrelineServoControllerError(
                f"length_scale must be finite and > 0 [m], got {length_scale}."
            )
        self._config = copy.deepcopy(config)
        self._mode = config.jacobian
        self._limits = ServoLimits.FromConfig(config)
        self._length_scale = float(length_scale)
        size = 3 * config.num_points
        self._points_port = self.DeclareVectorInputPort("centreline", size)
        self._status_in_port = self.DeclareAbstractInputPort(
            "centreline_status", AbstractValue.Make(FitStatus())
        )
        self._desired_port = self.DeclareVectorInputPort(
            "centreline_desired", size
        )
        self._X_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform())
        )
        self._J_port = None
        if self._mode in MODEL_JACOBIANS:
            self._J_port = self.DeclareVectorInputPort(
                "shape_jacobian", size * NUM_TWIST
            )
        self._command_index = self.DeclareDiscreteState(NUM_TWIST)
        self._memory_index = self.DeclareAbstractState(
            AbstractValue.Make(self._InitialMemory())
        )
        self._V_port = self.DeclareStateOutputPort(
            "V_WE_commanded", self._command_index
        )
        self._status_out_port = self.DeclareAbstractOutputPort(
            "controller_status",
            alloc=lambda: AbstractValue.Make(CentrelineControllerStatus()),
            calc=lambda c, out: out.set_value(self._Memory(c).status),
            prerequisites_of_calc={
                self.abstract_state_ticket(self._memory_index)
            },
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            config.period, 0.0, self._Update
        )
        self.DeclareForcedUnrestrictedUpdateEvent(self._Update)

    def _InitialMemory(self) -> _Memory:
        size = 3 * self._config.num_points
        return _Memory(
            learned=(
                np.zeros((size, NUM_TWIST))
                if self._mode == "model_adaptive"
                else None
            ),
            reference=None,
            exploration=_Exploration() if self._mode == "broyden" else None,
            updates=0,
            status=CentrelineControllerStatus(
                mode=self._mode,
                phase=(
                    PHASE_EXPLORING
                    if self._mode == "broyden"
                    else PHASE_SERVOING
                ),
            ),
        )

    # --- Accessors -------------------------------------------------------

    @property
    def period(self) -> float:
        """Update period [s]."""
        return self._config.period

    @property
    def mode(self) -> str:
        """The Jacobian's source (config.jacobian)."""
        return self._mode

    def get_centreline_input_port(self):
        return self._points_port

    def get_centreline_status_input_port(self):
        return self._status_in_port

    def get_centreline_desired_input_port(self):
        return self._desired_port

    def get_X_WE_measured_input_port(self):
        return self._X_port

    def get_shape_jacobian_input_port(self):
        """The model Jacobian's port (model modes; None for broyden)."""
        return self._J_port

    def get_V_WE_commanded_output_port(self):
        return self._V_port

    def get_controller_status_output_port(self):
        return self._status_out_port

    def GetLearnedJacobian(self, context: Context) -> np.ndarray | None:
        """broyden: the current estimate (None while exploring);
        model_adaptive: the correction D; model: None."""
        return self._Memory(context).learned

    # --- Implementation --------------------------------------------------

    def _Memory(self, context: Context) -> _Memory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _ReadSample(self, context: Context) -> _Sample:
        J_model = None
        if self._J_port is not None:
            J_model = np.array(self._J_port.Eval(context)).reshape(
                -1, NUM_TWIST
            )
        return _Sample(
            t=context.get_time(),
            points=np.array(self._points_port.Eval(context)),
            points_desired=np.array(self._desired_port.Eval(context)),
            estimate_status=self._status_in_port.Eval(context),
            # A copy: the port's value is overwritten in place when its
            # source recomputes, and the pose is kept in the state.
            X_WE=RigidTransform(self._X_port.Eval(context)),
            J_model=J_model,
        )

    def _Update(self, context: Context, state: State) -> None:
        sample = self._ReadSample(context)
        memory = self._Memory(context)
        errors = PointErrors(sample.points, sample.points_desired)
        try:
            self._CheckSample(sample)
            if memory.exploration is not None:
                V_WE, memory = self._Explore(sample, memory)
                status = self._Status(
                    memory,
                    sample,
                    errors,
                    held=not np.any(V_WE),
                    reason=REASON_EXPLORING,
                    V_WE=V_WE,
                )
            else:
                J, memory = self._Jacobian(sample, memory)
                command = self._Command(sample, J)
                V_WE = command.V_WE
                status = self._Status(
                    memory,
                    sample,
                    errors,
                    held=command.held,
                    reason=command.reason,
                    V_WE=V_WE,
                    saturated=command.saturated,
                    scale=command.scale,
                    singular_values=tuple(
                        float(v) for v in command.singular_values
                    ),
                )
        except HoldError as hold:
            V_WE = np.zeros(NUM_TWIST)
            status = self._Status(
                memory,
                sample,
                errors,
                held=True,
                reason=hold.reason,
                message=hold.message,
                V_WE=V_WE,
            )
        state.get_mutable_discrete_state(self._command_index).SetFromVector(
            V_WE
        )
        last_pose = memory.last_pose
        if np.all(np.isfinite(sample.X_WE.GetAsMatrix34())):
            last_pose = (sample.t, sample.X_WE)
        state.get_mutable_abstract_state(self._memory_index).set_value(
            dataclasses.replace(memory, status=status, last_pose=last_pose)
        )

    def _Status(self, memory, sample, errors, *, V_WE, **fields):
        return CentrelineControllerStatus(
            time=sample.t,
            mode=self._mode,
            phase=(
                PHASE_EXPLORING
                if memory.exploration is not None
                else PHASE_SERVOING
            ),
            max_point_error=errors[0],
            rms_point_error=errors[1],
            jacobian_updates=memory.updates,
            V_WE=tuple(float(v) for v in V_WE),
            **fields,
        )

    def _CheckSample(self, sample: _Sample) -> None:
        """Raises HoldError if the sample's inputs forbid motion."""
        CheckEstimateInputs(
            sample.estimate_status,
            sample.t,
            stale_timeout=self._config.stale_timeout,
            vectors=(sample.points, sample.points_desired),
            X_WE=sample.X_WE,
            invalid_message=str(sample.estimate_status.message),
        )

    def _Pair(self, sample: _Sample, memory: _Memory) -> _Pair:
        """The latest estimate and the gripper pose at the estimate's time:
        interpolated between this update's and the previous one's (the
        estimate is up to a controller period older than this update; at
        the speed caps that is a millimetre, as much as a Broyden update's
        whole motion)."""
        t_e = float(sample.estimate_status.time)
        X_WE = sample.X_WE
        if memory.last_pose is not None:
            t_prev, X_prev = memory.last_pose
            if t_prev <= t_e < sample.t:
                fraction = (t_e - t_prev) / (sample.t - t_prev)
                X_WE = InterpolatePose(X_prev, sample.X_WE, fraction)
        return _Pair(points=sample.points, X_WE=X_WE, time=t_e)

    def _Jacobian(self, sample: _Sample, memory: _Memory):
        """The Jacobian for this sample and the memory after any Broyden
        update; raises HoldError if there is no finite one."""
        if self._mode in MODEL_JACOBIANS and not np.all(
            np.isfinite(sample.J_model)
        ):
            raise HoldError(
                REASON_JACOBIAN_FAILED, "the model Jacobian is not finite yet"
            )
        if self._mode == "model":
            return sample.J_model, memory
        if self._mode == "model_adaptive":
            memory = self._Decay(sample, memory)
        memory = self._Learn(sample, memory)
        if self._mode == "model_adaptive":
            return sample.J_model + memory.learned, memory
        return memory.learned, memory

    def _Decay(self, sample: _Sample, memory: _Memory) -> _Memory:
        """The memory with the correction D decayed by exp(-dt / tau) since
        it was last decayed (tau: broyden_memory_time), held updates in
        between included."""
        if memory.decayed_at is None or memory.learned is None:
            return dataclasses.replace(memory, decayed_at=sample.t)
        dt = sample.t - memory.decayed_at
        tau = self._config.broyden_memory_time
        if not dt > 0:
            return memory
        factor = 0.0 if math.isinf(tau) else dt / tau
        return dataclasses.replace(
            memory,
            learned=math.exp(-factor) * memory.learned,
            decayed_at=sample.t,
        )

    def _Learn(self, sample: _Sample, memory: _Memory) -> _Memory:
        """The memory after Broyden's update from the last pair to this
        sample's, when a new estimate has come and the grasp has moved
        enough."""
        now = self._Pair(sample, memory)
        ref = memory.reference
        if ref is None:
            return dataclasses.replace(memory, reference=now)
        if not now.time > ref.time:
            return memory
        dx = TwistDisplacement(ref.X_WE, now.X_WE)
        c = self._config
        if MotionNorm(dx, length_scale=self._length_scale) < (
            c.broyden_min_motion
        ):
            return memory
        ds = now.points - ref.points
        if self._mode == "model_adaptive":
            learned = AdaptiveUpdate(
                sample.J_model,
                memory.learned,
                dx,
                ds,
                length_scale=self._length_scale,
                forgetting=c.broyden_forgetting,
            )
        else:
            learned = BroydenUpdate(
                memory.learned, dx, ds, length_scale=self._length_scale
            )
        return dataclasses.replace(
            memory, learned=learned, reference=now, updates=memory.updates + 1
        )

    def _Command(self, sample: _Sample, J: np.ndarray):
        c = self._config
        return ComputeCentrelineVelocity(
            points=sample.points,
            points_desired=sample.points_desired,
            J=J,
            tangent_W=sample.X_WE.rotation().col(2),
            gain=c.centreline_gain,
            damping=c.centreline_damping,
            limits=self._limits,
        )

    def _Explore(self, sample: _Sample, memory: _Memory):
        """(V_WE, memory) of one update of the exploratory motions."""
        c = self._config
        e = memory.exploration
        now = self._Pair(sample, memory)
        if e.stage == "wait":
            e = dataclasses.replace(
                e,
                stage="move",
                start=now,
                tangent=tuple(now.X_WE.rotation().col(2)),
            )
        if e.stage == "settle":
            if not now.time >= e.ready_time:
                return np.zeros(NUM_TWIST), dataclasses.replace(
                    memory, exploration=e
                )
            e = dataclasses.replace(
                e,
                axis=e.axis + 1,
                stage="move",
                periods_done=0,
                start=now,
                displacements=e.displacements
                + (TwistDisplacement(e.start.X_WE, now.X_WE),),
                point_changes=e.point_changes + (now.points - e.start.points,),
            )
            if e.axis == len(self._ExplorationSteps(e.tangent)):
                return np.zeros(NUM_TWIST), self._Explored(memory, e, now)
        step = self._ExplorationSteps(e.tangent)[e.axis]
        periods = self._MovePeriods(step)
        if e.periods_done >= periods:
            e = dataclasses.replace(
                e, stage="settle", ready_time=sample.t + c.exploration_settle
            )
            return np.zeros(NUM_TWIST), dataclasses.replace(
                memory, exploration=e
            )
        V_WE = step / (periods * c.period)
        e = dataclasses.replace(e, periods_done=e.periods_done + 1)
        return V_WE, dataclasses.replace(memory, exploration=e)

    def _ExplorationSteps(self, tangent) -> np.ndarray:
        c = self._config
        return ExplorationDisplacements(
            linear_step=c.exploration_linear_step,
            angular_step=c.exploration_angular_step,
            tangent_W=np.array(tangent),
        )

    def _MovePeriods(self, step: np.ndarray) -> int:
        """Controller periods of one exploratory motion: at most half the
        speed caps, so that the move is exactly ``step``."""
        c = self._config
        at_half_caps = 0.5 * SpeedLimitScale(step / c.period, self._limits)
        return max(1, math.ceil(1.0 / at_half_caps))

    def _Explored(self, memory: _Memory, e: _Exploration, now: _Pair):
        """The memory once the six motions are measured: J0 by finite
        differences, the servo's first Broyden pair."""
        try:
            J0 = FiniteDifferenceJacobian(
                np.array(e.displacements),
                np.array(e.point_changes),
                rank=NUM_TWIST - 1,
            )
        except BroydenInputError:
            # The arm did not follow the motions (they do not span the five
            # commanded twists): explore again from here.
            return dataclasses.replace(
                memory,
                exploration=_Exploration(
                    stage="move",
                    start=now,
                    tangent=tuple(now.X_WE.rotation().col(2)),
                ),
            )
        return dataclasses.replace(
            memory, learned=J0, reference=now, exploration=None
        )


__all__ = [
    "MODEL_JACOBIANS",
    "PHASE_EXPLORING",
    "PHASE_SERVOING",
    "REASON_EXPLORING",
    "CentrelineControllerStatus",
    "CentrelineServoController",
    "CentrelineServoControllerError",
]
