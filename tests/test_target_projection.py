"""Tests of drake_shapeservo.targets.projection: the nearest feasible target."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_load
from scipy.optimize import minimize

from drake_shapeservo.common.arc_feature import CENTER, NORMAL, RADIUS
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.control.jacobian.arc_model import (
    ArcShapeModel,
    InfeasibleShapeError,
)
from drake_shapeservo.targets.projection import (
    SWEEP_MARGIN,
    FormatTargetYaml,
    MinFeasibleRadius,
    NearestFeasibleTarget,
    TargetProjectionError,
)


def _Model(F, L) -> ArcShapeModel:
    return ArcShapeModel(p_WF=F, arc_length=L, direction=1, R_BE=np.eye(3))


def _Problem(seed):
    """A clamp point F, a rod length L and an arbitrary target y_d."""
    rng = np.random.default_rng(seed)
    F = rng.normal(size=3) * 0.3
    L = rng.uniform(0.2, 0.8)
    y_d = np.concatenate(
        [[rng.uniform(0.01, 0.5)], rng.normal(size=3) * 0.3, rng.normal(size=3)]
    )
    return rng, F, L, y_d


def _Feasible(F, r, u, n):
    """The feasible target of radius r whose centre lies at F - r u."""
    return np.concatenate([[r], F - r * u, n])


def _RandomFeasible(rng, F, L):
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    r = MinFeasibleRadius(L) + rng.uniform(0.0, 0.4)
    return _Feasible(F, r, u, n)


def _Distance(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


def _AssertFeasible(y, F, L, tol=1e-9):
    np.testing.assert_allclose(np.linalg.norm(y[NORMAL]), 1.0, atol=tol)
    np.testing.assert_allclose((F - y[CENTER]) @ y[NORMAL], 0.0, atol=tol)
    np.testing.assert_allclose(
        np.linalg.norm(F - y[CENTER]), y[RADIUS], atol=tol
    )
    assert y[RADIUS] >= MinFeasibleRadius(L) * (1 - 1e-12)
    # The project's own check accepts it.
    _Model(F, L).CheckTargetFeasible(y, tol=tol)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_projection_is_feasible(seed):
    _, F, L, y_d = _Problem(seed)
    _AssertFeasible(NearestFeasibleTarget(y_d, p_WF=F, arc_length=L), F, L)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_projection_is_idempotent_on_feasible_targets(seed):
    rng, F, L, _ = _Problem(seed)
    y = _RandomFeasible(rng, F, L)
    np.testing.assert_allclose(
        NearestFeasibleTarget(y, p_WF=F, arc_length=L), y, atol=1e-9
    )
    # And on its own output.
    _, _, _, y_d = _Problem(seed + 1)
    once = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    np.testing.assert_allclose(
        NearestFeasibleTarget(once, p_WF=F, arc_length=L), once, atol=1e-9
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_no_feasible_target_sampled_nearby_is_nearer(seed):
    rng, F, L, y_d = _Problem(seed)
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    best = _Distance(y, y_d)
    r, u, n = y[RADIUS], (F - y[CENTER]) / y[RADIUS], y[NORMAL]
    for scale in (1e-4, 1e-2, 0.3):
        for _ in range(100):
            # Turn the orthonormal pair (u, n) by a small random rotation
            # and change r: every sample is feasible.
            w = rng.normal(size=3) * scale
            angle = np.linalg.norm(w)
            k = w / angle
            K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
            r_s = max(MinFeasibleRadius(L), r + rng.normal() * scale)
            sample = _Feasible(F, r_s, R @ u, R @ n)
            assert _Distance(sample, y_d) >= best - 1e-12
        # Feasible targets near y_d itself (its own normal, F's direction).
        assert _Distance(_RandomFeasible(rng, F, L), y_d) >= best - 1e-12


@pytest.mark.parametrize("seed", range(8))
def test_the_projection_agrees_with_slsqp(seed):
    rng, F, L, y_d = _Problem(seed)
    r_min = MinFeasibleRadius(L)
    constraints = [
        {"type": "eq", "fun": lambda x: np.linalg.norm(x[4:]) - 1.0},
        {"type": "eq", "fun": lambda x: (F - x[1:4]) @ x[4:]},
        {"type": "eq", "fun": lambda x: np.linalg.norm(F - x[1:4]) - x[0]},
        {"type": "ineq", "fun": lambda x: x[0] - r_min},
    ]
    best = np.inf
    for _ in range(6):
        result = minimize(
            lambda x: np.sum((x - y_d) ** 2),
            y_d + rng.normal(size=7) * 0.1,
            constraints=constraints,
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        if result.success:
            best = min(best, result.fun)
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    assert np.isfinite(best)
    assert np.sum((y - y_d) ** 2) <= best + 1e-10


def test_a_small_radius_is_raised_to_where_the_rod_fits():
    F, L = np.array([0.1, 0.2, 0.0]), 0.5
    # A circle through F, but far too small for a 0.5 m rod.
    y_d = np.array([0.03, 0.1, 0.23, 0.0, 0.0, 0.0, 1.0])
    with pytest.raises(InfeasibleShapeError, match="does not fit"):
        _Model(F, L).CheckTargetFeasible(y_d)
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    assert y[RADIUS] == pytest.approx(L / (2 * np.pi) * (1 + SWEEP_MARGIN))
    _AssertFeasible(y, F, L)
    # The plane and the direction from F to the centre are kept.
    np.testing.assert_allclose(y[NORMAL], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(
        (y[CENTER] - F) / y[RADIUS], [0, 1, 0], atol=1e-12
    )


def test_a_centre_off_the_plane_of_f_is_moved_into_it():
    F, L = np.zeros(3), 0.5
    # F 3 cm below the arc's plane (z = 0.03), on its circle's cylinder.
    y_d = np.array([0.16, 0.16, 0.0, 0.03, 0.0, 0.0, 1.0])
    with pytest.raises(InfeasibleShapeError, match="from the target circle"):
        _Model(F, L).CheckTargetFeasible(y_d)
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    _AssertFeasible(y, F, L)
    assert _Distance(y, y_d) < 0.03


@pytest.mark.parametrize(
    "y_d",
    [
        # The centre at F: every direction from it is as good.
        [0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        # F - p_C along n: the plane must turn or slide.
        [0.2, 0.0, 0.0, -0.2, 0.0, 0.0, 1.0],
        # n of the wrong length.
        [0.2, 0.2, 0.0, 0.0, 0.0, 0.0, 3.0],
    ],
)
def test_degenerate_targets_project_to_feasible_ones(y_d):
    F, L = np.zeros(3), 0.5
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    _AssertFeasible(y, F, L)


def test_the_printed_yaml_loads_and_stays_feasible():
    rng, F, L, y_d = _Problem(3)
    y = NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    text = FormatTargetYaml(y)
    assert "\n" not in text
    # The command line prints an error on one line, whitespace collapsed.
    loaded = yaml_load(data=" ".join(text.split()))
    assert loaded["target"]["kind"] == "explicit"
    printed = np.array(loaded["target"]["y_desired"])
    np.testing.assert_allclose(printed, y, atol=5e-7)
    _Model(F, L).CheckTargetFeasible(printed, tol=1e-5)
    # At the smallest radius too: the margin survives the rounding.
    tight = NearestFeasibleTarget(
        [0.01, *F, 0.0, 0.0, 1.0], p_WF=F, arc_length=L
    )
    printed = yaml_load(data=FormatTargetYaml(tight))["target"]["y_desired"]
    _Model(F, L).CheckTargetFeasible(np.array(printed), tol=1e-5)


@pytest.mark.parametrize(
    "y_d, F, L, match",
    [
        ([0.1] * 6, np.zeros(3), 0.5, "7 finite numbers"),
        ([0.1, 0, 0, 0, 0, 0, np.nan], np.zeros(3), 0.5, "7 finite numbers"),
        ([0.1, 0, 0, 0, 0, 0, 0], np.zeros(3), 0.5, "normal n is zero"),
        ([0.1, 0, 0, 0, 0, 0, 1], np.zeros(2), 0.5, "p_WF"),
        ([0.1, 0, 0, 0, 0, 0, 1], np.zeros(3), 0.0, "arc_length"),
    ],
)
def test_malformed_inputs_are_refused(y_d, F, L, match):
    with pytest.raises(TargetProjectionError, match=match) as info:
        NearestFeasibleTarget(y_d, p_WF=F, arc_length=L)
    assert isinstance(info.value, ShapeServoError)
