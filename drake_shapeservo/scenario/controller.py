"""The controller section of a scenario: gains, limits and the Jacobian.

The option sets are defined here once, as ``typing.Literal`` types for
signatures and tuples for checks and command-line choices:

- :data:`COUPLINGS` (:data:`Coupling`): how the pose-shape Jacobian couples
  the orientation and position equations (docs/design.md 2.3);
- :data:`PARAMETRIZATIONS` (:data:`Parametrization`): the rows of the
  Jacobian's orientation block (docs/design.md 2.3, 2.4).

The feature (arc or centreline) and the Jacobian's source are chosen from
``common.choices`` (``SHAPE_FEATURES``, ``SHAPE_JACOBIANS``,
``JACOBIANS_OF_FEATURE``), which the command line reads without pydrake.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc
import math
import numbers
import typing

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.common.choices import (
    JACOBIANS_OF_FEATURE,
    SHAPE_FEATURES,
    SHAPE_JACOBIANS,
)
from drake_shapeservo.common.errors import ConfigFieldError
from drake_shapeservo.robot.ur3 import (
    UR3_MAX_TOOL_ANGULAR_SPEED,
    UR3_MAX_TOOL_SPEED,
)

Coupling = typing.Literal["full", "paper"]
"""``"full"``: all nine implicit equations solved together (exact);
``"paper"``: the paper's decoupled form, for comparison."""

COUPLINGS: tuple[str, ...] = typing.get_args(Coupling)
"""The values of :data:`Coupling`, in order."""

Parametrization = typing.Literal["angular_velocity", "zyz"]
"""``"angular_velocity"``: orientation rows are w_WE in W (no singularity);
``"zyz"``: the paper's Z-Y-Z Euler rates (singular at sin(x2) = 0)."""

PARAMETRIZATIONS: tuple[str, ...] = typing.get_args(Parametrization)
"""The values of :data:`Parametrization`, in order."""


class ControllerConfigError(ConfigFieldError):
    """A ControllerConfig field is out of range or not one of its options.

    Attributes: as ConfigFieldError's (``field``, ``problem``).
    """

    config_name = "ControllerConfig"


@dc.dataclass
class ControllerConfig:
    """The shape-servo controller (docs/design.md 2.4).

    The controller, the pose integrator and the differential IK take this
    dataclass itself, so each default below is the only one.

    Attributes:
      gains: diagonal of K (7,), 1/s, one per feature [r, p_C, n].
      max_linear_speed: cap on the commanded tool speed, m/s.
      max_angular_speed: cap on the commanded tool angular speed, rad/s.
      damping: damped-least-squares factor of the Jacobian's pseudo-inverse.
      parametrization: one of :data:`PARAMETRIZATIONS` ("angular_velocity",
        the default, or the paper's "zyz").
      coupling: one of :data:`COUPLINGS` ("full", exact, or "paper", the
        paper's decoupled form).
      project_admissible: project the commanded shape velocity onto the
        admissible directions (|n| = 1, F on the arc) before J_S. Off by
        default: a clamped rod is an elastica, not an arc, so its reachable
        shapes differ from the arc model's and the projected loop stalls
        where the projected error vanishes (measured on paper_bend: 3.5 mm
        radius and centre error left, gripper 30 mm from the taught pose);
        the least-squares J_S on the full error reaches the taught shape.
      track_grasp_offset: arc feature: evaluate J_S with the grasp offset
        R_BE re-measured every update (``R_WB(y)^T R_WE``,
        ArcShapeModel.WithGraspOffsetAt) instead of the start's constant.
        Off by default (the paper's rigid attachment, docs/design.md 2.3);
        random-100 turns it on: on short stiff rods bent far the start's
        R_BE leaves the loop a lightly damped or undamped mode at the
        target (docs/design.md 2.4, "The grasp offset").
      stale_timeout: an estimate older than this (s) makes the controller
        hold.
      period: update period of the controller, the pose integrator and the
        differential IK, s (50 Hz: the estimate changes at the camera's
        30 Hz, so faster updates only cost time).
      allow_beyond_ur3_limits: accept speed caps and gains beyond what the
        UR3 and the sampled loop honour (see :meth:`Validate`); off by
        default, for studies in simulation only: the real arm cannot
        follow such commands.
      feature: what the loop servos, one of ``common.choices.
        SHAPE_FEATURES``: "arc" (the paper's, the default) or "centerline"
        (M points along the rod). The fields below, up to
        exploration_settle, are the centreline path's (docs/design.md 2.5)
        and are ignored with feature "arc".
      jacobian: the Jacobian's source, one of ``SHAPE_JACOBIANS`` allowed
        for the feature (``JACOBIANS_OF_FEATURE``): "arc_exact" for the
        arc; "model" (the rod model's IFT Jacobian), "model_adaptive" (the
        model plus an online Broyden correction) or "broyden" (model-free,
        started from exploratory motions) for the centreline.
      centreline_gain: the scalar gain K on the stacked point error, 1/s.
      centreline_damping: damped-least-squares factor lambda of the point
        Jacobian's inverse (singular values sigma mapped to
        sigma / (sigma^2 + lambda^2)), in the Jacobian's units (m per rad,
        m per m).
      num_points: M, the centreline points servoed (at s_k = k L / M).
      jacobian_period: how often the model Jacobian follows the measured
        grasp (a Newton tracking of the rod's rest shape), s.
      broyden_forgetting: model_adaptive: the share of the online
        correction (J - J_model) kept per Broyden update, in (0, 1]; 1
        keeps it for good, smaller values blend back towards the model.
      broyden_memory_time: model_adaptive: between updates the correction
        decays as exp(-dt / this), s (inf: it never decays). Updates need
        the grasp to move; near the target it hardly does, so without a
        decay a correction learned far away stays, and on a near-taut rod
        (shape-30 task 13, on the stiff grasp weld) it drove the loop away
        from a target the model alone reaches to 0.4 mm.
      broyden_min_motion: a Broyden update needs the grasp to have moved
        at least this far since the last one, m, as the norm of
        ``[l dtheta; dp]`` with l the rod length (a turn of 1 rad counts
        as a motion of l); smaller motions accumulate.
      exploration_linear_step: broyden: each of the three translational
        exploratory motions, m.
      exploration_angular_step: broyden: each of the three rotational
        exploratory motions, rad.
      exploration_settle: broyden: how long the gripper rests after each
        exploratory motion before its points are measured, s.
    """

    gains: list[float] = dc.field(
        default_factory=lambda: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    )
    max_linear_speed: float = 0.05
    max_angular_speed: float = 0.5
    damping: float = 1e-3
    # str, not the Literal: yaml_load_typed cannot read Literal types.
    parametrization: str = "angular_velocity"
    coupling: str = "full"
    project_admissible: bool = False
    track_grasp_offset: bool = False
    stale_timeout: float = 0.2
    period: float = 0.02
    allow_beyond_ur3_limits: bool = False
    feature: str = "arc"
    jacobian: str = "arc_exact"
    centreline_gain: float = 2.0
    centreline_damping: float = 0.01
    num_points: int = 10
    jacobian_period: float = 0.1
    broyden_forgetting: float = 0.98
    broyden_min_motion: float = 0.01
    broyden_memory_time: float = 2.0
    exploration_linear_step: float = 0.01
    exploration_angular_step: float = 0.1
    exploration_settle: float = 0.3

    def Validate(self) -> None:
        """Checks every field's range and option, and the robot's limits.

        Unless ``allow_beyond_ur3_limits``, also what the UR3 (CB3) and the
        sampled loop can honour (docs/design.md 2.4, 6):

        - ``max_linear_speed`` <= UR3_MAX_TOOL_SPEED (1 m/s, the maker's
          tool speed);
        - ``max_angular_speed`` <= UR3_MAX_TOOL_ANGULAR_SPEED (2 pi rad/s,
          the wrist joints' 360 deg/s);
        - every gain <= 1 / ``period``: a larger one asks a single update
          for more than the whole error (e <- (1 - K period) e overshoots,
          and diverges beyond 2 / period).

        The joint speeds (180 deg/s for the base, shoulder and elbow, 360
        deg/s for the wrists) are the differential IK's own limits, not an
        option.

        Raises:
          ControllerConfigError: naming the first bad field and, for a
            robot limit, the limit and the override key.
        """
        if len(self.gains) != NUM_ARC_FEATURES:
            raise ControllerConfigError(
                "gains",
                f"needs {NUM_ARC_FEATURES} gains, one per feature "
                f"[r, p_C (3), n (3)]; got {len(self.gains)}.",
            )
        if not all(_IsPositiveFinite(g) for g in self.gains):
            raise ControllerConfigError(
                "gains",
                f"must all be finite and > 0 (K is positive definite); got "
                f"{list(self.gains)}.",
            )
        for field in (
            "max_linear_speed",
            "max_angular_speed",
            "stale_timeout",
            "period",
        ):
            value = getattr(self, field)
            if not _IsPositiveFinite(value):
                raise ControllerConfigError(
                    field, f"must be finite and > 0; got {value!r}."
                )
        if not (_IsReal(self.damping) and 0.0 <= self.damping < math.inf):
            raise ControllerConfigError(
                "damping", f"must be finite and >= 0; got {self.damping!r}."
            )
        for field, options in (
            ("parametrization", PARAMETRIZATIONS),
            ("coupling", COUPLINGS),
        ):
            value = getattr(self, field)
            if value not in options:
                raise ControllerConfigError(
                    field,
                    f"{value!r} is not one of "
                    f"{', '.join(repr(o) for o in options)}.",
                )
        self._ValidateCentreline()
        if not isinstance(self.allow_beyond_ur3_limits, bool):
            raise ControllerConfigError(
                "allow_beyond_ur3_limits",
                f"must be true or false; got {self.allow_beyond_ur3_limits!r}.",
            )
        if not self.allow_beyond_ur3_limits:
            self._CheckRobotLimits()

    def _ValidateCentreline(self) -> None:
        if self.feature not in SHAPE_FEATURES:
            raise ControllerConfigError(
                "feature",
                f"{self.feature!r} is not one of "
                f"{', '.join(repr(o) for o in SHAPE_FEATURES)}.",
            )
        allowed = JACOBIANS_OF_FEATURE[self.feature]
        if self.jacobian not in allowed:
            known = self.jacobian in SHAPE_JACOBIANS
            raise ControllerConfigError(
                "jacobian",
                f"{self.jacobian!r} "
                + (
                    f"does not go with feature {self.feature!r}"
                    if known
                    else "is not a Jacobian"
                )
                + f"; with feature {self.feature!r} use "
                + " or ".join(repr(o) for o in allowed)
                + ".",
            )
        for field in (
            "centreline_gain",
            "jacobian_period",
            "broyden_min_motion",
            "exploration_linear_step",
            "exploration_angular_step",
        ):
            value = getattr(self, field)
            if not _IsPositiveFinite(value):
                raise ControllerConfigError(
                    field, f"must be finite and > 0; got {value!r}."
                )
        if not (
            _IsReal(self.broyden_memory_time) and self.broyden_memory_time > 0
        ):
            raise ControllerConfigError(
                "broyden_memory_time",
                f"must be > 0 s (inf: no decay); got "
                f"{self.broyden_memory_time!r}.",
            )
        for field in ("centreline_damping", "exploration_settle"):
            value = getattr(self, field)
            if not (_IsReal(value) and 0.0 <= value < math.inf):
                raise ControllerConfigError(
                    field, f"must be finite and >= 0; got {value!r}."
                )
        if not (
            _IsReal(self.broyden_forgetting)
            and 0.0 < self.broyden_forgetting <= 1.0
        ):
            raise ControllerConfigError(
                "broyden_forgetting",
                f"must lie in (0, 1]; got {self.broyden_forgetting!r}.",
            )
        if not (
            isinstance(self.num_points, numbers.Integral)
            and not isinstance(self.num_points, bool)
            and self.num_points >= 2
        ):
            raise ControllerConfigError(
                "num_points",
                f"must be an integer >= 2 (M centreline points, the last "
                f"at G); got {self.num_points!r}.",
            )

    def _CheckRobotLimits(self) -> None:
        override = (
            "; or set controller.allow_beyond_ur3_limits: true to run it "
            "anyway (simulation only: the arm cannot follow)."
        )
        for field, value, limit, unit, name in (
            (
                "max_linear_speed",
                self.max_linear_speed,
                UR3_MAX_TOOL_SPEED,
                "m/s",
                "the UR3's tool speed (CB3 specification: typical 1 m/s)",
            ),
            (
                "max_angular_speed",
                self.max_angular_speed,
                UR3_MAX_TOOL_ANGULAR_SPEED,
                "rad/s",
                "the UR3's tool angular speed (its wrist joints' 360 deg/s)",
            ),
        ):
            if value > limit:
                raise ControllerConfigError(
                    field,
                    f"{value:g} {unit} is beyond {name}, {limit:.4g} {unit}: "
                    f"use at most {limit:.4g} {unit}{override}",
                )
        limit = 1.0 / self.period
        gains = {"gains": list(self.gains)}
        if self.feature == "centerline":
            gains["centreline_gain"] = [self.centreline_gain]
        for field, values in gains.items():
            too_big = [g for g in values if g > limit]
            if not too_big:
                continue
            raise ControllerConfigError(
                field,
                f"{too_big} 1/s exceed 1 / period = {limit:.4g} 1/s (period "
                f"{self.period:g} s): one update would ask for more than the "
                "whole error, and the loop overshoots every step (it diverges "
                f"beyond {2 * limit:.4g} 1/s); use gains of at most "
                f"{limit:.4g} 1/s or a shorter period{override}",
            )


def _IsReal(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _IsPositiveFinite(value) -> bool:
    return _IsReal(value) and 0.0 < value < math.inf
