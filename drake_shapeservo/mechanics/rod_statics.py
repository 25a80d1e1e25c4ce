"""Static equilibrium of the discretized rod (docs/design.md 3, Statics).

`SolveRodEquilibrium` minimises the rod's potential energy (springs plus
gravity; `rod_kinematics`) over the joint angles, with the grasp end held
at a pose (Newton steps on the optimality conditions, SLSQP where they do
not converge) or free (BFGS), and verifies the result. The energy, its
gradient and the end kinematics are computed here in numpy; they are the
plant's (`sim.rod.AddRod`), which `tests/test_shape_jacobian.py` checks.
"""

import dataclasses

import numpy as np
import scipy.linalg
import scipy.optimize
from pydrake.math import RigidTransform

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.mechanics.rod_kinematics import (
    GRAVITY_W,
    CalcRodCenterOfMassMoments,
    CalcRodEndJacobian,
    CalcRodGravityEnergy,
    CalcRodKinematics,
    Cross,
    RodJointName,
    RodJointPositionsForCenterline,
    RodJointStiffnesses,
    RodModelError,
)
from drake_shapeservo.mechanics.rod_stiffness import (
    CalcConstrainedLowestStiffness,
    CalcConstrainedLowestStiffnessValue,
    CalcRodLoadedStiffness,
)
from drake_shapeservo.scenario.rod import RodConfig


class RodEquilibriumError(ShapeServoError, RuntimeError):
    """The static equilibrium solve did not reach a verified rest state."""


@dataclasses.dataclass(frozen=True)
class RodEquilibriumSolution:
    """A verified static equilibrium of the discretized rod.

    Attributes:
        q: Rod joint angles [rad], in joint order (`rod_kinematics`;
            `RodModel.joints` in the plant).
        centerline: Node positions p_WN [m], shape (N+1, 3), F to G.
        X_WG: Pose of the rod end frame G at equilibrium.
        position_error: |p_WG - p_WG_desired| [m] (0 for a free end).
        orientation_error: Angle of R_WG_desired^T R_WG [rad] (0 if free).
        force_residual: Max |generalized force| left after the end
            constraint's reaction is removed [N m] (the static residual).
        force_scale: The load scale [N m] of the joint whose residual is
            largest against its own scale (see `relative_residual`).
        relative_residual: max over the joints of |residual| / load scale,
            the number `SolveRodEquilibrium` compares with its tolerance.
            A joint's load scale is what the rod itself puts through it:
            the bending moment scale EI / L, plus the moment of the
            weight of the rod beyond the joint (m' g l', m' the mass and
            l' the length of the rod beyond it; with gravity), plus the
            moment of the end reaction about the joint's node
            (|torque| + |force| times the node's distance from G).
        lowest_stiffness: The rod's lowest stiffness at the rest shape
            [N m/rad]: the smallest eigenvalue of the potential energy's
            Hessian over the joint-angle changes that keep the end pose
            (with the constraint's curvature). Positive: the rest shape is
            stable.
        end_wrench: Constraint reaction [torque (3) N m, force (3) N] in W
            at G, holding the rod end (zero for a free end): the wrench
            the grasp applies to the rod; the rod pushes back on the grasp
            with -end_wrench.
        solver: What found it: "newton" (`SolveRodEquilibrium`'s Newton
            iteration), "slsqp" (a held end: the former solver, and
            Newton's fallback), "bfgs" (a free end) or "tracked"
            (`TrackRodEquilibrium`'s Newton steps from a
            nearby rest shape).
    """

    q: np.ndarray
    centerline: np.ndarray
    X_WG: RigidTransform
    position_error: float
    orientation_error: float
    force_residual: float
    force_scale: float
    relative_residual: float
    lowest_stiffness: float
    end_wrench: np.ndarray
    solver: str


class _RodStatics:
    """Potential energy, its gradient and end kinematics of the rod, as
    functions of the joint angles. The kinematics of the last q asked for
    are kept (`Set`), and so are its energy, gradient, end pose, end
    Jacobian and best-fit end reaction (the arrays read-only), which a
    Newton step, its line search and convergence test, the constraint's
    Jacobian, the stability check and the verification all ask for at the
    same q."""

    def __init__(self, config: RodConfig, X_WF: RigidTransform, gravity: bool):
        config.Validate()
        self.config = config
        self.X_WF = X_WF
        self.gravity = gravity
        self.g_W = GRAVITY_W.copy() if gravity else np.zeros(3)
        self.stiffness = RodJointStiffnesses(config)
        self.num_positions = len(self.stiffness)
        self._q = None
        self._kinematics = None
        self._kept = {}

    def Set(self, q):
        if self._q is None or not np.array_equal(q, self._q):
            self._kinematics = CalcRodKinematics(self.config, self.X_WF, q)
            self._q = np.array(q)
            self._kept = {}

    def _Kept(self, name, calc):
        """calc() at the last q set, computed once (read-only)."""
        if name not in self._kept:
            value = calc()
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
            self._kept[name] = value
        return self._kept[name]

    def Kinematics(self, q=None):
        """The RodKinematics at q (default: the last q set)."""
        if q is not None:
            self.Set(q)
        return self._kinematics

    def Energy(self, q):
        self.Set(q)
        return self._Kept(
            "energy",
            lambda: (
                0.5 * float(np.sum(self.stiffness * self._q * self._q))
                + CalcRodGravityEnergy(self.config, self._kinematics, self.g_W)
            ),
        )

    def GravityForces(self, q):
        """Generalized gravity forces tau_g [N m], one per joint: the
        moment of the weight beyond the joint's node about its axis."""
        self.Set(q)
        _, r = CalcRodCenterOfMassMoments(self.config, self._kinematics)
        moment = np.repeat(Cross(r, self.g_W), 3, axis=0)
        return np.einsum("ij,ij->i", self._kinematics.axes_W, moment)

    def Gradient(self, q):
        self.Set(q)
        return self._Kept(
            "gradient",
            lambda: self.stiffness * self._q - self.GravityForces(self._q),
        )

    def EndPose(self, q):
        self.Set(q)
        return self._Kept("end_pose", self._kinematics.X_WG)

    def EndJacobian(self, q):
        """6 x n Jacobian [w; v] of frame G in W w.r.t. the rod angles."""
        self.Set(q)
        return self._Kept(
            "end_jacobian", lambda: CalcRodEndJacobian(self._kinematics)
        )

    def Reaction(self, q):
        """(gradient (n,), end Jacobian J_G (6, n), reaction (6,)) at q:
        the end reaction wrench [N m; N] (W, at G) that best balances the
        gradient, least squares over J_G^T (at rest K q - tau_g = J_G^T
        reaction)."""
        grad, J = self.Gradient(q), self.EndJacobian(q)
        reaction = self._Kept(
            "reaction", lambda: np.linalg.lstsq(J.T, grad, rcond=None)[0]
        )
        return grad, J, reaction

    def Centerline(self):
        """Node positions p_WN [m], (N+1, 3), at the last q set."""
        return self._kinematics.p_WN

    def JointName(self, index):
        return RodJointName(index)


def _Vee(A):
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def _HermiteGuess(config, X_WF, X_WG):
    """Nodes at arc-length spacing l along a cubic Hermite curve joining the
    end poses, with the tangent scale chosen so its length is L."""
    L, N = config.length, config.num_segments
    p0, p1 = X_WF.translation(), X_WG.translation()
    t0 = X_WF.rotation().matrix()[:, 2]
    t1 = X_WG.rotation().matrix()[:, 2]
    u = np.linspace(0.0, 1.0, 2001)[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2

    # The curve is affine in T: fixed + T tangent; so are its chords,
    # which the bisection below measures 50 times.
    fixed = h00 * p0 + h01 * p1
    tangent = h10 * t0 + h11 * t1
    fixed_chords = np.diff(fixed, axis=0)
    tangent_chords = np.diff(tangent, axis=0)

    def curve(T):
        return fixed + T * tangent

    def arc_length(T):
        chords = fixed_chords + T * tangent_chords
        return np.sum(np.sqrt(np.einsum("ij,ij->i", chords, chords)))

    T_lo, T_hi = 0.0, 4.0 * L
    if arc_length(T_lo) > L or arc_length(T_hi) < L:
        T = L
    else:
        for _ in range(50):
            T = 0.5 * (T_lo + T_hi)
            if arc_length(T) < L:
                T_lo = T
            else:
                T_hi = T
    points = curve(T)
    s = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    )
    s_nodes = np.linspace(0.0, s[-1], N + 1)
    return np.stack(
        [np.interp(s_nodes, s, points[:, k]) for k in range(3)], axis=1
    )


DEFAULT_EQUILIBRIUM_TOLERANCE = 1e-6
"""Static residual accepted by `SolveRodEquilibrium`, relative to each
joint's own load scale (`RodEquilibriumSolution.relative_residual`).

Converged solves leave 1e-9 to 3e-8 of the load scale (SLSQP's floor with
ftol = 1e-15, measured over the property test's rods); a solve stopped
early leaves 1e-5 and more. A residual of 1e-6 of EI / L would turn the
rod by about 1e-6 rad and move it by about 1e-6 L: far below anything the
camera or the plant resolves."""


def SolveRodEquilibrium(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    *,
    gravity: bool = True,
    q_guess: np.ndarray | None = None,
    tolerance: float = DEFAULT_EQUILIBRIUM_TOLERANCE,
    exclusion_radius: float | None = None,
    method: str = "newton",
) -> RodEquilibriumSolution:
    """Static rest shape of the rod with F clamped and G clamped or free.

    Minimizes the potential energy of the model `sim.rod.AddRod` builds
    (springs + gravity, `rod_kinematics`; analytic gradient K q - tau_g)
    over the joint angles. With X_WG, the end frame is constrained to X_WG
    (position, and the Gibbs vector tan(theta / 2) k of R_WG*^T R_WG for
    orientation, which vanishes only at the target: the skew part sin(theta)
    k would also vanish a half turn away) and Newton steps on the
    constrained problem's optimality conditions solve it (the analytic
    loaded stiffness as the Hessian, a merit line search; on random-100's
    rest shapes 3 or 4 steps where SLSQP takes 12 to 27, more on twisted
    shapes: docs/design.md 3, Statics); if they do not reach a verified,
    stable rest shape, SLSQP solves it from the same guess. With X_WG = None
    (free end) BFGS solves the unconstrained problem. The result is then
    verified: the end constraint must hold to 1e-9 m / 1e-8 rad, and at
    every joint the generalized force left after removing the best-fit end
    reaction (least squares over the constraint Jacobian) must be below
    `tolerance` times that joint's load scale (see
    `RodEquilibriumSolution`). The rest shape must also be stable (positive
    `lowest_stiffness`): a solve that ends on an unstable equilibrium
    restarts from it, displaced along its softest direction.

    Args:
        config: The rod.
        X_WF: Pose of the clamp frame F in W.
        X_WG: Desired pose of the end frame G in W (z = tangent continuing
            F -> G), or None for a free end.
        gravity: Whether gravity (0, 0, -9.81) m/s^2 in W acts.
        q_guess: Initial joint angles (default: a Hermite curve between the
            end poses, or straight for a free end).
        tolerance: Static residual accepted, relative to each joint's load
            scale.
        exclusion_radius: Radius [m] of the sphere about the clamp point F
            that the grasp point G must stay out of (default: the rod's
            diameter 2 rho, inside which the rod's two end sections would
            overlap). Ignored for a free end.
        method: "newton" (default: Newton, falling back to SLSQP) or
            "slsqp" (SLSQP alone, the solver before Newton: to compare
            with, or should Newton ever find a different rest shape than
            expected). Either way the result is verified alike; the
            solution's `solver` says which found it. Ignored for a free
            end (BFGS).

    Returns:
        The verified equilibrium.

    Raises:
        RodModelError: method is neither "newton" nor "slsqp".
        RodEquilibriumError: The grasp is out of the rod's reach (as far
            from the clamp as the rod is long, or inside the exclusion
            sphere), or the solve did not reach a verified, stable
            equilibrium.
    """
    config.Validate()
    if method not in _METHODS:
        raise RodModelError(
            f"method must be one of {', '.join(map(repr, _METHODS))}; got "
            f"{method!r}."
        )
    if X_WG is not None:
        _CheckEndGap(config, X_WF, X_WG, exclusion_radius)
    statics = _RodStatics(config, X_WF, gravity)
    q_guess = _InitialGuess(config, X_WF, X_WG, q_guess, statics.num_positions)
    if method == "newton" and X_WG is not None:
        try:
            return _SolveStable(
                statics,
                q_guess,
                X_WG,
                tolerance,
                _NewtonMinimizer(statics, X_WG, tolerance),
                "newton",
            )
        except (RodEquilibriumError, np.linalg.LinAlgError):
            # Newton did not reach a verified, stable rest shape (or its
            # linear algebra failed, on a non-finite guess): solve as
            # before, from the same guess.
            pass
    return _SolveStable(
        statics,
        q_guess,
        X_WG,
        tolerance,
        _Minimizer(statics, X_WG),
        "bfgs" if X_WG is None else "slsqp",
    )


_METHODS = ("newton", "slsqp")


def TrackRodEquilibrium(
    config: RodConfig,
    X_WF: RigidTransform,
    solution: RodEquilibriumSolution,
    X_WG: RigidTransform,
    *,
    gravity: bool = True,
    max_iterations: int = 8,
    tolerance: float = DEFAULT_EQUILIBRIUM_TOLERANCE,
) -> RodEquilibriumSolution:
    """The rest shape at the grasp X_WG, followed from a rest shape at a
    nearby grasp by `SolveRodEquilibrium`'s Newton steps, started from
    that rest shape instead of a guess, and without the SLSQP fallback (so
    that a controller can keep a rest shape, and with it its shape
    Jacobian, current every frame: `shape_jacobian`).

    The result is verified as `SolveRodEquilibrium`'s is (end pose, static
    residual against each joint's load scale, stability); its `solver` is
    "tracked".

    Args:
        config: The rod (as solved).
        X_WF: Pose of the clamp frame F in W (as solved).
        solution: The rest shape to start from.
        X_WG: The new grasp pose.
        gravity: Whether gravity acts (as in the solve).
        max_iterations: Newton steps allowed.
        tolerance: Static residual accepted, as in `SolveRodEquilibrium`.

    Returns:
        The verified rest shape at X_WG.

    Raises:
        RodEquilibriumError: The grasp is out of reach, ``solution`` is not
            one of this rod, Newton stopped short (the grasp moved too far
            for tracking, or the rod is near a snap-through: solve with
            `SolveRodEquilibrium` instead), or the result is not a
            verified, stable rest shape.
    """
    _CheckEndGap(config, X_WF, X_WG, None)
    statics = _RodStatics(config, X_WF, gravity)
    q_start = np.asarray(solution.q, dtype=float)
    if q_start.shape != (statics.num_positions,):
        raise RodEquilibriumError(
            f"Rod equilibrium not tracked: the last rest shape has "
            f"{q_start.size} joint angles, the rod {statics.num_positions} "
            f"({config.num_segments} segments): track a solution of this rod."
        )
    minimize = _NewtonMinimizer(statics, X_WG, tolerance, max_iterations)
    try:
        result = minimize(q_start)
        lowest = _LowestStiffnessValue(statics, result.x, X_WG)
    except (_NewtonError, np.linalg.LinAlgError) as e:
        raise RodEquilibriumError(
            "Rod equilibrium not tracked: Newton steps from the last rest "
            f"shape did not reach the new grasp ({e}): the grasp moved too "
            "far, or the rod is near a snap-through. Solve with "
            "SolveRodEquilibrium."
        ) from e
    return _VerifyEquilibrium(
        statics,
        result.x,
        X_WG,
        tolerance,
        "tracked by Newton steps",
        lowest,
        "tracked",
    )


def _SolveStable(statics, q_guess, X_WG, tolerance, minimize, solver):
    """Minimizes from q_guess, restarts from an unstable equilibrium along
    its softest direction, and verifies the result (`SolveRodEquilibrium`).
    """
    config = statics.config
    result = minimize(q_guess)
    # A solve can end on an unstable equilibrium, e.g. a planar S that a
    # planar guess and the problem's symmetry keep in its plane although
    # it would buckle out of it: step along the softest direction and
    # solve again until the rest shape is stable.
    lowest = _LowestStiffnessValue(statics, result.x, X_WG)
    for _ in range(_MAX_UNSTABLE_RESTARTS):
        if lowest >= -_UNSTABLE_STIFFNESS * config.BendingStiffness():
            break
        _, direction = _LowestStiffness(statics, result.x, X_WG)
        result = minimize(
            result.x + _RESTART_STEP * direction / np.abs(direction).max()
        )
        lowest = _LowestStiffnessValue(statics, result.x, X_WG)
    return _VerifyEquilibrium(
        statics, result.x, X_WG, tolerance, result.message, lowest, solver
    )


# The stability check of SolveRodEquilibrium: an equilibrium whose lowest
# stiffness is below -_UNSTABLE_STIFFNESS k_b is unstable (a margin for
# the end reaction's least-squares fit at a rest shape solved only to the
# acceptance tolerance); the solve restarts from
# it _RESTART_STEP rad (largest joint change) along the softest direction,
# at most _MAX_UNSTABLE_RESTARTS times.
_UNSTABLE_STIFFNESS = 1e-5
_RESTART_STEP = 0.05
_MAX_UNSTABLE_RESTARTS = 4


def _Minimizer(statics: _RodStatics, X_WG: RigidTransform | None):
    """A function q_start -> scipy result minimizing the potential energy,
    under the end pose constraint (SLSQP) or with a free end (BFGS)."""
    # Energies are O(1) J; scale so that the solvers' absolute tolerances
    # mean the same thing for any material.
    scale = 1.0 / max(statics.config.BendingStiffness(), 1e-300)

    def f(q):
        return scale * statics.Energy(q)

    def g(q):
        return scale * statics.Gradient(q)

    if X_WG is None:
        return lambda q0: scipy.optimize.minimize(
            f, q0, jac=g, method="BFGS", options={"gtol": 1e-12}
        )
    c, c_jac = _EndPoseConstraint(statics, X_WG)
    return lambda q0: scipy.optimize.minimize(
        f,
        q0,
        jac=g,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": c, "jac": c_jac}],
        options={"ftol": 1e-15, "maxiter": 1000},
    )


# SolveRodEquilibrium's Newton iteration (docs/design.md 3, Statics): at
# most _NEWTON_MAX_ITERATIONS steps; converged when the end is within
# _NEWTON_POSE_TOLERANCE [m, rad] of the grasp and the static residual
# within _NEWTON_RESIDUAL_FRACTION of the acceptance tolerance (both far
# inside the verification's 1e-9 m / 1e-8 rad and tolerance). A step that
# would turn a joint by more than _NEWTON_MAX_STEP rad means the guess is
# far from a rest shape: SLSQP takes over. (The steps of random-100's
# rest-shape solves from their Hermite guesses are at most 0.1 rad. From
# theirs, Newton solved 84 of 290 sampled set-ups of
# tests/test_rod_statics_property.py, all as SLSQP did, and left the rest
# to SLSQP: evidence on that sample, not a guarantee that Newton and
# SLSQP never end in different stable rest shapes of a rod that has
# several.)
_NEWTON_MAX_ITERATIONS = 16
_NEWTON_POSE_TOLERANCE = 1e-12
_NEWTON_RESIDUAL_FRACTION = 1e-3
_NEWTON_MAX_STEP = 0.5
_ARMIJO = 1e-4


class _NewtonError(RodEquilibriumError):
    """The Newton iteration stopped short of a converged rest shape."""


def _NewtonMinimizer(
    statics: _RodStatics,
    X_WG: RigidTransform,
    tolerance: float,
    max_iterations: int | None = None,
):
    """A function q_start -> scipy.optimize.OptimizeResult minimizing the
    potential energy under the end pose constraint by Newton steps on its
    optimality (KKT) conditions; raises _NewtonError unless they converge
    from q_start, in at most max_iterations steps (None:
    _NEWTON_MAX_ITERATIONS), as Newton's do near a stable rest shape.

    Each step solves the KKT system [[H, A^T], [A, 0]] by its null space
    (A the constraint's Jacobian, `_EndPoseConstraint`, SVD): the range
    part meets the linearized end pose, the null-space part is Newton's
    on the reduced Hessian Z^T H Z. H is the analytic loaded stiffness S
    at the best-fit end reaction (`CalcRodLoadedStiffness`): on the null
    space of A (that of J_G) it is the Lagrangian's Hessian, whatever the
    orientation coordinates' curvature, so the step is Newton's and
    converges quadratically. A step must descend an l1-penalty merit
    (energy + mu |c|_1, Armijo), or do so with a second-order correction
    (against the Maratos effect). The iteration gives up, rather than
    globalizing itself, where the reduced Hessian is not positive
    definite, a step is too long or the merit does not descend: from a
    guess that far from a rest shape, a rod with several stable rest
    shapes can end in either, and SLSQP, which takes over, ends where it
    always did (Newton with eigenvalue modification and backtracking
    ended in another stable rest shape than SLSQP's in 3 of 290 sampled
    set-ups of tests/test_rod_statics_property.py).
    """
    if max_iterations is None:
        max_iterations = _NEWTON_MAX_ITERATIONS
    config = statics.config
    k_b = config.BendingStiffness()
    # Energies in k_b (rad^2), the end position in L: O(1) numbers.
    row = np.concatenate([np.full(3, 1.0 / config.length), np.ones(3)])
    c_fun, c_jac = _EndPoseConstraint(statics, X_WG)
    target = _NEWTON_RESIDUAL_FRACTION * tolerance

    def Converged(q, c):
        if np.abs(c[:3]).max() > _NEWTON_POSE_TOLERANCE or (
            2.0 * np.abs(c[3:]).max() > _NEWTON_POSE_TOLERANCE
        ):
            return False
        reaction, residual, _, _ = _Residual(statics, q, X_WG)
        ratios = np.abs(residual) / _LoadScales(statics, reaction)
        return bool(ratios.max() <= target)

    def Merit(q, mu):
        return statics.Energy(q) / k_b + mu * np.abs(row * c_fun(q)).sum()

    def Minimize(q0):
        q = np.array(q0, dtype=float)
        mu = 0.0
        for iteration in range(max_iterations + 1):
            c = c_fun(q)
            if Converged(q, c):
                return scipy.optimize.OptimizeResult(
                    x=q,
                    success=True,
                    nit=iteration,
                    message=f"Newton converged in {iteration} steps",
                )
            if iteration == max_iterations:
                break
            A = row[:, None] * c_jac(q)
            g = statics.Gradient(q) / k_b
            step, multipliers = _NewtonStep(statics, q, X_WG, g, row * c, A)
            mu = _Penalty(mu, multipliers, float(g @ step), row * c)
            q = _MeritLineSearch(
                q,
                step,
                g,
                row * c,
                mu,
                lambda x, mu=mu: Merit(x, mu),
                lambda x: row * c_fun(x),
                A,
            )
        raise _NewtonError(f"Newton did not converge in {max_iterations} steps")

    return Minimize


def _NewtonStep(statics, q, X_WG, g, c, A):
    """(joint step (n,), constraint multipliers (6,)) of one Newton step at
    q towards the grasp X_WG, in the scaled units of `_NewtonMinimizer`
    (g = energy gradient / k_b, c and A the scaled end constraint and its
    Jacobian); the Hessian is `_LoadedStiffness`'s, the stability check's."""
    S, _ = _LoadedStiffness(statics, q, X_WG)
    S = S / statics.config.BendingStiffness()
    U, sigma, Vt = np.linalg.svd(A)
    m = len(sigma)
    if not sigma[-1] > 1e-12 * sigma[0]:
        raise _NewtonError("the end constraint's Jacobian lost rank")
    Y, Z = Vt[:m].T, Vt[m:].T
    step = -Y @ ((U.T @ c) / sigma)
    reduced = Z.T @ S @ Z
    rhs = Z.T @ (g + S @ step)
    try:
        # Cholesky: a test of positive definiteness that costs 0.1 ms,
        # where LAPACK's eigendecomposition can take 90 ms on a loaded
        # 2-core machine (`rod_stiffness`).
        factor = np.linalg.cholesky(0.5 * (reduced + reduced.T))
    except np.linalg.LinAlgError:
        raise _NewtonError(
            "the energy is not convex along the end constraint here"
        ) from None
    step = step - Z @ _CholeskySolve(factor, rhs)
    if np.abs(step).max() > _NEWTON_MAX_STEP:
        raise _NewtonError(
            f"a step would turn a joint by more than {_NEWTON_MAX_STEP} rad"
        )
    # First-order multipliers of the scaled problem: g = A^T multipliers.
    multipliers = U @ ((Vt[:m] @ g) / sigma)
    return step, multipliers


def _Penalty(mu, multipliers, descent, c):
    """The merit's penalty weight: never decreased, above the multipliers'
    largest magnitude (so that the l1 merit is exact), and large enough
    that the step descends it (descent = g . step)."""
    mu = max(mu, 1.1 * np.abs(multipliers).max() + 1e-3)
    violation = np.abs(c).sum()
    if violation > 0.0 and descent > 0.0:
        mu = max(mu, 2.0 * descent / violation)
    return mu


def _CholeskySolve(factor, rhs):
    """x with L L^T x = rhs, L = factor (lower triangular); raises
    _NewtonError (and so falls back to SLSQP) if x is not finite."""
    x = scipy.linalg.solve_triangular(
        factor.T,
        scipy.linalg.solve_triangular(
            factor, rhs, lower=True, check_finite=False
        ),
        check_finite=False,
    )
    if not np.all(np.isfinite(x)):
        raise _NewtonError("a Newton step is not finite")
    return x


def _MeritLineSearch(q, step, g, c, mu, merit, constraint, A):
    """The next Newton iterate, from q along step (scaled units of
    `_NewtonMinimizer`; merit(x) = energy / k_b + mu |c(x)|_1, constraint
    the scaled c): q + step if it decreases the merit enough (Armijo, with
    an allowance for rounding near the solution), else the second-order
    correction q + step - A^+ c(q + step) if that does; else raises
    _NewtonError."""
    phi = merit(q)
    slope = float(g @ step) - mu * np.abs(c).sum()
    bound = phi + _ARMIJO * slope + 1e-12 * (1.0 + abs(phi))
    x = q + step
    if merit(x) <= bound:
        return x
    corrected = x - np.linalg.lstsq(A, constraint(x), rcond=None)[0]
    if merit(corrected) <= bound:
        return corrected
    raise _NewtonError("a Newton step did not descend the merit")


def _LowestStiffness(
    statics: _RodStatics, q: np.ndarray, X_WG: RigidTransform | None
) -> tuple[float, np.ndarray]:
    """The lowest stiffness [N m/rad] of the rod at the equilibrium q and
    its direction (unit joint-angle vector): the smallest eigenvalue of the
    energy's second variation along the end constraint (all directions for
    a free end), from the analytic loaded stiffness at the best-fit end
    reaction (`rod_stiffness`). Negative: the equilibrium is unstable."""
    return CalcConstrainedLowestStiffness(*_LoadedStiffness(statics, q, X_WG))


def _LowestStiffnessValue(
    statics: _RodStatics, q: np.ndarray, X_WG: RigidTransform | None
) -> float:
    """`_LowestStiffness`'s eigenvalue alone, to rounding: without the
    eigenvector, which costs up to 90 ms on a loaded machine
    (`rod_stiffness`) and is needed only to restart from an unstable
    equilibrium."""
    return CalcConstrainedLowestStiffnessValue(
        *_LoadedStiffness(statics, q, X_WG)
    )


def _LoadedStiffness(statics, q, X_WG):
    """(S at the best-fit end reaction, J_G or None for a free end) at q."""
    if X_WG is None:
        J_G = None
        reaction = np.zeros(6)
    else:
        _, J_G, reaction = statics.Reaction(q)
    S = CalcRodLoadedStiffness(
        statics.config, statics.Kinematics(q), reaction, statics.g_W
    )
    return S, J_G


def _CheckEndGap(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform,
    exclusion_radius: float | None,
) -> None:
    """Refuses end poses no rest shape can join: G as far from F as the rod
    is long, or G inside the exclusion sphere about F."""
    gap = float(np.linalg.norm(X_WG.translation() - X_WF.translation()))
    if gap >= config.length:
        raise RodEquilibriumError(
            f"The ends are {gap:.4g} m apart but the rod is "
            f"{config.length} m long: the grasp is out of the rod's reach. "
            "Move the grasp closer to the clamp."
        )
    if exclusion_radius is None:
        exclusion_radius = 2.0 * config.radius
        why = "the rod's diameter: the rod's two ends would overlap"
    else:
        why = "exclusion_radius"
    if gap < exclusion_radius:
        raise RodEquilibriumError(
            f"The ends are {gap:.4g} m apart: the clamp F is inside the "
            f"grasp's exclusion sphere of radius {exclusion_radius:.4g} m "
            f"({why}). Move the grasp away from the clamp."
        )


def _InitialGuess(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    q_guess: np.ndarray | None,
    n: int,
) -> np.ndarray:
    """The caller's q_guess (checked), else straight for a free end or the
    Hermite curve between the end poses."""
    if q_guess is None:
        if X_WG is None:
            q_guess = np.zeros(n)
        else:
            q_guess = RodJointPositionsForCenterline(
                config,
                _HermiteGuess(config, X_WF, X_WG),
                R_WF=X_WF.rotation(),
                R_WG=X_WG.rotation(),
            )
    q_guess = np.asarray(q_guess, dtype=float)
    if q_guess.shape != (n,):
        raise RodEquilibriumError(
            f"q_guess must have shape ({n},); got {q_guess.shape}."
        )
    return q_guess


def _EndPoseConstraint(statics: _RodStatics, X_WG: RigidTransform):
    """The equality constraint c(q) = 0 holding frame G at X_WG, and its
    Jacobian: [p_WG(q) - p_target; Gibbs vector of A = Rt^T R_WG(q)] (6,),
    Jacobian (6, n). The Gibbs vector vee(A - A^T) / (1 + tr A) =
    tan(theta / 2) k is zero only at A = I; the skew part alone,
    vee(A - A^T) / 2 = sin(theta) k, is also zero at theta = pi, and SLSQP
    did converge there (end orientation error 3.14 rad) for S-shaped
    grasps."""
    p_target = X_WG.translation()
    R_target = X_WG.rotation().matrix()

    def c(q):
        X = statics.EndPose(q)
        A = R_target.T @ X.rotation().matrix()
        gibbs = _Vee(A - A.T) / (1.0 + np.trace(A))
        return np.concatenate([X.translation() - p_target, gibbs])

    def c_jac(q):
        X = statics.EndPose(q)
        R = X.rotation().matrix()
        A = R_target.T @ R
        J = statics.EndJacobian(q)
        w = J[:3]
        # d/dt (Rt^T R) = Rt^T [w] R, one (3, 3) slice per joint angle.
        dA = np.einsum("ij,jkn,kl->iln", R_target.T, _SkewStack(w), R)
        skew = _Vee(A - A.T)
        d_skew = np.stack(
            [
                dA[2, 1] - dA[1, 2],
                dA[0, 2] - dA[2, 0],
                dA[1, 0] - dA[0, 1],
            ]
        )
        denominator = 1.0 + np.trace(A)
        d_trace = np.einsum("iin->n", dA)
        d_gibbs = (
            d_skew / denominator - np.outer(skew, d_trace) / denominator**2
        )
        return np.vstack([J[3:], d_gibbs])

    return c, c_jac


def _SkewStack(w: np.ndarray) -> np.ndarray:
    """(3, 3, n) stack of skew matrices of the columns of w (3, n)."""
    S = np.zeros((3, 3, w.shape[1]))
    S[0, 1], S[0, 2] = -w[2], w[1]
    S[1, 0], S[1, 2] = w[2], -w[0]
    S[2, 0], S[2, 1] = -w[1], w[0]
    return S


def _LoadScales(statics: _RodStatics, reaction: np.ndarray) -> np.ndarray:
    """The load scale [N m] of every rod joint, in joint order.

    At node i (arc length s_i = i L / N from F): the bending moment scale
    EI / L, plus the weight of the rod beyond the node times the length
    beyond it, mu g (L - s_i)^2 (with gravity; a bound on its moment), plus
    the end reaction's moment about the node, |torque| + |force| |p_G -
    p_Ni|. The node's three joints share it.
    """
    config = statics.config
    N, L = config.num_segments, config.length
    nodes = statics.Centerline()
    beyond = L * (1.0 - np.arange(N + 1) / N)
    weight = config.MassPerLength() * 9.81 * beyond**2
    lever = np.linalg.norm(nodes[-1] - nodes, axis=1)
    moment = np.linalg.norm(reaction[:3]) + np.linalg.norm(reaction[3:]) * lever
    bending = config.youngs_modulus * config.SecondMomentOfArea() / L
    node_scale = bending + (weight if statics.gravity else 0.0) + moment
    return np.repeat(node_scale, 3)


def _Residual(statics, q, X_WG):
    """(reaction, residual, position_error, orientation_error) at q: the
    best-fit end reaction (zero for a free end), the generalized force
    it leaves, and the end's distance and angle from X_WG."""
    if X_WG is None:
        return np.zeros(6), statics.Gradient(q), 0.0, 0.0
    grad, J, reaction = statics.Reaction(q)
    X = statics.EndPose(q)
    residual = grad - J.T @ reaction
    position_error = float(np.linalg.norm(X.translation() - X_WG.translation()))
    orientation_error = float(
        (X_WG.rotation().inverse() @ X.rotation()).ToAngleAxis().angle()
    )
    return reaction, residual, position_error, orientation_error


def _VerifyEquilibrium(statics, q, X_WG, tolerance, message, lowest, solver):
    reaction, residual, position_error, orientation_error = _Residual(
        statics, q, X_WG
    )
    X = statics.EndPose(q)
    scales = _LoadScales(statics, reaction)
    ratios = np.abs(residual) / scales
    worst = int(np.argmax(ratios))
    relative_residual = float(ratios[worst])
    if position_error > 1e-9 or orientation_error > 1e-8:
        raise RodEquilibriumError(
            "Rod equilibrium not reached: the rod's end is "
            f"{position_error:.3g} m and {orientation_error:.3g} rad from "
            f"the grasp pose (optimizer: {message}). Try a better q_guess "
            "or check that the grasp is reachable without kinking the rod."
        )
    if not relative_residual <= tolerance:
        joint = statics.JointName(worst)
        raise RodEquilibriumError(
            "Rod equilibrium not reached: the shape found is not at rest; "
            f"joint {joint} is left with an unbalanced torque of "
            f"{abs(residual[worst]):.3g} N m, {relative_residual:.2g} of the "
            f"load it carries ({scales[worst]:.3g} N m: bending, weight and "
            f"grasp reaction), above the tolerance {tolerance:.2g} "
            f"(optimizer: {message}). Try a better q_guess."
        )
    if lowest < -_UNSTABLE_STIFFNESS * statics.config.BendingStiffness():
        found = (
            "the rest shape tracked to this grasp is"
            if solver == "tracked"
            else "every rest shape found for this grasp is"
        )
        hint = (
            "Solve with SolveRodEquilibrium instead."
            if solver == "tracked"
            else "Try a q_guess near the shape you expect, or move the grasp."
        )
        raise RodEquilibriumError(
            f"Rod equilibrium not stable: {found} unstable (lowest stiffness "
            f"{lowest:.3g} N m/rad): the rod would buckle or snap out of it. "
            + hint
        )
    statics.Set(q)
    # Copies: the statics' kept values are read-only and shared.
    return RodEquilibriumSolution(
        q=np.array(q),
        centerline=np.array(statics.Centerline()),
        X_WG=RigidTransform(X),
        position_error=position_error,
        orientation_error=orientation_error,
        force_residual=float(np.max(np.abs(residual))),
        force_scale=float(scales[worst]),
        relative_residual=relative_residual,
        lowest_stiffness=lowest,
        end_wrench=np.array(reaction),
        solver=solver,
    )


def RodEquilibrium(
    config: RodConfig,
    X_WF: RigidTransform,
    X_WG: RigidTransform | None,
    *,
    gravity: bool = True,
) -> np.ndarray:
    """Rest centreline p_WN [m], shape (N+1, 3), for the given end poses.

    Shorthand for `SolveRodEquilibrium(...).centerline`; X_WG = None leaves
    the G end free (cantilever).
    """
    return SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity).centerline
