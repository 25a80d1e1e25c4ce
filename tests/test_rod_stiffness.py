"""The rest shape's lowest stiffness along the end constraint
(mechanics/rod_stiffness.py), against the energy's second variation by
finite differences of the Lagrangian's gradient (independent of S)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_shapeservo.mechanics.rod_kinematics import CalcRodEndJacobian
from drake_shapeservo.mechanics.rod_statics import (
    SolveRodEquilibrium,
    _EndPoseConstraint,
    _LowestStiffness,
    _RodStatics,
)
from drake_shapeservo.mechanics.rod_stiffness import (
    CalcConstrainedLowestStiffness,
    CalcConstrainedLowestStiffnessValue,
    CalcRodLoadedStiffness,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.station import GraspPoseAt


def _Setup(name):
    scenario = LoadScenario("paper_bend")
    config = scenario.rod
    X_WF = scenario.X_WF.GetDeterministicValue()
    if name == "free_end":
        return config, X_WF, None
    X_WG = GraspPoseAt(scenario, np.asarray(scenario.target.q_taught))
    if name == "out_of_plane":
        X_WG = X_WG @ RigidTransform(
            RollPitchYaw(0.35, 0.25, 0.5), np.array([0.02, 0.06, -0.02])
        )
    return config, X_WF, X_WG


def _ReducedHessianByDifferences(statics, q, X_WG):
    """Smallest eigenvalue of the Lagrangian's Hessian (forward differences
    of its gradient, Gibbs-vector end constraint) on the constraint's null
    space."""
    n = len(q)
    if X_WG is None:
        grad_L, Z = statics.Gradient, np.eye(n)
    else:
        _, c_jac = _EndPoseConstraint(statics, X_WG)
        C = c_jac(q)
        lam = np.linalg.lstsq(C.T, statics.Gradient(q), rcond=None)[0]

        def grad_L(x):
            return statics.Gradient(x) - c_jac(x).T @ lam

        Z = np.linalg.svd(C)[2][C.shape[0] :].T
    h = 1e-7
    g0 = grad_L(q)
    H = np.column_stack([(grad_L(q + h * e) - g0) / h for e in np.eye(n)])
    return float(np.linalg.eigvalsh(Z.T @ (0.5 * (H + H.T)) @ Z)[0])


@pytest.mark.parametrize("name", ["held", "out_of_plane", "free_end"])
def test_lowest_stiffness_is_the_constrained_second_variation(name):
    config, X_WF, X_WG = _Setup(name)
    solution = SolveRodEquilibrium(config, X_WF, X_WG)
    statics = _RodStatics(config, X_WF, True)
    lowest, direction = _LowestStiffness(statics, solution.q, X_WG)
    expected = _ReducedHessianByDifferences(statics, solution.q, X_WG)
    # Forward differences err by ~1e-7 k_b.
    assert lowest == pytest.approx(
        expected, abs=1e-6 * config.BendingStiffness()
    )
    assert solution.lowest_stiffness == pytest.approx(lowest, rel=1e-9)
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    if X_WG is not None:
        J_G = CalcRodEndJacobian(statics.Kinematics(solution.q))
        # The softest direction keeps the grasp still.
        assert np.abs(J_G @ direction).max() < 1e-9


def test_constrained_lowest_stiffness_on_a_known_matrix():
    # S = diag(1, 2, 3) plus an antisymmetric part, which the symmetric
    # second variation drops; J = [1 0 0] leaves span(e2, e3): lowest 2.
    S = np.diag([1.0, 2.0, 3.0]) + np.array(
        [[0.0, 5.0, 0.0], [-5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    )
    lowest, direction = CalcConstrainedLowestStiffness(S, None)
    assert lowest == pytest.approx(1.0)
    np.testing.assert_allclose(np.abs(direction), [1.0, 0.0, 0.0], atol=1e-12)
    lowest, direction = CalcConstrainedLowestStiffness(
        S, np.array([[1.0, 0.0, 0.0]])
    )
    assert lowest == pytest.approx(2.0)
    np.testing.assert_allclose(np.abs(direction), [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("name", ["held", "out_of_plane", "free_end"])
def test_lowest_stiffness_value_alone_is_the_full_decompositions(name):
    # TrackRodEquilibrium's eigenvalue without the eigenvectors (the loop's
    # model Jacobian) is the full decomposition's, to rounding.
    config, X_WF, X_WG = _Setup(name)
    solution = SolveRodEquilibrium(config, X_WF, X_WG)
    statics = _RodStatics(config, X_WF, True)
    kinematics = statics.Kinematics(solution.q)
    J_G = None if X_WG is None else CalcRodEndJacobian(kinematics)
    S = CalcRodLoadedStiffness(
        config, kinematics, np.asarray(solution.end_wrench), statics.g_W
    )
    lowest, _ = CalcConstrainedLowestStiffness(S, J_G)
    assert CalcConstrainedLowestStiffnessValue(S, J_G) == pytest.approx(
        lowest, rel=1e-10, abs=1e-12 * config.BendingStiffness()
    )
