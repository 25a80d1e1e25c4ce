"""General implicit shape models and their pose-shape Jacobian.

A shape model states the implicit relation ``h(y, x) = 0`` between a shape
feature ``y`` and the gripper pose ``x`` (the pose X_WE of the gripper frame
E in the world frame W) once, in :meth:`ImplicitShapeModel.h`, written with
operations that work on floats and on ``pydrake.autodiffutils.AutoDiffXd``
(numpy object arrays, ``pydrake.math`` scalar functions). This layer
differentiates it automatically, ``J1 = dh/dy`` and ``J2 = dh/dx``, and
returns the pose-shape Jacobian ``J_S = -pinv(J2) J1`` (optionally damped).

Pose parametrisations (the rows of ``J_S``, orientation first, then
position):

- ``"angular_velocity"`` (default): the columns of J2 are derivatives with
  respect to a world-frame rotation perturbation
  ``R_WE(delta) = exp([delta]x) R_WE`` and a position perturbation
  ``p_WE + delta_p``, so the rows of J_S are ``[w_WE (3); v_WE (3)]``, the
  world-frame angular velocity of E and the translational velocity of its
  origin, both expressed in W. No singularity.
- ``"zyz"`` (the paper's): ``x = [x1, x2, x3, p_WE]`` with
  ``R_WE = R_Z(x1) R_Y(x2) R_Z(x3)``; the orientation rows are Euler-angle
  rates (rad per unit of shape change). **Singular where sin(x2) = 0**, i.e.
  when the tool z-axis is parallel to the world (base) z-axis, which includes
  a gripper pointing straight down. Near it the rates grow as 1/sin(x2): a
  :class:`EulerSingularityWarning` is issued when sin(x2) <
  ``ZYZ_WARN_SIN`` and :class:`EulerSingularityError` is raised when
  sin(x2) < ``ZYZ_SINGULAR_SIN``. Use ``"angular_velocity"`` for control.
"""

from __future__ import annotations

import abc
import warnings
from collections.abc import Callable

import numpy as np
from pydrake.autodiffutils import (
    AutoDiffXd,
    ExtractGradient,
    ExtractValue,
    InitializeAutoDiff,
)
from pydrake.math import RigidTransform, cos, sin

from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario.controller import (
    PARAMETRIZATIONS,
    Parametrization,
)

# Below this sin(x2) the Z-Y-Z angles themselves are undefined.
ZYZ_SINGULAR_SIN = 1e-6
# Below this sin(x2) (about 2.9 degrees from singular) Euler rates are
# amplified more than 20x relative to the angular velocity.
ZYZ_WARN_SIN = 0.05

# Relative smallest singular value of J2 below which the pose is not
# determined by h (undamped pseudo-inverse would silently pick one).
_J2_RANK_RTOL = 1e-10


class ImplicitModelError(ShapeServoError, ValueError):
    """An implicit shape model was given invalid inputs or options."""


class EulerSingularityError(ImplicitModelError):
    """The Z-Y-Z Euler parametrisation is singular (sin(x2) ~ 0)."""


class SingularJacobianError(ShapeServoError, RuntimeError):
    """dh/dx is rank deficient: the pose is not determined by h."""


class EulerSingularityWarning(RuntimeWarning):
    """The Z-Y-Z Euler parametrisation is close to its singularity."""


def _Skew(w: np.ndarray) -> np.ndarray:
    # Float zeros mix with AutoDiffXd entries in an object array.
    return np.array(
        [
            [0.0, -w[2], w[1]],
            [w[2], 0.0, -w[0]],
            [-w[1], w[0], 0.0],
        ]
    )


def RotationMatrixFromZyz(x: np.ndarray) -> np.ndarray:
    """Returns R = R_Z(x[0]) R_Y(x[1]) R_Z(x[2]) as a 3x3 array.

    Works on floats and on AutoDiffXd (object arrays).

    Args:
        x: Z-Y-Z Euler angles (3,), radians.

    Returns:
        The rotation matrix (3, 3), dtype float or object.
    """
    c1, s1 = cos(x[0]), sin(x[0])
    c2, s2 = cos(x[1]), sin(x[1])
    c3, s3 = cos(x[2]), sin(x[2])
    return np.array(
        [
            [c1 * c2 * c3 - s1 * s3, -c1 * c2 * s3 - s1 * c3, c1 * s2],
            [s1 * c2 * c3 + c1 * s3, -s1 * c2 * s3 + c1 * c3, s1 * s2],
            [-s2 * c3, s2 * s3, c2],
        ]
    )


def ZyzFromRotationMatrix(R: np.ndarray) -> np.ndarray:
    """Returns Z-Y-Z Euler angles ``[x1, x2, x3]`` with x2 in [0, pi].

    Args:
        R: A rotation matrix (3, 3) (float array or RotationMatrix).

    Returns:
        The angles (3,), radians; x1, x3 in (-pi, pi]. At sin(x2) = 0 only
        x1 + x3 (or x1 - x3) is defined; for sin(x2) < ZYZ_SINGULAR_SIN,
        x3 = 0 is returned (the round trip is then exact to O(sin(x2))).
    """
    R = np.asarray(R.matrix() if hasattr(R, "matrix") else R, dtype=float)
    s2 = np.hypot(R[0, 2], R[1, 2])
    x2 = np.arctan2(s2, R[2, 2])
    if s2 < ZYZ_SINGULAR_SIN:
        # R ~ R_Z(x1 +- x3) R_Y(x2): both cases read x1 from R[0:2, 1].
        return np.array([np.arctan2(-R[0, 1], R[1, 1]), x2, 0.0])
    return np.array(
        [np.arctan2(R[1, 2], R[0, 2]), x2, np.arctan2(R[2, 1], -R[2, 0])]
    )


def ZyzRateMatrix(x: np.ndarray) -> np.ndarray:
    """Returns E(x) (3, 3) with ``w_WE = E(x) xdot`` for Z-Y-Z angles.

    det E = -sin(x2): E is singular where sin(x2) = 0.
    """
    c1, s1 = np.cos(x[0]), np.sin(x[0])
    c2, s2 = np.cos(x[1]), np.sin(x[1])
    return np.array([[0.0, -s1, c1 * s2], [0.0, c1, s1 * s2], [1.0, 0.0, c2]])


def DampedPseudoInverse(A: np.ndarray, *, damping: float = 0.0) -> np.ndarray:
    """Returns the (damped) pseudo-inverse of A.

    ``damping = 0``: the Moore-Penrose pseudo-inverse. ``damping = lam > 0``:
    the damped least-squares inverse ``(A^T A + lam^2 I)^-1 A^T``, i.e.
    singular values sigma mapped to ``sigma / (sigma^2 + lam^2)``.

    Args:
        A: Matrix (m, n).
        damping: lam >= 0, in the units of A's singular values.

    Raises:
        ImplicitModelError: damping negative or not finite.
    """
    if not (np.isfinite(damping) and damping >= 0.0):
        raise ImplicitModelError(
            f"damping must be finite and >= 0, got {damping!r}."
        )
    if damping == 0.0:
        return np.linalg.pinv(A)
    U, sigma, Vt = np.linalg.svd(A, full_matrices=False)
    return (Vt.T * (sigma / (sigma**2 + damping**2))) @ U.T


def CheckParametrization(parametrization: Parametrization) -> None:
    """Raises ImplicitModelError unless ``parametrization`` is one of
    PARAMETRIZATIONS (the pose-error parametrisations of docs/design.md
    2.3)."""
    if parametrization not in PARAMETRIZATIONS:
        raise ImplicitModelError(
            f"Unknown parametrization {parametrization!r}; use one of "
            f"{PARAMETRIZATIONS}."
        )


def _CheckZyz(x2: float) -> None:
    s2 = np.sin(x2)
    if s2 < ZYZ_SINGULAR_SIN:
        raise EulerSingularityError(
            f"Z-Y-Z Euler angles are singular here (sin(x2) = {s2:.2e}): the "
            "tool z-axis is parallel to the world z-axis (e.g. a gripper "
            "pointing straight down). Use parametrization='angular_velocity'."
        )
    if s2 < ZYZ_WARN_SIN:
        warnings.warn(
            f"Z-Y-Z Euler rates near their singularity (sin(x2) = {s2:.3f}): "
            f"rates amplified by ~{1.0 / s2:.0f}x. Prefer "
            "parametrization='angular_velocity'.",
            EulerSingularityWarning,
            stacklevel=3,
        )


def ZyzColumnsFromAngular(J2: np.ndarray, R_WE) -> np.ndarray:
    """dh/dx for the "zyz" parametrisation from dh/dx for "angular_velocity".

    ``R_WE(x) = R_Z(x1) R_Y(x2) R_Z(x3)`` has ``dR/dx_i = [E(x) e_i]x R``
    (:func:`ZyzRateMatrix`: ``w_WE = E(x) xdot``), so the Euler columns are
    the angular columns times E(x); the position columns are unchanged. A
    closed-form model (docs/design.md 2.3) differentiates once, with
    respect to the angular perturbation, and converts here.

    Args:
        J2: (p, 6) dh/dx with columns [w (3); p_WE (3)].
        R_WE: Gripper orientation in W (RotationMatrix or 3x3).

    Returns:
        (p, 6) dh/dx with columns [x1, x2, x3 (rad); p_WE (m)].

    Raises:
        EulerSingularityError: sin(x2) ~ 0 (warns near it), as
            EvalWithGradients does.
    """
    x = ZyzFromRotationMatrix(R_WE)
    _CheckZyz(x[1])
    J2 = np.array(J2, dtype=float)
    J2[:, :3] = J2[:, :3] @ ZyzRateMatrix(x)
    return J2


def EvalWithGradients(
    func: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    y: np.ndarray,
    X_WE: RigidTransform,
    *,
    parametrization: Parametrization = "angular_velocity",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluates ``func(y, R_WE, p_WE)`` and its derivatives by autodiff.

    Args:
        func: An implicit relation h(y, R_WE, p_WE) -> (p,) written for
            floats and AutoDiffXd.
        y: Shape feature (m,).
        X_WE: Gripper pose in W.
        parametrization: "angular_velocity" or "zyz" (see module docs).

    Returns:
        (h (p,), J1 = dh/dy (p, m), J2 = dh/dx (p, 6)); J2's columns are the
        orientation coordinates then the position p_WE.

    Raises:
        ImplicitModelError: unknown parametrization.
        EulerSingularityError: "zyz" at sin(x2) ~ 0.
    """
    CheckParametrization(parametrization)
    y = np.asarray(y, dtype=float).reshape(-1)
    m = y.size
    R_WE = X_WE.rotation().matrix()
    p_WE = X_WE.translation()
    if parametrization == "angular_velocity":
        x0 = np.zeros(3)
    else:
        x0 = ZyzFromRotationMatrix(R_WE)
        _CheckZyz(x0[1])
    v = InitializeAutoDiff(np.concatenate([y, x0, p_WE])).reshape(-1)
    y_ad, q_ad, p_ad = v[:m], v[m : m + 3], v[m + 3 :]
    if parametrization == "angular_velocity":
        # exp([d]x) R to first order; exact value and gradient at d = 0.
        R_ad = R_WE + _Skew(q_ad) @ R_WE
    else:
        R_ad = RotationMatrixFromZyz(q_ad)
    h_ad = np.asarray(func(y_ad, R_ad, p_ad)).reshape(-1)
    h_ad = np.array(
        [e if isinstance(e, AutoDiffXd) else AutoDiffXd(float(e)) for e in h_ad]
    )
    value = ExtractValue(h_ad).reshape(-1)
    grad = ExtractGradient(h_ad)
    # x holds 6 pose coordinates, as many as a twist has entries.
    num_gradients = m + NUM_TWIST
    if grad.shape[1] != num_gradients:  # Constant rows: empty gradients.
        grad = np.vstack(
            [
                e.derivatives()
                if e.derivatives().size
                else np.zeros(num_gradients)
                for e in h_ad
            ]
        )
    return value, grad[:, :m], grad[:, m:]


def SolvePoseShapeJacobian(
    J1: np.ndarray, J2: np.ndarray, *, damping: float = 0.0
) -> np.ndarray:
    """Returns ``J_S = -pinv(J2) J1`` (damped if ``damping > 0``).

    Raises:
        SingularJacobianError: J2 rank deficient and damping = 0.
    """
    if damping == 0.0:
        sigma = np.linalg.svd(J2, compute_uv=False)
        if sigma[-1] <= _J2_RANK_RTOL * max(sigma[0], 1e-300):
            raise SingularJacobianError(
                "dh/dx is rank deficient (singular values "
                f"{np.array2string(sigma, precision=3)}): the pose is not "
                "determined by the implicit model here. Check the shape "
                "feature or pass damping > 0."
            )
    return -DampedPseudoInverse(J2, damping=damping) @ J1


class ImplicitShapeModel(abc.ABC):
    """Base class for implicit shape models ``h(y, R_WE, p_WE) = 0``.

    Subclasses implement :meth:`h` once, for floats and AutoDiffXd; this
    class provides the residual, its autodiff Jacobians and the pose-shape
    Jacobian in either pose parametrisation.
    """

    @abc.abstractmethod
    def h(
        self, y: np.ndarray, R_WE: np.ndarray, p_WE: np.ndarray
    ) -> np.ndarray:
        """The implicit relation between shape and gripper pose.

        Args:
            y: Shape feature (m,), float or AutoDiffXd entries.
            R_WE: Gripper orientation in W (3, 3), float or AutoDiffXd.
            p_WE: Gripper position in W (3,), metres, float or AutoDiffXd.

        Returns:
            Residuals (p,), zero on a consistent (y, X_WE).
        """

    def CalcResidual(self, y: np.ndarray, X_WE: RigidTransform) -> np.ndarray:
        """Returns h(y, X_WE) (p,) evaluated on floats."""
        y = np.asarray(y, dtype=float).reshape(-1)
        return np.asarray(
            self.h(y, X_WE.rotation().matrix(), X_WE.translation()),
            dtype=float,
        )

    def CalcJacobians(
        self,
        y: np.ndarray,
        X_WE: RigidTransform,
        *,
        parametrization: Parametrization = "angular_velocity",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Returns (J1 = dh/dy (p, m), J2 = dh/dx (p, 6)) by autodiff."""
        _, J1, J2 = EvalWithGradients(
            self.h, y, X_WE, parametrization=parametrization
        )
        return J1, J2

    def PoseShapeJacobian(
        self,
        y: np.ndarray,
        X_WE: RigidTransform,
        *,
        parametrization: Parametrization = "angular_velocity",
        damping: float = 0.0,
    ) -> np.ndarray:
        """Returns ``J_S = -pinv(J2) J1`` (6, m), with ``xdot = J_S ydot``.

        Rows: orientation (w_WE in W, or Z-Y-Z rates), then v_WE in W.

        Args:
            y: Shape feature (m,).
            X_WE: Gripper pose in W.
            parametrization: "angular_velocity" (default) or "zyz".
            damping: Damped-least-squares factor (>= 0).
        """
        J1, J2 = self.CalcJacobians(y, X_WE, parametrization=parametrization)
        return SolvePoseShapeJacobian(J1, J2, damping=damping)
