"""Tests of the UR3's holding torques (sim/holding_torque.py)."""

import dataclasses

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.robot.ur3 import (
    GRASP_FRAME_NAME,
    UR3_JOINT_EFFORT_LIMITS,
    MakeUr3ControllerPlant,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.holding_torque import (
    CalcHoldingTorques,
    CheckHoldingTorques,
    HoldingTorqueError,
)
from drake_shapeservo.sim.rod import AddRod, SolveRodEquilibrium


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


class _PotentialEnergy:
    """V(q): the arm's gravity potential plus the rod's potential at its
    rest shape with the grasp at X_WE(q), computed with plants of its own
    (the rest shape warm-started from the last one)."""

    def __init__(self, scenario):
        self.scenario = scenario
        self.arm = MakeUr3ControllerPlant(
            X_WBase=scenario.robot.X_WBase.GetDeterministicValue()
        )
        self.arm_context = self.arm.CreateDefaultContext()
        self.rod_plant = MultibodyPlant(0.0)
        self.rod = AddRod(
            self.rod_plant,
            scenario.rod,
            X_PF=scenario.X_WF.GetDeterministicValue(),
        )
        self.rod_plant.Finalize()
        self.rod_context = self.rod_plant.CreateDefaultContext()
        self.q_rod = None

    def __call__(self, q):
        self.arm.SetPositions(self.arm_context, q)
        X_WE = self.arm.CalcRelativeTransform(
            self.arm_context,
            self.arm.world_frame(),
            self.arm.GetFrameByName(GRASP_FRAME_NAME),
        )
        rest = SolveRodEquilibrium(
            self.scenario.rod,
            self.scenario.X_WF.GetDeterministicValue(),
            X_WE,
            q_guess=self.q_rod,
        )
        self.q_rod = rest.q
        self.rod.SetPositions(self.rod_plant, self.rod_context, rest.q)
        return self.arm.CalcPotentialEnergy(
            self.arm_context
        ) + self.rod_plant.CalcPotentialEnergy(self.rod_context)


def test_holding_torques_are_the_gradient_of_the_potential_energy(scenario):
    # At rest the actuators balance dV/dq: the arm's weight and the work
    # the rod's rest energy asks when the grasp moves (envelope theorem).
    # The taught pose: out of the plane, every joint loaded.
    q = np.asarray(scenario.target.q_taught)
    dut = CalcHoldingTorques(scenario, q)
    V = _PotentialEnergy(scenario)
    V(q)
    h = 1e-4
    fd = np.array([(V(q + h * e) - V(q - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(dut.torques, fd, atol=2e-3)
    np.testing.assert_allclose(dut.torques, dut.gravity + dut.rod)
    np.testing.assert_allclose(
        dut.ratios, np.abs(dut.torques) / UR3_JOINT_EFFORT_LIMITS
    )
    # The rod does matter: a few N m, most of the wrists' load.
    assert np.abs(dut.rod).max() > 2.0
    assert np.all(np.abs(dut.torques) > 0.1)


def test_gravity_part_is_drakes_and_vanishes_without_gravity(scenario):
    q = np.asarray(scenario.robot.q0)
    arm = MakeUr3ControllerPlant()
    context = arm.CreateDefaultContext()
    arm.SetPositions(context, q)
    dut = CalcHoldingTorques(scenario, q)
    np.testing.assert_allclose(
        dut.gravity, -arm.CalcGravityGeneralizedForces(context), atol=1e-12
    )
    weightless = dataclasses.replace(scenario, gravity=False)
    dut = CalcHoldingTorques(weightless, q)
    np.testing.assert_allclose(dut.gravity, 0.0, atol=1e-12)
    np.testing.assert_allclose(dut.torques, dut.rod)


def test_a_given_end_wrench_is_used_as_it_is(scenario):
    q = np.asarray(scenario.robot.q0)
    dut = CalcHoldingTorques(scenario, q, end_wrench=np.zeros(6))
    np.testing.assert_allclose(dut.rod, 0.0)
    # A pure force along W's z at G: its torques are the Jacobian's
    # translational z row.
    arm = MakeUr3ControllerPlant()
    context = arm.CreateDefaultContext()
    arm.SetPositions(context, q)
    frame = arm.GetFrameByName(GRASP_FRAME_NAME)
    p_WG = arm.CalcRelativeTransform(context, arm.world_frame(), frame)
    h = 1e-6
    dz = []
    for e in np.eye(6):
        arm.SetPositions(context, q + h * e)
        X = arm.CalcRelativeTransform(context, arm.world_frame(), frame)
        dz.append((X.translation()[2] - p_WG.translation()[2]) / h)
    dut = CalcHoldingTorques(
        scenario, q, end_wrench=np.array([0, 0, 0, 0, 0, 10.0])
    )
    np.testing.assert_allclose(dut.rod, 10.0 * np.array(dz), atol=1e-4)


def test_the_paper_scenarios_are_within_the_ratings():
    for name in ("paper_bend", "soft_short", "stiff_long", "off_half"):
        scenario = LoadScenario(name)
        poses = [scenario.robot.q0]
        if scenario.target.kind == "taught":
            poses.append(scenario.target.q_taught)
        for q in poses:
            ratio = CheckHoldingTorques(scenario, np.asarray(q))
            assert 0.2 < ratio < 0.6


def test_a_stiff_thick_rod_bent_tight_is_refused_naming_the_joint(scenario):
    # Issue 10's example (docs/design.md 3): E = 500 MPa, radius 12 mm,
    # bent to r = 0.16 m: the grasp must apply E I / r ~ 51 N m to the rod.
    stiff = dataclasses.replace(
        scenario,
        rod=dataclasses.replace(scenario.rod, youngs_modulus=5e8, radius=0.012),
    )
    q = np.asarray(scenario.robot.q0)
    dut = CalcHoldingTorques(stiff, q)
    assert np.linalg.norm(dut.end_wrench[:3]) == pytest.approx(51.0, abs=2)
    assert dut.worst_joint() == "wrist_2_joint"
    with pytest.raises(HoldingTorqueError) as info:
        CheckHoldingTorques(stiff, q, where="robot.q0")
    e = info.value
    assert isinstance(e, ShapeServoError) and isinstance(e, ValueError)
    assert e.joint == "wrist_2_joint" and e.rating == 12.0
    assert abs(e.torque) == pytest.approx(abs(dut.torques[4]))
    assert (
        f"holding the arm at robot.q0 = {np.round(q, 3).tolist()} rad needs "
        f"{abs(dut.torques[4]):.1f} N m at wrist_2_joint, rated 12 N m"
    ) in str(e)
    assert "A UR3 cannot hold this pose" in str(e)


def test_the_rating_bounds_are_inclusive(scenario):
    # Scale a wrench until the first joint reaches its rating: exactly
    # there the pose holds; just beyond, it is refused.
    q = np.asarray(scenario.robot.q0)
    base = CalcHoldingTorques(scenario, q, end_wrench=np.zeros(6))
    w = np.array([0.3, -0.2, 0.5, 1.0, 2.0, -3.0])
    unit = CalcHoldingTorques(scenario, q, end_wrench=w).rod
    limits = UR3_JOINT_EFFORT_LIMITS
    # Smallest s > 0 with |base_i + s unit_i| = limit_i for some joint i.
    s = min(
        (np.sign(u) * r - b) / u
        for b, u, r in zip(base.torques, unit, limits, strict=True)
        if u != 0.0
    )
    ratio = CheckHoldingTorques(scenario, q, end_wrench=(1 - 1e-9) * s * w)
    assert ratio == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(HoldingTorqueError):
        CheckHoldingTorques(scenario, q, end_wrench=(1 + 1e-6) * s * w)


def test_x_wbase_moves_the_arm_with_its_gravity(scenario):
    # The base turned upside down: the arm's gravity torques flip sign.
    q = np.asarray(scenario.robot.q0)
    upright = CalcHoldingTorques(scenario, q, end_wrench=np.zeros(6))
    flipped = dataclasses.replace(
        scenario,
        robot=dataclasses.replace(
            scenario.robot,
            X_WBase=Transform(
                RigidTransform(RollPitchYaw(np.pi, 0, 0), [0] * 3)
            ),
        ),
    )
    dut = CalcHoldingTorques(flipped, q, end_wrench=np.zeros(6))
    np.testing.assert_allclose(dut.gravity, -upright.gravity, atol=1e-9)
