"""Tests for the discretized Drake rod, validated against the elastica."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    DiscreteContactApproximation,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import FixedOffsetFrame, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.mechanics.rod_kinematics import _DecomposeZXY
from drake_shapeservo.mechanics.rod_statics import _RodStatics
from drake_shapeservo.scenario.rod import RodConfig, RodConfigError
from drake_shapeservo.sim.elastica import SolvePlanarElastica
from drake_shapeservo.sim.rod import (
    AddRod,
    AddRodGraspWeld,
    RodEquilibrium,
    RodEquilibriumError,
    RodJointDampings,
    RodJointPositionsForCenterline,
    RodJointStiffnesses,
    RodModelError,
    SolveRodEquilibrium,
)


def _PlanarPose(x, z, theta):
    """Pose in the vertical x-z plane of W: tangent (cos, 0, sin) theta,
    bending axis along W's y."""
    t = np.array([np.cos(theta), 0.0, np.sin(theta)])
    y = np.array([0.0, 1.0, 0.0])
    R = RotationMatrix(np.column_stack([np.cross(y, t), y, t]))
    return RigidTransform(R, [x, 0.0, z])


def _FinalizedRod(config, X_WF=None, time_step=0.0):
    plant = MultibodyPlant(time_step)
    rod = AddRod(plant, config, X_PF=X_WF or RigidTransform())
    plant.Finalize()
    return plant, rod, plant.CreateDefaultContext()


def test_stiffness_and_damping_follow_the_formulas():
    config = RodConfig(
        length=0.4,
        radius=0.005,
        youngs_modulus=2e8,
        poisson_ratio=0.4,
        num_segments=8,
        joint_damping=0.02,
    )
    l_seg = 0.05
    I_area = np.pi * 0.005**4 / 4
    J = np.pi * 0.005**4 / 2
    G = 2e8 / (2 * 1.4)
    k_b, k_t = 2e8 * I_area / l_seg, G * J / l_seg
    assert config.BendingStiffness() == pytest.approx(k_b, rel=1e-14)
    assert config.TwistStiffness() == pytest.approx(k_t, rel=1e-14)
    dut = RodJointStiffnesses(config)
    expected = np.tile([k_t, k_b, k_b], (9, 1))
    expected[[0, -1]] *= 2.0  # half-segment end nodes
    np.testing.assert_allclose(dut, expected.reshape(-1), rtol=1e-14)
    np.testing.assert_allclose(
        RodJointDampings(config), 0.02 / k_b * dut, rtol=1e-14
    )
    plant, rod, context = _FinalizedRod(config)
    assert len(rod.joints) == len(rod.springs) == 27
    np.testing.assert_allclose(
        [s.default_stiffness() for s in rod.springs], dut, rtol=1e-14
    )
    np.testing.assert_allclose(
        [j.default_damping() for j in rod.joints],
        RodJointDampings(config),
        rtol=1e-14,
    )
    assert [j.name()[-1] for j in rod.joints[:3]] == ["z", "x", "y"]
    total_mass = sum(b.default_mass() for b in rod.segments)
    assert total_mass == pytest.approx(
        config.density * np.pi * 0.005**2 * 0.4, rel=1e-12
    )


@pytest.mark.parametrize(
    "field, value",
    [
        ("length", 0.0),
        ("radius", -0.01),
        ("radius", 0.3),
        ("youngs_modulus", float("nan")),
        ("density", 0.0),
        ("poisson_ratio", 0.6),
        ("num_segments", 1),
        ("num_segments", 2.5),
        ("joint_damping", 0.0),
        ("diffuse_color", [1.0, 0.0, 0.0]),
    ],
)
def test_invalid_config_raises(field, value):
    dut = dataclasses.replace(RodConfig(), **{field: value})
    with pytest.raises(RodConfigError, match=rf"RodConfig\.{field}\b"):
        dut.Validate()


# Every field RodConfig.Validate requires to be a finite number > 0.
_POSITIVE_FIELDS = (
    "length",
    "radius",
    "youngs_modulus",
    "density",
    "joint_damping",
)


@pytest.mark.parametrize("field", _POSITIVE_FIELDS)
@pytest.mark.parametrize(
    "value", [float("nan"), float("inf"), float("-inf"), 0.0, -1.0]
)
def test_every_positive_field_refuses_nan_inf_zero_and_negatives(field, value):
    # The message must name this very field's positivity rule: "length"
    # alone also appears in the radius-versus-length message, so a check
    # that skipped `length` would pass a bare-word match.
    dut = dataclasses.replace(RodConfig(), **{field: value})
    with pytest.raises(
        RodConfigError,
        match=rf"^RodConfig\.{field} must be a finite number > 0;",
    ):
        dut.Validate()


def test_positive_fields_are_the_physical_ones():
    # The list above covers every float field except the Poisson ratio,
    # which may be zero or negative (auxetic materials): adding a float
    # field to RodConfig asks for a decision here.
    floats = {f.name for f in dataclasses.fields(RodConfig) if f.type is float}
    assert floats == {*_POSITIVE_FIELDS, "poisson_ratio"}
    for value in (float("nan"), float("inf"), -1.0, 0.6):
        dut = dataclasses.replace(RodConfig(), poisson_ratio=value)
        with pytest.raises(RodConfigError, match=r"^RodConfig\.poisson_ratio"):
            dut.Validate()
    dataclasses.replace(RodConfig(), poisson_ratio=0.0).Validate()
    dataclasses.replace(RodConfig(), poisson_ratio=-0.5).Validate()


def test_damping_below_half_the_time_step_is_refused():
    config = RodConfig(
        joint_damping=0.4 * 0.002 * RodConfig().BendingStiffness()
    )
    with pytest.raises(RodConfigError, match="time step"):
        AddRod(MultibodyPlant(0.002), config, X_PF=RigidTransform())
    AddRod(MultibodyPlant(0.0), config, X_PF=RigidTransform())  # fine


def test_config_loads_from_yaml():
    dut = yaml_load_typed(
        schema=RodConfig, data="{length: 0.3, num_segments: 12}"
    )
    assert dut.length == 0.3 and dut.num_segments == 12
    assert dut.radius == RodConfig().radius
    dut.Validate()


def test_straight_rest_configuration_and_frames():
    config = RodConfig(num_segments=6)
    X_WF = RigidTransform(RollPitchYaw(0.3, -0.5, 1.0), [0.1, 0.2, 0.3])
    plant, rod, context = _FinalizedRod(config, X_WF)
    dut = rod.CalcCenterline(plant, context)
    s = np.linspace(0.0, config.length, 7)
    z_F = X_WF.rotation().matrix()[:, 2]
    np.testing.assert_allclose(
        dut, X_WF.translation() + s[:, None] * z_F, atol=1e-14
    )
    X_WG = rod.CalcEndPose(plant, context)
    assert X_WG.IsNearlyEqualTo(
        X_WF @ RigidTransform([0, 0, config.length]), 1e-14
    )
    with pytest.raises(RodModelError):
        rod.SetPositions(plant, context, np.zeros(5))


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_zxy_decomposition_inverts_the_composition(angles):
    a, b, c = angles[0], angles[1] / 2.5, angles[2]  # |b| < pi / 2
    R = (
        RotationMatrix.MakeZRotation(a)
        @ RotationMatrix.MakeXRotation(b)
        @ RotationMatrix.MakeYRotation(c)
    ).matrix()
    np.testing.assert_allclose(_DecomposeZXY(R), (a, b, c), atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_joint_positions_for_centerline_reproduce_the_shape(seed):
    config = RodConfig(num_segments=8)
    X_WF = RigidTransform(RollPitchYaw(0.2, 0.4, -0.7), [0.0, 0.1, 0.2])
    plant, rod, context = _FinalizedRod(config, X_WF)
    q = np.random.default_rng(seed).uniform(-0.4, 0.4, 27)
    rod.SetPositions(plant, context, q)
    np.testing.assert_allclose(rod.GetPositions(plant, context), q)
    target = rod.CalcCenterline(plant, context)
    X_WG = rod.CalcEndPose(plant, context)
    dut = RodJointPositionsForCenterline(
        config, target, R_WF=X_WF.rotation(), R_WG=X_WG.rotation()
    )
    rod.SetPositions(plant, context, dut)
    np.testing.assert_allclose(
        rod.CalcCenterline(plant, context), target, atol=1e-12
    )
    assert rod.CalcEndPose(plant, context).IsNearlyEqualTo(X_WG, 1e-10)


def test_energy_gradient_matches_finite_differences():
    config = RodConfig(num_segments=5)
    dut = _RodStatics(config, _PlanarPose(0.0, 0.0, 0.4), gravity=True)
    q = np.random.default_rng(1).uniform(-0.5, 0.5, 18)
    h = 1e-6
    fd = [
        (dut.Energy(q + h * e) - dut.Energy(q - h * e)) / (2 * h)
        for e in np.eye(18)
    ]
    np.testing.assert_allclose(dut.Gradient(q), fd, rtol=1e-6, atol=1e-8)


# End poses (x, z, theta) in the vertical x-z plane, F at the origin with
# tangent +z. The first is close to a half circle (a half circle of this
# length spans 2 L / pi = 0.318 m).
_PLANAR_CASES = [
    (0.28, 0.0, -np.pi / 2),
    (0.35, 0.1, 0.3),
    (-0.2, 0.3, 2.0),
]


def _ElasticaError(config, end, gravity):
    X_WF = _PlanarPose(0.0, 0.0, np.pi / 2)
    X_WG = _PlanarPose(*end)
    solution = SolveRodEquilibrium(config, X_WF, X_WG, gravity=gravity)
    assert solution.position_error < 1e-9
    assert solution.force_residual < 1e-6 * solution.force_scale
    reference = SolvePlanarElastica(
        length=config.length,
        bending_stiffness=config.youngs_modulus * config.SecondMomentOfArea(),
        start=(0.0, 0.0, np.pi / 2),
        end=end,
        weight_per_length=config.MassPerLength() * 9.81 if gravity else 0.0,
    )
    s = np.linspace(0.0, config.length, config.num_segments + 1)
    p_ref = reference.CalcPosition(s)
    # Planar: the rod stays in y = 0.
    np.testing.assert_allclose(solution.centerline[:, 1], 0.0, atol=1e-9)
    error = np.linalg.norm(solution.centerline[:, [0, 2]] - p_ref, axis=1)
    return error.max() / config.length


@pytest.mark.parametrize("end", _PLANAR_CASES)
def test_rod_matches_elastica_and_converges(end):
    errors = [
        _ElasticaError(RodConfig(num_segments=N), end, gravity=False)
        for N in (5, 10, 20)
    ]
    assert errors[-1] < 0.01
    # Second-order discretization: the error falls ~4x per halving of l.
    assert errors[1] < errors[0] / 3 and errors[2] < errors[1] / 3


def test_rod_matches_elastica_under_gravity():
    assert _ElasticaError(RodConfig(), _PLANAR_CASES[0], gravity=True) < 0.01


def test_cantilever_matches_euler_bernoulli():
    # Stiff, short rod: w / L ~ 2e-3, so geometric nonlinearity is ~1e-5.
    config = RodConfig(length=0.3, youngs_modulus=1e9)
    X_WF = _PlanarPose(0.0, 0.0, 0.0)  # horizontal along +x
    dut = RodEquilibrium(config, X_WF, None)
    q = config.MassPerLength() * 9.81
    EI = config.youngs_modulus * config.SecondMomentOfArea()
    w_tip = q * config.length**4 / (8 * EI)
    assert -dut[-1, 2] == pytest.approx(w_tip, rel=5e-3)
    # Whole deflection curve w(s) = q s^2 (6 L^2 - 4 L s + s^2) / (24 EI).
    s = np.linspace(0.0, config.length, 21)
    w = q * s**2 * (6 * config.length**2 - 4 * config.length * s + s**2)
    np.testing.assert_allclose(-dut[:, 2], w / (24 * EI), atol=5e-3 * w_tip)


def _FitCircle(points):
    """Least-squares circle through 3D points: (centre, radius, rms)."""
    centroid = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - centroid)
    u, v = Vt[0], Vt[1]
    xy = np.stack([(points - centroid) @ u, (points - centroid) @ v], 1)
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy**2).sum(axis=1)
    (cx, cy, c), *_ = np.linalg.lstsq(A, b, rcond=None)
    radius = np.sqrt(c + cx**2 + cy**2)
    rms = np.sqrt(
        np.mean((np.linalg.norm(xy - [cx, cy], axis=1) - radius) ** 2)
    )
    return centroid + cx * u + cy * v, radius, rms


@pytest.mark.parametrize("turn", [1.0, 2.6])
def test_consistent_arc_ends_give_that_arc(turn):
    # Gravity off; ends on a circular arc in a tilted plane with the arc's
    # tangents (and zero twist): the rest shape is that arc.
    config = RodConfig()
    R = config.length / turn
    X_WA = RigidTransform(RollPitchYaw(0.4, -0.3, 0.8), [0.2, -0.1, 0.3])

    def arc_pose(phi):
        # Arc in the A frame's x-z plane, centre at A's origin; the bending
        # axis is A's y (kept as the frame y axis).
        p = R * np.array([1 - np.cos(phi), 0.0, np.sin(phi)])
        return X_WA @ _PlanarPose(p[0], p[2], np.pi / 2 - phi)

    X_WF, X_WG = arc_pose(0.0), arc_pose(turn)
    dut = SolveRodEquilibrium(config, X_WF, X_WG, gravity=False)
    _, radius, rms = _FitCircle(dut.centerline)
    # Measured (N = 20): -0.15% (turn 1.0), -0.07% (turn 2.6), falling 4x
    # per halving of l. The gentler arc is worse: the inscribed polyline's
    # length mismatch matters more for a nearly taut rod.
    assert radius == pytest.approx(R, rel=2e-3)
    assert rms < 2e-4 * R


def test_unreachable_grasp_raises():
    with pytest.raises(RodEquilibriumError, match="apart"):
        SolveRodEquilibrium(
            RodConfig(),
            _PlanarPose(0.0, 0.0, 0.0),
            _PlanarPose(0.6, 0.0, 0.0),
        )


def test_grasp_weld_needs_a_discrete_sap_plant():
    tamsi = MultibodyPlant(0.002)
    tamsi.set_discrete_contact_approximation(
        DiscreteContactApproximation.kTamsi
    )
    for plant in (MultibodyPlant(0.0), tamsi):
        rod = AddRod(plant, RodConfig(), X_PF=RigidTransform())
        with pytest.raises(RodModelError):
            AddRodGraspWeld(plant, rod, plant.world_frame())


@pytest.mark.parametrize("grasp_on_world", [True, False])
def test_welded_rod_rests_at_the_static_equilibrium(grasp_on_world):
    # Simulates the SAP plant from the static solution: it must stay at
    # rest there (validates both the static solve and the weld).
    config = RodConfig()
    X_WF = _PlanarPose(0.0, 0.0, np.pi / 2)
    X_WG = _PlanarPose(0.28, 0.0, -np.pi / 2)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=0.002, discrete_contact_approximation="sap"
        ),
        builder,
    )
    rod = AddRod(plant, config, X_PF=X_WF)
    if grasp_on_world:
        grasp = plant.AddFrame(
            FixedOffsetFrame("grasp", plant.world_frame(), X_WG)
        )
    else:
        holder = plant.AddRigidBody(
            "holder",
            plant.AddModelInstance("holder"),
            SpatialInertia.SolidSphereWithMass(1.0, 0.02),
        )
        plant.WeldFrames(plant.world_frame(), holder.body_frame(), X_WG)
        grasp = holder.body_frame()
    AddRodGraspWeld(plant, rod, grasp)
    plant.Finalize()
    diagram = builder.Build()
    equilibrium = SolveRodEquilibrium(config, X_WF, X_WG)
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    rod.SetPositions(plant, context, equilibrium.q)
    simulator.AdvanceTo(0.4)
    centerline = rod.CalcCenterline(plant, context)
    gap = np.linalg.norm(
        rod.CalcEndPose(plant, context).translation() - X_WG.translation()
    )
    assert gap < 1e-3  # SAP's weld is near-rigid: ~0.08 mm at ~22 N.
    np.testing.assert_allclose(centerline, equilibrium.centerline, atol=1e-3)
    assert np.abs(plant.GetVelocities(context)).max() < 1e-4
