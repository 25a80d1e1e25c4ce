"""The automatic crop (perception.known_geometry.RodReachEllipsoid and its
use in RodCloudExtractor): where a rod clamped at F and held at G can be,
per frame from the measured grasp; and a given box unchanged."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform
from scipy.spatial.transform import Rotation

from drake_shapeservo.closed_loop import (
    BuildClosedLoop,
    MeasureClosedLoop,
    SimulateClosedLoop,
)
from drake_shapeservo.perception.cloud_processing import (
    InBox,
    PinholeIntrinsics,
    RodCloudExtractor,
    SplatPointsToDepth,
)
from drake_shapeservo.perception.known_geometry import (
    EllipsoidBoundingBox,
    InEllipsoid,
    RodReachEllipsoid,
)
from drake_shapeservo.scenario import (
    LoadScenario,
    LoadScenarioFromString,
    PerceptionConfig,
    ScenarioError,
)
from drake_shapeservo.scenario.camera import CameraPoseLookingAt
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    CloudProcessingError,
    PerceptionConfigError,
)

K = PinholeIntrinsics(width=320, height=240, fx=300, fy=300, cx=160, cy=120)


def _RandomRod(rng, length, n=400):
    """A random smooth space curve of the given length from F: its nodes
    (n, 3) and unit tangents (n, 3)."""
    ds = length / (n - 1)
    kappa = rng.uniform(-25, 25, (n, 3)).cumsum(axis=0) * ds
    t = np.empty((n, 3))
    t[0] = Rotation.random(random_state=rng).apply([0, 0, 1])
    for i in range(1, n):
        t[i] = Rotation.from_rotvec(kappa[i] * ds).apply(t[i - 1])
    p_F = rng.uniform(-0.5, 0.5, 3)
    p = p_F + np.vstack([0 * t[0], np.cumsum(t[:-1] * ds, axis=0)])
    return p, t


def _Surface(nodes, tangents, radius, rng, m=8):
    """Points on the tube of the given radius around the nodes."""
    a = np.cross(tangents, rng.normal(size=tangents.shape))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(tangents, a)
    phi = rng.uniform(0, 2 * np.pi, (len(nodes), m))
    return (
        nodes[:, None]
        + radius * np.cos(phi)[..., None] * a[:, None]
        + radius * np.sin(phi)[..., None] * b[:, None]
    ).reshape(-1, 3)


@pytest.mark.parametrize("seed", range(20))
def test_every_point_of_any_rod_lies_in_its_reach_spheroid(seed):
    rng = np.random.default_rng(seed)
    length, radius = rng.uniform(0.2, 0.9), rng.uniform(0.002, 0.015)
    nodes, tangents = _RandomRod(rng, length)
    surface = _Surface(nodes, tangents, radius, rng)
    spheroid = RodReachEllipsoid(
        nodes[0], nodes[-1], length=length, slack=radius
    )
    assert np.all(InEllipsoid(surface, *spheroid))
    box_min, box_max = EllipsoidBoundingBox(*spheroid)
    assert np.all(InBox(surface, box_min, box_max))
    # No point of the rod is farther than L + radius from F or from G (the
    # lens of two balls), and the spheroid is inside that lens.
    for p_focus in (nodes[0], nodes[-1]):
        d = np.linalg.norm(surface - p_focus, axis=1)
        assert d.max() <= length + radius + 1e-9


def test_the_box_bounds_the_spheroid_tightly():
    rng = np.random.default_rng(0)
    p_F, p_G = np.array([0.1, -0.2, 0.3]), np.array([-0.15, 0.05, 0.2])
    spheroid = RodReachEllipsoid(p_F, p_G, length=0.5, slack=0.01)
    box_min, box_max = EllipsoidBoundingBox(*spheroid)
    # Points on the spheroid's surface: all in the box, and they reach
    # every face.
    c, a = 0.5 * (p_F + p_G), 0.5 * spheroid[2]
    u = (p_G - p_F) / np.linalg.norm(p_G - p_F)
    b = np.sqrt(a * a - np.sum((p_G - c) ** 2))
    basis = np.linalg.svd(np.eye(3) - np.outer(u, u))[0][:, :2]
    d = rng.normal(size=(100000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    surface = c + a * d[:, :1] * u + b * d[:, 1:] @ basis.T
    assert np.all(InBox(surface, box_min - 1e-12, box_max + 1e-12))
    np.testing.assert_allclose(surface.min(axis=0), box_min, atol=2e-3)
    np.testing.assert_allclose(surface.max(axis=0), box_max, atol=2e-3)
    on = InEllipsoid(surface * (1 - 1e-9) + 1e-9 * c, *spheroid)
    assert on.all()
    assert not InEllipsoid(c + 1.01 * (surface - c), *spheroid).any()


def test_a_grasp_out_of_reach_is_refused():
    with pytest.raises(CloudProcessingError, match="rod.length"):
        RodReachEllipsoid([0, 0, 0], [0.6, 0, 0], length=0.5, slack=0.04)
    # At F itself the spheroid is a ball.
    box = EllipsoidBoundingBox(
        *RodReachEllipsoid([0, 0, 0], [0, 0, 0], length=0.5, slack=0.0)
    )
    np.testing.assert_allclose(box, [[-0.25] * 3, [0.25] * 3])


# --- The extractor ------------------------------------------------------

P_WF = np.array([-0.2, 0.0, 0.0])
L, RHO = 0.5, 0.008


def _Arc(p_WG):
    """A planar arc (y = 0) from F to p_WG of length L: nodes (N, 3)."""
    from scipy.optimize import brentq

    chord = np.linalg.norm(p_WG - P_WF)
    theta = brentq(lambda t: L * np.sin(t / 2) / (t / 2) - chord, 1e-6, 6.2)
    R = L / theta
    mid = 0.5 * (P_WF + p_WG)
    e = (p_WG - P_WF) / chord
    n = np.cross(e, [0, 1, 0])
    c = mid + n * np.sqrt(max(R * R - chord * chord / 4, 0.0))
    a0 = np.arctan2(*(P_WF - c)[[2, 0]])
    a1 = np.arctan2(*(p_WG - c)[[2, 0]])
    if a1 < a0:
        a1 += 2 * np.pi
    if a1 - a0 < np.pi and theta > np.pi:
        a1 -= 2 * np.pi
    phi = np.linspace(a0, a1, 2000)
    return c + R * np.column_stack([np.cos(phi), 0 * phi, np.sin(phi)])


X_WC = CameraPoseLookingAt([0.0, -1.2, 0.0], [0.0, 0.0, -0.1])


def _Frame(p_WG, clutter):
    nodes = _Arc(p_WG)
    t = np.gradient(nodes, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    surface = _Surface(nodes, t, RHO, np.random.default_rng(0), m=40)
    return SplatPointsToDepth(np.vstack([surface, clutter]), K, X_WC)


def _Extractor(config):
    return RodCloudExtractor(K, config, p_WF=P_WF, rod_length=L, rod_radius=RHO)


def _Clutter():
    # A wall of points 0.3 m beyond the rod's reach (like the arm's base).
    g = np.linspace(-0.6, 0.6, 200)
    x, z = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), np.full(x.size, 0.55), z.ravel()])


@pytest.mark.parametrize("p_WG", [[0.1, 0.0, 0.0], [0.0, 0.0, 0.15]])
def test_the_automatic_crop_keeps_the_rod_and_follows_the_grasp(p_WG):
    p_WG = np.asarray(p_WG)
    X_WG = RigidTransform(p_WG)
    depth = _Frame(p_WG, _Clutter())
    config = PerceptionConfig(
        filters=CloudFilterParams(
            outlier_method="none", max_points=0, gripper_radius=0.0
        )
    )
    assert not config.HasBox() and config.SelfFilterOn()
    extractor = _Extractor(
        dc.replace(
            config, filters=dc.replace(config.filters, self_filter="off")
        )
    )
    assert extractor.auto_box and extractor.robot is None
    points = extractor.Extract(depth, X_WC, X_WG)
    # Every rod point and nothing of the wall (which the old default box,
    # +-1 m, took in).
    rod_only = extractor.Extract(_Frame(p_WG, np.zeros((0, 3))), X_WC, X_WG)
    assert len(points) > 100
    np.testing.assert_array_equal(points, rod_only)
    wide = dc.replace(
        config, box_min=[-1.0, -1.0, -1.0], box_max=[1.0, 1.0, 1.0]
    )
    assert len(_Extractor(wide).Extract(depth, X_WC, X_WG)) > 3 * len(points)
    # The crop moves with the grasp every frame: the same image seen with
    # the grasp measured 0.2 m lower keeps less of the rod.
    elsewhere = extractor.Extract(
        depth, X_WC, RigidTransform(p_WG - [0, 0, 0.2])
    )
    assert len(elsewhere) < 0.9 * len(points)
    lo, hi, spheroid = extractor.CropRegion(X_WG)
    np.testing.assert_allclose(spheroid[1], p_WG)
    assert spheroid[2] == pytest.approx(L + 2 * (RHO + 0.02))
    # The image-space crop sees fewer pixels than the whole frame.
    v0, v1, u0, u1, *_ = extractor.Roi(X_WC, X_WG)
    assert (v1 - v0) * (u1 - u0) < K.width * K.height


def test_the_automatic_crop_needs_the_rod_length_and_the_grasp():
    with pytest.raises(CloudProcessingError, match="rod_length"):
        RodCloudExtractor(K, PerceptionConfig(), p_WF=P_WF)
    config = PerceptionConfig(
        filters=CloudFilterParams(self_filter="off", gripper_radius=0.0)
    )
    extractor = _Extractor(config)
    assert extractor.needs_grasp_pose
    with pytest.raises(CloudProcessingError, match="X_WE"):
        extractor.Extract(np.zeros((K.height, K.width)), X_WC, None)


def test_a_given_box_is_used_as_it_is():
    # The box of paper_bend: the same crop as before the automatic one,
    # with the self filter off unless asked for.
    config = LoadScenario("paper_bend").perception
    assert config.HasBox() and not config.SelfFilterOn()
    extractor = _Extractor(config)
    assert not extractor.auto_box and extractor.robot is None
    lo, hi, spheroid = extractor.CropRegion(None)
    np.testing.assert_array_equal(lo, config.box_min)
    np.testing.assert_array_equal(hi, config.box_max)
    assert spheroid is None
    p_WG = np.array([0.1, 0.0, 0.0])
    depth = _Frame(p_WG, _Clutter())
    points = extractor.Extract(depth, X_WC, RigidTransform(p_WG))
    same = _Extractor(
        dc.replace(
            config, filters=dc.replace(config.filters, self_filter="off")
        )
    ).Extract(depth, X_WC, RigidTransform(p_WG))
    np.testing.assert_array_equal(points, same)
    # "on" adds the self filter to a given box.
    on = dc.replace(
        config, filters=dc.replace(config.filters, self_filter="on")
    )
    assert on.SelfFilterOn() and _Extractor(on).robot is not None


@pytest.mark.parametrize(
    "text, field",
    [
        ("{box_min: [0, 0, 0]}", "box_min.*box_max is not given"),
        ("{box_max: [1, 1, 1]}", "box_max.*box_min is not given"),
        ("{box_min: [0, 0], box_max: [1, 1, 1]}", "box_min"),
        ("{filters: {self_filter: maybe}}", "self_filter.*auto, on, off"),
        ("{filters: {crop_margin: -0.01}}", "crop_margin"),
        ("{filters: {self_filter_margin: .nan}}", "self_filter_margin"),
    ],
)
def test_bad_crop_settings_name_the_field(text, field):
    with pytest.raises(ScenarioError, match=f"perception.*{field}"):
        LoadScenarioFromString(f"s: {{perception: {text}}}", "s")


def test_no_perception_block_means_the_automatic_crop():
    scenario = LoadScenarioFromString("s: {seed: 1}", "s")
    assert scenario.perception.box_min == [] == scenario.perception.box_max
    assert not scenario.perception.HasBox()
    assert scenario.perception.SelfFilterOn()
    explicit = LoadScenarioFromString(
        "s: {perception: {box_min: [], box_max: []}}", "s"
    )
    assert explicit.perception == scenario.perception
    PerceptionConfig().Validate()
    with pytest.raises(PerceptionConfigError, match="box_max"):
        PerceptionConfig(box_max=[1.0, 1.0, 1.0]).Validate()


# --- In the loop ---------------------------------------------------------


def test_paper_bend_without_its_perception_block_converges():
    # The same task with no crop box and no filter settings: the automatic
    # crop and the self filter alone. (paper_bend with its box converges at
    # 4.6 s; 8 s leaves room.) About two minutes on two busy cores.
    scenario = dc.replace(
        LoadScenario("paper_bend"), perception=PerceptionConfig()
    )
    loop = BuildClosedLoop(scenario)
    extractor = loop.systems.processor.extractor
    assert extractor.auto_box and extractor.robot is not None
    metrics = MeasureClosedLoop(
        loop, SimulateClosedLoop(loop, duration=8.0, progress=False)
    )
    assert metrics["outcome"] == "converged"
    assert metrics["convergence_time_s"] < 7.0
    assert metrics["held_fraction"] == 0.0
    assert metrics["valid_fraction"] == 1.0
    final = metrics["final_error"]
    assert np.hypot(final["radius_m"], final["center_m"]) < 0.005
    assert final["normal_deg"] < 0.5
