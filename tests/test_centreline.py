"""Tests of drake_shapeservo.perception.centreline (docs/design.md 2.5).

Synthetic tubes (points on the visible side of a tube about a known curve,
with depth noise and outliers: ``centreline.synthetic``) check accuracy
against the known axis, the refusals, the arc-length spacing and the end
anchoring; one rendered frame of paper_bend's station checks the estimator
on the real pipeline (RenderEngineVtk depth, the D415 noise model, the
loop's cloud chain) against the plant's rod centreline.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
from drake_shapeservo.perception.centreline import (
    CentrelineError,
    CentrelineFitError,
    CentrelineGapError,
    CentrelineInputError,
    CentrelineOrderingError,
    CentrelineParams,
    CentrelineRefusal,
    EstimateCentreline,
    TooFewCentrelinePointsError,
)
from drake_shapeservo.perception.centreline.spline import (
    AnchoredControlPoints,
    CumulativeLength,
    Knots,
    ResampleByArcLength,
    SampledBasis,
)
from drake_shapeservo.perception.centreline.synthetic import (
    SampleVisibleTube,
)

R_ROD = 0.01
P_WC = np.array([-0.21, 0.95, 0.05])  # paper_bend's camera position


def _HalfCircle(n=2000):
    """paper_bend's U: a half circle of radius 0.159 m in the plane y = 0.3,
    from F = (-0.368, 0.3, 0) down and round to G = (-0.05, 0.3, 0)."""
    phi = np.linspace(np.pi, 2 * np.pi, n)
    return np.array([-0.209, 0.30, 0.0]) + 0.159 * np.column_stack(
        [np.cos(phi), 0 * phi, np.sin(phi)]
    )


def _Hermite(p0, m0, p1, m1, n=2000):
    """A cubic Hermite curve (dense polyline) from p0 to p1 with end
    derivatives m0, m1 [m]."""
    u = np.linspace(0.0, 1.0, n)[:, None]
    return (
        (2 * u**3 - 3 * u**2 + 1) * p0
        + (u**3 - 2 * u**2 + u) * m0
        + (-2 * u**3 + 3 * u**2) * p1
        + (u**3 - u**2) * m1
    )


def _Frame(p, t) -> RigidTransform:
    """A pose at p whose +z is the unit tangent t."""
    t = np.asarray(t, float) / np.linalg.norm(t)
    return RigidTransform(RotationMatrix.MakeFromOneVector(t, 2), p)


def _Scene(curve, *, p_WC=P_WC):
    """EstimateCentreline's keyword arguments for a tube about curve."""
    tangents = np.diff(curve[[0, 1, -2, -1]], axis=0)
    return dict(
        X_WF=_Frame(curve[0], tangents[0]),
        X_WG=_Frame(curve[-1], tangents[2]),
        X_WC=RigidTransform(p_WC),
        length=float(CumulativeLength(curve)[-1]),
        radius=R_ROD,
    )


def _Cloud(curve, *, noise=1e-3, outliers=0, seed=0, p_WC=P_WC):
    """The loop's view of the tube: visible side, depth noise, the fixture
    (4 cm about F) and the finger tips (1.5 cm about G) excluded."""
    rng = np.random.default_rng(seed)
    points = SampleVisibleTube(
        curve,
        radius=R_ROD,
        p_WC=p_WC,
        spacing=0.003,
        noise=noise,
        num_outliers=outliers,
        rng=rng,
    )
    keep = (np.linalg.norm(points - curve[0], axis=1) > 0.04) & (
        np.linalg.norm(points - curve[-1], axis=1) > 0.015
    )
    return points[keep]


def _Truth(curve, M=10):
    return ResampleByArcLength(curve, np.arange(1, M + 1) / M)


def _Errors(curve, estimate):
    return np.linalg.norm(
        estimate.points - _Truth(curve, len(estimate.points)), axis=1
    )


def _Curves():
    """name -> axis: the U, an out-of-plane bend, an inflected S and a
    near-straight rod (all about 0.5 m long)."""
    F = np.array([-0.368, 0.30, 0.0])
    return {
        "u": _HalfCircle(),
        "out_of_plane": _Hermite(
            F, [0, 0, -0.5], [-0.06, 0.36, -0.02], [0.3, 0.1, 0.45]
        ),
        "inflected": _Hermite(
            F, [0, 0, -0.45], [-0.05, 0.30, -0.12], [0.45, 0.0, 0.0]
        ),
        "near_straight": _Hermite(
            F, [0.5, 0, 0], F + [0.495, 0, -0.01], [0.5, 0, 0]
        ),
    }


@pytest.mark.parametrize("name", list(_Curves()))
@pytest.mark.parametrize("noise", [0.5e-3, 2e-3])
def test_error_is_bounded_by_the_noise(name, noise):
    curve = _Curves()[name]
    dut = EstimateCentreline(_Cloud(curve, noise=noise), **_Scene(curve))
    errors = _Errors(curve, dut)
    # The axis from one side of a tube with depth noise sigma: the point
    # errors stay well below sigma (hundreds of surface points per point).
    assert np.max(errors) < 0.6 * noise + 1.5e-4, errors
    # The residual is the depth noise's component along the surface
    # normal, which turns away from the line of sight across the tube.
    assert 0.5 * noise < dut.rms_distance < noise
    assert dut.inlier_fraction > 0.95
    assert dut.length == pytest.approx(_Scene(curve)["length"], rel=5e-3)


def test_noise_free_tube_is_recovered_to_the_spline_resolution():
    curve = _HalfCircle()
    dut = EstimateCentreline(_Cloud(curve, noise=0.0), **_Scene(curve))
    assert np.max(_Errors(curve, dut)) < 1e-4
    assert dut.rms_distance < 1e-4


def test_tube_correction_moves_the_curve_from_the_surface_to_the_axis():
    # The visible surface lies about r in front of the axis: a fit of the
    # points themselves would be ~r off. The estimate is on the axis.
    curve = _HalfCircle()
    cloud = _Cloud(curve, noise=1e-3)
    dut = EstimateCentreline(cloud, **_Scene(curve))
    assert np.max(_Errors(curve, dut)) < 1e-3
    towards_camera = P_WC - _Truth(curve)
    towards_camera /= np.linalg.norm(towards_camera, axis=1, keepdims=True)
    offset = np.einsum("ij,ij->i", dut.points - _Truth(curve), towards_camera)
    assert np.max(np.abs(offset[:-1])) < 0.05 * R_ROD


@pytest.mark.parametrize("loss", ["cauchy", "huber"])
def test_outliers_are_rejected(loss):
    curve = _HalfCircle()
    cloud = _Cloud(curve, noise=1e-3, outliers=150)
    dut = EstimateCentreline(
        cloud, **_Scene(curve), params=CentrelineParams(loss=loss)
    )
    assert np.max(_Errors(curve, dut)) < 1e-3
    # About 150 of ~1100 points are outliers; a few fall inside the tube.
    assert 0.82 < dut.inlier_fraction < 0.95
    # The linear loss is pulled away by the same outliers (the robust
    # weights are what reject them): far worse, or refused.
    try:
        linear = EstimateCentreline(
            cloud, **_Scene(curve), params=CentrelineParams(loss="linear")
        )
    except CentrelineFitError:
        return
    assert np.max(_Errors(curve, linear)) > 2 * np.max(_Errors(curve, dut))


def test_near_straight_rod_refused_by_the_arc_fit_is_estimated():
    curve = _Curves()["near_straight"]
    cloud = _Cloud(curve, noise=1e-3)
    with pytest.raises(ArcFitError, match="too straight"):
        FitArc(cloud, tube_radius=R_ROD)
    dut = EstimateCentreline(cloud, **_Scene(curve))
    assert np.max(_Errors(curve, dut)) < 1e-3


@pytest.mark.parametrize("M", [1, 4, 10, 25])
def test_points_are_equally_spaced_in_arc_length_from_F(M):
    curve = _Curves()["inflected"]
    scene = _Scene(curve)
    dut = EstimateCentreline(
        _Cloud(curve), **scene, params=CentrelineParams(num_points=M)
    )
    assert dut.points.shape == (M, 3)
    L = scene["length"]
    np.testing.assert_allclose(dut.arc_lengths, L * np.arange(1, M + 1) / M)
    # Where the points lie on the true curve: their feet's arc lengths.
    s_true = CumulativeLength(curve)
    feet = np.argmin(
        np.linalg.norm(curve[None, :, :] - dut.points[:, None, :], axis=2),
        axis=1,
    )
    np.testing.assert_allclose(s_true[feet], dut.arc_lengths, atol=1.5e-3)


def test_curve_is_anchored_at_F_and_G_with_their_tangents():
    curve = _Curves()["out_of_plane"]
    scene = _Scene(curve)
    dut = EstimateCentreline(_Cloud(curve), **scene)
    P = dut.control_points
    p_WF, p_WG = scene["X_WF"].translation(), scene["X_WG"].translation()
    np.testing.assert_array_equal(P[0], p_WF)
    np.testing.assert_array_equal(P[-1], p_WG)
    t_F = scene["X_WF"].rotation().col(2)
    t_G = scene["X_WG"].rotation().col(2)
    np.testing.assert_allclose(
        (P[1] - P[0]) / np.linalg.norm(P[1] - P[0]), t_F, atol=1e-12
    )
    np.testing.assert_allclose(
        (P[-1] - P[-2]) / np.linalg.norm(P[-1] - P[-2]), t_G, atol=1e-12
    )
    # The last point is G itself; the curve's samples start at F.
    np.testing.assert_allclose(dut.points[-1], p_WG, atol=1e-12)
    samples = SampledBasis.Make(CentrelineParams().num_intervals).B @ P
    np.testing.assert_allclose(samples[0], p_WF, atol=1e-12)
    # A grasp pose off the rod's true end moves the estimate with it.
    moved = dict(
        scene,
        X_WG=RigidTransform(scene["X_WG"].rotation(), p_WG + [0.004, 0, 0]),
    )
    shifted = EstimateCentreline(_Cloud(curve), **moved)
    np.testing.assert_allclose(shifted.points[-1], p_WG + [0.004, 0, 0])


def test_anchored_spline_has_the_ends_and_end_speed_L():
    # Checked against scipy's own B-spline and its derivative.
    from scipy.interpolate import BSpline

    basis = SampledBasis.Make(10)
    t_F = np.array([0.0, 0.6, -0.8])
    t_G = np.array([1.0, 0.0, 0.0])
    P = AnchoredControlPoints(
        basis, p_WF=np.zeros(3), t_F=t_F, p_WG=np.ones(3), t_G=t_G, length=0.5
    )
    spline = BSpline(Knots(10), P, 3)
    np.testing.assert_allclose(spline(0.0), np.zeros(3), atol=1e-15)
    np.testing.assert_allclose(spline(1.0), np.ones(3), atol=1e-15)
    np.testing.assert_allclose(spline.derivative()(0.0), 0.5 * t_F, atol=1e-12)
    np.testing.assert_allclose(spline.derivative()(1.0), 0.5 * t_G, atol=1e-12)
    np.testing.assert_allclose(basis.B @ P, spline(basis.u), atol=1e-12)
    np.testing.assert_allclose(basis.B.sum(axis=1), 1.0)


def _Loop():
    """A rod that loops over itself: a trochoid in the x-z plane whose two
    strands cross, one 2.2 cm (the rod's diameter and a bit) nearer the
    camera than the other there."""
    t = np.linspace(0.0, 1.0, 3000)
    x = 0.3 * t + 0.1 * np.sin(2 * np.pi * t)
    z = -0.1 * (1 - np.cos(2 * np.pi * t))
    # The crossing: x(t1) = x(1 - t1) for t1 < 0.5.
    gap = x - x[::-1]
    t1 = t[np.flatnonzero(np.diff(np.sign(gap[: len(t) // 2 - 10])))[0]]
    y = 0.30 + 0.022 * (0.5 - t) / (0.5 - t1) / 2
    return np.column_stack([x - 0.3, y, z])


def test_crossing_loop_is_refused_as_unordered():
    curve = _Loop()
    with pytest.raises(CentrelineOrderingError) as info:
        EstimateCentreline(_Cloud(curve), **_Scene(curve))
    assert info.value.code == CentrelineRefusal.UNORDERED
    assert "cannot be ordered" in str(info.value) or "short-cuts" in str(
        info.value
    )


def _WithGap(curve, start, stop, cloud):
    """The cloud without the points whose foot on the curve lies between
    the arc lengths start and stop [m]."""
    s = CumulativeLength(curve)
    feet = np.argmin(
        np.linalg.norm(curve[None, ::5, :] - cloud[:, None, :], axis=2), axis=1
    )
    s_points = s[::5][feet]
    return cloud[(s_points < start) | (s_points > stop)]


def test_big_gap_is_refused_and_a_small_one_is_bridged():
    curve = _HalfCircle()
    cloud = _Cloud(curve)
    with pytest.raises(CentrelineGapError, match="hidden") as info:
        EstimateCentreline(_WithGap(curve, 0.20, 0.32, cloud), **_Scene(curve))
    assert info.value.code == CentrelineRefusal.GAP
    # A 4 cm occlusion (max_gap is 7.5 cm on this rod) costs little.
    dut = EstimateCentreline(
        _WithGap(curve, 0.20, 0.24, cloud), **_Scene(curve)
    )
    assert np.max(_Errors(curve, dut)) < 1.5e-3
    assert 0.04 < dut.max_gap < 0.06
    # A hidden grasp end is a gap too.
    with pytest.raises(CentrelineGapError, match="grasp G"):
        EstimateCentreline(_WithGap(curve, 0.40, 0.6, cloud), **_Scene(curve))


def test_too_few_points_are_refused():
    curve = _HalfCircle()
    scene = _Scene(curve)
    cloud = _Cloud(curve)
    params = CentrelineParams(min_points=50)
    with pytest.raises(TooFewCentrelinePointsError, match="49 rod points"):
        EstimateCentreline(cloud[::20][:49], **scene, params=params)
    with pytest.raises(TooFewCentrelinePointsError, match="0 rod points"):
        EstimateCentreline(np.zeros((0, 3)), **scene)
    assert EstimateCentreline(cloud[::20][:50], **scene, params=params)


def test_a_curve_that_does_not_fit_the_rod_length_is_refused():
    # The points of a 0.5 m U given as a 0.6 m rod: the fitted curve is
    # ~17 % shorter than the rod.
    curve = _HalfCircle()
    scene = dict(_Scene(curve), length=0.6)
    with pytest.raises(CentrelineFitError, match="m long, the rod") as info:
        EstimateCentreline(_Cloud(curve), **scene)
    assert info.value.code == CentrelineRefusal.FIT_FAILED


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(points_W=np.zeros((10, 2))), "shape"),
        (dict(points_W=np.full((50, 3), np.nan)), "non-finite"),
        (dict(radius=0.06), "slender"),
        (dict(radius=-1.0), "radius must be positive"),
        (dict(length=0.2), "apart, more than the rod length 0.2 m allows"),
        (dict(X_WC=np.eye(4)), "RigidTransform"),
        (dict(params=CentrelineParams(loss="l1")), "loss"),
        (dict(params=CentrelineParams(num_points=0)), "num_points"),
    ],
)
def test_malformed_input_is_an_input_error(change, match):
    curve = _HalfCircle()
    kwargs = dict(points_W=_Cloud(curve)) | _Scene(curve) | change
    with pytest.raises(CentrelineInputError, match=match) as info:
        EstimateCentreline(kwargs.pop("points_W"), **kwargs)
    assert info.value.code == CentrelineRefusal.BAD_INPUT


def test_every_refusal_is_a_shape_servo_value_error_with_its_code():
    codes = {
        CentrelineInputError: CentrelineRefusal.BAD_INPUT,
        TooFewCentrelinePointsError: CentrelineRefusal.TOO_FEW_POINTS,
        CentrelineGapError: CentrelineRefusal.GAP,
        CentrelineOrderingError: CentrelineRefusal.UNORDERED,
        CentrelineFitError: CentrelineRefusal.FIT_FAILED,
    }
    for error, code in codes.items():
        assert issubclass(error, CentrelineError)
        assert issubclass(error, ShapeServoError)
        assert issubclass(error, ValueError)
        assert error("x").code == code
    assert len(set(codes.values())) == len(CentrelineRefusal)


def test_same_frame_same_estimate():
    curve = _Curves()["inflected"]
    cloud = _Cloud(curve)
    a = EstimateCentreline(cloud, **_Scene(curve))
    b = EstimateCentreline(cloud.copy(), **_Scene(curve))
    np.testing.assert_array_equal(a.points, b.points)
    assert a.Flattened().shape == (30,)
    np.testing.assert_array_equal(a.Flattened()[3:6], a.points[1])


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    yaw=st.floats(-np.pi, np.pi),
    bend=st.floats(0.1, 0.6),
    lift=st.floats(-0.15, 0.15),
)
def test_random_bends_seen_from_anywhere_in_front(seed, yaw, bend, lift):
    # A random planar-to-spatial bend (Hermite ends), the whole scene turned
    # about the vertical and moved: the estimate moves with it and stays
    # within the noise bound.
    F = np.zeros(3)
    G = np.array([bend, lift, -0.2])
    curve = _Hermite(F, [0, 0, -0.45], G, [0.0, 0.2, 0.45])
    R = RotationMatrix.MakeZRotation(yaw).matrix()
    shift = np.array([0.1, -0.2, 0.3])
    turned = curve @ R.T + shift
    # The camera 0.65 m in front of the rod's middle, on the turned side.
    middle = turned[len(turned) // 2]
    p_WC = middle + R @ np.array([0.0, 0.65, 0.1])
    cloud = _Cloud(turned, noise=1e-3, seed=seed, p_WC=p_WC)
    dut = EstimateCentreline(cloud, **_Scene(turned, p_WC=p_WC))
    assert np.max(_Errors(turned, dut)) < 1.2e-3


# The real pipeline: paper_bend's station (MultibodyPlant rod, VTK depth
# rendering, the D415 noise model), held at q0, one frame through the
# loop's cloud chain.


@pytest.fixture(scope="module")
def rendered_frame():
    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sim.station import GraspPoseAt, MakeSimulatedStation
    from drake_shapeservo.targets.shapes import MakeRodCloudExtractor

    scenario = LoadScenario("paper_bend")
    assert scenario.camera.config.noise_enabled
    station, _ = MakeSimulatedStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("ur3.position").FixValue(context, scenario.robot.q0)
    cfg = scenario.camera.config
    # Just after the fourth capture (the rod has settled in the weld).
    simulator.AdvanceTo(cfg.capture_offset + 3.0 / cfg.fps + 1e-4)
    depth = station.GetOutputPort("camera0.depth_image").Eval(context)
    X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
    q = station.GetOutputPort("ur3.position_measured").Eval(context)
    X_WE = GraspPoseAt(scenario, q)
    nodes = station.GetOutputPort("rod.centerline").Eval(context)
    points = MakeRodCloudExtractor(scenario).Extract(
        np.asarray(depth.data).squeeze(), X_WC, X_WE
    )
    return dict(
        scenario=scenario,
        points=points,
        X_WC=X_WC,
        X_WE=X_WE,
        nodes=np.asarray(nodes).reshape(-1, 3).copy(),
    )


def test_rendered_paper_bend_frame_matches_the_plant_centreline(
    rendered_frame,
):
    frame = rendered_frame
    scenario = frame["scenario"]
    dut = EstimateCentreline(
        frame["points"],
        X_WF=scenario.X_WF.GetDeterministicValue(),
        X_WG=frame["X_WE"],
        X_WC=frame["X_WC"],
        length=scenario.rod.length,
        radius=scenario.rod.radius,
    )
    truth = ResampleByArcLength(frame["nodes"], np.arange(1, 11) / 10)
    errors = np.linalg.norm(dut.points - truth, axis=1)
    # Measured 0.36 mm median, 0.6 mm at most (benchmarks/
    # centreline_benchmark.py); the rod's surface alone is 10 mm off.
    assert np.median(errors) < 0.8e-3
    assert np.max(errors) < 1.5e-3
    assert dut.num_points > 1000
    assert dut.inlier_fraction > 0.95
    assert dut.rms_distance < 2e-3
    assert dut.length == pytest.approx(scenario.rod.length, rel=0.01)
    # The wrong rod radius (the surface taken for the axis) is visibly
    # worse: the tube correction is what puts the points on the axis.
    thin = EstimateCentreline(
        frame["points"],
        X_WF=scenario.X_WF.GetDeterministicValue(),
        X_WG=frame["X_WE"],
        X_WC=frame["X_WC"],
        length=scenario.rod.length,
        radius=0.002,
        params=CentrelineParams(voxel_size=scenario.rod.radius),
    )
    thin_errors = np.linalg.norm(thin.points - truth, axis=1)
    assert np.median(thin_errors) > 4 * np.median(errors)


def _Block(centre, size, spacing=0.003):
    """Points filling an axis-aligned box (a robot link in the crop box) [m]."""
    axes = [
        np.arange(-h / 2, h / 2 + 1e-9, spacing) + c
        for c, h in zip(centre, size, strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_clutter_pieces_off_the_rod_are_dropped():
    # shape-30's pitched and rolled grasps put the UR3's links in the crop
    # box (the self filter is off with a given box): dense pieces of the
    # cloud off the rod, one within max_gap of it beside G (refused as
    # unordered before) and one larger than the rod 15 cm away (refused as
    # a gap). They are dropped and the rod is estimated as without them.
    curve = _HalfCircle()
    cloud = _Cloud(curve)
    clean = EstimateCentreline(cloud, **_Scene(curve))
    near = _Block(curve[-1] + [0.0, 0.0, 0.035], [0.05, 0.02, 0.02])
    far = _Block(curve[-1] + [0.05, 0.15, 0.05], [0.06, 0.05, 0.06])
    assert len(far) > len(cloud)
    for clutter in (near, far, np.vstack([near, far])):
        dut = EstimateCentreline(np.vstack([cloud, clutter]), **_Scene(curve))
        assert dut.num_clutter_points == len(clutter)
        assert dut.num_points == len(cloud) + len(clutter)
        assert np.max(_Errors(curve, dut)) < 1.5e-3
        np.testing.assert_allclose(dut.points, clean.points, atol=2e-4)
    assert clean.num_clutter_points == 0


def test_clutter_does_not_hide_a_crossing_or_a_gap():
    # The dropped pieces are those off the rod's path from F to G: a
    # crossing rod's strands lie on one piece and are still refused, and a
    # hidden stretch still leaves G unreachable.
    loop = _Loop()
    clutter = _Block(loop[-1] + [0.0, 0.12, 0.0], [0.05, 0.03, 0.05])
    with pytest.raises(CentrelineOrderingError):
        EstimateCentreline(np.vstack([_Cloud(loop), clutter]), **_Scene(loop))
    curve = _HalfCircle()
    hidden = _WithGap(curve, 0.20, 0.32, _Cloud(curve))
    near = _Block(curve[-1] + [0.0, 0.0, 0.035], [0.05, 0.02, 0.02])
    with pytest.raises(CentrelineGapError, match="hidden"):
        EstimateCentreline(np.vstack([hidden, near]), **_Scene(curve))


@pytest.fixture(scope="module")
def shape30_clutter_frame():
    """shape-30's task 3 at its target (grasp rolled 42 deg, pitched 20):
    one rendered frame through the loop's cloud chain with the given crop
    box (the UR3's wrist in the cloud) and with the self filter on (the
    arm removed), without the task's model mismatch."""
    import dataclasses as dc
    from pathlib import Path

    from drake_shapeservo.scenario import LoadScenarioFromString
    from drake_shapeservo.sweep.sampling import TaskSampler
    from drake_shapeservo.sweep.spec import LoadSweepSpec
    from drake_shapeservo.sweep.task import ScenarioName
    from drake_shapeservo.targets.shapes import (
        MakeRodCloudExtractor,
        RenderRodFrames,
    )

    spec_file = Path(__file__).parents[1] / "benchmarks/shape-30-model.yaml"
    spec, base = LoadSweepSpec(spec_file)
    # The target as drawn before shape-30 kept targets on the start's arm
    # configuration (4c94d5b redraws it): only its frame matters here.
    spec = dc.replace(spec, max_joint_move=None, holding=None)
    task = TaskSampler(spec, base).Sample(3)
    scenario = LoadScenarioFromString(
        task.scenario_yaml, ScenarioName(task.scenario_yaml)
    )
    scenario = dc.replace(scenario, faults=type(scenario.faults)())
    q = np.asarray(scenario.target.q_taught)
    frames = RenderRodFrames(scenario, q, num_frames=1)
    clouds = {}
    for self_filter in ("auto", "on"):
        scenario.perception.filters.self_filter = self_filter
        clouds[self_filter] = MakeRodCloudExtractor(scenario).Extract(
            frames.depths[0], frames.X_WC, frames.X_WE, q
        )
    return scenario, frames, clouds


def test_rendered_frame_with_the_arm_in_the_crop_box(shape30_clutter_frame):
    scenario, frames, clouds = shape30_clutter_frame
    args = dict(
        X_WF=scenario.X_WF.GetDeterministicValue(),
        X_WG=frames.X_WE,
        X_WC=frames.X_WC,
        length=scenario.rod.length,
        radius=scenario.rod.radius,
    )
    truth = ResampleByArcLength(frames.centerline, np.arange(1, 11) / 10)
    dut = EstimateCentreline(clouds["auto"], **args)
    # Measured: 1190 of 2474 points are the wrist; 0.7-0.9 mm at most.
    assert dut.num_clutter_points > 0.3 * dut.num_points
    assert np.max(np.linalg.norm(dut.points - truth, axis=1)) < 1.5e-3
    # The self filter removes the arm upstream: the same rod, no clutter.
    filtered = EstimateCentreline(clouds["on"], **args)
    assert filtered.num_clutter_points == 0
    np.testing.assert_allclose(dut.points, filtered.points, atol=5e-4)


@pytest.mark.parametrize("short", [0.0, 0.01, 0.03])
def test_taut_rod_with_chord_past_the_believed_length_is_straight(short):
    # A near-straight rod (chord 0.999 of its length) whose believed length
    # is up to 3 % short (shape-30's model mismatch): the chord is past the
    # believed L, still a straight rod, not an error (the taut loop was
    # refused every frame here). The points lie at equal fractions of the
    # fitted curve's length, so they stay on the true ones.
    F = np.array([-0.368, 0.30, 0.0])
    curve = _Hermite(F, [0.5, 0, 0], F + [0.4995, 0, -0.004], [0.5, 0, 0])
    true_length = float(CumulativeLength(curve)[-1])
    chord = np.linalg.norm(curve[-1] - curve[0])
    assert chord / true_length > 0.998
    believed = true_length * (1.0 - short)
    scene = dict(_Scene(curve), length=believed)
    dut = EstimateCentreline(_Cloud(curve, noise=5e-4), **scene)
    assert np.max(_Errors(curve, dut)) < 1e-3
    assert dut.length == pytest.approx(true_length, rel=2e-3)
    # Past the length check's tolerance it is still refused.
    with pytest.raises(CentrelineInputError, match="more than the rod"):
        EstimateCentreline(
            _Cloud(curve), **dict(scene, length=0.85 * true_length)
        )
