"""The target section of a scenario: how the desired shape is given.

The arc feature's targets are ``initial``, ``explicit`` and ``taught``; the
centreline feature (``controller.feature: centerline``) also takes
``centreline_file`` (points from a file) and ``sequence`` (shapes to pass
through, one after the other). Their fields' defaults live here, once
(:class:`TargetConfig`, :class:`CentrelineShape`).
"""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses as dc
import math

import numpy as np
from pydrake.common.schema import Transform

from drake_shapeservo.common.arc_feature import (
    NORMAL,
    NUM_ARC_FEATURES,
    RADIUS,
)
from drake_shapeservo.common.errors import ConfigFieldError

TARGET_KINDS = ("initial", "explicit", "taught", "centreline_file", "sequence")
"""Every ``target.kind`` (the last two for the centreline feature only)."""

NORMAL_EXACT_TOLERANCE = 1e-4
"""An explicit target's normal with ``||n| - 1|`` up to this is used as
given (unitless): numbers written with 4 decimals are within it."""

NORMAL_NORMALIZE_TOLERANCE = 0.02
"""An explicit target's normal with ``||n| - 1|`` above
:data:`NORMAL_EXACT_TOLERANCE` and up to this (2 %) is normalised, with a
:class:`TargetNormalizedWarning`; beyond it the target is refused: a normal
that far from unit length is more likely a typing error than rounding."""


@dc.dataclass
class CentrelineShape:
    """One shape of a target ``sequence``: exactly one of

    - ``q_taught`` (6 joint positions, rad) or ``X_WG`` (a pose of the
      grasp frame G in W, as TargetConfig's): the rod's rest shape with the
      gripper there, taught as a ``taught`` target is;
    - ``centreline_file``: points from a file, as a ``centreline_file``
      target's (checked with the target's clamp and length tolerances).
    """

    q_taught: list[float] = dc.field(default_factory=list)
    X_WG: Transform | None = None
    centreline_file: str = ""

    def Given(self) -> list[str]:
        """The names of the fields given (exactly one is valid)."""
        given = {
            "q_taught": bool(self.q_taught),
            "X_WG": self.X_WG is not None,
            "centreline_file": bool(self.centreline_file),
        }
        return [name for name, set_ in given.items() if set_]


@dc.dataclass
class TargetConfig:
    """The desired shape.

    Exactly one way of giving it:

    - ``kind: initial`` (default): the shape measured at the start, held
      (regulation; useful to test disturbance rejection).
    - ``kind: explicit`` with ``y_desired`` (7 numbers [r, p_C, n] in W):
      a normal within 2 % of unit length is normalised with a warning, one
      farther is refused (:func:`NormalizedExplicitTarget`); then the
      target is checked for feasibility (F on the arc, the rod's length
      fits on the circle) and an infeasible one is refused with the
      nearest feasible target printed, to paste (docs/design.md 6).
    - ``kind: taught`` with ``q_taught`` (6 joint positions, rad) or
      ``X_WG`` (a pose of the gripper), not both: the robot is moved there,
      the rod's arc measured, and that becomes y_d, so the target is known
      to be reachable.

    ``X_WG`` is the pose of the grasp frame G (origin at the grasped rod
    end, +z the rod's tangent there, running from the clamped end F along
    the rod) in the world W: translation in m, rotation as in any Drake
    Transform (e.g. ``!Rpy {deg: [...]}``); None (the default) means the
    target is q_taught. When given, loading solves the UR3's inverse
    kinematics for it (joint limits respected, the solution nearest the
    start robot.q0, collisions not checked) and the loaded scenario holds
    that q_taught and X_WG None.

    ``feasibility_tolerance`` is the explicit target's feasibility check's:
    the largest distance of F from the target circle (m) and of |n| from 1
    (unitless, after the normalisation above).

    For the centreline feature only:

    - ``kind: centreline_file`` with ``centreline_file``: a CSV file (one
      point ``x, y, z`` a line; a header line and ``#`` comments allowed)
      or a YAML file (a list of ``[x, y, z]``, or ``points:`` holding one)
      of N >= 2 points in W, m, ordered from the clamp F to the grasp; a
      relative path is taken from the current directory. The first point
      must lie within ``clamp_tolerance`` (m) of F and the polyline's
      length within ``length_tolerance`` (a fraction) of the rod's; it is
      resampled by arc length to the M points the loop servoes
      (targets.centreline_sources).
    - ``kind: sequence`` with ``sequence``: a list of
      :class:`CentrelineShape` (taught poses or files) passed through in
      order: the target steps to the next shape once every estimated point
      has stayed within ``sequence_tolerance`` (m) of the current one for
      ``sequence_dwell`` (s) (targets.centreline_sequence); the last one is
      held.
    """

    kind: str = "initial"
    y_desired: list[float] = dc.field(default_factory=list)
    q_taught: list[float] = dc.field(default_factory=list)
    X_WG: Transform | None = None
    feasibility_tolerance: float = 0.005
    centreline_file: str = ""
    clamp_tolerance: float = 0.005
    length_tolerance: float = 0.02
    sequence: list[CentrelineShape] = dc.field(default_factory=list)
    sequence_tolerance: float = 0.003
    sequence_dwell: float = 0.5

    def ValidateCentrelineFields(self) -> None:
        """Checks the centreline targets' fields (whatever the kind, so a
        typo in a tolerance is caught before the kind is switched on).

        Raises:
          TargetConfigError: naming the field, what is wrong and what to do.
        """
        for field, unit in (
            ("clamp_tolerance", "m"),
            ("length_tolerance", "a fraction of the rod length"),
            ("sequence_tolerance", "m"),
        ):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0):
                raise TargetConfigError(
                    field, f"{value} must be a finite number > 0 ({unit})."
                )
        if not (
            math.isfinite(self.sequence_dwell) and self.sequence_dwell >= 0
        ):
            raise TargetConfigError(
                "sequence_dwell",
                f"{self.sequence_dwell} must be a finite number >= 0 (s).",
            )
        if self.kind == "centreline_file" and not self.centreline_file:
            raise TargetConfigError(
                "centreline_file",
                "a centreline_file target needs the path of a CSV or YAML "
                "file of points (N x 3 in W, m, from the clamp F).",
            )
        if self.kind == "sequence":
            self._ValidateSequence()

    def _ValidateSequence(self) -> None:
        if not self.sequence:
            raise TargetConfigError(
                "sequence",
                "a sequence target needs at least one shape: a list of "
                "{q_taught: [6 angles]}, {X_WG: ...} or {centreline_file: "
                "path}.",
            )
        for i, shape in enumerate(self.sequence):
            given = shape.Given()
            if len(given) != 1:
                raise TargetConfigError(
                    f"sequence[{i}]",
                    f"gives {given or 'nothing'}; give exactly one of "
                    "q_taught, X_WG or centreline_file.",
                )
            if shape.X_WG is not None and not shape.X_WG.IsDeterministic():
                raise TargetConfigError(
                    f"sequence[{i}].X_WG",
                    "must be a fixed pose (no random distributions).",
                )
            if shape.q_taught and len(shape.q_taught) != 6:
                raise TargetConfigError(
                    f"sequence[{i}].q_taught",
                    f"needs 6 joint angles, rad; got {len(shape.q_taught)}.",
                )


class TargetConfigError(ConfigFieldError):
    """A TargetConfig field cannot describe a target.

    Attributes: as ConfigFieldError's (``field``, ``problem``).
    """

    config_name = "TargetConfig"


class TargetNormalizedWarning(UserWarning):
    """An explicit target's normal was not of unit length and was scaled."""


def NormalizedExplicitTarget(y_desired) -> tuple[np.ndarray, str | None]:
    """An explicit target with a unit normal, and what was done to it.

    ``||n| - 1| <= NORMAL_EXACT_TOLERANCE``: returned as given (note None).
    Up to :data:`NORMAL_NORMALIZE_TOLERANCE` (2 %): n is divided by |n| and
    the note says so (callers warn with it). Beyond: refused.

    Args:
      y_desired: the target [r, p_C (3), n (3)] in W (m, m, unitless).

    Returns:
      (y, note): y (7,) with n of unit length (or within
      NORMAL_EXACT_TOLERANCE of it), note None or a sentence naming |n|, the
      normal given and the one used.

    Raises:
      TargetConfigError: y_desired is not 7 finite numbers, r <= 0, or
        ``||n| - 1| > NORMAL_NORMALIZE_TOLERANCE``; the message says the
        norm and what to do.
    """
    y = np.asarray(y_desired, dtype=float).reshape(-1)
    if y.shape != (NUM_ARC_FEATURES,) or not np.all(np.isfinite(y)):
        raise TargetConfigError(
            "y_desired",
            f"an explicit target needs {NUM_ARC_FEATURES} finite numbers "
            f"[r, p_C (3), n (3)]; got {list(y_desired)}.",
        )
    if y[RADIUS] <= 0.0:
        raise TargetConfigError(
            "y_desired",
            f"the arc radius r = {y[RADIUS]} m must be > 0 (the first of "
            "the seven numbers).",
        )
    n = y[NORMAL]
    norm = float(np.linalg.norm(n))
    deviation = abs(norm - 1.0)
    if deviation <= NORMAL_EXACT_TOLERANCE:
        return y, None
    if deviation > NORMAL_NORMALIZE_TOLERANCE:
        hint = (
            f"; n / |n| would be {np.round(n / norm, 6).tolist()}"
            if norm > 0.0
            else ""
        )
        raise TargetConfigError(
            "y_desired",
            f"the normal n = {n.tolist()} (the last three numbers) has "
            f"|n| = {norm:.6f}, {100 * deviation:.2f} % from 1, more than "
            f"the {100 * NORMAL_NORMALIZE_TOLERANCE:g} % that is normalised "
            "as rounding: give the arc plane's unit normal (check the "
            f"numbers{hint}).",
        )
    y = y.copy()
    y[NORMAL] = n / norm
    return y, (
        f"target.y_desired: the normal n = {n.tolist()} has |n| = "
        f"{norm:.6f} ({100 * deviation:.2f} % from 1, within "
        f"{100 * NORMAL_NORMALIZE_TOLERANCE:g} %); normalised to n = "
        f"{np.round(y[NORMAL], 6).tolist()}. Give a unit normal to silence "
        "this warning."
    )
