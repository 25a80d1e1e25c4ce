"""ModelShapeJacobian: the rod model's point Jacobian at the measured grasp
(docs/design.md 2.5, 3 "The shape Jacobian").

The controller's model of the rod (its belief: stiffness, length, clamp)
gives the rest shape at the measured grasp by `mechanics.rod_statics.
SolveRodEquilibrium`, follows it from update to update by Newton steps
(`mechanics.rod_statics.TrackRodEquilibrium`, 10-16 ms: docs/design.md 3),
and differentiates it by the implicit function theorem
(`CalcRodShapeJacobian`): a (3 M x 6) Jacobian per update, no finite
differences.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    Context,
    InputPort,
    LeafSystem,
    OutputPort,
)

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.memory import (
    DeclareMemoryOutputPort,
    DeclarePeriodicMemory,
    ImmutableMemory,
    ReadMemory,
)
from drake_shapeservo.mechanics.rod_kinematics import RodModelError
from drake_shapeservo.mechanics.rod_statics import (
    RodEquilibriumError,
    RodEquilibriumSolution,
    SolveRodEquilibrium,
    TrackRodEquilibrium,
)
from drake_shapeservo.mechanics.shape_jacobian import (
    CalcRodShapeJacobian,
)
from drake_shapeservo.scenario.rod import RodConfig

#: ModelJacobianStatus.method values.
METHOD_NONE = "none"
METHOD_SOLVED = "solved"
METHOD_TRACKED = "tracked"


class ModelShapeJacobianError(ShapeServoError, ValueError):
    """Invalid ModelShapeJacobian construction arguments."""


@dataclasses.dataclass(frozen=True)
class ModelJacobianStatus:
    """The ``jacobian_status`` output: what the latest update did.

    Attributes:
        valid: whether the latest update gave a rest shape and its
            Jacobian at the grasp it read (otherwise the outputs keep the
            last valid ones).
        method: ``"none"`` (no update yet, or it failed), ``"tracked"``
            (Newton steps from the last rest shape) or ``"solved"`` (a full
            static solve: the first update, or tracking failed).
        message: why the update failed, or what fell back ("" otherwise).
        time: context time of the latest update [s] (-inf before any).
        last_valid_time: time of the last valid update [s] (-inf).
    """

    valid: bool = False
    method: str = METHOD_NONE
    message: str = "no update yet"
    time: float = -math.inf
    last_valid_time: float = -math.inf


@dataclasses.dataclass(frozen=True)
class _Memory(ImmutableMemory):
    solution: RodEquilibriumSolution | None
    jacobian: np.ndarray
    points: np.ndarray
    status: ModelJacobianStatus


class ModelShapeJacobian(LeafSystem):
    """The model's (3 M x 6) centreline Jacobian at the measured grasp.

    .. pydrake_system::
        name: ModelShapeJacobian
        input_ports:
        - X_WG_measured
        output_ports:
        - shape_jacobian
        - model_centreline
        - jacobian_status

    Input ``X_WG_measured``: RigidTransform, the grasp frame G in W (E from
    the measured joints).

    Outputs:
        shape_jacobian: BasicVector (18 M,), the (3 M x 6) Jacobian of the
            model's points with respect to the grasp twist ``[w_WG; v_WG]``
            (W, angular first), row-major: entry ``6 i + j`` is row i
            (point i // 3, coordinate i % 3), column j; m/rad and m/m. All
            NaN before the first valid update.
        model_centreline: BasicVector (3 M,), the model's rest-shape points
            at ``s_k = k L / M`` (L the model's length), point-major [m].
        jacobian_status: ModelJacobianStatus.

    State (abstract): the tracked rest shape (RodEquilibriumSolution), the
    Jacobian, the points and the status. A periodic unrestricted update
    every ``period`` seconds (and the same as a forced event) reads the
    grasp and follows the rest shape there with TrackRodEquilibrium; the
    first update, and one whose tracking fails, solves it with
    SolveRodEquilibrium (warm-started from the last rest shape when there
    is one). An update that fails keeps the last valid outputs and marks
    the status invalid; the rest shape it keeps is the last valid one.

    Args:
        rod: the rod as the controller believes it (``scenario.faults.
            ModelRod(scenario.rod)``).
        X_WF: the clamp as the controller believes it (the measured
            ``scenario.X_WF``).
        gravity: whether the model's rod feels gravity.
        num_points: M.
        period: update period [s].
        offset: time of the first update [s], in [0, period).

    Raises:
        ModelShapeJacobianError: naming the invalid argument.
        RodConfigError: the rod is invalid.
    """

    def __init__(
        self,
        *,
        rod: RodConfig,
        X_WF: RigidTransform,
        gravity: bool,
        num_points: int,
        period: float,
        offset: float = 0.0,
    ) -> None:
        super().__init__()
        if not isinstance(rod, RodConfig):
            raise ModelShapeJacobianError(
                f"rod must be a RodConfig, got {type(rod).__name__}."
            )
        rod.Validate()
        if not isinstance(X_WF, RigidTransform):
            raise ModelShapeJacobianError(
                f"X_WF must be a RigidTransform, got {type(X_WF).__name__}."
            )
        if isinstance(num_points, bool) or not (
            isinstance(num_points, int) and num_points >= 1
        ):
            raise ModelShapeJacobianError(
                f"num_points must be an integer >= 1, got {num_points!r}."
            )
        if not (math.isfinite(period) and period > 0):
            raise ModelShapeJacobianError(
                f"period must be > 0 [s], got {period}."
            )
        if not (math.isfinite(offset) and 0.0 <= offset < period):
            raise ModelShapeJacobianError(
                f"offset must lie in [0, period) [s], got {offset}."
            )
        self._rod = copy.deepcopy(rod)
        self._X_WF = RigidTransform(X_WF)
        self._gravity = bool(gravity)
        self._M = int(num_points)
        self._period = float(period)
        rows = 3 * self._M
        self._X_WG_port = self.DeclareAbstractInputPort(
            "X_WG_measured", AbstractValue.Make(RigidTransform())
        )
        self._state_index = DeclarePeriodicMemory(
            self,
            _Memory(
                solution=None,
                jacobian=np.full((rows, NUM_TWIST), np.nan),
                points=np.full(rows, np.nan),
                status=ModelJacobianStatus(),
            ),
            period=self._period,
            offset=offset,
            step=self._NextMemory,
        )
        self._J_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "shape_jacobian",
            lambda memory: memory.jacobian,
            size=rows * NUM_TWIST,
        )
        self._points_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "model_centreline",
            lambda memory: memory.points,
            size=rows,
        )
        self._status_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "jacobian_status",
            lambda memory: memory.status,
            model_value=ModelJacobianStatus(),
        )

    @property
    def num_points(self) -> int:
        """M."""
        return self._M

    @property
    def period(self) -> float:
        """Update period [s]."""
        return self._period

    def get_X_WG_measured_input_port(self) -> InputPort:
        return self._X_WG_port

    def get_shape_jacobian_output_port(self) -> OutputPort:
        return self._J_port

    def get_model_centreline_output_port(self) -> OutputPort:
        return self._points_port

    def get_jacobian_status_output_port(self) -> OutputPort:
        return self._status_port

    def GetRestShape(self, context: Context) -> RodEquilibriumSolution | None:
        """The tracked rest shape in ``context`` (None before any)."""
        return self._Memory(context).solution

    def _Memory(self, context: Context) -> _Memory:
        return ReadMemory(context, self._state_index)

    def _NextMemory(self, context: Context, memory: _Memory) -> _Memory:
        t = context.get_time()
        X_WG = self._X_WG_port.Eval(context)
        try:
            solution, method, note = self._RestShape(memory.solution, X_WG)
            jacobian = CalcRodShapeJacobian(
                self._rod,
                self._X_WF,
                solution,
                gravity=self._gravity,
                num_points=self._M,
            )
        except (RodEquilibriumError, RodModelError) as e:
            status = ModelJacobianStatus(
                valid=False,
                method=METHOD_NONE,
                message=str(e),
                time=t,
                last_valid_time=memory.status.last_valid_time,
            )
            return dataclasses.replace(memory, status=status)
        return _Memory(
            solution=solution,
            jacobian=jacobian.J,
            points=jacobian.p_WP.reshape(-1),
            status=ModelJacobianStatus(
                valid=True,
                method=method,
                message=note,
                time=t,
                last_valid_time=t,
            ),
        )

    def _RestShape(self, previous, X_WG: RigidTransform):
        """(solution, method, note) at X_WG, tracked from ``previous`` or
        solved; raises RodEquilibriumError if neither works."""
        if not np.all(np.isfinite(X_WG.GetAsMatrix34())):
            raise RodEquilibriumError("the measured grasp is not finite")
        note = ""
        if previous is not None:
            try:
                solution = TrackRodEquilibrium(
                    self._rod,
                    self._X_WF,
                    previous,
                    X_WG,
                    gravity=self._gravity,
                )
                return solution, METHOD_TRACKED, note
            except RodEquilibriumError as e:
                note = f"tracking failed, solved instead: {e}"
        solution = SolveRodEquilibrium(
            self._rod,
            self._X_WF,
            X_WG,
            gravity=self._gravity,
            q_guess=None if previous is None else previous.q,
        )
        return solution, METHOD_SOLVED, note


__all__ = [
    "METHOD_NONE",
    "METHOD_SOLVED",
    "METHOD_TRACKED",
    "ModelJacobianStatus",
    "ModelShapeJacobian",
    "ModelShapeJacobianError",
]
