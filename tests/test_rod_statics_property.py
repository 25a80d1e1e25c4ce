"""Property test of the rod statics over rods and grasps a user would set up.

Every sampled set-up (rod, clamp, grasp) must either have a rest shape that
`SolveRodEquilibrium` finds and the dynamic (SAP) plant then holds, or be
refused for a physical reason that the geometry confirms: the grasp as far
from the clamp as the rod is long, or the clamp inside the grasp's
exclusion sphere. A refusal of a solve that converged is a failure.

Run as a script to count the outcomes over many sampled set-ups:

    python tests/test_rod_statics_property.py [NUM_CASES [SEED [NUM_HELD]]]

(defaults 100, 0, 0) prints one line per case and the counts by outcome
and refusal reason, how many accepted rest shapes the former acceptance
rule (a residual below 1e-7 of the largest spring torque) would have
refused, and, for the first NUM_HELD rest shapes, whether the plant held
them (and the drift and the weld's give).
"""

import collections
import dataclasses
import math
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.mechanics.rod_statics import (
    _EndPoseConstraint,
    _InitialGuess,
    _LoadScales,
    _LowestStiffness,
    _Minimizer,
    _RodStatics,
    _VerifyEquilibrium,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.sim.rod import (
    DEFAULT_EQUILIBRIUM_TOLERANCE,
    AddRod,
    AddRodGraspWeld,
    RodEquilibriumError,
    RodJointStiffnesses,
    SolveRodEquilibrium,
)
from drake_shapeservo.sim.station import GraspPoseAt

# The sampled set-ups: uniform in each range (E log-uniform). The grasp
# interpolates, by u in [0, 1], between a taut S (u = 0: G ahead of F at
# s_chord L, offset sideways by s_side L, tangent parallel to F's) and a
# deep U (u = 1: G beside F at u_side L, and u_ahead u_side L ahead of it,
# tangent reversed), in the bending plane (F's x-z plane); then it is moved
# out of that plane by out_of_plane L, its tangent tilted out of the plane
# by tilt and the grasp twisted about its tangent by twist. u is drawn from
# [-0.15, 1.15] and clipped, so that the pure S and the pure U come up
# often. F's tangent points anywhere from straight down to straight up
# (elevation), in any heading, with the bending plane rolled about it.
# s_chord reaches past 1 and u_side down to 0, so that both physical
# refusals can occur (the grasp beyond the rod's length: about 5% of the
# draws; inside the exclusion sphere: rare, hence an explicit example).
_RANGES = {
    "length": (0.3, 0.8),  # m
    "radius": (0.003, 0.012),  # m
    "log10_youngs_modulus": (7.0, 9.0),  # log10 Pa
    "elevation": (-90.0, 90.0),  # deg
    "heading": (-180.0, 180.0),  # deg
    "roll": (-180.0, 180.0),  # deg
    "u": (-0.15, 1.15),
    "s_chord": (0.75, 1.1),
    "s_side": (0.1, 0.4),
    "u_side": (0.0, 0.65),
    "u_ahead": (-0.3, 0.3),
    "out_of_plane": (-0.15, 0.15),
    "tilt": (-35.0, 35.0),  # deg
    "twist": (-90.0, 90.0),  # deg
}
_SEGMENTS = (12, 16, 20, 24)

# The dynamic check: the plant's time step and the rod's damping time
# constant (RodConfig's default rod has 4.8 ms; the default joint_damping
# itself would be refused for the stiffest rods at this time step).
_TIME_STEP = 0.002
_DAMPING_TIME_CONSTANT = 4.8e-3
_HOLD_DURATION = 2.0  # s
_SETTLE = 1.0  # s: the rod has followed the weld's give by then
_MAX_DRIFT = 1e-3  # m


@dataclasses.dataclass(frozen=True)
class _Setup:
    config: RodConfig
    X_WF: RigidTransform
    X_WG: RigidTransform
    gravity: bool

    def Gap(self) -> float:
        return float(
            np.linalg.norm(self.X_WG.translation() - self.X_WF.translation())
        )


def _MakeSetup(p: dict) -> _Setup:
    """The rod, clamp and grasp for one set of sampled parameters p."""
    L = p["length"]
    config = RodConfig(
        length=L,
        radius=p["radius"],
        youngs_modulus=10.0 ** p["log10_youngs_modulus"],
        num_segments=p["num_segments"],
    )
    deg = math.radians
    # F's z axis: Ry(90 deg + elevation) turns W's z to pitch down...up.
    R_WF = (
        RotationMatrix.MakeZRotation(deg(p["heading"]))
        @ RotationMatrix.MakeYRotation(deg(90.0 + p["elevation"]))
        @ RotationMatrix.MakeZRotation(deg(p["roll"]))
    )
    u = min(max(p["u"], 0.0), 1.0)
    p_S = np.array(
        [
            p["s_side"],
            0.0,
            math.sqrt(max(p["s_chord"] ** 2 - p["s_side"] ** 2, 0.0)),
        ]
    )
    p_U = p["u_side"] * np.array([1.0, 0.0, p["u_ahead"]])
    p_FG = (1.0 - u) * p_S + u * p_U
    p_FG[1] = p["out_of_plane"]
    # Untwisted in-plane grasp: bending axis F's y, tangent turned by u pi.
    t = np.array([math.sin(math.pi * u), 0.0, math.cos(math.pi * u)])
    y = np.array([0.0, 1.0, 0.0])
    R_FG = (
        RotationMatrix(np.column_stack([np.cross(y, t), y, t]))
        @ RotationMatrix.MakeXRotation(deg(p["tilt"]))
        @ RotationMatrix.MakeZRotation(deg(p["twist"]))
    )
    X_WF = RigidTransform(R_WF, np.zeros(3))
    return _Setup(
        config=config,
        X_WF=X_WF,
        X_WG=X_WF @ RigidTransform(R_FG, L * p_FG),
        gravity=p["gravity"],
    )


def _SetupParameters() -> st.SearchStrategy:
    return st.fixed_dictionaries(
        {
            **{
                k: st.floats(lo, hi, allow_nan=False)
                for k, (lo, hi) in _RANGES.items()
            },
            "gravity": st.booleans(),
            "num_segments": st.sampled_from(_SEGMENTS),
        }
    )


def _DrawParameters(rng: np.random.Generator) -> dict:
    p = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in _RANGES.items()}
    p["gravity"] = bool(rng.integers(2))
    p["num_segments"] = int(rng.choice(_SEGMENTS))
    return p


# Refusal reasons and the words of SolveRodEquilibrium's message for each.
_PHYSICAL_REFUSALS = {
    "out of reach": "out of the rod's reach",
    "exclusion sphere": "inside the grasp's exclusion sphere",
}


def _Solve(setup: _Setup):
    """("rest", solution) or ("out of reach" | "exclusion sphere", message).

    Any other RodEquilibriumError propagates: that is the failure the
    property is about.
    """
    try:
        solution = SolveRodEquilibrium(
            setup.config, setup.X_WF, setup.X_WG, gravity=setup.gravity
        )
    except RodEquilibriumError as e:
        for reason, words in _PHYSICAL_REFUSALS.items():
            if words in str(e):
                return reason, str(e)
        raise
    return "rest", solution


def _CheckOutcome(setup: _Setup, outcome: str, result) -> None:
    """The outcome agrees with the geometry, and a rest shape is verified."""
    gap, L = setup.Gap(), setup.config.length
    if outcome == "out of reach":
        assert gap >= L
    elif outcome == "exclusion sphere":
        assert gap < 2.0 * setup.config.radius
    else:
        assert 2.0 * setup.config.radius <= gap < L
        assert result.relative_residual <= DEFAULT_EQUILIBRIUM_TOLERANCE
        assert result.position_error < 1e-9
        assert result.orientation_error < 1e-8
        np.testing.assert_allclose(
            result.centerline[-1], setup.X_WG.translation(), atol=1e-9
        )


# An S-shaped, twisted grasp (case 38 of `python
# tests/test_rod_statics_property.py 100 0` before the fix) on which SLSQP
# converged to the grasp turned by a half turn (orientation error 3.14 rad)
# while the orientation constraint was the skew part of R_WG*^T R_WG.
_HALF_TURN_CASE = {
    "length": 0.4873,
    "radius": 0.0073,
    "log10_youngs_modulus": 7.4331,
    "num_segments": 16,
    "gravity": False,
    "elevation": -49.8975,
    "heading": -78.5419,
    "roll": 153.6736,
    "u": 0.4172,
    "s_chord": 0.8542,
    "s_side": 0.2834,
    "u_side": 0.4485,
    "u_ahead": 0.0716,
    "out_of_plane": -0.1661,
    "tilt": 5.7332,
    "twist": 42.4662,
}


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(_SetupParameters())
@example(p={**_HALF_TURN_CASE, "u": 1.0, "u_side": 0.01, "out_of_plane": 0})
@example(p={**_HALF_TURN_CASE, "u": 0.0, "s_chord": 1.05})
def test_every_setup_rests_or_is_refused_for_a_physical_reason(p):
    setup = _MakeSetup(p)
    outcome, result = _Solve(setup)
    _CheckOutcome(setup, outcome, result)
    if outcome == "rest" and result.solver == "newton":
        _CheckSlsqpAgrees(setup, result)


def _CheckSlsqpAgrees(setup: _Setup, newton) -> None:
    """SLSQP from the same guess ends in Newton's rest shape: Newton gives
    up rather than find another of a rod's stable rest shapes (docs/
    design.md 3, The solver)."""
    slsqp = SolveRodEquilibrium(
        setup.config,
        setup.X_WF,
        setup.X_WG,
        gravity=setup.gravity,
        method="slsqp",
    )
    distance = np.linalg.norm(newton.centerline - slsqp.centerline, axis=1)
    assert distance.max() < 1e-6 * setup.config.length


def test_newton_solves_a_share_of_the_sampled_setups():
    # The property test above passes whichever method solves; this checks
    # that Newton is what solves some of the same kind of set-ups (a
    # broken Newton that always fell back to SLSQP would pass it), and
    # that those rest shapes are SLSQP's. 12 seeded draws: 10 rest, 4 of
    # them by Newton steps at 5d804ff.
    solvers = []
    rng = np.random.default_rng(0)
    for _ in range(12):
        setup = _MakeSetup(_DrawParameters(rng))
        outcome, result = _Solve(setup)
        _CheckOutcome(setup, outcome, result)
        if outcome == "rest":
            solvers.append(result.solver)
            if result.solver == "newton":
                _CheckSlsqpAgrees(setup, result)
    assert solvers.count("newton") >= 2, solvers


# A planar S without gravity: the chord is 0.75 L with parallel tangents,
# so the rod is compressed and buckles out of its plane. The planar guess
# and the problem's mirror symmetry keep SLSQP in the plane, on an unstable
# equilibrium (found by hypothesis: the plant let it go by 17 cm).
_PLANAR_S_CASE = {
    **_HALF_TURN_CASE,
    "length": 0.5,
    "radius": 0.0078125,
    "log10_youngs_modulus": 7.0,
    "num_segments": 12,
    "elevation": 0.0,
    "heading": 0.0,
    "roll": 0.0,
    "u": 0.0,
    "s_chord": 0.75,
    "s_side": 0.25,
    "out_of_plane": 0.0,
    "tilt": 0.0,
    "twist": 0.0,
}


def _HoldInPlant(setup: _Setup, q: np.ndarray) -> dict:
    """Simulates the SAP plant (grasp welded to the world) from the rest
    shape q for _HOLD_DURATION.

    Returns:
        drift: the largest node displacement from q's centreline [m];
        creep: the largest node displacement after _SETTLE [m], once the
            rod has followed the weld's give;
        weld_give: the largest distance of the rod end from the grasp [m];
        centerline, X_WG: the rod's nodes and end pose at the end;
        max_speed: the largest joint rate at the end [rad/s].
    """
    config = dataclasses.replace(
        setup.config,
        joint_damping=_DAMPING_TIME_CONSTANT * setup.config.BendingStiffness(),
    )
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=_TIME_STEP, discrete_contact_approximation="sap"
        ),
        builder,
    )
    rod = AddRod(plant, config, X_PF=setup.X_WF)
    grasp = plant.AddFrame(
        FixedOffsetFrame("grasp", plant.world_frame(), setup.X_WG)
    )
    AddRodGraspWeld(plant, rod, grasp)
    if not setup.gravity:
        plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    simulator = Simulator(builder.Build())
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    rod.SetPositions(plant, context, q)
    start = rod.CalcCenterline(plant, context)
    simulator.AdvanceTo(_SETTLE)
    settled = rod.CalcCenterline(plant, context)
    drift = np.linalg.norm(settled - start, axis=1).max()
    give = np.linalg.norm(settled[-1] - setup.X_WG.translation())
    creep = 0.0
    for t in np.linspace(_SETTLE, _HOLD_DURATION, 20)[1:]:
        simulator.AdvanceTo(t)
        nodes = rod.CalcCenterline(plant, context)
        drift = max(drift, np.linalg.norm(nodes - start, axis=1).max())
        creep = max(creep, np.linalg.norm(nodes - settled, axis=1).max())
        give = max(give, np.linalg.norm(nodes[-1] - setup.X_WG.translation()))
    return {
        "drift": float(drift),
        "creep": float(creep),
        "weld_give": float(give),
        "centerline": nodes,
        "X_WG": rod.CalcEndPose(plant, context),
        "max_speed": float(np.abs(plant.GetVelocities(context)).max()),
    }


def _CheckHeld(setup: _Setup, solution) -> dict:
    """Asserts that the plant holds the rest shape; returns _HoldInPlant's
    numbers and off_rest [m], the largest distance of the plant's nodes
    from the rest shape for the end pose its weld holds."""
    held = _HoldInPlant(setup, solution.q)
    # SAP's weld is a regularised constraint: within the first 10 ms it
    # gives under the end reaction (0.24 to 6.1 mm over 40 sampled rest
    # shapes at h = 2 ms, measured before the grasp adapter of sim/rod.py
    # cut the give 5-20x: the rod end's mobility sets the regularisation,
    # not the statics), and the rod follows its end, more and more slowly
    # where it is soft (a near-taut planar S: 0.64 mm at G, 2.8 mm along
    # the rod, settling over ~1 s). So the rest shape is held if, once the
    # rod has followed that give, it moves by less than 1 mm, comes to
    # rest, and is the rest shape for the end pose the weld holds.
    assert held["creep"] < _MAX_DRIFT
    assert held["max_speed"] < 1e-3
    at_held_end = SolveRodEquilibrium(
        setup.config,
        setup.X_WF,
        held["X_WG"],
        gravity=setup.gravity,
        q_guess=solution.q,
    )
    held["off_rest"] = float(
        np.linalg.norm(
            held["centerline"] - at_held_end.centerline, axis=1
        ).max()
    )
    assert held["off_rest"] < _MAX_DRIFT / 10
    return held


@settings(
    max_examples=3,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(_SetupParameters())
# Found by hypothesis: a near-taut planar S, soft (lowest stiffness
# 0.06 k_b), where the weld's give moves the rod by 2.8 mm.
@example(
    p={
        **_PLANAR_S_CASE,
        "length": 0.5792,
        "radius": 0.007318,
        "s_chord": 0.9524,
        "s_side": 0.35,
    }
)
def test_the_plant_holds_every_rest_shape(p):
    setup = _MakeSetup(p)
    outcome, solution = _Solve(setup)
    _CheckOutcome(setup, outcome, solution)
    if outcome != "rest":
        return
    _CheckHeld(setup, solution)


def test_issue_thin_soft_long_rod_has_a_rest_shape():
    # The rod of issue 9, refused at build time by the former acceptance
    # rule ("static residual 8.7e-08 N m (scale 0.474 N m)").
    scenario = LoadScenario("paper_bend")
    config = dataclasses.replace(
        scenario.rod,
        length=0.56,
        radius=0.006,
        youngs_modulus=5e7,
        num_segments=24,
    )
    for q in (scenario.robot.q0, scenario.target.q_taught):
        dut = SolveRodEquilibrium(
            config,
            scenario.X_WF.GetDeterministicValue(),
            GraspPoseAt(scenario, np.asarray(q)),
        )
        assert dut.relative_residual < DEFAULT_EQUILIBRIUM_TOLERANCE / 10


def test_orientation_constraint_vanishes_only_at_the_grasp():
    setup = _MakeSetup(_HALF_TURN_CASE)
    statics = _RodStatics(setup.config, setup.X_WF, setup.gravity)
    n = 3 * (setup.config.num_segments + 1)
    q = np.random.default_rng(3).uniform(-0.2, 0.2, n)
    X_WE = statics.EndPose(q)

    def Gibbs(turn):
        # Target turned by `turn` about the end's x axis.
        c, _ = _EndPoseConstraint(
            statics, X_WE @ RigidTransform(RotationMatrix.MakeXRotation(turn))
        )
        return c(q)[3:]

    for turn in (0.0, 0.4, 1.0, 2.5):
        np.testing.assert_allclose(
            Gibbs(turn), [-math.tan(turn / 2), 0.0, 0.0], atol=1e-12
        )
    # Nearly a half turn off: the skew part (sin 3.14 = 1.6e-3) was almost
    # a root; the Gibbs vector is large.
    assert np.linalg.norm(Gibbs(math.pi - 1e-3)) > 1e3
    # The Jacobian against central differences.
    c, c_jac = _EndPoseConstraint(
        statics, X_WE @ RigidTransform(RotationMatrix.MakeYRotation(0.7))
    )
    h = 1e-6
    fd = np.column_stack(
        [(c(q + h * e) - c(q - h * e)) / (2 * h) for e in np.eye(n)]
    )
    np.testing.assert_allclose(c_jac(q), fd, atol=1e-7)


def test_twisted_s_grasp_reaches_the_grasp_orientation():
    setup = _MakeSetup(_HALF_TURN_CASE)
    outcome, dut = _Solve(setup)
    assert outcome == "rest"
    assert dut.orientation_error < 1e-8


def _Unconverged(setup: _Setup, solution, size: float) -> np.ndarray:
    """A shape off the rest shape by `size` rad along the end constraint's
    null space, projected back onto the constraint (Gauss-Newton)."""
    statics = _RodStatics(setup.config, setup.X_WF, setup.gravity)
    c, c_jac = _EndPoseConstraint(statics, setup.X_WG)
    J = c_jac(solution.q)
    null = np.linalg.svd(J)[2][J.shape[0] :]
    rng = np.random.default_rng(0)
    q = solution.q + size * null.T @ rng.standard_normal(len(null))
    for _ in range(20):
        q = q - np.linalg.lstsq(c_jac(q), c(q), rcond=None)[0]
    return statics, q


@pytest.mark.parametrize("gravity", [False, True])
def test_a_shape_off_the_rest_shape_is_refused_naming_the_joint(gravity):
    setup = dataclasses.replace(_MakeSetup(_HALF_TURN_CASE), gravity=gravity)
    _, solution = _Solve(setup)
    # Converged: the solution passes its own verification again.
    statics, q = _Unconverged(setup, solution, 0.0)
    _VerifyEquilibrium(statics, q, setup.X_WG, 1e-6, "converged", 1.0, "newton")
    # 1e-4 rad off, on the constraint: the residual is ~1e-4 of the loads.
    statics, q = _Unconverged(setup, solution, 1e-4)
    with pytest.raises(
        RodEquilibriumError,
        match=r"not at rest; joint rod_node\d+_[zxy] is left with an "
        r"unbalanced torque of .* N m, .* of the load it carries",
    ):
        _VerifyEquilibrium(
            statics, q, setup.X_WG, 1e-6, "stopped early", 1.0, "newton"
        )


def test_load_scales_add_bending_weight_and_reaction():
    setup = _MakeSetup(_HALF_TURN_CASE)
    for gravity in (False, True):
        setup = dataclasses.replace(setup, gravity=gravity)
        _, dut = _Solve(setup)
        config = setup.config
        EI = config.youngs_modulus * config.SecondMomentOfArea()
        # The last node: no rod beyond it, no lever for the force.
        torque = np.linalg.norm(dut.end_wrench[:3])
        statics = _RodStatics(config, setup.X_WF, gravity)
        statics.Set(dut.q)
        scales = _LoadScales(statics, dut.end_wrench)
        assert scales[-1] == pytest.approx(EI / config.length + torque)
        # The clamp node: all of the rod's weight times its length, and
        # the force's lever is the whole chord F -> G.
        weight = config.MassPerLength() * 9.81 * config.length**2
        expected = (
            EI / config.length
            + (weight if gravity else 0.0)
            + torque
            + np.linalg.norm(dut.end_wrench[3:]) * setup.Gap()
        )
        assert scales[0] == pytest.approx(expected)


def test_physical_refusals_say_which():
    setup = _MakeSetup(_HALF_TURN_CASE)
    L = setup.config.length
    far = RigidTransform(setup.X_WF.rotation(), [0.0, 0.0, -1.01 * L])
    with pytest.raises(RodEquilibriumError, match="out of the rod's reach"):
        SolveRodEquilibrium(setup.config, setup.X_WF, far)
    near = RigidTransform(setup.X_WF.rotation(), [0.01, 0.0, 0.0])
    with pytest.raises(
        RodEquilibriumError,
        match=r"clamp F is inside the grasp's exclusion sphere of radius "
        r"0\.0146 m \(the rod's diameter",
    ):
        SolveRodEquilibrium(setup.config, setup.X_WF, near)
    with pytest.raises(RodEquilibriumError, match="radius 0.05 m"):
        SolveRodEquilibrium(
            setup.config,
            setup.X_WF,
            RigidTransform([0.04, 0.0, 0.0]),
            exclusion_radius=0.05,
        )


def _EnergyAlong(statics, X_WG, q, direction, step):
    """Potential energy [J] at q + step direction, projected back onto the
    end constraint (Gauss-Newton, minimum-norm corrections)."""
    c, c_jac = _EndPoseConstraint(statics, X_WG)
    x = q + step * direction
    for _ in range(20):
        x = x - np.linalg.lstsq(c_jac(x), c(x), rcond=None)[0]
    assert np.abs(c(x)).max() < 1e-12
    return statics.Energy(x)


def test_an_unstable_equilibrium_is_left_for_a_stable_rest_shape():
    setup = _MakeSetup(_PLANAR_S_CASE)
    config, X_WG = setup.config, setup.X_WG
    statics = _RodStatics(config, setup.X_WF, setup.gravity)
    n = 3 * (config.num_segments + 1)
    q0 = _InitialGuess(config, setup.X_WF, X_WG, None, n)
    planar = _Minimizer(statics, X_WG)(q0).x
    lowest, direction = _LowestStiffness(statics, planar, X_WG)
    assert lowest < -0.1 * config.BendingStiffness()
    # Independently, from energies: along the softest direction the energy
    # falls, second order, as lowest / 2 step^2.
    V0 = statics.Energy(planar)
    for step in (1e-3, 2e-3):
        dV = _EnergyAlong(statics, X_WG, planar, direction, step) - V0
        assert dV == pytest.approx(0.5 * lowest * step**2, rel=0.05)
    # The solve leaves it for a stable, out-of-plane rest shape.
    dut = SolveRodEquilibrium(config, setup.X_WF, X_WG, gravity=False)
    assert dut.lowest_stiffness > 0.0
    assert dut.relative_residual < DEFAULT_EQUILIBRIUM_TOLERANCE
    out_of_plane = dut.centerline @ setup.X_WF.rotation().matrix()[:, 1]
    assert np.abs(out_of_plane).max() > 0.05 * config.length
    # Every feasible direction raises the energy there, at least as fast
    # as the lowest stiffness says.
    rng = np.random.default_rng(1)
    V0 = statics.Energy(dut.q)
    for _ in range(5):
        direction = rng.standard_normal(n)
        direction /= np.linalg.norm(direction)
        dV = _EnergyAlong(statics, X_WG, dut.q, direction, 1e-3) - V0
        assert dV > 0.5 * dut.lowest_stiffness * 1e-6 * 0.9


def _FormerRuleRefuses(setup: _Setup, solution) -> bool:
    """Whether the acceptance rule before issue 9 (residual below 1e-7 of
    max(|K q|, |K q - tau_g|)) would have refused this rest shape."""
    statics = _RodStatics(setup.config, setup.X_WF, setup.gravity)
    grad = statics.Gradient(solution.q)
    k_q = RodJointStiffnesses(setup.config) * solution.q
    scale = max(np.abs(k_q).max(), np.abs(grad).max(), 1e-12)
    return bool(solution.force_residual > 1e-7 * scale)


def _Main(num_cases: int, seed: int, num_held: int) -> None:
    rng = np.random.default_rng(seed)
    counts = collections.Counter()
    for k in range(num_cases):
        p = _DrawParameters(rng)
        setup = _MakeSetup(p)
        start = time.perf_counter()
        try:
            outcome, result = _Solve(setup)
            _CheckOutcome(setup, outcome, result)
        except (RodEquilibriumError, AssertionError) as e:
            outcome, result = "FAILED", str(e)
        counts[outcome] += 1
        line = f"{k:4d} {outcome:16s} gap/L {setup.Gap() / p['length']:.3f}"
        if outcome == "rest":
            former = _FormerRuleRefuses(setup, result)
            counts["rest, refused by the former rule"] += former
            line += f" relative residual {result.relative_residual:.1e}"
            line += f" |f_G| {np.linalg.norm(result.end_wrench[3:]):.3g} N"
            line += " (former rule: refused)" if former else ""
            if counts["held"] + counts["not held"] < num_held:
                try:
                    held = _CheckHeld(setup, result)
                    counts["held"] += 1
                    line += (
                        f" held: drift {1e3 * held['drift']:.3f} mm (weld "
                        f"give {1e3 * held['weld_give']:.3f} mm), creep "
                        f"{1e3 * held['creep']:.3f} mm, off the rest shape "
                        f"{1e6 * held['off_rest']:.1f} um"
                    )
                except AssertionError as e:
                    counts["not held"] += 1
                    line += f" NOT HELD: {e}"
        else:
            line += f" {str(result)[:100]}"
        print(f"{line} {time.perf_counter() - start:.2f} s", flush=True)
    print(f"{num_cases} cases (seed {seed}):", dict(counts))


if __name__ == "__main__":
    _ARGS = [int(a) for a in sys.argv[1:]]
    _Main(*(_ARGS + [100, 0, 0][len(_ARGS) :]))
