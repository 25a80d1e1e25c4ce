"""Tests for the planar elastica reference solver."""

import numpy as np
import pytest

from drake_shapeservo.sim.elastica import (
    ElasticaInputError,
    SolvePlanarElastica,
)

L = 0.5
EI = 0.785


def _ArcEnd(theta0, turn, length=L):
    """End pose of a circular arc of the given length turning by `turn`."""
    kappa = turn / length
    x = (np.sin(theta0 + turn) - np.sin(theta0)) / kappa
    y = -(np.cos(theta0 + turn) - np.cos(theta0)) / kappa
    return (x, y, theta0 + turn)


@pytest.mark.parametrize("turn", [0.7, np.pi, -2.5])
def test_consistent_arc_is_the_solution(turn):
    end = _ArcEnd(0.3, turn)
    dut = SolvePlanarElastica(
        length=L, bending_stiffness=EI, start=(0.0, 0.0, 0.3), end=end
    )
    s = np.linspace(0.0, L, 11)
    np.testing.assert_allclose(dut.CalcCurvature(s), turn / L, rtol=1e-6)
    np.testing.assert_allclose(dut.force_at_start, 0.0, atol=1e-6)
    np.testing.assert_allclose(dut.CalcPosition(L), end[:2], atol=1e-12)


def _BendingEnergy(solution):
    s = np.linspace(0.0, L, 4001)
    m = solution.CalcMoment(s)
    w = m**2 / (2.0 * EI)
    return float(np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(s)))


@pytest.mark.parametrize("end", [(0.35, 0.1, 0.3), (0.28, 0.0, -np.pi / 2)])
def test_end_force_is_the_energy_gradient(end):
    # Virtual work: the end clamp applies n(L) = n0 (no weight) to the rod,
    # so dU/dp_end = n0. Checked by central differences of the energy.
    start = (0.0, 0.0, np.pi / 2)
    dut = SolvePlanarElastica(
        length=L, bending_stiffness=EI, start=start, end=end
    )
    h = 1e-5
    grad = []
    for k in range(2):
        e_plus, e_minus = np.array(end), np.array(end)
        e_plus[k] += h
        e_minus[k] -= h
        u_plus = _BendingEnergy(
            SolvePlanarElastica(
                length=L, bending_stiffness=EI, start=start, end=e_plus
            )
        )
        u_minus = _BendingEnergy(
            SolvePlanarElastica(
                length=L, bending_stiffness=EI, start=start, end=e_minus
            )
        )
        grad.append((u_plus - u_minus) / (2 * h))
    np.testing.assert_allclose(grad, dut.force_at_start, rtol=1e-4, atol=1e-4)


def test_weight_raises_the_start_reaction_by_the_load_share():
    # Symmetric U under its own weight: each clamp carries half the weight,
    # so n(0) (force of the rod on the start side) has n_y = -q L / 2.
    q = 3.7
    R = L / np.pi
    dut = SolvePlanarElastica(
        length=L,
        bending_stiffness=EI,
        start=(0.0, 0.0, np.pi / 2),
        end=(1.8 * R, 0.0, -np.pi / 2),
        weight_per_length=q,
    )
    assert dut.force_at_start[1] == pytest.approx(-0.5 * q * L, rel=1e-6)
    # Mirror symmetry about x = 0.9 R.
    s = np.linspace(0.0, L, 7)
    p = dut.CalcPosition(s)
    p_mirror = dut.CalcPosition(L - s)
    np.testing.assert_allclose(p[:, 0], 1.8 * R - p_mirror[:, 0], atol=1e-7)
    np.testing.assert_allclose(p[:, 1], p_mirror[:, 1], atol=1e-7)


def test_solution_is_a_unit_speed_curve_with_its_tangent_angle():
    dut = SolvePlanarElastica(
        length=L,
        bending_stiffness=EI,
        start=(0.0, 0.0, np.pi / 2),
        end=(0.35, 0.1, 0.3),
        weight_per_length=3.7,
    )
    s = np.linspace(0.01, L - 0.01, 25)
    h = 1e-6
    dp = (dut.CalcPosition(s + h) - dut.CalcPosition(s - h)) / (2 * h)
    theta = dut.CalcTangentAngle(s)
    np.testing.assert_allclose(
        dp, np.stack([np.cos(theta), np.sin(theta)], axis=1), atol=1e-5
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(length=-1.0),
        dict(bending_stiffness=0.0),
        dict(end=(0.6, 0.0, 0.0)),
        dict(num_points=3),
    ],
)
def test_invalid_input_raises(kwargs):
    args = dict(
        length=L,
        bending_stiffness=EI,
        start=(0.0, 0.0, 0.0),
        end=(0.45, 0.1, 0.3),
    )
    args.update(kwargs)
    with pytest.raises(ElasticaInputError):
        SolvePlanarElastica(**args)


def test_evaluation_outside_the_rod_raises():
    dut = SolvePlanarElastica(
        length=L,
        bending_stiffness=EI,
        start=(0.0, 0.0, 0.0),
        end=(0.45, 0.1, 0.3),
    )
    with pytest.raises(ElasticaInputError):
        dut.CalcPosition(L + 0.01)
