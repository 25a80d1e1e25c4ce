"""The arc shape model and its exact pose-shape Jacobian.

docs/design.md 2.2 and 2.3. The rod between the clamped end F and the
grasped end G (the origin of the gripper frame E, p_WE = p_G) is a circular
arc ``y = [r, p_C (3), n (3)]`` (radius in metres, centre and unit plane
normal in the world frame W) of constant length L, travelled from F to G in
direction s about n. The body frame B sits at G with
``X_B = d_C / r`` (``d_C = p_G - p_C``), ``Z_B = n``, ``Y_B = Z_B x X_B``; the
gripper is rigidly attached to the rod end, so ``R_WE = R_WB R_BE`` with a
constant ``R_BE = R_WB0^T R_WE0``.

The nine implicit equations

    h_O = [X_B - R_WE R_BE^T e_x ;  Z_B - R_WE R_BE^T e_z]          (6)
    h_P = [wrap(theta - s L / r) ;  n . d_C ;  d_C . d_C - r^2]     (3)

are solved together: ``J_S = -pinv(dh/dx) dh/dy`` with dh/dy, dh/dx in
closed form (:func:`ArcImplicitJacobians`; the paper's coupling, and
``derivatives="autodiff"`` as the reference, by automatic
differentiation). On admissible shape velocities (|n| = 1 and F on
the arc preserved; see :meth:`ArcShapeModel.AdmissibleProjector`) J_S equals
the derivative of the explicit map :meth:`ArcShapeModel.PoseFromShape`.
Project commanded shape velocities onto the admissible directions first.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix, acos

from drake_shapeservo.common.arc_feature import (
    CENTER,
    NORMAL,
    NUM_ARC_FEATURES,
    NUM_TWIST,
    RADIUS,
)
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian.branch import (
    DetectDirection,
    PaperCaseFromDirection,
    PaperTableTheta,
    SignedSweptAngle,
    SignedSweptAngleGradient,
    SweepAngle,
    WrapToPi,
)
from drake_shapeservo.control.jacobian.implicit import (
    CheckParametrization,
    EvalWithGradients,
    ImplicitModelError,
    ImplicitShapeModel,
    SolvePoseShapeJacobian,
    ZyzColumnsFromAngular,
)
from drake_shapeservo.scenario.controller import (
    COUPLINGS,
    Coupling,
    Parametrization,
)

# |eta| = |f . d_C| / r^2 above this makes the paper's arccos derivative
# (1 / sqrt(1 - eta^2)) exceed ~7e3: treat it as the singularity it is.
_PAPER_ETA_MAX = 1.0 - 1e-8


Derivatives = Literal["closed_form", "autodiff"]
DERIVATIVES: tuple[str, ...] = ("closed_form", "autodiff")
"""How ArcShapeModel differentiates its equations (docs/design.md 2.3)."""


def _CheckDerivatives(derivatives: str) -> None:
    if derivatives not in DERIVATIVES:
        raise ImplicitModelError(
            f"Unknown derivatives {derivatives!r}; use one of {DERIVATIVES}."
        )


class ShapeFeatureError(ShapeServoError, ValueError):
    """A shape feature y is malformed (shape, NaN, r <= 0, n = 0)."""


class InfeasibleShapeError(ShapeServoError, ValueError):
    """A shape cannot be realised by the rod (F off the arc, L too long)."""


class SingularBranchError(ShapeServoError, RuntimeError):
    """The paper's arccos form is singular (theta = 0 or pi)."""


# Rows of h = [h_O (6); h_P (3)] (docs/design.md 2.3) and the columns of
# dh/dx (orientation coordinates, then p_WE).
NUM_ARC_EQUATIONS = 9
"""Number of implicit equations of the arc model, h = [h_O (6); h_P (3)]."""
_ROWS_X_B = slice(0, 3)
_ROWS_Z_B = slice(3, 6)
_ROW_THETA, _ROW_PLANE, _ROW_CIRCLE = 6, 7, 8
_COLS_ORIENTATION = slice(0, 3)
_COLS_POSITION = slice(3, 6)


def _Skew3(v) -> np.ndarray:
    """[v]x (3, 3) of a float 3-vector: [v]x u = v x u."""
    vx, vy, vz = v
    return np.array(((0.0, -vz, vy), (vz, 0.0, -vx), (-vy, vx, 0.0)))


def ArcImplicitJacobians(
    y: np.ndarray,
    R_WE: np.ndarray,
    p_WE: np.ndarray,
    *,
    p_WF: np.ndarray,
    arc_length: float,
    direction: int,
    R_BE: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """dh/dy and dh/dx of the arc model's nine equations, in closed form.

    docs/design.md 2.3 ("The Jacobians in closed form"). The same
    quantities :func:`EvalWithGradients` computes by autodiff from
    :meth:`ArcShapeModel.h` with the "angular_velocity" parametrisation,
    at any (y, X_WE), on or off the model's manifold h = 0. With
    ``d_C = p_WE - p_C``, ``c_x = R_WE R_BE^T e_x``,
    ``c_z = R_WE R_BE^T e_z`` and theta the signed swept angle
    (:func:`SignedSweptAngleGradient`; wrap has derivative 1):

        h_O,x = d_C / r - c_x:      d/dr = -d_C / r^2, d/dp_C = -I / r,
                                    d/dp_WE = I / r,   d/dw = [c_x]x
        h_O,z = n - c_z:            d/dn = I,          d/dw = [c_z]x
        wrap(theta - s L / r):      d/dr = s L / r^2, d/d(p_C, n, p_WE) from
                                    theta
        n . d_C:                    d/dp_C = -n, d/dn = d_C, d/dp_WE = n
        d_C . d_C - r^2:            d/dr = -2 r, d/dp_C = -2 d_C,
                                    d/dp_WE = 2 d_C

    The orientation coordinate w is the world-frame rotation perturbation
    ``R_WE(w) = (I + [w]x) R_WE`` at w = 0, so ``d(R c)/dw = -[R c]x``.

    Args:
        y: Shape feature [r, p_C (3), n (3)] in W (r > 0; n used as given).
        R_WE: Gripper orientation in W (3, 3).
        p_WE: Gripper origin G in W (3,), metres.
        p_WF: Clamped end F in W (3,), metres.
        arc_length: L, metres.
        direction: s = +1 or -1.
        R_BE: Orientation of E in the body frame B (3, 3).

    Returns:
        (J1 = dh/dy (9, 7), J2 = dh/dx (9, 6)); J2's columns are w (rad)
        then p_WE (m), the rows [h_O (6); h_P (3)].
    """
    y = np.asarray(y, dtype=float)
    p_WE = np.asarray(p_WE, dtype=float)
    r = float(y[RADIUS])
    n = y[NORMAL]
    d_C = p_WE - y[CENTER]
    R_WB = np.asarray(R_WE, dtype=float) @ np.asarray(R_BE, dtype=float).T
    theta_y, theta_G = SignedSweptAngleGradient(y, p_WE, p_WF=p_WF)
    J1 = np.zeros((NUM_ARC_EQUATIONS, NUM_ARC_FEATURES))
    J2 = np.zeros((NUM_ARC_EQUATIONS, NUM_TWIST))
    inv_r = 1.0 / r
    identity = np.eye(3)
    J1[_ROWS_X_B, RADIUS] = -d_C * (inv_r * inv_r)
    J1[_ROWS_X_B, CENTER] = -inv_r * identity
    J2[_ROWS_X_B, _COLS_ORIENTATION] = _Skew3(R_WB[:, 0].tolist())
    J2[_ROWS_X_B, _COLS_POSITION] = inv_r * identity
    J1[_ROWS_Z_B, NORMAL] = identity
    J2[_ROWS_Z_B, _COLS_ORIENTATION] = _Skew3(R_WB[:, 2].tolist())
    J1[_ROW_THETA] = theta_y
    J1[_ROW_THETA, RADIUS] = direction * arc_length * (inv_r * inv_r)
    J2[_ROW_THETA, _COLS_POSITION] = theta_G
    J1[_ROW_PLANE, CENTER] = -n
    J1[_ROW_PLANE, NORMAL] = d_C
    J2[_ROW_PLANE, _COLS_POSITION] = n
    J1[_ROW_CIRCLE, RADIUS] = -2.0 * r
    J1[_ROW_CIRCLE, CENTER] = -2.0 * d_C
    J2[_ROW_CIRCLE, _COLS_POSITION] = 2.0 * d_C
    return J1, J2


def _CheckY(y) -> np.ndarray:
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.shape != (NUM_ARC_FEATURES,):
        raise ShapeFeatureError(
            "y must be [r, p_C (3), n (3)] with "
            f"{NUM_ARC_FEATURES} entries, got {y.size}."
        )
    if not np.all(np.isfinite(y)):
        raise ShapeFeatureError(f"y has non-finite entries: {y}.")
    if y[RADIUS] <= 0.0:
        raise ShapeFeatureError(f"The arc radius must be > 0, got {y[RADIUS]}.")
    if np.linalg.norm(y[NORMAL]) < 1e-12:
        raise ShapeFeatureError("The arc normal n is zero.")
    return y


def _AsRotationArray(R, name: str) -> np.ndarray:
    R = np.asarray(R.matrix() if hasattr(R, "matrix") else R, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9):
        raise ImplicitModelError(f"{name} must be a 3x3 rotation matrix.")
    if np.linalg.det(R) < 0.0:
        raise ImplicitModelError(f"{name} must be a proper rotation (det 1).")
    return R


def BodyRotation(y: np.ndarray, p_WG: np.ndarray) -> RotationMatrix:
    """Returns R_WB: X_B along d_C (projected into the arc plane), Z_B = n.

    Args:
        y: Shape feature [r, p_C, n] in W (n normalised here).
        p_WG: Grasped end G in W, metres.

    Raises:
        ShapeFeatureError: y malformed or G on the normal through C.
    """
    y = _CheckY(y)
    n = y[NORMAL] / np.linalg.norm(y[NORMAL])
    d_C = np.asarray(p_WG, dtype=float) - y[CENTER]
    d_perp = d_C - (d_C @ n) * n
    norm = np.linalg.norm(d_perp)
    if norm < 1e-12:
        raise ShapeFeatureError("G lies on the arc axis: X_B is undefined.")
    X_B = d_perp / norm
    return RotationMatrix(np.column_stack([X_B, np.cross(n, X_B), n]))


INITIAL_TOLERANCE_M = 0.03
"""The tolerance's floor, m (see InitialStateTolerance)."""

INITIAL_TOLERANCE_PER_RADIUS = 0.25
"""The tolerance's growth with the fitted radius (see
InitialStateTolerance)."""

INITIAL_TOLERANCE_MAX_M = 0.06
"""The tolerance's cap, m (see InitialStateTolerance)."""


def InitialStateTolerance(y0: np.ndarray) -> float:
    """How far F and G may lie from the first fitted circle, m:
    INITIAL_TOLERANCE_PER_RADIUS r0 between INITIAL_TOLERANCE_M and
    INITIAL_TOLERANCE_MAX_M (3 cm, r0 / 4, 6 cm).

    A clamped rod is an elastica, not an arc, and how far its clamped end
    lies off the arc that fits it best grows with the rod: 1.5 cm on
    paper_bend's rod (r0 about 0.16 m), 4.2 cm on random-100's task 13
    (L 0.68 m, E 147 MPa, r0 0.205 m), which a fixed 3 cm refused, holding
    the loop for the whole run (docs/design.md 2.4). A quarter of the
    radius still refuses a fit that does not belong to the rod (its ends
    a large share of the circle away); the cap keeps the check alive on a
    nearly straight rod, whose fitted radius has no bound.

    Args:
        y0: the fitted shape feature [r, p_C, n] (its radius is used).
    """
    y0 = _CheckY(y0)
    grown = INITIAL_TOLERANCE_PER_RADIUS * y0[RADIUS]
    return min(max(INITIAL_TOLERANCE_M, grown), INITIAL_TOLERANCE_MAX_M)


class ArcShapeModel(ImplicitShapeModel):
    """Implicit model h(y, X_WE) = 0 of a rod bent along a circular arc.

    Args:
        p_WF: Clamped end F in W (3,), metres (rod centreline).
        arc_length: L, the rod length from F to G along the arc, metres.
        direction: s = +1 if the rod runs from F to G counter-clockwise
            about n, -1 if clockwise.
        R_BE: Constant orientation of the gripper frame E in the body
            frame B (RotationMatrix or 3x3).
        R_WB0: Optional initial body orientation; only used by
            ``coupling="paper"`` to form the paper's left offset
            ``R_WE0 R_WB0^T``. Without it, that offset is initialised at the
            state being evaluated (the most favourable case for the paper).
    """

    def __init__(
        self,
        *,
        p_WF: np.ndarray,
        arc_length: float,
        direction: int,
        R_BE: RotationMatrix | np.ndarray,
        R_WB0: RotationMatrix | np.ndarray | None = None,
    ) -> None:
        p_WF = np.asarray(p_WF, dtype=float).reshape(-1)
        if p_WF.shape != (3,) or not np.all(np.isfinite(p_WF)):
            raise ImplicitModelError(f"p_WF must be a finite 3-vector: {p_WF}")
        if not (np.isfinite(arc_length) and arc_length > 0.0):
            raise ImplicitModelError(f"arc_length must be > 0: {arc_length}")
        if direction not in (1, -1):
            raise ImplicitModelError(f"direction must be +1 or -1: {direction}")
        self._p_WF = p_WF
        self._L = float(arc_length)
        self._s = int(direction)
        self._R_BE = _AsRotationArray(R_BE, "R_BE")
        self._R_WB0 = (
            None if R_WB0 is None else _AsRotationArray(R_WB0, "R_WB0")
        )

    # --- Properties ------------------------------------------------------

    def p_WF(self) -> np.ndarray:
        """Clamped end F in W (3,), metres."""
        return self._p_WF.copy()

    def arc_length(self) -> float:
        """Rod arc length L from F to G, metres."""
        return self._L

    def direction(self) -> int:
        """s = +1 (counter-clockwise about n from F to G) or -1."""
        return self._s

    def R_BE(self) -> RotationMatrix:
        """Constant orientation of E in the body frame B."""
        return RotationMatrix(self._R_BE)

    # --- Construction from an observed initial state --------------------

    @classmethod
    def FromInitialState(
        cls,
        points_W: np.ndarray,
        y0: np.ndarray,
        X_WE0: RigidTransform,
        p_WF: np.ndarray,
        *,
        min_fraction: float = 0.75,
        tol: float | None = None,
    ) -> ArcShapeModel:
        """Builds the model from the first fitted arc and gripper pose.

        Detects s from the observed points, sets ``L = r0 sweep0`` (sweep0
        in (0, 2 pi), from F to G in direction s) and
        ``R_BE = R_WB0^T R_WE0``.

        The model's F is the clamp point projected onto the fitted circle. A
        clamped rod is an elastica, not an arc: the clamp's moment bends its
        first centimetres differently, so the measured F lies off the arc
        that fits the rod best (1.5 cm on a rod bent 20 degrees less than a
        half circle). The arc model needs F on its circle; projecting it
        keeps the model consistent with the shape it will be fed.

        Args:
            points_W: Observed rod centreline points (N, 3) in W, metres.
            y0: Fitted shape feature at start-up.
            X_WE0: Gripper pose at start-up (its origin is G).
            p_WF: Clamped end F in W, metres.
            min_fraction: See :func:`DetectDirection`.
            tol: Largest distance (metres) of F and G from the fitted
                circle; None: :func:`InitialStateTolerance` of the fit.

        Raises:
            ShapeFeatureError: y0 malformed.
            InfeasibleShapeError: F or G farther than tol from the circle.
            BranchDetectionError: the direction is ambiguous.
        """
        y0 = _CheckY(y0)
        p_WG0 = X_WE0.translation()
        p_WF = np.asarray(p_WF, dtype=float)
        tol = InitialStateTolerance(y0) if tol is None else float(tol)
        for name, p in (("F", p_WF), ("G", p_WG0)):
            dist = _DistanceToCircle(y0, p)
            if dist > tol:
                raise InfeasibleShapeError(
                    f"{name} is {dist:.4f} m from the fitted circle (tol "
                    f"{tol:.4g} m): the initial fit does not match the rod "
                    "ends."
                )
        p_WF = _ClosestPointOnCircle(y0, p_WF)
        s = DetectDirection(
            points_W, y0, p_WF=p_WF, p_WG=p_WG0, min_fraction=min_fraction
        )
        sweep0 = SweepAngle(y0, p_WG0, p_WF=p_WF, direction=s)
        R_WB0 = BodyRotation(y0, p_WG0)
        R_BE = R_WB0.inverse() @ X_WE0.rotation()
        return cls(
            p_WF=p_WF,
            arc_length=y0[RADIUS] * sweep0,
            direction=s,
            R_BE=R_BE,
            R_WB0=R_WB0,
        )

    def WithGraspOffsetAt(
        self, y: np.ndarray, X_WE: RigidTransform
    ) -> ArcShapeModel:
        """This model with the grasp offset R_BE re-measured at (y, X_WE).

        ``R_BE = R_WB(y)^T R_WE`` (:func:`BodyRotation`), so the orientation
        equations h_O hold at the measured state; L, s, F and R_WB0 are
        kept. A clamped rod is an elastica: its fitted arc's end frame B
        turns against the gripper as the rod bends, so the start's R_BE
        leaves h_O tens of degrees from zero on a short stiff rod bent far,
        and J_S is then linearised off the model's own manifold
        (docs/design.md 2.4, "The grasp offset").

        Raises:
            ShapeFeatureError: y malformed or G on the arc's axis.
        """
        R_WB = BodyRotation(y, X_WE.translation())
        return ArcShapeModel(
            p_WF=self._p_WF,
            arc_length=self._L,
            direction=self._s,
            R_BE=R_WB.inverse() @ X_WE.rotation(),
            R_WB0=self._R_WB0,
        )

    # --- Implicit equations ----------------------------------------------

    def h_orientation(self, y, R_WE, p_WE) -> np.ndarray:
        """h_O (6,): X_B - R_WE R_BE^T e_x and Z_B - R_WE R_BE^T e_z."""
        R_WB = np.asarray(R_WE) @ self._R_BE.T
        X_B = (np.asarray(p_WE) - np.asarray(y[CENTER])) / y[RADIUS]
        return np.concatenate(
            [X_B - R_WB[:, 0], np.asarray(y[NORMAL]) - R_WB[:, 2]]
        )

    def h_position(self, y, R_WE, p_WE) -> np.ndarray:
        """h_P (3,): wrap(theta - s L / r), n . d_C, d_C . d_C - r^2."""
        r, p_C, n = y[RADIUS], np.asarray(y[CENTER]), np.asarray(y[NORMAL])
        d_C = np.asarray(p_WE) - p_C
        theta = SignedSweptAngle(y, p_WE, p_WF=self._p_WF)
        return np.array(
            [
                WrapToPi(theta - self._s * self._L / r),
                np.dot(n, d_C),
                np.dot(d_C, d_C) - r * r,
            ]
        )

    def h(self, y, R_WE, p_WE) -> np.ndarray:
        """All nine equations [h_O (6); h_P (3)]."""
        return np.concatenate(
            [self.h_orientation(y, R_WE, p_WE), self.h_position(y, R_WE, p_WE)]
        )

    def _PaperCase(self, r: float) -> int:
        return PaperCaseFromDirection(self._s, self._L / r)

    def _PaperOrientationResidual(self, R_left):
        def h_O(y, R_WE, p_WE):
            X_B = (np.asarray(p_WE) - np.asarray(y[CENTER])) / y[RADIUS]
            R = np.asarray(R_WE)
            return np.concatenate(
                [
                    R_left @ X_B - R[:, 0],
                    R_left @ np.asarray(y[NORMAL]) - R[:, 2],
                ]
            )

        return h_O

    def _PaperPositionResidual(self, case: int):
        def h_P(y, R_WE, p_WE):
            r, p_C, n = y[RADIUS], np.asarray(y[CENTER]), np.asarray(y[NORMAL])
            f = self._p_WF - p_C
            d_C = np.asarray(p_WE) - p_C
            eta = np.dot(f, d_C) / (r * r)
            # The table's theta is s * arccos(eta); arccos >= 0 needs |theta|.
            theta_abs = self._s * PaperTableTheta(case, arc_length=self._L, r=r)
            return np.array(
                [
                    acos(eta) - theta_abs,
                    np.dot(n, d_C),
                    np.dot(d_C, d_C) - r * r,
                ]
            )

        return h_P

    # --- Jacobians -------------------------------------------------------

    def CalcJacobians(
        self,
        y: np.ndarray,
        X_WE: RigidTransform,
        *,
        parametrization: Parametrization = "angular_velocity",
        derivatives: Derivatives = "closed_form",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Returns (J1 = dh/dy (9, 7), J2 = dh/dx (9, 6)) of :meth:`h`.

        Args:
            y: Shape feature [r, p_C, n] in W.
            X_WE: Gripper pose in W (origin at G).
            parametrization: "angular_velocity" (default) or "zyz".
            derivatives: "closed_form" (default,
                :func:`ArcImplicitJacobians`, docs/design.md 2.3) or
                "autodiff" (:func:`EvalWithGradients` on :meth:`h`, the
                reference the closed form is tested against).

        Raises:
            ShapeFeatureError: y malformed.
            ImplicitModelError: unknown option.
            EulerSingularityError: "zyz" at sin(x2) ~ 0.
        """
        _CheckDerivatives(derivatives)
        return self._Jacobians(_CheckY(y), X_WE, parametrization, derivatives)

    def _Jacobians(self, y, X_WE, parametrization, derivatives):
        """CalcJacobians for a checked y and derivatives option."""
        if derivatives == "autodiff":
            _, J1, J2 = EvalWithGradients(
                self.h, y, X_WE, parametrization=parametrization
            )
            return J1, J2
        CheckParametrization(parametrization)
        R_WE = X_WE.rotation().matrix()
        J1, J2 = ArcImplicitJacobians(
            y,
            R_WE,
            X_WE.translation(),
            p_WF=self._p_WF,
            arc_length=self._L,
            direction=self._s,
            R_BE=self._R_BE,
        )
        if parametrization == "zyz":
            J2 = ZyzColumnsFromAngular(J2, R_WE)
        return J1, J2

    def PoseShapeJacobian(
        self,
        y: np.ndarray,
        X_WE: RigidTransform,
        *,
        parametrization: Parametrization = "angular_velocity",
        coupling: Coupling = "full",
        damping: float = 0.0,
        derivatives: Derivatives = "closed_form",
    ) -> np.ndarray:
        """Returns J_S (6, 7), ``xdot = J_S ydot``.

        Rows: orientation (w_WE in W for "angular_velocity", Z-Y-Z Euler
        rates for "zyz", singular at sin(x2) = 0), then v_WE in W (m/s per
        unit shape rate).

        Args:
            y: Shape feature [r, p_C, n] in W.
            X_WE: Current gripper pose in W (origin at G).
            parametrization: "angular_velocity" (default) or "zyz".
            coupling: "full" (default): all nine equations solved together
                (exact). "paper": the paper's decoupled form for comparison
                only: left rotation offset ``R_WE0 R_WB0^T``, orientation
                block differentiated with p_G held fixed, position block
                from the arccos form of h_P (case from Table 2), each block
                ``-pinv(J2_block) J1_block``, derivatives by autodiff.
            damping: Damped-least-squares factor (>= 0) applied to J2.
            derivatives: how "full" differentiates h: "closed_form"
                (default, :func:`ArcImplicitJacobians`) or "autodiff" (the
                reference); see :meth:`CalcJacobians`. "paper" always uses
                autodiff.

        Raises:
            ShapeFeatureError: y malformed.
            ImplicitModelError: unknown option.
            EulerSingularityError: "zyz" at sin(x2) ~ 0.
            SingularBranchError: "paper" at theta = 0 or pi (arccos).
        """
        y = _CheckY(y)
        if coupling not in COUPLINGS:
            raise ImplicitModelError(
                f"Unknown coupling {coupling!r}; use one of {COUPLINGS}."
            )
        _CheckDerivatives(derivatives)
        if coupling == "full":
            J1, J2 = self._Jacobians(y, X_WE, parametrization, derivatives)
            return SolvePoseShapeJacobian(J1, J2, damping=damping)
        return self._PaperPoseShapeJacobian(
            y, X_WE, parametrization=parametrization, damping=damping
        )

    def _PaperPoseShapeJacobian(self, y, X_WE, *, parametrization, damping):
        R_WE = X_WE.rotation().matrix()
        p_WG = X_WE.translation()
        if self._R_WB0 is not None:
            R_left = self._R_WB0 @ self._R_BE @ self._R_WB0.T
        else:
            R_left = R_WE @ BodyRotation(y, p_WG).matrix().T
        f = self._p_WF - y[CENTER]
        eta = f @ (p_WG - y[CENTER]) / y[RADIUS] ** 2
        if abs(eta) > _PAPER_ETA_MAX:
            raise SingularBranchError(
                f"The paper's arccos form is singular here (f.d_C/r^2 = "
                f"{eta:.9f}, theta = 0 or pi, e.g. a half circle). Use "
                "coupling='full'."
            )
        _, J1_O, J2_O = EvalWithGradients(
            self._PaperOrientationResidual(R_left),
            y,
            X_WE,
            parametrization=parametrization,
        )
        _, J1_P, J2_P = EvalWithGradients(
            self._PaperPositionResidual(self._PaperCase(y[RADIUS])),
            y,
            X_WE,
            parametrization=parametrization,
        )
        return np.vstack(
            [
                SolvePoseShapeJacobian(J1_O, J2_O[:, :3], damping=damping),
                SolvePoseShapeJacobian(J1_P, J2_P[:, 3:], damping=damping),
            ]
        )

    def CalcPositionJacobiansClosedForm(
        self, y: np.ndarray, p_WG: np.ndarray, *, form: str = "signed"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand-derived (J1 = dh_P/dy (3, 7), J2 = dh_P/dp_G (3, 3)).

        A reference for testing the autodiff Jacobians. ``form="signed"``:
        this model's h_P. ``form="paper"``: the paper's arccos form with the
        1/r^2 factors its printed J1, J2 drop (and the sign of the L/r^2
        term following from the case's theta).
        """
        y = _CheckY(y)
        r, p_C, n = y[RADIUS], y[CENTER], y[NORMAL]
        f = self._p_WF - p_C
        d = np.asarray(p_WG, dtype=float) - p_C
        J1 = np.zeros((3, NUM_ARC_FEATURES))
        J2 = np.zeros((3, 3))
        J1[1, CENTER], J1[1, NORMAL], J2[1] = -n, d, n
        J1[2, RADIUS], J1[2, CENTER], J2[2] = -2.0 * r, -2.0 * d, 2.0 * d
        if form == "signed":
            a, b = np.cross(f, d) @ n, f @ d
            q = a * a + b * b
            J1[0, RADIUS] = self._s * self._L / r**2
            J1[0, CENTER] = (b * np.cross(n, d - f) + a * (f + d)) / q
            J1[0, NORMAL] = b * np.cross(f, d) / q
            J2[0] = (b * np.cross(n, f) - a * f) / q
        elif form == "paper":
            eta = f @ d / r**2
            gamma = -1.0 / np.sqrt(1.0 - eta**2)
            minor = self._PaperCase(r) in (1, 3)
            J1[0, RADIUS] = (
                -2.0 * r * gamma * eta + (1 if minor else -1) * self._L
            ) / r**2
            J1[0, CENTER] = -gamma * (f + d) / r**2
            J2[0] = gamma * f / r**2
        else:
            raise ImplicitModelError(
                f"form must be 'signed' or 'paper': {form}"
            )
        return J1, J2

    # --- Explicit map and constraints ------------------------------------

    def PoseFromShape(self, y: np.ndarray) -> RigidTransform:
        """Returns X_WE for shape y (the explicit map y -> pose).

        p_G is the point of the circle at signed angle s L / r from F about
        n (F projected onto the circle, n normalised: on feasible shapes
        these are F and n themselves); R_WE = R_WB R_BE.

        Raises:
            ShapeFeatureError: y malformed or F on the circle's axis.
        """
        y = _CheckY(y)
        r, p_C = y[RADIUS], y[CENTER]
        n = y[NORMAL] / np.linalg.norm(y[NORMAL])
        f = self._p_WF - p_C
        f_perp = f - (f @ n) * n
        norm = np.linalg.norm(f_perp)
        if norm < 1e-12 * max(r, 1e-12):
            raise ShapeFeatureError("F lies on the arc axis: no arc to follow.")
        u = f_perp / norm
        phi = self._s * self._L / r
        X_B = np.cos(phi) * u + np.sin(phi) * np.cross(n, u)
        R_WB = np.column_stack([X_B, np.cross(n, X_B), n])
        return RigidTransform(RotationMatrix(R_WB @ self._R_BE), p_C + r * X_B)

    def ShapeConstraintResidual(self, y: np.ndarray) -> np.ndarray:
        """Returns [|n| - 1, n . f, |f| - r] (3,): zero on feasible shapes."""
        y = _CheckY(y)
        n, f = y[NORMAL], self._p_WF - y[CENTER]
        return np.array(
            [np.linalg.norm(n) - 1.0, n @ f, np.linalg.norm(f) - y[RADIUS]]
        )

    def ShapeConstraintJacobian(self, y: np.ndarray) -> np.ndarray:
        """d(ShapeConstraintResidual)/dy (3, 7)."""
        y = _CheckY(y)
        n, f = y[NORMAL], self._p_WF - y[CENTER]
        C = np.zeros((3, NUM_ARC_FEATURES))
        C[0, NORMAL] = n / np.linalg.norm(n)
        C[1, CENTER], C[1, NORMAL] = -n, f
        C[2, RADIUS], C[2, CENTER] = -1.0, -f / np.linalg.norm(f)
        return C

    def AdmissibleProjector(self, y: np.ndarray) -> np.ndarray:
        """Orthogonal projector (7, 7) onto admissible shape velocities.

        The null space of :meth:`ShapeConstraintJacobian`: shape rates that
        keep |n| = 1 and F on the arc (to first order).
        """
        C = self.ShapeConstraintJacobian(y)
        return np.eye(NUM_ARC_FEATURES) - np.linalg.pinv(C) @ C

    def CheckTargetFeasible(
        self, y_d: np.ndarray, *, tol: float = 1e-3
    ) -> None:
        """Raises unless the rod can take the shape y_d.

        Args:
            y_d: Target shape feature [r, p_C, n] in W.
            tol: Tolerance on ||n| - 1| (unitless) and on the distance of F
                from the target circle (metres).

        Raises:
            ShapeFeatureError: y_d malformed.
            InfeasibleShapeError: |n| != 1, F not on the arc, or the rod's
                length L cannot lie on the circle (L / r >= 2 pi).
        """
        y_d = _CheckY(y_d)
        norm_n = np.linalg.norm(y_d[NORMAL])
        if abs(norm_n - 1.0) > tol:
            raise InfeasibleShapeError(
                f"Target normal has |n| = {norm_n:.6f}, not 1 (tol {tol}); "
                "normalise n."
            )
        dist = _DistanceToCircle(y_d, self._p_WF)
        if dist > tol:
            raise InfeasibleShapeError(
                f"The clamped end F is {dist:.4f} m from the target circle "
                f"(tol {tol} m): choose a target arc through F."
            )
        r = y_d[RADIUS]
        sweep = self._L / r
        if sweep >= 2.0 * np.pi:
            raise InfeasibleShapeError(
                f"A rod of length L = {self._L:.4f} m does not fit on a "
                f"circle of radius {r:.4f} m (L/r = {sweep:.3f} >= 2 pi): "
                f"use r > {self._L / (2.0 * np.pi):.4f} m."
            )


def _ClosestPointOnCircle(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The point of the circle y nearest to p (p not on the axis)."""
    r, p_C = y[RADIUS], y[CENTER]
    n = y[NORMAL] / np.linalg.norm(y[NORMAL])
    v = p - p_C
    in_plane = v - (v @ n) * n
    return p_C + r * in_plane / np.linalg.norm(in_plane)


def _DistanceToCircle(y: np.ndarray, p: np.ndarray) -> float:
    r, p_C = y[RADIUS], y[CENTER]
    n = y[NORMAL] / np.linalg.norm(y[NORMAL])
    v = p - p_C
    along = v @ n
    radial = np.linalg.norm(v - along * n)
    return float(np.hypot(along, radial - r))
