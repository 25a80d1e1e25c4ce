"""SolveRodEquilibrium's Newton iteration for a held end, against SLSQP.

Newton (the default) must reach the rest shape SLSQP reaches
(method="slsqp", the former solver) in a few steps, to far below what the
camera resolves; fall back to SLSQP, from the same guess and to the same
result, when it does not converge; and refuse what SLSQP refuses, with the
same words.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from pydrake.math import RigidTransform, RotationMatrix

from drake_shapeservo.mechanics import rod_statics
from drake_shapeservo.mechanics.rod_kinematics import (
    CalcRodEndJacobian,
    RodModelError,
)
from drake_shapeservo.mechanics.rod_statics import (
    RodEquilibriumError,
    SolveRodEquilibrium,
    _InitialGuess,
    _Minimizer,
    _NewtonMinimizer,
    _RodStatics,
)
from drake_shapeservo.mechanics.rod_stiffness import CalcRodLoadedStiffness
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.sim.station import GraspPoseAt
from tests.test_rod_statics_property import (
    _HALF_TURN_CASE,
    _PLANAR_S_CASE,
    _MakeSetup,
    _SetupParameters,
)


def _PaperBend(where: str):
    scenario = LoadScenario("paper_bend")
    q = scenario.robot.q0 if where == "q0" else scenario.target.q_taught
    return (
        scenario.rod,
        scenario.X_WF.GetDeterministicValue(),
        GraspPoseAt(scenario, np.asarray(q)),
        scenario.gravity,
    )


def _Sampled(p: dict):
    setup = _MakeSetup(p)
    return setup.config, setup.X_WF, setup.X_WG, setup.gravity


def _SoftPaperBend(where: str):
    # Issue 9's thin, soft, long rod in paper_bend's cell.
    rod, X_WF, X_WG, gravity = _PaperBend(where)
    rod = dataclasses.replace(
        rod, length=0.56, radius=0.006, youngs_modulus=5e7, num_segments=24
    )
    return rod, X_WF, X_WG, gravity


# Draws of tests/test_rod_statics_property.py (its _DrawParameters, seed 2,
# cases 10, 14, 48 and 57, rounded) that Newton solves from the Hermite
# guess: a twisted S, a long twisted U under gravity, a near-taut S, an S
# under gravity pointing up.
_TWISTED_S = {
    "length": 0.772,
    "radius": 0.0052,
    "log10_youngs_modulus": 8.2816,
    "elevation": -25.1824,
    "heading": 71.0364,
    "roll": -148.7102,
    "u": 0.461,
    "s_chord": 0.956,
    "s_side": 0.2879,
    "u_side": 0.4503,
    "u_ahead": 0.2348,
    "out_of_plane": -0.0776,
    "tilt": -24.2764,
    "twist": -19.6908,
    "gravity": False,
    "num_segments": 20,
}
_LONG_TWISTED_U = {
    **_TWISTED_S,
    "length": 0.7866,
    "radius": 0.0061,
    "log10_youngs_modulus": 8.3425,
    "elevation": 41.9803,
    "heading": -84.5185,
    "roll": -175.765,
    "u": 1.0104,
    "s_chord": 1.0847,
    "s_side": 0.1511,
    "u_side": 0.0998,
    "u_ahead": -0.0404,
    "out_of_plane": 0.0293,
    "tilt": 34.2288,
    "twist": 83.4293,
    "gravity": True,
    "num_segments": 24,
}
_TAUT_S = {
    **_TWISTED_S,
    "length": 0.765,
    "radius": 0.0115,
    "log10_youngs_modulus": 7.6393,
    "elevation": -62.0027,
    "heading": -74.603,
    "roll": -132.2358,
    "u": 0.1861,
    "s_chord": 1.0737,
    "s_side": 0.3631,
    "u_side": 0.294,
    "u_ahead": 0.0299,
    "out_of_plane": 0.0602,
    "tilt": 14.0926,
    "twist": 34.8586,
}
_RISING_S = {
    **_TWISTED_S,
    "length": 0.6213,
    "radius": 0.0044,
    "log10_youngs_modulus": 7.9916,
    "elevation": 72.052,
    "heading": 137.7955,
    "roll": -34.6845,
    "u": 0.1597,
    "s_chord": 1.0831,
    "s_side": 0.3206,
    "u_side": 0.4312,
    "u_ahead": -0.0547,
    "out_of_plane": 0.1096,
    "tilt": -21.4974,
    "twist": 59.0437,
    "gravity": True,
    "num_segments": 24,
}

_CASES = {
    "paper_bend q0": lambda: _PaperBend("q0"),
    "paper_bend target": lambda: _PaperBend("target"),
    "soft paper_bend q0": lambda: _SoftPaperBend("q0"),
    "soft paper_bend target": lambda: _SoftPaperBend("target"),
    "twisted S": lambda: _Sampled(_TWISTED_S),
    "long twisted U": lambda: _Sampled(_LONG_TWISTED_U),
    "taut S": lambda: _Sampled(_TAUT_S),
    "rising S": lambda: _Sampled(_RISING_S),
}


def _NodeDistance(a, b) -> float:
    return float(np.linalg.norm(a.centerline - b.centerline, axis=1).max())


@pytest.mark.parametrize("name", list(_CASES))
def test_newton_reaches_the_slsqp_rest_shape(name):
    config, X_WF, X_WG, gravity = _CASES[name]()
    dut = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    slsqp = SolveRodEquilibrium(
        config, X_WF, X_WG, gravity=gravity, method="slsqp"
    )
    assert dut.solver == "newton"
    assert slsqp.solver == "slsqp"
    # Newton converges far past SLSQP's floor (1e-9 to 3e-8).
    assert dut.relative_residual < 1e-9
    assert dut.position_error < 1e-11
    assert dut.orientation_error < 1e-10
    # The same rest shape, to SLSQP's own accuracy: nanometres.
    assert _NodeDistance(dut, slsqp) < 1e-8
    np.testing.assert_allclose(
        dut.end_wrench,
        slsqp.end_wrench,
        atol=1e-6 * max(1.0, np.abs(slsqp.end_wrench).max()),
    )
    assert dut.lowest_stiffness == pytest.approx(
        slsqp.lowest_stiffness, rel=1e-5
    )


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(_SetupParameters())
def test_over_sampled_setups_newton_and_slsqp_agree(p):
    # The property test's set-ups: whichever solver the default ends with,
    # the rest shape (or the refusal) is SLSQP's.
    config, X_WF, X_WG, gravity = _Sampled(p)
    results = []
    for method in ("newton", "slsqp"):
        try:
            results.append(
                SolveRodEquilibrium(
                    config, X_WF, X_WG, gravity=gravity, method=method
                )
            )
        except RodEquilibriumError as e:
            results.append(str(e))
    dut, slsqp = results
    if isinstance(slsqp, str):
        assert dut == slsqp
        return
    assert _NodeDistance(dut, slsqp) < 1e-8
    if dut.solver == "slsqp":
        np.testing.assert_array_equal(dut.q, slsqp.q)


@pytest.mark.parametrize("name", ["soft paper_bend q0", "long twisted U"])
def test_newton_takes_a_handful_of_steps_where_slsqp_takes_tens(name):
    config, X_WF, X_WG, gravity = _CASES[name]()
    statics = _RodStatics(config, X_WF, gravity)
    q0 = _InitialGuess(config, X_WF, X_WG, None, statics.num_positions)
    newton = _NewtonMinimizer(statics, X_WG, 1e-6)(q0)
    slsqp = _Minimizer(statics, X_WG)(q0)
    assert newton.success
    assert newton.nit <= 8
    assert slsqp.nit >= 2 * newton.nit


def test_newton_from_the_rest_shape_stops_at_once():
    # The model Jacobian solves again from its last rest shape.
    config, X_WF, X_WG, gravity = _CASES["paper_bend q0"]()
    rest = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    statics = _RodStatics(config, X_WF, gravity)
    again = _NewtonMinimizer(statics, X_WG, 1e-6)(rest.q)
    assert again.nit <= 1
    np.testing.assert_allclose(again.x, rest.q, atol=1e-12)


@pytest.mark.parametrize("name", ["paper_bend q0", "twisted S"])
def test_a_failed_newton_falls_back_to_slsqp_from_the_same_guess(
    name, monkeypatch
):
    config, X_WF, X_WG, gravity = _CASES[name]()
    slsqp = SolveRodEquilibrium(
        config, X_WF, X_WG, gravity=gravity, method="slsqp"
    )
    monkeypatch.setattr(rod_statics, "_NEWTON_MAX_ITERATIONS", 0)
    statics = _RodStatics(config, X_WF, gravity)
    q0 = _InitialGuess(config, X_WF, X_WG, None, statics.num_positions)
    with pytest.raises(rod_statics._NewtonError, match="did not converge"):
        _NewtonMinimizer(statics, X_WG, 1e-6)(q0)
    dut = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    assert dut.solver == "slsqp"
    # The fallback is method="slsqp" from the same guess, step for step.
    np.testing.assert_array_equal(dut.q, slsqp.q)


def test_a_step_that_does_not_descend_the_merit_falls_back(monkeypatch):
    config, X_WF, X_WG, gravity = _CASES["paper_bend q0"]()
    monkeypatch.setattr(rod_statics, "_ARMIJO", 1e6)
    statics = _RodStatics(config, X_WF, gravity)
    q0 = _InitialGuess(config, X_WF, X_WG, None, statics.num_positions)
    with pytest.raises(rod_statics._NewtonError, match="descend the merit"):
        _NewtonMinimizer(statics, X_WG, 1e-6)(q0)
    dut = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    assert dut.solver == "slsqp"


def test_newton_leaves_a_far_guess_to_slsqp():
    # The compressed planar S that symmetry keeps in its plane
    # (test_rod_statics_property): the Hermite guess is far from the rest
    # shape (non-convex there), and so is a knotted guess; SLSQP solves
    # both as it always did, and its restart leaves the unstable plane.
    config, X_WF, X_WG, gravity = _Sampled(_PLANAR_S_CASE)
    n = 3 * (config.num_segments + 1)
    for q_guess in (None, np.ones(n)):
        dut = SolveRodEquilibrium(
            config, X_WF, X_WG, gravity=gravity, q_guess=q_guess
        )
        slsqp = SolveRodEquilibrium(
            config,
            X_WF,
            X_WG,
            gravity=gravity,
            q_guess=q_guess,
            method="slsqp",
        )
        assert dut.solver == "slsqp"
        np.testing.assert_array_equal(dut.q, slsqp.q)
    assert dut.lowest_stiffness > 0.0
    out_of_plane = dut.centerline @ X_WF.rotation().matrix()[:, 1]
    assert np.abs(out_of_plane).max() > 0.05 * config.length


def test_every_unstable_rest_shape_is_refused_alike(monkeypatch):
    config, X_WF, X_WG, gravity = _Sampled(_PLANAR_S_CASE)
    monkeypatch.setattr(rod_statics, "_MAX_UNSTABLE_RESTARTS", 0)
    messages = []
    for method in ("newton", "slsqp"):
        with pytest.raises(RodEquilibriumError, match="not stable") as e:
            SolveRodEquilibrium(
                config, X_WF, X_WG, gravity=gravity, method=method
            )
        messages.append(str(e.value))
    # Newton fell back: the refusal is SLSQP's, word for word.
    assert messages[0] == messages[1]


def test_an_unreachable_tolerance_is_refused_alike():
    config, X_WF, X_WG, gravity = _CASES["twisted S"]()
    messages = []
    for method in ("newton", "slsqp"):
        with pytest.raises(
            RodEquilibriumError, match="not at rest; joint rod_node"
        ) as e:
            SolveRodEquilibrium(
                config,
                X_WF,
                X_WG,
                gravity=gravity,
                tolerance=1e-30,
                method=method,
            )
        messages.append(str(e.value))
    assert messages[0] == messages[1]


@pytest.mark.parametrize("method", ["newton", "slsqp"])
def test_physical_refusals_are_unchanged(method):
    config, X_WF, _, _ = _Sampled(_HALF_TURN_CASE)
    L = config.length
    far = RigidTransform(X_WF.rotation(), [0.0, 0.0, -1.01 * L])
    with pytest.raises(RodEquilibriumError, match="out of the rod's reach"):
        SolveRodEquilibrium(config, X_WF, far, method=method)
    near = RigidTransform(X_WF.rotation(), [0.01, 0.0, 0.0])
    with pytest.raises(RodEquilibriumError, match="exclusion sphere"):
        SolveRodEquilibrium(config, X_WF, near, method=method)


def test_an_unknown_method_is_refused():
    config, X_WF, X_WG, _ = _Sampled(_HALF_TURN_CASE)
    with pytest.raises(RodModelError, match="'newton', 'slsqp'; got 'bfgs'"):
        SolveRodEquilibrium(config, X_WF, X_WG, method="bfgs")


def test_a_free_end_is_solved_by_bfgs_either_way():
    config = RodConfig(length=0.4, radius=0.005, youngs_modulus=5e7)
    X_WF = RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2), [0, 0, 0])
    a = SolveRodEquilibrium(config, X_WF, None)
    b = SolveRodEquilibrium(config, X_WF, None, method="slsqp")
    assert a.solver == b.solver == "bfgs"
    np.testing.assert_array_equal(a.q, b.q)


def test_the_reduced_loaded_stiffness_is_symmetric_anywhere():
    # Why S serves as the Hessian away from a rest shape: on the null space
    # Z of J_G, Z^T S(w) Z is the Lagrangian's reduced Hessian, symmetric
    # for any shape and any end wrench w, although S is not.
    config, X_WF, _, _ = _Sampled({**_HALF_TURN_CASE, "gravity": True})
    statics = _RodStatics(config, X_WF, True)
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.3, 0.3, statics.num_positions)
    w = rng.normal(0.0, 5.0, 6)
    kinematics = statics.Kinematics(q)
    S = CalcRodLoadedStiffness(config, kinematics, w, statics.g_W)
    J_G = CalcRodEndJacobian(kinematics)
    Z = np.linalg.svd(J_G)[2][6:].T
    reduced = Z.T @ S @ Z
    scale = np.abs(S).max()
    assert np.abs(S - S.T).max() > 1e-3 * scale
    np.testing.assert_allclose(reduced, reduced.T, atol=1e-12 * scale)


def test_newton_is_the_default_of_the_plants_users():
    # sim.rod re-exports the solver: its users get Newton.
    from drake_shapeservo.sim.rod import SolveRodEquilibrium as Reexported

    config, X_WF, X_WG, gravity = _CASES["paper_bend q0"]()
    dut = Reexported(dataclasses.replace(config), X_WF, X_WG, gravity=gravity)
    assert dut.solver == "newton"


def test_newton_converges_quadratically(monkeypatch):
    # Each step's largest joint change is at most C times the square of
    # the one before (Newton's rate: here 2.2e-2, 2.2e-4, 7.4e-8 rad); a
    # linearly converging method's last step would be far above C s^2.
    steps = []
    line_search = rod_statics._MeritLineSearch

    def Recording(q, step, *args):
        steps.append(float(np.abs(step).max()))
        return line_search(q, step, *args)

    monkeypatch.setattr(rod_statics, "_MeritLineSearch", Recording)
    config, X_WF, X_WG, gravity = _CASES["paper_bend q0"]()
    dut = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    assert dut.solver == "newton"
    assert len(steps) >= 3
    for before, after in zip(steps[1:-1], steps[2:], strict=True):
        assert after <= 10.0 * before**2


def test_a_non_finite_newton_step_falls_back():
    # A NaN in the reduced Hessian's factor gives a NaN step: Newton gives
    # up (and SolveRodEquilibrium falls back to SLSQP) instead of raising
    # scipy's ValueError past the fallback.
    factor = np.array([[1.0, 0.0], [np.nan, 1.0]])
    with pytest.raises(rod_statics._NewtonError, match="not finite"):
        rod_statics._CholeskySolve(factor, np.ones(2))


def test_the_statics_keep_each_q_s_values_and_see_it_change_in_place():
    # SLSQP moves its x in place between calls: the kept values must follow
    # q's values, not the array, and equal a fresh computation's bits.
    config, X_WF, X_WG, gravity = _CASES["paper_bend q0"]()
    dut = _RodStatics(config, X_WF, gravity)
    q = _InitialGuess(config, X_WF, X_WG, None, dut.num_positions)

    def Values(statics, q):
        grad, J, reaction = statics.Reaction(q)
        return [
            statics.Energy(q),
            statics.Gradient(q),
            statics.EndPose(q).GetAsMatrix34(),
            statics.EndJacobian(q),
            grad,
            J,
            reaction,
        ]

    for _ in range(2):
        kept = Values(dut, q)
        fresh = Values(_RodStatics(config, X_WF, gravity), q.copy())
        for a, b in zip(kept, fresh, strict=True):
            np.testing.assert_array_equal(a, b)
        assert not dut.Gradient(q).flags.writeable
        q += 0.01  # In place: the next round must see the new q.
    # A solution owns its arrays: writable, not the statics' kept ones.
    solution = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    for array in (solution.q, solution.centerline, solution.end_wrench):
        assert array.flags.writeable
    solution.end_wrench[:] = 0.0
