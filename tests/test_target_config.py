"""Tests of explicit targets: the normal's tolerance and the refusal of an
infeasible target with the nearest feasible one (scenario.target,
targets.shapes.ResolveTarget)."""

import dataclasses as dc
import re
import warnings

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_shapeservo.common.arc_feature import CENTER, NORMAL, RADIUS
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import (
    LoadScenario,
    LoadScenarioFromString,
    ScenarioError,
)
from drake_shapeservo.scenario.target import (
    NORMAL_EXACT_TOLERANCE,
    NORMAL_NORMALIZE_TOLERANCE,
    NormalizedExplicitTarget,
    TargetConfig,
    TargetConfigError,
    TargetNormalizedWarning,
)
from drake_shapeservo.targets.shapes import (
    MeasuredShape,
    MeasureShape,
    ResolveTarget,
    TargetError,
)

_Y = [0.16, -0.2, 0.3, 0.0, 0.0, 1.0, 0.0]


def _WithNormalNorm(norm: float) -> list[float]:
    y = np.array(_Y)
    y[NORMAL] *= norm
    return y.tolist()


@pytest.mark.parametrize("norm", [1.0, 1.0 + 0.9e-4, 1.0 - 0.9e-4])
def test_a_unit_normal_is_used_as_given(norm):
    y, note = NormalizedExplicitTarget(_WithNormalNorm(norm))
    assert note is None
    np.testing.assert_array_equal(y, _WithNormalNorm(norm))


@pytest.mark.parametrize("norm", [0.992, 1.015, 0.98 + 1e-9, 1.0 + 2e-4])
def test_a_normal_within_two_percent_is_normalised(norm):
    y, note = NormalizedExplicitTarget(_WithNormalNorm(norm))
    np.testing.assert_allclose(np.linalg.norm(y[NORMAL]), 1.0, atol=1e-15)
    np.testing.assert_allclose(y[NORMAL], np.array(_Y)[NORMAL], atol=1e-15)
    np.testing.assert_array_equal(y[: NORMAL.start], _Y[: NORMAL.start])
    # The note names the value and what was done.
    assert f"|n| = {norm:.6f}" in note
    assert "normalised to n = [0.0, 1.0, 0.0]" in note
    assert "target.y_desired" in note


@pytest.mark.parametrize("norm", [0.98 - 1e-6, 1.021, 0.5, 3.0])
def test_a_normal_beyond_two_percent_is_refused(norm):
    with pytest.raises(TargetConfigError, match="y_desired") as info:
        NormalizedExplicitTarget(_WithNormalNorm(norm))
    message = str(info.value)
    assert f"|n| = {norm:.6f}" in message
    assert "unit normal" in message
    assert isinstance(info.value, ShapeServoError)
    assert isinstance(info.value, ValueError)


def test_the_tolerances():
    assert NORMAL_NORMALIZE_TOLERANCE == 0.02
    assert 0 < NORMAL_EXACT_TOLERANCE < NORMAL_NORMALIZE_TOLERANCE


@pytest.mark.parametrize(
    "y, match",
    [
        ([0.0, 0, 0, 0, 0, 1, 0], "radius"),
        ([-0.1, 0, 0, 0, 0, 1, 0], "radius"),
        ([0.1, 0, 0, 0, 0, 1, np.nan], "finite"),
        ([0.1, 0, 0, 0, 0, 0, 0], r"\|n\| = 0.000000"),
    ],
)
def test_malformed_explicit_targets_are_refused(y, match):
    with pytest.raises(TargetConfigError, match=match):
        NormalizedExplicitTarget(y)


def _Inline(y) -> str:
    return f"s: {{target: {{kind: explicit, y_desired: {list(y)}}}}}"


def test_loading_refuses_a_normal_beyond_two_percent_naming_the_key():
    with pytest.raises(
        ScenarioError, match=r"'s': target\.y_desired: .*\|n\| = 1\.050000"
    ):
        LoadScenarioFromString(_Inline(_WithNormalNorm(1.05)), "s")
    with pytest.raises(ScenarioError, match=r"target\.y_desired: .*radius"):
        LoadScenarioFromString(_Inline([-0.1, 0, 0, 0, 0, 1, 0]), "s")


def test_loading_accepts_a_normal_within_two_percent_quietly():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dut = LoadScenarioFromString(_Inline(_WithNormalNorm(0.992)), "s")
    # Loading checks; resolving the target normalises (and warns).
    assert dut.target.y_desired == _WithNormalNorm(0.992)


def _ArcShape(p_WF, *, r=0.16, sweep=2.5) -> tuple[np.ndarray, MeasuredShape]:
    """A rod lying exactly on an arc from F, as if measured (no camera)."""
    n = np.array([0.0, 1.0, 0.0])
    u = np.array([-1.0, 0.0, 0.0])  # from the centre to F
    v = np.cross(n, u)
    p_C = p_WF - r * u
    phi = np.linspace(0.0, sweep, 60)[:, None]
    points = p_C + r * (np.cos(phi) * u + np.sin(phi) * v)
    y = np.concatenate([[r], p_C, n])
    shape = MeasuredShape(
        q=np.zeros(6),
        y=y,
        y_std=np.zeros(7),
        points=points[1:-1],
        X_WE=RigidTransform(points[-1]),
        centerline=points,
    )
    return y, shape


@pytest.fixture(scope="module")
def base():
    return LoadScenario("paper_bend")


def _Explicit(scenario, y):
    return dc.replace(
        scenario, target=TargetConfig(kind="explicit", y_desired=list(y))
    )


def _F(scenario) -> np.ndarray:
    return scenario.X_WF.GetDeterministicValue().translation()


def test_resolving_normalises_a_near_unit_normal_with_a_warning(base):
    y0, initial = _ArcShape(_F(base))
    y_d = y0.copy()
    y_d[NORMAL] *= 0.992
    with pytest.warns(TargetNormalizedWarning, match=r"\|n\| = 0\.992000"):
        resolved = ResolveTarget(_Explicit(base, y_d), initial=initial)
    np.testing.assert_allclose(resolved, y0, atol=1e-15)
    # A unit normal resolves without a warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(
            ResolveTarget(_Explicit(base, y0), initial=initial), y0
        )


def test_resolving_refuses_a_far_from_unit_normal_before_measuring(base):
    y0, _ = _ArcShape(_F(base))
    y_d = y0.copy()
    y_d[NORMAL] *= 1.03
    # No initial shape: the normal is refused before anything is measured.
    with pytest.raises(TargetError, match=r"\|n\| = 1\.030000"):
        ResolveTarget(_Explicit(base, y_d))


_PASTE = re.compile(r"paste into the scenario: (target: \{.*\})$")


def _PastedTarget(message: str) -> TargetConfig:
    """The target a user gets by pasting the message's YAML into a file."""
    # The command line prints the message on one line.
    (text,) = _PASTE.findall(" ".join(message.split()))
    return LoadScenarioFromString(f"s: {{{text}}}", "s").target


@pytest.mark.parametrize(
    "change",
    [
        "centre_off_plane",
        "centre_moved",
        "radius_too_small",
    ],
)
def test_an_infeasible_target_is_refused_with_the_nearest_to_paste(
    base, change
):
    y0, initial = _ArcShape(_F(base))
    y_d = y0.copy()
    if change == "centre_off_plane":
        y_d[CENTER] += 0.03 * y0[NORMAL]
    elif change == "centre_moved":
        y_d[CENTER] += [0.02, 0.0, -0.015]
    else:
        y_d[RADIUS] = 0.05
        y_d[CENTER] = _F(base) - 0.05 * np.array([-1.0, 0.0, 0.0])
    with pytest.raises(TargetError, match="not a shape this rod can take"):
        ResolveTarget(_Explicit(base, y_d), initial=initial)
    try:
        ResolveTarget(_Explicit(base, y_d), initial=initial)
    except TargetError as e:
        message = str(e)
    assert "The nearest feasible target" in message
    pasted = _PastedTarget(message)
    assert pasted.kind == "explicit"
    # Pasted, it is accepted as it is: no warning, no change.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        resolved = ResolveTarget(
            dc.replace(base, target=pasted), initial=initial
        )
    np.testing.assert_array_equal(resolved, pasted.y_desired)
    # It is no farther from y_d than the measured shape, which is feasible.
    assert np.linalg.norm(resolved - y_d) <= np.linalg.norm(y0 - y_d) + 1e-6


def test_a_target_measured_by_the_camera_is_refused_and_its_paste_accepted(
    base,
):
    # The arc model's F is the clamp point projected onto the first fitted
    # circle: the projection must use that F, or the pasted target fails.
    initial = MeasureShape(base, np.asarray(base.robot.q0))
    y_d = initial.y.copy()
    y_d[CENTER] += [0.0, 0.02, 0.01]
    with pytest.raises(TargetError) as info:
        ResolveTarget(_Explicit(base, y_d), initial=initial)
    assert "from the target circle" in str(info.value)
    pasted = _PastedTarget(str(info.value))
    resolved = ResolveTarget(dc.replace(base, target=pasted), initial=initial)
    np.testing.assert_array_equal(resolved, pasted.y_desired)
