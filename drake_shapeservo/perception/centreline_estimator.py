"""CentrelineEstimator: rod points -> M centreline points (docs/design.md 2.5).

A LeafSystem around the pure estimator
`drake_shapeservo.perception.centreline.EstimateCentreline`, run at the
camera rate as ArcEstimator runs the arc fit: the last valid estimate in
the Context, a refused frame keeping it and publishing an invalid
FitStatus (``common.fit_status``) whose code says why.
"""

from __future__ import annotations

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

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.common.memory import (
    DeclareMemoryOutputPort,
    DeclarePeriodicMemory,
    ImmutableMemory,
    ReadMemory,
)
from drake_shapeservo.perception.centreline import (
    CentrelineError,
    CentrelineEstimate,
    CentrelineParams,
    CentrelineRefusal,
    EstimateCentreline,
)

#: The FitStatusCode published for each CentrelineRefusal.
STATUS_CODE_OF_REFUSAL: dict[CentrelineRefusal, FitStatusCode] = {
    CentrelineRefusal.BAD_INPUT: FitStatusCode.BAD_INPUT,
    CentrelineRefusal.TOO_FEW_POINTS: FitStatusCode.TOO_FEW_POINTS,
    CentrelineRefusal.GAP: FitStatusCode.GAP,
    CentrelineRefusal.UNORDERED: FitStatusCode.UNORDERED,
    CentrelineRefusal.FIT_FAILED: FitStatusCode.FIT_FAILED,
}


class CentrelineEstimatorError(ShapeServoError, ValueError):
    """Invalid CentrelineEstimator construction arguments."""


@dataclasses.dataclass(frozen=True)
class _Memory(ImmutableMemory):
    # The whole abstract state: the last accepted estimate (None before
    # any), the (3 M,) output vector, the status of the latest update and
    # the grasp pose of the last accepted estimate (the jump guard's).
    estimate: CentrelineEstimate | None
    points: np.ndarray
    status: FitStatus
    X_WG: RigidTransform | None = None


class CentrelineEstimator(LeafSystem):
    """Estimates the rod's M centreline points from its surface points.

    .. pydrake_system::
        name: CentrelineEstimator
        input_ports:
        - rod_points
        - X_WG_measured
        - X_WC
        output_ports:
        - centreline
        - centreline_status

    Inputs:
        rod_points: numpy (N, 3) rod surface points in W [m]
            (DepthCloudProcessor's output).
        X_WG_measured: RigidTransform, the grasp frame G in W (the
            gripper frame E from the measured joints; its +z the rod's
            tangent continuing F -> G).
        X_WC: RigidTransform, the camera pose in W (``camera0.X_WC``; the
            visible surface faces it).

    Outputs:
        centreline: BasicVector (3 M,), the M points in W at
            ``s_k = k L / M``, k = 1..M, point-major ``[x1 y1 z1 x2 ...]``
            [m]; the last valid estimate, all NaN before the first.
        centreline_status: FitStatus (abstract) of the latest update; a
            refusal's CentrelineRefusal is mapped by
            :data:`STATUS_CODE_OF_REFUSAL`.

    State (one abstract state): the last valid CentrelineEstimate, the
    output vector and the status. A periodic unrestricted update every
    ``period`` seconds (first at ``offset``) estimates the current frame;
    the same update is declared as a forced event. A refused frame keeps
    the last valid points and ``last_valid_time`` and sets
    ``valid = False``, so the controller's stale timeout works as on the
    arc path. The outputs depend on the state only.

    Jump guard: an estimate whose points moved farther (the largest point
    distance) from the last accepted ones than ``k params.max_jump +
    params.jump_motion_gain (|dp_G| + L |dtheta_G|)`` is refused with
    FitStatusCode.JUMP, so the controller never acts on it: k >= 1 the
    periods since the last accepted estimate (rounded up), dp_G and
    dtheta_G the grasp's move and turn (rad) since then
    (`CentrelineJumpAllowance`).

    Args:
        length: the rod length L [m] the estimator believes.
        radius: the rod radius r [m].
        X_WF: the clamp frame F in W (+z the tangent into the rod).
        params: the estimator's parameters; M is ``params.num_points``.
        period: update period [s] (the camera's frame period).
        offset: time of the first update [s], in [0, period): a small
            offset after the capture estimates the frame just taken.

    Raises:
        CentrelineEstimatorError: naming the invalid argument.
        CentrelineInputError: a field of ``params`` is invalid.
    """

    def __init__(
        self,
        *,
        length: float,
        radius: float,
        X_WF: RigidTransform,
        params: CentrelineParams,
        period: float,
        offset: float = 0.0,
    ) -> None:
        super().__init__()
        for name, value in (("length", length), ("radius", radius)):
            if not (math.isfinite(value) and value > 0):
                raise CentrelineEstimatorError(
                    f"{name} must be finite and > 0 [m], got {value}."
                )
        if not (math.isfinite(period) and period > 0):
            raise CentrelineEstimatorError(
                f"period must be > 0 [s], got {period}."
            )
        if not (math.isfinite(offset) and 0.0 <= offset < period):
            raise CentrelineEstimatorError(
                f"offset must lie in [0, period) [s], got {offset}."
            )
        if not isinstance(X_WF, RigidTransform):
            raise CentrelineEstimatorError(
                f"X_WF must be a RigidTransform, got {type(X_WF).__name__}."
            )
        if not isinstance(params, CentrelineParams):
            raise CentrelineEstimatorError(
                "params must be a CentrelineParams, got "
                f"{type(params).__name__}."
            )
        params.Validate()
        self._length = float(length)
        self._radius = float(radius)
        self._X_WF = RigidTransform(X_WF)
        self._params = params
        self._period = float(period)
        size = 3 * params.num_points

        self._points_port = self.DeclareAbstractInputPort(
            "rod_points", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._X_WG_port = self.DeclareAbstractInputPort(
            "X_WG_measured", AbstractValue.Make(RigidTransform())
        )
        self._X_WC_port = self.DeclareAbstractInputPort(
            "X_WC", AbstractValue.Make(RigidTransform())
        )
        self._state_index = DeclarePeriodicMemory(
            self,
            _Memory(
                estimate=None,
                points=np.full(size, np.nan),
                status=FitStatus(),
            ),
            period=self._period,
            offset=offset,
            step=self._NextMemory,
        )
        self._centreline_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "centreline",
            lambda memory: memory.points,
            size=size,
        )
        self._status_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "centreline_status",
            lambda memory: memory.status,
            model_value=FitStatus(),
        )

    @property
    def period(self) -> float:
        """Update period [s]."""
        return self._period

    @property
    def num_points(self) -> int:
        """M, the centreline points on the output."""
        return self._params.num_points

    def get_rod_points_input_port(self) -> InputPort:
        return self._points_port

    def get_X_WG_measured_input_port(self) -> InputPort:
        return self._X_WG_port

    def get_X_WC_input_port(self) -> InputPort:
        return self._X_WC_port

    def get_centreline_output_port(self) -> OutputPort:
        return self._centreline_port

    def get_centreline_status_output_port(self) -> OutputPort:
        return self._status_port

    def GetLastValidEstimate(
        self, context: Context
    ) -> CentrelineEstimate | None:
        """The last accepted CentrelineEstimate in ``context`` (or None)."""
        return self._Memory(context).estimate

    def _Memory(self, context: Context) -> _Memory:
        return ReadMemory(context, self._state_index)

    def _NextMemory(self, context: Context, memory: _Memory) -> _Memory:
        return _Step(
            memory,
            np.asarray(self._points_port.Eval(context), dtype=float),
            X_WG=self._X_WG_port.Eval(context),
            X_WC=self._X_WC_port.Eval(context),
            t=context.get_time(),
            estimator=self,
        )


def _Step(
    memory: _Memory,
    points: np.ndarray,
    *,
    X_WG: RigidTransform,
    X_WC: RigidTransform,
    t: float,
    estimator: CentrelineEstimator,
) -> _Memory:
    """One update: the new memory from the old one and this frame."""
    e = estimator
    n = len(points) if points.ndim == 2 else 0

    def Refused(code: FitStatusCode, message: str) -> _Memory:
        status = FitStatus(
            valid=False,
            code=code,
            message=message,
            time=t,
            last_valid_time=memory.status.last_valid_time,
            num_points=n,
        )
        return dataclasses.replace(memory, status=status)

    try:
        estimate = EstimateCentreline(
            points,
            X_WF=e._X_WF,
            X_WG=X_WG,
            X_WC=X_WC,
            length=e._length,
            radius=e._radius,
            params=e._params,
        )
    except CentrelineError as error:
        return Refused(STATUS_CODE_OF_REFUSAL[error.code], str(error))
    if memory.estimate is not None:
        jump = float(
            np.max(
                np.linalg.norm(estimate.points - memory.estimate.points, axis=1)
            )
        )
        allowed = CentrelineJumpAllowance(
            e._params,
            length=e._length,
            periods=(t - memory.status.last_valid_time) / e._period,
            X_WG_last=memory.X_WG,
            X_WG=X_WG,
        )
        if jump > allowed:
            return Refused(
                FitStatusCode.JUMP,
                f"the centreline's points moved {1e3 * jump:.1f} mm since the "
                f"last accepted estimate, more than the {1e3 * allowed:.1f} mm "
                "the grasp's motion and the noise allow: an outlier frame.",
            )
    status = FitStatus(
        valid=True,
        code=FitStatusCode.OK,
        message="",
        time=t,
        last_valid_time=t,
        num_points=n,
        rms_distance=estimate.rms_distance,
        iterations=estimate.iterations,
        inlier_fraction=estimate.inlier_fraction,
    )
    return _Memory(
        estimate=estimate,
        points=estimate.Flattened(),
        status=status,
        X_WG=RigidTransform(X_WG),
    )


def CentrelineJumpAllowance(
    params: CentrelineParams,
    *,
    length: float,
    periods: float,
    X_WG_last: RigidTransform,
    X_WG: RigidTransform,
) -> float:
    """The farthest a centreline point may move between two accepted
    estimates [m]: ``k max_jump + jump_motion_gain (|dp_G| + L |dtheta_G|)``
    with k = max(1, ceil(periods)) (CentrelineParams).

    Args:
        params: the estimator's parameters.
        length: the rod length L [m].
        periods: camera periods since the last accepted estimate.
        X_WG_last: the grasp pose then; X_WG: now.
    """
    k = max(1.0, math.ceil(periods - 1e-9))
    turn = (X_WG.rotation() @ X_WG_last.rotation().inverse()).ToAngleAxis()
    motion = np.linalg.norm(
        X_WG.translation() - X_WG_last.translation()
    ) + length * abs(turn.angle())
    return k * params.max_jump + params.jump_motion_gain * motion


__all__ = [
    "STATUS_CODE_OF_REFUSAL",
    "CentrelineEstimator",
    "CentrelineJumpAllowance",
    "CentrelineEstimatorError",
]
