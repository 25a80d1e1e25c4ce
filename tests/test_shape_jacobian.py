"""The rod's mechanics (mechanics/): the numpy statics against the plant,
and the implicit-function-theorem shape Jacobian against finite
differences of the static solve (docs/design.md 3)."""

import dataclasses
import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import (
    MultibodyPlant,
)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from welded_rod import BuildWeldedRod

from drake_shapeservo.mechanics.rod_kinematics import (
    GRAVITY_W,
    CalcCenterlinePointJacobian,
    CalcCenterlinePoints,
    CalcRodCenterOfMassMoments,
    CalcRodKinematics,
    CenterlineArcLengths,
    RodModelError,
)
from drake_shapeservo.mechanics.rod_statics import (
    TrackRodEquilibrium,
    _EndPoseConstraint,
    _RodStatics,
)
from drake_shapeservo.mechanics.shape_jacobian import (
    CalcRestShapeDerivatives,
    CalcRodLoadedStiffness,
    CalcRodShapeJacobian,
    SingularRestShapeError,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.sim.rod import (
    AddRod,
    RodEquilibriumError,
    SolveRodEquilibrium,
)
from drake_shapeservo.sim.station import GraspPoseAt

_X_WF_TILTED = RigidTransform(
    RollPitchYaw(0.3, -0.7, 1.1), np.array([0.1, -0.2, 0.3])
)


@pytest.mark.parametrize("gravity", [True, False])
def test_the_numpy_statics_are_the_plants(gravity):
    # The same rod in a MultibodyPlant (sim/rod.py's AddRod): energy,
    # gravity forces, end pose and Jacobian, nodes, to rounding.
    config = RodConfig(num_segments=7, radius=0.008)
    plant = MultibodyPlant(0.0)
    rod = AddRod(plant, config, X_PF=_X_WF_TILTED)
    if not gravity:
        plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    dut = _RodStatics(config, _X_WF_TILTED, gravity)
    index = rod._PositionIndices()
    rng = np.random.default_rng(4)
    for _ in range(3):
        q = rng.uniform(-0.8, 0.8, rod.num_joint_positions())
        rod.SetPositions(plant, context, q)
        assert dut.Energy(q) == pytest.approx(
            plant.CalcPotentialEnergy(context), rel=1e-13, abs=1e-13
        )
        tau_g = plant.CalcGravityGeneralizedForces(context)[index]
        np.testing.assert_allclose(
            dut.GravityForces(q), tau_g, rtol=0, atol=1e-14
        )
        assert dut.EndPose(q).IsNearlyEqualTo(
            rod.CalcEndPose(plant, context), 1e-14
        )
        J = plant.CalcJacobianSpatialVelocity(
            context,
            JacobianWrtVariable.kQDot,
            rod.rod_end_frame,
            np.zeros(3),
            plant.world_frame(),
            plant.world_frame(),
        )[:, index]
        np.testing.assert_allclose(dut.EndJacobian(q), J, atol=1e-14)
        np.testing.assert_allclose(
            dut.Centerline(), rod.CalcCenterline(plant, context), atol=1e-14
        )
    assert dut.JointName(3 * 4 + 1) == rod.joints[13].name()


def test_centerline_points_and_their_jacobian():
    config = RodConfig(num_segments=8)
    s = CenterlineArcLengths(config, 4)
    np.testing.assert_allclose(s, [0.125, 0.25, 0.375, 0.5])
    q = np.random.default_rng(5).uniform(-0.5, 0.5, 27)
    kinematics = CalcRodKinematics(config, _X_WF_TILTED, q)
    # On the nodes (s = 2 l, 4 l, ...) the points are the nodes; G last.
    np.testing.assert_allclose(
        CalcCenterlinePoints(config, kinematics, s),
        kinematics.p_WN[2::2],
        atol=1e-15,
    )
    # Between nodes: on the chord, at the fraction of the segment.
    mid = CalcCenterlinePoints(config, kinematics, np.array([0.3 * 0.0625]))
    expected = 0.7 * kinematics.p_WN[0] + 0.3 * kinematics.p_WN[1]
    np.testing.assert_allclose(mid[0], expected, atol=1e-15)
    s = np.array([0.01, 0.2, 0.3125, 0.49, 0.5])
    P = CalcCenterlinePointJacobian(config, kinematics, s)
    h = 1e-6

    def Points(x):
        k = CalcRodKinematics(config, _X_WF_TILTED, x)
        return CalcCenterlinePoints(config, k, s).reshape(-1)

    fd = np.column_stack(
        [(Points(q + h * e) - Points(q - h * e)) / (2 * h) for e in np.eye(27)]
    )
    np.testing.assert_allclose(P, fd, atol=1e-9)


@pytest.mark.parametrize("num_points", [0, -2, 2.5, True])
def test_a_bad_number_of_points_is_refused(num_points):
    with pytest.raises(RodModelError, match="num_points must be an integer"):
        CenterlineArcLengths(RodConfig(), num_points)


# The rest shapes checked: paper_bend's taught shape, an out-of-plane and
# twisted grasp near it, and paper_bend's start without gravity.
_CASES = ["paper_bend", "out_of_plane", "no_gravity"]


@functools.cache
def _Case(name):
    """(config, X_WF, X_WG, gravity, rest shape)."""
    scenario = LoadScenario("paper_bend")
    config = scenario.rod
    X_WF = scenario.X_WF.GetDeterministicValue()
    gravity = name != "no_gravity"
    if name == "no_gravity":
        X_WG = GraspPoseAt(scenario, np.asarray(scenario.robot.q0))
    else:
        X_WG = GraspPoseAt(scenario, np.asarray(scenario.target.q_taught))
    if name == "out_of_plane":
        # 6 cm out of the bending plane (G's y), tangent tilted and
        # rolled.
        X_WG = X_WG @ RigidTransform(
            RollPitchYaw(0.35, 0.25, 0.5), np.array([0.02, 0.06, -0.02])
        )
    solution = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    return config, X_WF, X_WG, gravity, solution


def _Moved(X_WG, V, eps):
    """X_WG moved by the twist eps V (V = [w; v] in W): R <- exp(eps [w]x)
    R, p <- p + eps v (the pose integrator's step)."""
    w = eps * np.asarray(V[:3])
    angle = np.linalg.norm(w)
    R = X_WG.rotation()
    if angle > 0.0:
        R = RotationMatrix(AngleAxis(angle, w / angle)) @ R
    return RigidTransform(R, X_WG.translation() + eps * np.asarray(V[3:]))


class _PolishedSolve:
    """The static solve re-run at a moved grasp, warm-started from the rest
    shape, then polished by Newton steps on the equilibrium equations
    (grad V = C^T mu, c = 0, with the solver's own Gibbs constraint c)
    until they hold to rounding: SLSQP leaves 1e-9 to 3e-8 of the load,
    which divided by a small step would swamp a 1e-5 comparison. The
    Newton matrix is a central-difference Hessian of the Lagrangian at the
    rest shape (independent of CalcRodLoadedStiffness)."""

    def __init__(self, config, X_WF, gravity, solution, X_WG):
        self.config, self.X_WF, self.gravity = config, X_WF, gravity
        self.solution = solution
        self.statics = _RodStatics(config, X_WF, gravity)
        c, c_jac = _EndPoseConstraint(self.statics, X_WG)
        q = solution.q
        mu, *_ = np.linalg.lstsq(
            c_jac(q).T, self.statics.Gradient(q), rcond=None
        )
        n, h = len(q), 1e-6

        def grad_L(x):
            return self.statics.Gradient(x) - c_jac(x).T @ mu

        H = np.column_stack(
            [
                (grad_L(q + h * e) - grad_L(q - h * e)) / (2 * h)
                for e in np.eye(n)
            ]
        )
        C = c_jac(q)
        self.newton = np.block([[H, -C.T], [C, np.zeros((6, 6))]])

    def At(self, X_WG):
        """(q, end wrench) at rest with the grasp at X_WG."""
        q = SolveRodEquilibrium(
            self.config,
            self.X_WF,
            X_WG,
            gravity=self.gravity,
            q_guess=self.solution.q,
        ).q
        statics = self.statics
        c, c_jac = _EndPoseConstraint(statics, X_WG)
        mu, *_ = np.linalg.lstsq(c_jac(q).T, statics.Gradient(q), rcond=None)
        n = len(q)
        for _ in range(6):
            residual = np.concatenate(
                [statics.Gradient(q) - c_jac(q).T @ mu, c(q)]
            )
            step = np.linalg.solve(self.newton, -residual)
            q, mu = q + step[:n], mu + step[n:]
        residual = statics.Gradient(q) - c_jac(q).T @ mu
        assert np.abs(residual).max() < 1e-12 * self.config.BendingStiffness()
        assert np.abs(c(q)).max() < 1e-14
        J = statics.EndJacobian(q)
        wrench, *_ = np.linalg.lstsq(J.T, statics.Gradient(q), rcond=None)
        return q, wrench


# Central-difference steps: rad for the angular columns, m for the linear
# ones. At 1e-3 the truncation error (1e-6 of the column, second order)
# was already near the tolerance for the translations; at 2e-4 it is
# below 5e-7, and the polished solves' rounding (1e-14 rad) divided by
# the step stays below 1e-10.
_EPS = 2e-4


@functools.cache
def _FiniteDifferences(name):
    """Central differences of the polished static solve for the six unit
    twists: (points (3 M, 6), q (n, 6), end wrench (6, 6))."""
    config, X_WF, X_WG, gravity, solution = _Case(name)
    solve = _PolishedSolve(config, X_WF, gravity, solution, X_WG)
    s = CenterlineArcLengths(config, 10)
    columns = []
    for V in np.eye(6):
        (q_plus, w_plus), (q_minus, w_minus) = (
            solve.At(_Moved(X_WG, V, sign * _EPS)) for sign in (1.0, -1.0)
        )
        points = [
            CalcCenterlinePoints(
                config, CalcRodKinematics(config, X_WF, x), s
            ).reshape(-1)
            for x in (q_plus, q_minus)
        ]
        columns.append(
            [
                (points[0] - points[1]) / (2 * _EPS),
                (q_plus - q_minus) / (2 * _EPS),
                (w_plus - w_minus) / (2 * _EPS),
            ]
        )
    return tuple(np.column_stack(c) for c in zip(*columns, strict=True))


def _ColumnErrors(actual, expected):
    return np.linalg.norm(actual - expected, axis=0) / np.linalg.norm(
        expected, axis=0
    )


@pytest.mark.parametrize("name", _CASES)
def test_shape_jacobian_matches_finite_differences_of_the_solve(name):
    config, X_WF, _, gravity, solution = _Case(name)
    dut = CalcRodShapeJacobian(config, X_WF, solution, gravity=gravity)
    points_fd, q_fd, wrench_fd = _FiniteDifferences(name)
    assert dut.J.shape == (30, 6)
    assert _ColumnErrors(dut.J, points_fd).max() < 1e-5
    assert _ColumnErrors(dut.dq_dV, q_fd).max() < 1e-5
    assert _ColumnErrors(dut.dwrench_dV, wrench_fd).max() < 1e-5
    np.testing.assert_allclose(
        dut.p_WP,
        CalcCenterlinePoints(
            config,
            CalcRodKinematics(config, X_WF, solution.q),
            dut.arc_lengths,
        ),
    )


@pytest.mark.parametrize("name", _CASES)
def test_loaded_stiffness_matches_finite_differences(name):
    config, X_WF, _, gravity, solution = _Case(name)
    statics = _RodStatics(config, X_WF, gravity)
    w = solution.end_wrench

    def F(q):
        return statics.Gradient(q) - statics.EndJacobian(q).T @ w

    q, h = solution.q, 1e-6
    fd = np.column_stack(
        [(F(q + h * e) - F(q - h * e)) / (2 * h) for e in np.eye(len(q))]
    )
    g_W = GRAVITY_W if gravity else np.zeros(3)
    dut = CalcRodLoadedStiffness(
        config, CalcRodKinematics(config, X_WF, q), w, g_W
    )
    np.testing.assert_allclose(dut, fd, atol=1e-7 * config.BendingStiffness())


@pytest.mark.parametrize("name", _CASES)
def test_end_wrench_balances_the_rod_and_is_the_energys_gradient(name):
    config, X_WF, X_WG, gravity, solution = _Case(name)
    statics = _RodStatics(config, X_WF, gravity)
    q = solution.q
    tau, f = solution.end_wrench[:3], solution.end_wrench[3:]
    # The clamp's side: the moment about F of the end wrench and the
    # weight, resolved on the clamp node's three joint axes, is what its
    # springs hold (force balance of the whole rod, moments about F).
    kinematics = CalcRodKinematics(config, X_WF, q)
    g_W = GRAVITY_W if gravity else np.zeros(3)
    _, r = CalcRodCenterOfMassMoments(config, kinematics)
    p_FG = kinematics.p_WN[-1] - kinematics.p_WN[0]
    moment_F = tau + np.cross(p_FG, f) + np.cross(r[0], g_W)
    spring = statics.stiffness[:3] * q[:3]
    np.testing.assert_allclose(
        kinematics.axes_W[:3] @ moment_F,
        spring,
        atol=1e-7 * np.abs(spring).max(),
    )
    # Envelope theorem: moving the grasp by the twist V changes the rest
    # energy by w . V (the grasp's work): central differences of the
    # polished solve's energy. The wrench is the polished rest shape's:
    # the solver's (from SLSQP's iterate) is within 1e-5 of it.
    solve = _PolishedSolve(config, X_WF, gravity, solution, X_WG)
    _, wrench = solve.At(X_WG)
    assert np.linalg.norm(solution.end_wrench - wrench) < 1e-5 * np.linalg.norm(
        wrench
    )
    # The rest energy's third derivative along translations is large:
    # 1e-4 m leaves up to 2.3e-5 of w . V (second order in the step), 1e-5
    # up to 2.3e-7.
    eps = 1e-5
    for V in np.eye(6):
        energies = [
            statics.Energy(solve.At(_Moved(X_WG, V, sign * eps))[0])
            for sign in (1.0, -1.0)
        ]
        dV = (energies[0] - energies[1]) / (2 * eps)
        assert dV == pytest.approx(
            wrench @ V, rel=1e-6, abs=1e-9 * np.abs(wrench).max()
        )


@settings(max_examples=6, deadline=None, derandomize=True)
@given(
    roll=st.floats(-0.6, 0.6),
    pitch=st.floats(-0.6, 0.6),
    yaw=st.floats(-0.6, 0.6),
    offset=st.tuples(*[st.floats(-0.05, 0.05)] * 3),
    gravity=st.booleans(),
)
def test_translating_the_grasp_moves_the_last_point_by_the_translation(
    roll, pitch, yaw, offset, gravity
):
    config, X_WF, X_WG, _, _ = _Case("paper_bend")
    X_WG = X_WG @ RigidTransform(RollPitchYaw(roll, pitch, yaw), offset)
    solution = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    dut = CalcRodShapeJacobian(config, X_WF, solution, gravity=gravity)
    np.testing.assert_allclose(
        dut.p_WP[-1], X_WG.translation(), rtol=0, atol=1e-9
    )
    # G is the last point: a translation of G moves it by exactly that
    # translation, a rotation about G not at all.
    np.testing.assert_allclose(dut.J[-3:, 3:], np.eye(3), rtol=0, atol=1e-9)
    np.testing.assert_allclose(dut.J[-3:, :3], 0.0, rtol=0, atol=1e-9)
    # The points nearer the clamp move less than G on a translation.
    moved = np.linalg.norm(dut.J[:, 3:].reshape(10, 3, 3), axis=(1, 2))
    assert moved[0] < moved[-1]


def _SettleInPlant(config, X_WF, X_WG, q, duration=1.5):
    """The rod's joint angles and end pose after `duration` s in the SAP
    plant (h = 2 ms, the rod's own damping) with its end welded at X_WG,
    starting at rest at q."""
    diagram, plant, rod = BuildWeldedRod(config, X_WF, X_WG)
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    rod.SetPositions(plant, context, q)
    simulator.AdvanceTo(duration)
    assert np.abs(plant.GetVelocities(context)).max() < 1e-3
    return rod.GetPositions(plant, context), rod.CalcEndPose(plant, context)


def test_the_sap_plant_settles_by_the_jacobian():
    # The dynamic plant's quasi-static response: settle at paper_bend's
    # taught grasp, step the weld by 1 mm (then by 1 mrad), settle again
    # (a step this small stays on the rest shape's branch; the damping
    # settles it), and compare the points' change with J V. SAP's weld
    # gives under the end reaction, so the end moves by a little less
    # than the weld: against the twist the end did make, J V is within
    # 0.13 % (1 mm) and 0.09 % (1 mrad) of the plant's change, the second
    # order of the step; against the weld's twist within 0.8 % and 1.4 %
    # (both measured before the grasp adapter of sim/rod.py stiffened the
    # weld 5-20x; the test's bounds hold either way).
    config, X_WF, X_WG, gravity, solution = _Case("paper_bend")
    dut = CalcRodShapeJacobian(config, X_WF, solution, gravity=gravity)
    s = dut.arc_lengths
    q_0, X_0 = _SettleInPlant(config, X_WF, X_WG, solution.q)

    def Points(q):
        kinematics = CalcRodKinematics(config, X_WF, q)
        return CalcCenterlinePoints(config, kinematics, s).reshape(-1)

    eps = 1e-3
    for V in ([0.0, 0.0, 0.0, 0.6, 0.0, 0.8], [0.6, -0.8, 0.0, 0.0, 0.0, 0.0]):
        V = np.array(V)
        q_1, X_1 = _SettleInPlant(config, X_WF, _Moved(X_WG, V, eps), q_0)
        turn = (X_1.rotation() @ X_0.rotation().inverse()).ToAngleAxis()
        V_made = np.concatenate(
            [turn.angle() * turn.axis(), X_1.translation() - X_0.translation()]
        )
        change = Points(q_1) - Points(q_0)
        assert np.linalg.norm(change - dut.J @ V_made) < 3e-3 * np.linalg.norm(
            change
        )
        assert np.linalg.norm(
            change - dut.J @ (eps * V)
        ) < 5e-2 * np.linalg.norm(change)


def test_a_straight_rod_at_full_stretch_is_singular():
    # G at the rod's full length along the tangent cannot move along it.
    config = RodConfig(num_segments=6)
    n = 3 * (config.num_segments + 1)
    with pytest.raises(SingularRestShapeError, match="singular"):
        CalcRestShapeDerivatives(
            config, RigidTransform(), np.zeros(n), np.zeros(6), gravity=False
        )


@pytest.mark.parametrize("name", _CASES)
def test_tracking_follows_the_rest_shape(name):
    # Three grasp steps of 6 mm and 0.04 rad: each tracked rest shape (the
    # solver's Newton steps from the previous rest shape) is the one SLSQP,
    # an independent method, finds from there, with its lowest stiffness
    # and end wrench.
    config, X_WF, X_WG, gravity, solution = _Case(name)
    V = np.array([0.3, -0.2, 0.5, 0.4, -0.3, 0.2]) / 0.25
    for _ in range(3):
        X_WG = _Moved(X_WG, V, 0.01)
        reference = SolveRodEquilibrium(
            config,
            X_WF,
            X_WG,
            gravity=gravity,
            q_guess=solution.q,
            method="slsqp",
        )
        assert reference.solver == "slsqp"
        solution = TrackRodEquilibrium(
            config, X_WF, solution, X_WG, gravity=gravity
        )
        np.testing.assert_allclose(solution.q, reference.q, rtol=0, atol=1e-7)
        assert solution.relative_residual < 1e-9
        assert solution.position_error < 1e-12
        assert solution.lowest_stiffness == pytest.approx(
            reference.lowest_stiffness, abs=1e-6 * config.BendingStiffness()
        )
        np.testing.assert_allclose(
            solution.end_wrench,
            reference.end_wrench,
            rtol=0,
            atol=1e-5 * np.abs(reference.end_wrench).max(),
        )


def test_tracking_too_far_or_out_of_reach_is_refused():
    config, X_WF, X_WG, gravity, solution = _Case("paper_bend")
    far = _Moved(X_WG, np.array([0.0, 0.0, 0.0, 0.6, 0.0, 0.8]), 0.05)
    with pytest.raises(
        RodEquilibriumError, match="did not reach the new grasp.*SolveRod"
    ):
        TrackRodEquilibrium(config, X_WF, solution, far, max_iterations=1)
    out = RigidTransform(
        X_WG.rotation(), X_WF.translation() + [config.length, 0.0, 0.0]
    )
    with pytest.raises(RodEquilibriumError, match="out of the rod's reach"):
        TrackRodEquilibrium(config, X_WF, solution, out)
    other_rod = dataclasses.replace(
        solution, q=np.zeros(3 * (config.num_segments + 2))
    )
    with pytest.raises(RodEquilibriumError, match="track a solution of this"):
        TrackRodEquilibrium(config, X_WF, other_rod, X_WG)


def test_tracking_s_old_import_still_works_with_a_deprecation_warning():
    # TrackRodEquilibrium moved to rod_statics; the old name is the same
    # function, and says where it went.
    from drake_shapeservo.mechanics import shape_jacobian

    with pytest.deprecated_call(match="moved to .*rod_statics"):
        from drake_shapeservo.mechanics.shape_jacobian import (
            TrackRodEquilibrium as Old,
        )
    assert Old is TrackRodEquilibrium
    with pytest.raises(AttributeError, match="no attribute 'Nonexistent'"):
        shape_jacobian.Nonexistent  # noqa: B018


def test_tracking_from_a_broken_rest_shape_is_refused_as_such():
    # Whatever stops the Newton steps (here their linear algebra, on a
    # non-finite start) is a RodEquilibriumError, the one error the model
    # Jacobian answers with a full solve (control/centreline).
    config, X_WF, X_WG, gravity, solution = _Case("paper_bend")
    broken = dataclasses.replace(solution, q=np.full_like(solution.q, np.nan))
    with pytest.raises(RodEquilibriumError, match="not tracked"):
        TrackRodEquilibrium(config, X_WF, broken, X_WG, gravity=gravity)
