"""ArcEstimator: rod points -> shape feature y (docs/design.md 1, step 2).

A LeafSystem around drake_shapeservo.perception.rod_fit.FitRodPoints (the
one per-frame fit, shared with the targets) that runs at the camera rate,
warm-starts every fit from the last valid one, keeps the normal's sign
continuous, rejects jumps, and reports why a frame gave no estimate.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    Context,
    InputPort,
    LeafSystem,
    OutputPort,
)

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.common.memory import (
    DeclareMemoryOutputPort,
    DeclarePeriodicMemory,
    ImmutableMemory,
    ReadMemory,
)
from drake_shapeservo.perception.arc_fit import ArcFit, ArcFitError
from drake_shapeservo.perception.rod_fit import (
    FitRodPoints,
    TooFewRodPointsError,
)
from drake_shapeservo.scenario.perception import PerceptionConfig


class ArcEstimatorError(ShapeServoError, ValueError):
    """Invalid ArcEstimator configuration or initial fit."""


@dataclasses.dataclass(frozen=True)
class _Memory(ImmutableMemory):
    # The whole abstract state: the last accepted fit (warm start, normal
    # reference and jump reference), the y on the output and the status.
    last_fit: ArcFit | None
    y: np.ndarray
    status: FitStatus


class ArcEstimator(LeafSystem):
    """Fits the arc feature y = [r, p_C, n] to the rod points periodically.

    .. pydrake_system::
        name: ArcEstimator
        input_ports:
        - rod_points
        output_ports:
        - shape_feature
        - fit_status

    Input ``rod_points``: numpy (N, 3) array of rod surface points in W [m]
    (DepthCloudProcessor's output).

    Outputs:
        shape_feature: BasicVector (7,), ``[r, p_C (3), n (3)]`` in W [m],
            the last valid fit; all NaN before the first valid fit.
        fit_status: FitStatus (abstract) of the latest update.

    State (one abstract state, nothing on the Python side): the last valid
    ArcFit, the output y and the FitStatus. A periodic unrestricted update
    every ``period`` seconds (offset ``offset``) fits the current points
    with FitRodPoints and the config: warm-started from the last valid fit,
    with its normal as the sign reference (``config.normal_hint`` before
    the first fit), so that ``n . n_prev >= 0`` frame to frame. The outputs
    depend on the state only (no direct feedthrough). The same update is
    also declared as a forced event (``CalcForcedUnrestrictedUpdate``).

    Failed updates (fewer than ``config.min_points`` points, ArcFitError,
    a jump) keep the last valid y and ``last_valid_time`` and set
    ``valid = False`` with the code.

    Jump guard: a fit is rejected (JUMP) when ``max |y - y_prev|`` (inf-norm
    over the 7 entries: metres for r and p_C, unitless for n) exceeds
    ``config.max_jump * k``, with ``k >= 1`` the number of periods since
    the last valid fit (rounded up). The allowance so grows while the
    estimate is stale, which bounds the feature's speed without locking the
    estimator out for good after an occlusion during which the rod moved.
    ``max_jump = inf`` disables the guard.
    """

    def __init__(
        self,
        config: PerceptionConfig,
        *,
        tube_radius: float,
        period: float,
        seed: int,
        offset: float = 0.0,
    ) -> None:
        """Constructs the estimator.

        Args:
            config: the scenario's perception section; its ``loss``,
                ``ransac``, ``min_points``, ``normal_hint`` and ``max_jump``
                apply (a copy is kept).
            tube_radius: the rod's radius rho [m] (the points are surface
                points; 0 fits the points themselves).
            period: update period [s] (the camera's frame period).
            seed: RANSAC's seed (the scenario's seed).
            offset: time of the first update [s], in [0, period). Updates
                that coincide with the camera's capture see the previous
                frame (Drake evaluates simultaneous updates on the old
                state); a small offset after the capture (a processing
                latency) fits the frame just taken.

        Raises:
            ArcEstimatorError: naming the invalid argument.
            PerceptionConfigError: naming the invalid config field.
        """
        super().__init__()
        if not (math.isfinite(period) and period > 0):
            raise ArcEstimatorError(f"period must be > 0 [s], got {period}.")
        if not (math.isfinite(offset) and 0.0 <= offset < period):
            raise ArcEstimatorError(
                f"offset must lie in [0, period) [s], got {offset}."
            )
        if not (math.isfinite(tube_radius) and tube_radius >= 0):
            raise ArcEstimatorError(
                f"tube_radius must be finite and >= 0 [m], got {tube_radius}."
            )
        config.Validate()
        self._config = copy.deepcopy(config)
        self._hint = np.asarray(config.normal_hint, dtype=float)
        self._tube = float(tube_radius)
        self._period = float(period)
        self._seed = int(seed)

        self._points_port = self.DeclareAbstractInputPort(
            "rod_points", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._state_index = DeclarePeriodicMemory(
            self,
            _Memory(
                last_fit=None,
                y=np.full(NUM_ARC_FEATURES, np.nan),
                status=FitStatus(),
            ),
            period=self._period,
            offset=offset,
            step=self._NextMemory,
        )
        self._feature_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "shape_feature",
            lambda memory: memory.y,
            size=NUM_ARC_FEATURES,
        )
        self._status_port = DeclareMemoryOutputPort(
            self,
            self._state_index,
            "fit_status",
            lambda memory: memory.status,
            model_value=FitStatus(),
        )

    @property
    def period(self) -> float:
        """Update period [s]."""
        return self._period

    @property
    def config(self) -> PerceptionConfig:
        """A copy of the perception config the estimator applies."""
        return copy.deepcopy(self._config)

    def get_rod_points_input_port(self) -> InputPort:
        return self._points_port

    def get_shape_feature_output_port(self) -> OutputPort:
        return self._feature_port

    def get_fit_status_output_port(self) -> OutputPort:
        return self._status_port

    def SetInitialFit(
        self, context: Context, arc_fit: ArcFit, *, time: float | None = None
    ) -> None:
        """Sets a known fit as the last valid one (e.g. a taught shape).

        It becomes the output y (valid, code OK), the next warm start, the
        normal reference and the jump reference.

        Args:
            context: this system's context.
            arc_fit: the fit, in W; its normal is flipped if
                ``config.normal_hint`` says so.
            time: its time stamp [s]; default the context's time.

        Raises:
            ArcEstimatorError: if the fit's y is not finite.
        """
        y = np.asarray(arc_fit.y, dtype=float)
        if y.shape != (NUM_ARC_FEATURES,) or not np.all(np.isfinite(y)):
            raise ArcEstimatorError(
                f"SetInitialFit: the fit's y must be {NUM_ARC_FEATURES} "
                f"finite numbers, got {y!r}."
            )
        if np.dot(arc_fit.normal, self._hint) < 0:
            arc_fit = _Flipped(arc_fit)
        t = context.get_time() if time is None else float(time)
        status = FitStatus(
            valid=True,
            code=FitStatusCode.OK,
            message="initial fit",
            time=t,
            last_valid_time=t,
            num_points=arc_fit.num_points,
            residual_mean=arc_fit.residual_mean,
            residual_variance=arc_fit.residual_variance,
            rms_distance=arc_fit.rms_distance,
            iterations=arc_fit.iterations,
        )
        context.SetAbstractState(
            self._state_index,
            _Memory(last_fit=arc_fit, y=arc_fit.y, status=status),
        )

    def GetLastValidFit(self, context: Context) -> ArcFit | None:
        """The last accepted ArcFit in ``context`` (None before any)."""
        return self._Memory(context).last_fit

    def _Memory(self, context: Context) -> _Memory:
        return ReadMemory(context, self._state_index)

    def _NextMemory(self, context: Context, memory: _Memory) -> _Memory:
        return _Step(
            memory,
            np.asarray(self._points_port.Eval(context), dtype=float),
            t=context.get_time(),
            estimator=self,
        )


def _Flipped(fit: ArcFit) -> ArcFit:
    return dataclasses.replace(fit, normal=-np.asarray(fit.normal))


def _Step(
    memory: _Memory, points: np.ndarray, *, t: float, estimator: ArcEstimator
) -> _Memory:
    """One update: the new memory from the old one and the points."""
    e = estimator
    last = memory.last_fit
    last_valid_time = memory.status.last_valid_time
    n = len(points) if points.ndim == 2 else 0

    def Invalid(code, message, fit=None) -> _Memory:
        status = FitStatus(
            valid=False,
            code=code,
            message=message,
            time=t,
            last_valid_time=last_valid_time,
            num_points=n,
            residual_mean=fit.residual_mean if fit else math.nan,
            residual_variance=fit.residual_variance if fit else math.nan,
            rms_distance=fit.rms_distance if fit else math.nan,
            iterations=fit.iterations if fit else 0,
        )
        return _Memory(last_fit=last, y=memory.y, status=status)

    try:
        fit = FitRodPoints(
            points,
            e._config,
            tube_radius=e._tube,
            seed=e._seed,
            previous=last,
        )
    except TooFewRodPointsError as error:
        return Invalid(FitStatusCode.TOO_FEW_POINTS, str(error))
    except ArcFitError as error:
        return Invalid(FitStatusCode.FIT_FAILED, str(error))
    y = fit.y
    if not np.all(np.isfinite(y)):
        return Invalid(FitStatusCode.FIT_FAILED, f"non-finite fit y={y}", fit)
    max_jump = e._config.max_jump
    if last is not None:
        periods = max(1.0, math.ceil((t - last_valid_time) / e._period - 1e-9))
        jump = float(np.max(np.abs(y - last.y)))
        allowed = max_jump * periods
        if jump > allowed:
            return Invalid(
                FitStatusCode.JUMP,
                f"|y - y_prev|_inf = {jump:.4g} exceeds {allowed:.4g} "
                f"(max_jump {max_jump:.4g} x {periods:.0f} periods)",
                fit,
            )
    status = FitStatus(
        valid=True,
        code=FitStatusCode.OK,
        message="",
        time=t,
        last_valid_time=t,
        num_points=n,
        residual_mean=fit.residual_mean,
        residual_variance=fit.residual_variance,
        rms_distance=fit.rms_distance,
        iterations=fit.iterations,
    )
    return _Memory(last_fit=fit, y=y, status=status)
