"""Tests of drake_shapeservo.perception.rod_fit: one shape measurement.

FitRodPoints applies every PerceptionConfig option; the loop (the
DepthCloudProcessor and ArcEstimator that diagram.AddPerception builds) and
targets.shapes.FitRodFrame (taught targets, identify, measure over LCM) fit
a frame to the same y.
"""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.common.fit_status import FitStatusCode
from drake_shapeservo.diagram import AddPerception
from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
from drake_shapeservo.perception.cloud_processing import (
    PinholeIntrinsics,
    SplatPointsToDepth,
)
from drake_shapeservo.perception.rod_fit import (
    FitRodPoints,
    TooFewRodPointsError,
)
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.scenario.perception import PerceptionConfig
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig
from drake_shapeservo.targets.shapes import (
    FitRodFrame,
    MakeRodCloudExtractor,
    TargetError,
)

RHO = 0.01


def _Arc(n=300, noise=1e-3, seed=3, outliers=0):
    """Points on a tube of radius RHO about a 150 deg arc (r 0.2 m, normal
    +y, centre at the origin), with noise and uniform outliers."""
    rng = np.random.default_rng(seed)
    phi = np.linspace(0.0, np.radians(150.0), n)
    psi = rng.uniform(-np.pi / 2, np.pi / 2, n)
    d = np.column_stack([np.cos(phi), np.zeros(n), np.sin(phi)])
    p = 0.2 * d + RHO * (
        np.cos(psi)[:, None] * d + np.sin(psi)[:, None] * [0.0, 1.0, 0.0]
    )
    p += noise * rng.standard_normal(p.shape)
    junk = rng.uniform(p.min(0) - 0.05, p.max(0) + 0.05, (outliers, 3))
    return np.vstack([p, junk])


def test_min_points_is_the_configs():
    config = PerceptionConfig(min_points=40)
    points = _Arc()
    with pytest.raises(TooFewRodPointsError, match="39 rod points, need at"):
        FitRodPoints(points[::7][:39], config, tube_radius=RHO, seed=0)
    fit = FitRodPoints(points[::7][:40], config, tube_radius=RHO, seed=0)
    assert fit.num_points == 40
    # An empty or malformed cloud is "too few", not a crash.
    with pytest.raises(TooFewRodPointsError, match="0 rod points"):
        FitRodPoints(np.zeros((0, 3)), config, tube_radius=RHO, seed=0)
    assert issubclass(TooFewRodPointsError, ArcFitError)


@pytest.mark.parametrize(
    "options",
    [
        dict(loss="linear"),
        dict(loss="huber"),
        dict(loss="cauchy"),
        dict(loss="huber", ransac=True),
        dict(loss="linear", ransac=True),
    ],
    ids=lambda o: "-".join(f"{v}" for v in o.values()),
)
def test_every_fit_option_is_applied(options):
    points = _Arc(outliers=40)
    config = PerceptionConfig(normal_hint=[0.0, -1.0, 0.0], **options)
    dut = FitRodPoints(points, config, tube_radius=RHO, seed=5)
    expected = FitArc(
        points,
        tube_radius=RHO,
        normal_hint=[0.0, -1.0, 0.0],
        seed=5,
        **options,
    )
    np.testing.assert_array_equal(dut.y, expected.y)
    assert dut.normal[1] < 0  # the config's hint
    # The options matter on this cloud (so the check above can fail):
    # the plain least-squares fit differs.
    plain = FitArc(points, tube_radius=RHO, normal_hint=[0, -1, 0])
    if options != dict(loss="linear"):
        assert np.max(np.abs(dut.y - plain.y)) > 1e-6
    if options.get("ransac"):
        # The seed is applied: another seed samples other hypotheses.
        other = FitRodPoints(points, config, tube_radius=RHO, seed=6)
        assert dut.iterations != other.iterations or not np.array_equal(
            dut.y, other.y
        )


def test_previous_fit_warm_starts_and_fixes_the_sign():
    points = _Arc()
    config = PerceptionConfig(loss="linear", normal_hint=[0.0, 1.0, 0.0])
    first = FitRodPoints(points, config, tube_radius=RHO, seed=0)
    flipped = dc.replace(first, normal=-first.normal)
    moved = points + [0.002, 0.0, -0.001]
    dut = FitRodPoints(moved, config, tube_radius=RHO, seed=0, previous=flipped)
    # The previous normal, not the config's hint, fixes the sign, and the
    # fit is FitArc's warm start from the previous fit.
    assert dut.normal[1] < 0
    warm = FitArc(
        moved,
        tube_radius=RHO,
        normal_hint=-first.normal,
        initial=flipped,
        loss="linear",
    )
    np.testing.assert_array_equal(dut.y, warm.y)
    assert dut.iterations == warm.iterations
    # With RANSAC every frame starts from its own hypotheses.
    ransac = dc.replace(config, ransac=True)
    np.testing.assert_array_equal(
        FitRodPoints(moved, ransac, tube_radius=RHO, seed=0, previous=first).y,
        FitRodPoints(moved, ransac, tube_radius=RHO, seed=0).y,
    )


# The loop against FitRodFrame on one synthetic frame of paper_bend: the
# rod's U (centre between F and G, radius 0.159 m, plane y = 0.30) rendered
# by z-buffering dense samples of its surface, with 1 mm depth noise.


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


@pytest.fixture(scope="module")
def frame(scenario):
    info = CameraIntrinsicsFromConfig(scenario.camera.config)
    K = PinholeIntrinsics.FromCameraInfo(info)
    X_WC = scenario.camera.CalcX_WC()
    phi = np.repeat(np.linspace(np.pi, 2 * np.pi, 2000), 120)
    psi = np.tile(np.linspace(0, 2 * np.pi, 120, endpoint=False), 2000)
    d = np.column_stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)])
    n = np.array([0.0, 1.0, 0.0])
    surface = (
        np.array([-0.209, 0.30, 0.0])
        + 0.159 * d
        + scenario.rod.radius
        * (np.cos(psi)[:, None] * d + np.sin(psi)[:, None] * n)
    )
    depth = SplatPointsToDepth(surface, K, X_WC)
    rng = np.random.default_rng(11)
    hit = depth > 0
    depth[hit] += (1e-3 * rng.standard_normal(np.count_nonzero(hit))).astype(
        np.float32
    )
    image = ImageDepth32F(K.width, K.height)
    image.mutable_data[:, :, 0] = depth
    return image, X_WC


def _LoopFit(scenario, image, X_WC):
    """The loop's first fit of the frame: AddPerception's systems fed by a
    station that holds the frame, the camera pose and q0."""
    station_builder = DiagramBuilder()
    for name, source in [
        ("ur3.position_measured", ConstantVectorSource(scenario.robot.q0)),
        ("camera0.depth_image", ConstantValueSource(AbstractValue.Make(image))),
        ("camera0.X_WC", ConstantValueSource(AbstractValue.Make(X_WC))),
    ]:
        system = station_builder.AddSystem(source)
        station_builder.ExportOutput(system.get_output_port(), name)
    builder = DiagramBuilder()
    station = builder.AddSystem(station_builder.Build())
    perception = AddPerception(builder, scenario, station)
    simulator = Simulator(builder.Build())
    # The estimator's first periodic update: 1 ms after the first capture.
    simulator.AdvanceTo(scenario.camera.config.capture_offset + 2e-3)
    context = simulator.get_context()
    estimator = perception.estimator
    estimator_context = estimator.GetMyContextFromRoot(context)
    y = estimator.get_shape_feature_output_port().Eval(estimator_context)
    status = estimator.get_fit_status_output_port().Eval(estimator_context)
    X_WE = perception.gripper_pose.get_output_port().Eval(
        perception.gripper_pose.GetMyContextFromRoot(context)
    )
    return np.array(y), status, X_WE


def _FrameFit(scenario, image, X_WC, X_WE):
    """FitRodFrame's (fit, points) of the frame, as a taught target, identify
    and measure fit it."""
    return FitRodFrame(
        scenario,
        MakeRodCloudExtractor(scenario),
        np.asarray(image.data).squeeze(),
        X_WC,
        X_WE,
        where="the synthetic frame",
    )


@pytest.mark.parametrize(
    "perception",
    [
        {},  # paper_bend's own: linear loss, no RANSAC
        dict(loss="huber", ransac=True),
        dict(loss="cauchy", min_points=60),
    ],
    ids=["paper_bend", "huber-ransac", "cauchy"],
)
def test_fit_rod_frame_and_the_loop_give_the_same_y(
    scenario, frame, perception
):
    image, X_WC = frame
    dut_scenario = dc.replace(
        scenario, perception=dc.replace(scenario.perception, **perception)
    )
    y_loop, status, X_WE = _LoopFit(dut_scenario, image, X_WC)
    assert status.valid, status.message
    fit, points = _FrameFit(dut_scenario, image, X_WC, X_WE)
    assert status.num_points == len(points) > 1000
    np.testing.assert_array_equal(fit.y, y_loop)
    # The frame is the rod's U: the check compares real fits.
    assert fit.radius == pytest.approx(0.159, abs=5e-3)
    assert fit.normal[1] > 0.99
    # And the options changed the answer (a dropped option would show).
    if perception:
        y_plain, _, _ = _LoopFit(scenario, image, X_WC)
        assert np.max(np.abs(y_plain - y_loop)) > 1e-7


def test_too_few_points_refused_by_both(scenario, frame):
    image, X_WC = frame
    strict = dc.replace(
        scenario,
        perception=dc.replace(scenario.perception, min_points=10**6),
    )
    y, status, X_WE = _LoopFit(strict, image, X_WC)
    assert status.code == FitStatusCode.TOO_FEW_POINTS
    assert np.all(np.isnan(y))
    with pytest.raises(TargetError, match="need at least 1000000"):
        _FrameFit(strict, image, X_WC, X_WE)
