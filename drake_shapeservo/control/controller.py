"""The shape-servo controller as a Drake LeafSystem (docs/design.md 2.3, 2.4).

:class:`ShapeServoController` samples the arc estimate, the desired shape
and the measured gripper pose every ``period`` seconds and stores the
commanded gripper spatial velocity

    V_WE = J_S(y, X_WE) P(y) (ydot_d - K (y - y_d))      [w_WE; v_WE] in W

in its discrete state (a zero-order hold: the output only reads the state).
The math lives in :func:`drake_shapeservo.control.law.ComputeServoVelocity` and
:class:`drake_shapeservo.control.jacobian.ArcShapeModel`; this module adds the
timing, the model initialisation and the hold logic.

The arc model (the rod length L, the direction s of travel about n, the
gripper offset R_BE) is built in the Context on the first update that sees a
valid estimate, by ``ArcShapeModel.FromInitialState(rod_points, y, X_WE,
p_WF)``, and kept in abstract state; or it is passed in fixed at
construction.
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

from drake_shapeservo.common.arc_feature import (
    NUM_ARC_FEATURES,
    NUM_TWIST,
    ArcFeatureErrors,
)
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus
from drake_shapeservo.common.memory import ImmutableMemory
from drake_shapeservo.control.jacobian import (
    ArcShapeModel,
    BranchDetectionError,
    ImplicitModelError,
    InfeasibleShapeError,
    ShapeFeatureError,
    SingularBranchError,
    SingularJacobianError,
    ZyzFromRotationMatrix,
    ZyzRateMatrix,
)
from drake_shapeservo.control.law import (
    REASON_INVALID_ESTIMATE,
    REASON_NON_FINITE_INPUT,
    ComputeServoVelocity,
    ServoCommand,
    ServoGains,
    ServoLimits,
)
from drake_shapeservo.scenario.controller import ControllerConfig

#: Status reason before the first periodic update.
REASON_NOT_STARTED = "not_started"
#: Status reason when the last valid estimate is older than stale_timeout.
REASON_STALE_ESTIMATE = "stale_estimate"
#: Status reason when no arc model exists yet and none could be built.
REASON_MODEL_INIT_FAILED = "model_init_failed"
#: Status reason when the pose-shape Jacobian could not be computed (Z-Y-Z
#: singularity, rank-deficient dh/dx, the paper's arccos singularity, or a
#: malformed y such as r <= 0).
REASON_JACOBIAN_FAILED = "jacobian_failed"

# Exceptions of the jacobian module that a bad sample (not a bad wiring or
# option) can raise: they make the controller hold, with the message kept.
_MODEL_INIT_ERRORS = (
    ShapeFeatureError,
    InfeasibleShapeError,
    BranchDetectionError,
    ImplicitModelError,
)
_JACOBIAN_ERRORS = (
    ShapeFeatureError,
    ImplicitModelError,
    SingularJacobianError,
    SingularBranchError,
)


class ShapeServoControllerError(ShapeServoError, ValueError):
    """Invalid construction arguments of ShapeServoController (besides the
    config's own fields, which raise ControllerConfigError)."""


@dataclasses.dataclass(frozen=True)
class ShapeServoControllerStatus:
    """The ``controller_status`` output: what the latest update did.

    Attributes:
        held: True if the command is an exact zero velocity (see ``reason``).
        reason: ``"ok"``, ``"not_started"``, ``"invalid_estimate"``,
            ``"stale_estimate"``, ``"non_finite_input"``,
            ``"model_init_failed"``, ``"jacobian_failed"`` or
            ``"non_finite_output"``.
        message: detail for a hold (an exception's text), "" otherwise.
        time: context time of the latest update, s (-inf before any).
        saturated: True if a tool speed limit scaled the command down.
        scale: speed-limit factor in (0, 1] (0 when held).
        model_initialized: True once the arc model exists.
        shape_error_norm: |y - y_d| over all 7 features (mixed units; NaN if
            an input is not finite).
        radius_error: |r - r_d|, m.
        center_error: |p_C - p_Cd|, m.
        normal_angle_error: angle between n and n_d, rad.
        V_WE: the commanded [w_WE (rad/s); v_WE (m/s)] in W, as a tuple.
    """

    held: bool = True
    reason: str = REASON_NOT_STARTED
    message: str = ""
    time: float = -math.inf
    saturated: bool = False
    scale: float = 0.0
    model_initialized: bool = False
    shape_error_norm: float = math.nan
    radius_error: float = math.nan
    center_error: float = math.nan
    normal_angle_error: float = math.nan
    V_WE: tuple[float, ...] = (0.0,) * NUM_TWIST


@dataclasses.dataclass(frozen=True)
class _Memory(ImmutableMemory):
    # The abstract state: the arc model (None until initialised; fixed
    # once made, so copies share it, not a deepcopy of the whole model)
    # and the status of the latest update.
    model: ArcShapeModel | None
    status: ShapeServoControllerStatus


@dataclasses.dataclass(frozen=True)
class _Sample:
    # What one update reads: the context time (s) and the input ports.
    t: float
    y: np.ndarray
    y_d: np.ndarray
    ydot_d: np.ndarray
    fit_status: Any
    X_WE: RigidTransform


class HoldError(Exception):
    """Raised inside a controller's update when the command must be an
    exact zero (ShapeServoController, CentrelineServoController); never
    leaves the update.

    Attributes:
        reason: the status reason (a REASON_* value).
        message: what the status says of it ("" if nothing).
    """

    def __init__(self, reason: str, message: str = "") -> None:
        self.reason = reason
        self.message = message


def CheckEstimateInputs(
    estimate_status: Any,
    t: float,
    *,
    stale_timeout: float,
    vectors: tuple[np.ndarray, ...],
    X_WE: RigidTransform,
    invalid_message: str = "",
) -> None:
    """The holds both controllers share, on one update's inputs.

    Raises HoldError with reason REASON_INVALID_ESTIMATE (message
    ``invalid_message``) if the estimate's status is not valid,
    REASON_STALE_ESTIMATE if its last valid estimate is older than
    ``stale_timeout`` at ``t`` (or its age is NaN), and
    REASON_NON_FINITE_INPUT if one of ``vectors`` or X_WE is not finite.

    Args:
        estimate_status: the estimator's FitStatus (``valid``,
            ``last_valid_time`` [s]).
        t: the update's time [s].
        stale_timeout: the controller's config.stale_timeout [s].
        vectors: the update's feature inputs (estimate, target, ...).
        X_WE: the measured gripper pose in W.
        invalid_message: the status message for an invalid estimate.
    """
    if not bool(estimate_status.valid):
        raise HoldError(REASON_INVALID_ESTIMATE, invalid_message)
    age = t - float(estimate_status.last_valid_time)
    if not age <= stale_timeout:  # Also catches NaN.
        raise HoldError(
            REASON_STALE_ESTIMATE,
            f"last valid estimate is {age:.3f} s old "
            f"(timeout {stale_timeout} s)",
        )
    if not (
        all(np.isfinite(v).all() for v in vectors)
        and np.isfinite(X_WE.GetAsMatrix34()).all()
    ):
        raise HoldError(REASON_NON_FINITE_INPUT)


def _StatusErrors(y: np.ndarray, y_desired: np.ndarray) -> dict[str, float]:
    """The status's error fields between two (7,) features (NaN if unusable)."""
    errors = ArcFeatureErrors(y, y_desired)
    return {
        "shape_error_norm": float(errors["norm"][0]),
        "radius_error": float(errors["radius_m"][0]),
        "center_error": float(errors["center_m"][0]),
        "normal_angle_error": float(errors["normal_rad"][0]),
    }


def SpatialJacobianFromZyz(J_zyz: np.ndarray, R_WE) -> np.ndarray:
    """Converts a Z-Y-Z-rate pose-shape Jacobian to spatial-velocity rows.

    ``w_WE = E(x) xdot_euler`` with x the Z-Y-Z angles of R_WE
    (:func:`drake_shapeservo.control.jacobian.ZyzRateMatrix`); position rows are
    unchanged. The Euler rates themselves blow up as 1/sin(x2) near the
    singularity sin(x2) = 0 (tool z-axis parallel to world z, e.g. a gripper
    pointing straight down); E(x) maps them back to a finite angular
    velocity only while the Jacobian could be computed at all.

    Args:
        J_zyz: (6, k) Jacobian with rows [Z-Y-Z rates (3); v_WE (3)].
        R_WE: orientation of E in W (RotationMatrix or 3x3).

    Returns:
        (6, k) Jacobian with rows [w_WE (3); v_WE (3)] in W.
    """
    J_zyz = np.asarray(J_zyz)
    E = ZyzRateMatrix(ZyzFromRotationMatrix(R_WE))
    return np.vstack([E @ J_zyz[:3], J_zyz[3:]])


class ShapeServoController(LeafSystem):
    """Shape error -> commanded gripper spatial velocity, sampled.

    Every ``config.period`` (first update at t = 0) the controller evaluates
    its inputs and stores ``V_WE_commanded`` in discrete state; between
    updates the output holds. The command is an exact zero (``held``) when:

    - ``fit_status.valid`` is False (``"invalid_estimate"``);
    - ``t - fit_status.last_valid_time > config.stale_timeout``
      (``"stale_estimate"``; an age exactly at the timeout is fresh);
    - y, y_d, ydot_d or X_WE_measured holds a NaN or an infinity
      (``"non_finite_input"``);
    - there is no arc model yet and ``FromInitialState`` fails on this frame
      (``"model_init_failed"``; retried at the next update);
    - the Jacobian cannot be computed (``"jacobian_failed"``).

    With ``config.parametrization == "zyz"`` the Jacobian's Euler-rate rows
    are converted to ``w_WE = E(x) xdot`` before the speed limits and the
    output (see :func:`SpatialJacobianFromZyz`); it fails (holds) within
    ``ZYZ_SINGULAR_SIN`` of sin(x2) = 0, a tool z-axis parallel to the world
    z-axis.

    .. pydrake_system::
        name: ShapeServoController
        input_ports:
        - shape_feature
        - fit_status
        - rod_points
        - shape_feature_desired
        - shape_feature_rate_desired
        - X_WE_measured
        output_ports:
        - V_WE_commanded
        - controller_status

    Ports: ``shape_feature``, ``shape_feature_desired`` (7,) ``[r, p_C, n]``
    in m, frame W; ``shape_feature_rate_desired`` (7,) per second;
    ``fit_status`` an ArcEstimator FitStatus (any object with ``valid`` and
    ``last_valid_time``); ``rod_points`` an (N, 3) array of rod points in W,
    m, read only to initialise the model; ``X_WE_measured`` the
    RigidTransform of the gripper frame E (origin at the grasped end G) in
    W. ``V_WE_commanded`` (6,) ``[w_WE (rad/s); v_WE (m/s)]`` in W, v_WE the
    velocity of E's origin; ``controller_status`` a
    :class:`ShapeServoControllerStatus`.

    State: discrete (6,) the held command; abstract: the arc model and the
    latest status. The system itself keeps no memory: a copy of ``config``
    taken at construction, ``p_WF`` and the gains and limits built from
    ``config`` are read-only.

    Args:
        config: gains, speed caps, Jacobian options, projection, staleness
            and period (docs/design.md 2.4); its defaults are the loop's.
        p_WF: clamped end F in W (3,), m; needed unless ``model`` is given.
        model: a fixed ArcShapeModel; None builds one from the first valid
            frame.

    Raises:
        ControllerConfigError: a field of ``config`` is invalid.
        ShapeServoControllerError: p_WF or model are invalid.
    """

    def __init__(
        self,
        config: ControllerConfig,
        *,
        p_WF: np.ndarray | None = None,
        model: ArcShapeModel | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(config, ControllerConfig):
            raise ShapeServoControllerError(
                f"config must be a ControllerConfig, got "
                f"{type(config).__name__}."
            )
        config.Validate()
        # A copy: the caller's dataclass stays theirs to change.
        self._config = copy.deepcopy(config)
        self._gains = ServoGains.FromConfig(self._config)
        self._limits = ServoLimits.FromConfig(self._config)
        self._p_WF = _CheckedClampedEnd(p_WF, model)
        self._DeclarePorts()
        self._command_index = self.DeclareDiscreteState(NUM_TWIST)
        self._memory_index = self.DeclareAbstractState(
            AbstractValue.Make(
                _Memory(
                    model=model,
                    status=ShapeServoControllerStatus(
                        model_initialized=model is not None
                    ),
                )
            )
        )
        self._V_port = self.DeclareStateOutputPort(
            "V_WE_commanded", self._command_index
        )
        self._status_out_port = self.DeclareAbstractOutputPort(
            "controller_status",
            alloc=lambda: AbstractValue.Make(ShapeServoControllerStatus()),
            calc=self._CalcStatus,
            prerequisites_of_calc={
                self.abstract_state_ticket(self._memory_index)
            },
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._config.period, 0.0, self._Update
        )
        self.DeclareForcedUnrestrictedUpdateEvent(self._Update)

    def _DeclarePorts(self) -> None:
        self._y_port = self.DeclareVectorInputPort(
            "shape_feature", NUM_ARC_FEATURES
        )
        self._status_in_port = self.DeclareAbstractInputPort(
            "fit_status", AbstractValue.Make(FitStatus())
        )
        self._points_port = self.DeclareAbstractInputPort(
            "rod_points", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._y_d_port = self.DeclareVectorInputPort(
            "shape_feature_desired", NUM_ARC_FEATURES
        )
        self._ydot_d_port = self.DeclareVectorInputPort(
            "shape_feature_rate_desired", NUM_ARC_FEATURES
        )
        self._X_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform())
        )

    # --- Accessors -------------------------------------------------------

    @property
    def period(self) -> float:
        """Update period, s."""
        return self._config.period

    def get_shape_feature_input_port(self):
        return self._y_port

    def get_fit_status_input_port(self):
        return self._status_in_port

    def get_rod_points_input_port(self):
        return self._points_port

    def get_shape_feature_desired_input_port(self):
        return self._y_d_port

    def get_shape_feature_rate_desired_input_port(self):
        return self._ydot_d_port

    def get_X_WE_measured_input_port(self):
        return self._X_port

    def get_V_WE_commanded_output_port(self):
        return self._V_port

    def get_controller_status_output_port(self):
        return self._status_out_port

    def GetModel(self, context: Context) -> ArcShapeModel | None:
        """Returns the arc model held in ``context`` (None before init)."""
        return self._GetMemory(context).model

    def GetStatus(self, context: Context) -> ShapeServoControllerStatus:
        """Returns the status of the latest update held in ``context``."""
        return self._GetMemory(context).status

    # --- Implementation --------------------------------------------------

    def _GetMemory(self, context: Context) -> _Memory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _CalcStatus(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._GetMemory(context).status)

    def _ReadSample(self, context: Context) -> _Sample:
        return _Sample(
            t=context.get_time(),
            y=self._y_port.Eval(context).copy(),
            y_d=self._y_d_port.Eval(context).copy(),
            ydot_d=self._ydot_d_port.Eval(context).copy(),
            fit_status=self._status_in_port.Eval(context),
            X_WE=self._X_port.Eval(context),
        )

    def _Update(self, context: Context, state: State) -> None:
        sample = self._ReadSample(context)
        model = self._GetMemory(context).model
        errors = _StatusErrors(sample.y, sample.y_d)
        try:
            self._CheckSample(sample)
            if model is None:
                model = self._InitialModel(context, sample)
            command = self._Command(model, sample)
        except HoldError as hold:
            status = ShapeServoControllerStatus(
                held=True,
                reason=hold.reason,
                message=hold.message,
                time=sample.t,
                model_initialized=model is not None,
                **errors,
            )
            V_WE = np.zeros(NUM_TWIST)
        else:
            status = ShapeServoControllerStatus(
                held=command.held,
                reason=command.reason,
                time=sample.t,
                saturated=command.saturated,
                scale=command.scale,
                model_initialized=True,
                V_WE=tuple(command.V_WE.tolist()),
                **errors,
            )
            V_WE = command.V_WE
        state.get_mutable_discrete_state(self._command_index).SetFromVector(
            V_WE
        )
        state.get_mutable_abstract_state(self._memory_index).set_value(
            _Memory(model=model, status=status)
        )

    def _CheckSample(self, sample: _Sample) -> None:
        """Raises HoldError if the sample's inputs forbid motion."""
        CheckEstimateInputs(
            sample.fit_status,
            sample.t,
            stale_timeout=self._config.stale_timeout,
            vectors=(sample.y, sample.y_d, sample.ydot_d),
            X_WE=sample.X_WE,
        )

    def _InitialModel(self, context: Context, sample: _Sample) -> ArcShapeModel:
        """The arc model from this frame; raises HoldError if impossible."""
        points = self._points_port.Eval(context)
        try:
            return ArcShapeModel.FromInitialState(
                points, sample.y, sample.X_WE, self._p_WF
            )
        except _MODEL_INIT_ERRORS as e:
            raise HoldError(REASON_MODEL_INIT_FAILED, str(e)) from e

    def _Command(self, model: ArcShapeModel, sample: _Sample) -> ServoCommand:
        """The law's command for this sample; raises HoldError if J_S fails."""
        c = self._config
        try:
            if c.track_grasp_offset:
                model = model.WithGraspOffsetAt(sample.y, sample.X_WE)
            J_S = model.PoseShapeJacobian(
                sample.y,
                sample.X_WE,
                parametrization=c.parametrization,
                coupling=c.coupling,
                damping=c.damping,
            )
            projector = (
                model.AdmissibleProjector(sample.y)
                if c.project_admissible
                else None
            )
        except _JACOBIAN_ERRORS as e:
            raise HoldError(REASON_JACOBIAN_FAILED, str(e)) from e
        if c.parametrization == "zyz":
            J_S = SpatialJacobianFromZyz(J_S, sample.X_WE.rotation())
        return ComputeServoVelocity(
            y=sample.y,
            y_desired=sample.y_d,
            ydot_desired=sample.ydot_d,
            J_S=J_S,
            projector=projector,
            gains=self._gains,
            limits=self._limits,
        )


def _CheckedClampedEnd(
    p_WF: np.ndarray | None, model: ArcShapeModel | None
) -> np.ndarray:
    """p_WF as a finite (3,) array, consistent with a fixed model."""
    if model is not None and not isinstance(model, ArcShapeModel):
        raise ShapeServoControllerError(
            f"model must be an ArcShapeModel, got {type(model).__name__}."
        )
    if p_WF is None:
        if model is None:
            raise ShapeServoControllerError(
                "Pass p_WF (the clamped end in W) so the arc model can be "
                "initialised, or a fixed model=."
            )
        p_WF = model.p_WF()
    p_WF = np.array(p_WF, dtype=float)
    if p_WF.shape != (3,) or not np.all(np.isfinite(p_WF)):
        raise ShapeServoControllerError(
            f"p_WF must be a finite 3-vector, got {p_WF}."
        )
    if model is not None and not np.allclose(model.p_WF(), p_WF):
        raise ShapeServoControllerError(
            f"p_WF {p_WF} differs from the fixed model's {model.p_WF()}."
        )
    return p_WF


__all__ = [
    "REASON_JACOBIAN_FAILED",
    "REASON_MODEL_INIT_FAILED",
    "REASON_NOT_STARTED",
    "REASON_STALE_ESTIMATE",
    "CheckEstimateInputs",
    "HoldError",
    "ShapeServoController",
    "ShapeServoControllerError",
    "ShapeServoControllerStatus",
    "SpatialJacobianFromZyz",
]
