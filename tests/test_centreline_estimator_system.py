"""Tests of perception.centreline_estimator.CentrelineEstimator (ports,
state, refusals mapped to FitStatus codes, stale bookkeeping)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.perception.centreline import (
    CentrelineParams,
    CentrelineRefusal,
    EstimateCentreline,
)
from drake_shapeservo.perception.centreline.spline import (
    ResampleByArcLength,
)
from drake_shapeservo.perception.centreline.synthetic import (
    SampleVisibleTube,
)
from drake_shapeservo.perception.centreline_estimator import (
    STATUS_CODE_OF_REFUSAL,
    CentrelineEstimator,
    CentrelineEstimatorError,
    CentrelineJumpAllowance,
)

R_ROD = 0.01
L = 0.5
P_WC = np.array([-0.21, 0.95, 0.05])
PERIOD = 1.0 / 30.0


def _HalfCircle(n=2000):
    phi = np.linspace(np.pi, 2 * np.pi, n)
    return np.array([-0.209, 0.30, 0.0]) + 0.159 * np.column_stack(
        [np.cos(phi), 0 * phi, np.sin(phi)]
    )


def _Frame(p, t) -> RigidTransform:
    t = np.asarray(t, float) / np.linalg.norm(t)
    return RigidTransform(RotationMatrix.MakeFromOneVector(t, 2), p)


CURVE = _HalfCircle()
X_WF = _Frame(CURVE[0], CURVE[1] - CURVE[0])
X_WG = _Frame(CURVE[-1], CURVE[-1] - CURVE[-2])
X_WC = RigidTransform(P_WC)
LENGTH = float(np.sum(np.linalg.norm(np.diff(CURVE, axis=0), axis=1)))


def _Cloud(seed=0):
    rng = np.random.default_rng(seed)
    points = SampleVisibleTube(
        CURVE, radius=R_ROD, p_WC=P_WC, spacing=0.003, noise=5e-4, rng=rng
    )
    keep = (np.linalg.norm(points - CURVE[0], axis=1) > 0.04) & (
        np.linalg.norm(points - CURVE[-1], axis=1) > 0.015
    )
    return points[keep]


def _Dut(M=10, **kwargs):
    args = dict(
        length=LENGTH,
        radius=R_ROD,
        X_WF=X_WF,
        params=CentrelineParams(num_points=M),
        period=PERIOD,
    )
    args.update(kwargs)
    return CentrelineEstimator(**args)


def _Step(dut, context, points, t, X_WG=X_WG):
    context.SetTime(t)
    dut.get_rod_points_input_port().FixValue(context, points)
    dut.get_X_WG_measured_input_port().FixValue(context, X_WG)
    dut.get_X_WC_input_port().FixValue(context, X_WC)
    state = context.Clone().get_mutable_state()
    dut.CalcForcedUnrestrictedUpdate(context, state)
    context.SetAbstractState(0, state.get_abstract_state(0).get_value())
    return (
        np.array(dut.get_centreline_output_port().Eval(context)),
        dut.get_centreline_status_output_port().Eval(context),
    )


def test_ports():
    dut = _Dut(M=7)
    assert dut.num_input_ports() == 3
    names = [dut.get_input_port(i).get_name() for i in range(3)]
    assert names == ["rod_points", "X_WG_measured", "X_WC"]
    assert dut.get_centreline_output_port().get_name() == "centreline"
    assert dut.get_centreline_output_port().size() == 21
    assert (
        dut.get_centreline_status_output_port().get_name()
        == "centreline_status"
    )
    assert dut.num_points == 7
    assert not dut.HasAnyDirectFeedthrough()


def test_before_any_estimate_nan_and_invalid():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    assert np.all(np.isnan(dut.get_centreline_output_port().Eval(context)))
    status = dut.get_centreline_status_output_port().Eval(context)
    assert isinstance(status, FitStatus)
    assert not status.valid and status.code == FitStatusCode.NO_FIT_YET


def test_valid_frame_gives_the_pure_estimate_point_major():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    cloud = _Cloud()
    points, status = _Step(dut, context, cloud, 0.5)
    expected = EstimateCentreline(
        cloud,
        X_WF=X_WF,
        X_WG=X_WG,
        X_WC=X_WC,
        length=LENGTH,
        radius=R_ROD,
        params=CentrelineParams(),
    )
    np.testing.assert_array_equal(points, expected.points.reshape(-1))
    # Point-major: the last three entries are G.
    np.testing.assert_allclose(points[-3:], X_WG.translation(), atol=1e-12)
    truth = ResampleByArcLength(CURVE, np.arange(1, 11) / 10)
    assert np.abs(points.reshape(-1, 3) - truth).max() < 2e-3
    assert status.valid and status.code == FitStatusCode.OK
    assert status.time == status.last_valid_time == 0.5
    assert status.num_points == len(cloud)
    assert status.rms_distance == expected.rms_distance
    assert status.inlier_fraction == expected.inlier_fraction
    assert status.iterations == expected.iterations >= 1
    assert dut.GetLastValidEstimate(context).length == expected.length


def test_refused_frame_keeps_the_last_estimate_and_marks_invalid():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    good, _ = _Step(dut, context, _Cloud(), 0.2)
    points, status = _Step(dut, context, _Cloud()[:10], 0.3)
    np.testing.assert_array_equal(points, good)
    assert not status.valid
    assert status.code == FitStatusCode.TOO_FEW_POINTS
    assert "rod points" in status.message
    assert status.time == 0.3 and status.last_valid_time == 0.2
    # A second refusal still remembers the last valid time.
    _, status = _Step(dut, context, np.zeros((0, 3)), 0.4)
    assert status.last_valid_time == 0.2 and status.num_points == 0


def test_gap_and_bad_input_codes():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    cloud = _Cloud()
    # Drop the middle third of the rod: a gap longer than 0.15 L.
    middle = (cloud[:, 2] < -0.1) & (np.abs(cloud[:, 0] + 0.209) < 0.1)
    _, status = _Step(dut, context, cloud[~middle], 0.1)
    assert status.code == FitStatusCode.GAP and not status.valid
    far = RigidTransform(X_WG.rotation(), X_WF.translation() + [0.6, 0, 0])
    _, status = _Step(dut, context, cloud, 0.2, X_WG=far)
    assert status.code == FitStatusCode.BAD_INPUT


def test_every_refusal_has_its_own_status_code():
    assert set(STATUS_CODE_OF_REFUSAL) == set(CentrelineRefusal)
    codes = list(STATUS_CODE_OF_REFUSAL.values())
    assert len(set(codes)) == len(codes)
    assert FitStatusCode.OK not in codes
    assert FitStatusCode.NO_FIT_YET not in codes


def test_periodic_updates_in_a_diagram():
    builder = DiagramBuilder()
    dut = builder.AddSystem(_Dut(offset=1e-3))
    for value, port in (
        (_Cloud(), dut.get_rod_points_input_port()),
        (X_WG, dut.get_X_WG_measured_input_port()),
        (X_WC, dut.get_X_WC_input_port()),
    ):
        source = builder.AddSystem(
            ConstantValueSource(port.Allocate().__class__.Make(value))
        )
        builder.Connect(source.get_output_port(), port)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(2.5 * PERIOD)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    status = dut.get_centreline_status_output_port().Eval(context)
    assert status.valid
    assert status.time == pytest.approx(2 * PERIOD + 1e-3)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(length=0.0), "length"),
        (dict(radius=np.nan), "radius"),
        (dict(period=0.0), "period"),
        (dict(offset=PERIOD), "offset"),
        (dict(X_WF=np.eye(4)), "X_WF"),
        (dict(params=None), "params"),
    ],
)
def test_bad_arguments_are_refused(change, match):
    with pytest.raises(CentrelineEstimatorError, match=match):
        _Dut(**change)


def _Bulged(height, seed=1):
    """A cloud of CURVE bulged out of its plane (y) by height [m] in the
    middle, F, G and the end tangents unchanged."""
    phase = np.linspace(0.0, 1.0, len(CURVE))
    bulge = height * np.sin(np.pi * phase) ** 2
    curve = CURVE + bulge[:, None] * np.array([0.0, 1.0, 0.0])
    rng = np.random.default_rng(seed)
    points = SampleVisibleTube(
        curve, radius=R_ROD, p_WC=P_WC, spacing=0.003, noise=5e-4, rng=rng
    )
    keep = (np.linalg.norm(points - CURVE[0], axis=1) > 0.04) & (
        np.linalg.norm(points - CURVE[-1], axis=1) > 0.015
    )
    return points[keep]


def test_a_jump_the_grasp_cannot_explain_is_refused_until_stale():
    dut = _Dut()
    context = dut.CreateDefaultContext()
    first, status = _Step(dut, context, _Cloud(), 0.0)
    assert status.valid
    # The rod's middle 25 mm off with the grasp still: an outlier (the
    # allowance is max_jump, 10 mm, for one period).
    points, status = _Step(dut, context, _Bulged(0.025), PERIOD)
    assert not status.valid
    assert status.code == FitStatusCode.JUMP
    assert "moved" in status.message and "outlier" in status.message
    assert status.last_valid_time == 0.0
    np.testing.assert_array_equal(points, first)
    # An ordinary frame after it is accepted (measured against the last
    # accepted estimate, not the refused one).
    _, status = _Step(dut, context, _Cloud(seed=3), 2 * PERIOD)
    assert status.valid
    # The allowance grows while the estimate is stale: three periods
    # later the same shape (25 mm < 3 x 10 mm) is accepted.
    _, status = _Step(dut, context, _Bulged(0.025), 3 * PERIOD)
    assert not status.valid
    _, status = _Step(dut, context, _Bulged(0.025), 5 * PERIOD)
    assert status.valid, status.message
    # Without the guard every frame is taken.
    unguarded = _Dut(params=CentrelineParams(max_jump=np.inf))
    context = unguarded.CreateDefaultContext()
    _Step(unguarded, context, _Cloud(), 0.0)
    _, status = _Step(unguarded, context, _Bulged(0.025), PERIOD)
    assert status.valid


def test_jump_allowance_counts_the_grasp_motion_and_the_periods():
    params = CentrelineParams()
    X_WG_last = RigidTransform(RotationMatrix.MakeXRotation(0.3), [0, 0, 0.1])
    moved = RigidTransform(
        RotationMatrix.MakeXRotation(0.3) @ RotationMatrix.MakeZRotation(0.02),
        [0.003, -0.004, 0.1],
    )
    dut = CentrelineJumpAllowance(
        params, length=0.5, periods=1.0, X_WG_last=X_WG_last, X_WG=moved
    )
    expected = params.max_jump + params.jump_motion_gain * (0.005 + 0.5 * 0.02)
    assert dut == pytest.approx(expected)
    # Periods round up; fewer than one count as one.
    still = dict(length=0.5, X_WG_last=X_WG_last, X_WG=X_WG_last)
    assert CentrelineJumpAllowance(
        params, periods=2.2, **still
    ) == pytest.approx(3 * params.max_jump)
    assert CentrelineJumpAllowance(
        params, periods=0.5, **still
    ) == pytest.approx(params.max_jump)


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan])
def test_max_jump_must_be_positive(value):
    with pytest.raises(ValueError, match="max_jump"):
        CentrelineParams(max_jump=value).Validate()
