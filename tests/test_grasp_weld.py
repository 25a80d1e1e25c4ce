"""The grasp weld under tension (sim/rod.py, AddRodGraspWeld).

SAP regularises a weld by the mobility of the bodies it holds; the rod's
end body alone (micrograms, behind three damped joints) made the weld give
by millimetres under a near-taut rod's pull. The grasp adapter's rotational
inertia at G stiffens it (docs/design.md 3, 7).
"""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from welded_rod import BuildWeldedRod

from drake_shapeservo.scenario.rod import RodConfig
from drake_shapeservo.sim.rod import (
    GRASP_ADAPTER_ROTATIONAL_INERTIA,
    RodJointStiffnesses,
    SolveRodEquilibrium,
)

_GRAVITY_W = np.array([0.0, 0.0, -9.81])

# F at the origin, the rod along W's +x; G 0.9 L out along the chord with
# its tangent pitched 0.3 rad: a rod pulled near taut (end reaction 108 N
# for the default rod, 14 N for the 6 mm one).
_X_WF = RigidTransform(RollPitchYaw(0.0, np.pi / 2, 0.0), [0.0, 0.0, 0.0])


def _TautGrasp(config: RodConfig) -> RigidTransform:
    return RigidTransform(
        RollPitchYaw(0.0, np.pi / 2 - 0.3, 0.0), [0.9 * config.length, 0, 0]
    )


def _WeldedRod(config: RodConfig, X_WG: RigidTransform):
    return BuildWeldedRod(config, _X_WF, X_WG)


# The default rod (1 cm radius) and shape-30 task 13's (6 mm, its damping).
_RODS = {
    "default": RodConfig(),
    "6mm": RodConfig(radius=0.006, joint_damping=0.0195),
}


@pytest.mark.parametrize("name", sorted(_RODS))
def test_the_grasp_weld_holds_a_taut_rod_within_half_a_millimetre(name):
    # Before the grasp adapter the weld gave 2.1 mm and 9e-5 rad (default
    # rod, 108 N) and 1.6 mm and 7e-5 rad (6 mm rod, 14 N) here; now
    # 0.41 mm and 1.9e-5 rad, 0.07 mm and 3e-6 rad.
    config = _RODS[name]
    X_WG = _TautGrasp(config)
    solution = SolveRodEquilibrium(config, _X_WF, X_WG)
    assert np.linalg.norm(solution.end_wrench[3:]) > 10.0  # it pulls
    diagram, plant, rod = _WeldedRod(config, X_WG)
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    rod.SetPositions(plant, context, solution.q)
    simulator.AdvanceTo(0.3)
    assert np.abs(plant.GetVelocities(context)).max() < 1e-3  # settled
    X_WG_rod = rod.CalcEndPose(plant, context)
    gap = np.linalg.norm(X_WG_rod.translation() - X_WG.translation())
    assert gap < 0.5e-3
    angle = (X_WG.rotation().inverse() @ X_WG_rod.rotation()).ToAngleAxis()
    assert abs(angle.angle()) < 5e-5


def test_the_adapter_changes_neither_the_rest_shape_nor_the_reaction():
    # The adapter is welded to the end body with its centre of mass at G:
    # the static solver's rest shape (which knows nothing of it) is still
    # an equilibrium of the plant, and the grasp's reaction changes by the
    # adapter's weight only, below 1e-4 N.
    config = RodConfig()
    X_WG = _TautGrasp(config)
    solution = SolveRodEquilibrium(config, _X_WF, X_WG)
    _, plant, rod = _WeldedRod(config, X_WG)
    adapter = plant.GetBodyByName("rod_end_grasp_adapter")
    inertia = adapter.default_rotational_inertia().get_moments()
    np.testing.assert_allclose(inertia, GRASP_ADAPTER_ROTATIONAL_INERTIA)
    np.testing.assert_allclose(adapter.default_com(), np.zeros(3))
    weight = adapter.default_mass() * _GRAVITY_W
    assert np.linalg.norm(weight) < 1e-4
    context = plant.CreateDefaultContext()
    rod.SetPositions(plant, context, solution.q)
    index = rod._PositionIndices()
    # Joint torques of springs and gravity, and the end Jacobian.
    tau = (
        plant.CalcGravityGeneralizedForces(context)[index]
        - RodJointStiffnesses(config) * solution.q
    )
    J_G = plant.CalcJacobianSpatialVelocity(
        context,
        JacobianWrtVariable.kQDot,
        rod.rod_end_frame,
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )[:, index]
    # The wrench the grasp must apply at G for the plant to be at rest.
    wrench = np.linalg.lstsq(J_G.T, -tau, rcond=None)[0]
    residual = tau + J_G.T @ wrench
    assert np.abs(residual).max() < 1e-6 * np.abs(tau).max()
    expected = solution.end_wrench - np.concatenate([np.zeros(3), weight])
    np.testing.assert_allclose(wrench, expected, rtol=0, atol=1e-6)
