"""perception/compiled.py: the compiled neighbour search and cluster sizes
against scipy (cKDTree, connected_components), to the bit, on generated
clouds and on a frame the simulated camera renders; and the switch."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from drake_shapeservo.perception import cloud_processing, compiled

pytestmark = pytest.mark.skipif(
    not compiled.Available(), reason="numba is not installed"
)


def _Reference(points, k):
    n = len(points)
    return cKDTree(points).query(points, k=min(k, max(n - 1, 0)) + 1)


def _AssertSameTable(points, k):
    distances, indices = compiled.NearestNeighbours(points, k)
    expected_d, expected_i = _Reference(points, k)
    assert distances.dtype == expected_d.dtype
    assert indices.dtype == expected_i.dtype
    assert distances.shape == expected_d.shape
    # Every distance to the bit.
    np.testing.assert_array_equal(distances, expected_d)
    if len(points) == 0:
        return
    # The neighbours too, wherever no two candidates tie.
    d = distances.reshape(len(points), -1)
    rows_without_ties = np.all(np.diff(d, axis=1) > 0, axis=1)
    np.testing.assert_array_equal(
        indices.reshape(len(points), -1)[rows_without_ties],
        expected_i.reshape(len(points), -1)[rows_without_ties],
    )


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 300),
    k=st.integers(1, 12),
    scale=st.tuples(*[st.sampled_from([0.0, 1e-3, 1.0, 50.0])] * 3),
    far=st.integers(0, 3),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_same_neighbours_as_ckdtree_on_any_cloud(n, k, scale, far, seed):
    # Clouds flat or straight along some axes (a zero scale), spread over
    # six orders of magnitude, and a few points far away (the grid then
    # coarsens rather than growing).
    rng = np.random.default_rng(seed)
    points = rng.standard_normal((n, 3)) * np.asarray(scale)
    points[: min(far, n)] *= 1e4
    _AssertSameTable(points, k)


def test_exact_on_a_rod_like_cloud_with_outliers():
    # A thin noisy arc (the cloud a frame gives) and stray points near it.
    rng = np.random.default_rng(3)
    s = rng.uniform(0.0, np.pi, 2500)
    points = np.c_[
        0.15 * np.cos(s), 0.005 * rng.standard_normal(s.size), 0.15 * np.sin(s)
    ]
    points = np.vstack([points, rng.uniform(-0.2, 0.2, (40, 3))])
    _AssertSameTable(points, 6)


def test_tiny_clouds_and_repeated_points():
    for points in (
        np.zeros((0, 3)),
        np.array([[1.0, 2.0, 3.0]]),
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
        np.zeros((5, 3)),  # All at one place: every distance ties at 0.
    ):
        _AssertSameTable(points, 6)


def test_refuses_what_cktree_refuses():
    with pytest.raises(ValueError, match="must be finite"):
        compiled.NearestNeighbours(np.array([[0.0, 0.0, np.nan]] * 3), 2)
    with pytest.raises(ValueError, match="must be finite"):
        compiled.NearestNeighbours(np.array([[0.0, np.inf, 0.0]] * 3), 2)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        compiled.NearestNeighbours(np.zeros((4, 2)), 2)


def _ReferenceSizes(indices, linked):
    n = len(indices)
    rows = np.repeat(np.arange(n), linked.sum(axis=1))
    graph = coo_matrix(
        (np.ones(rows.size), (rows, indices[linked])), shape=(n, n)
    )
    _, labels = connected_components(graph, directed=False)
    return np.bincount(labels)[labels]


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(1, 200),
    m=st.integers(1, 6),
    p_link=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_component_sizes_are_connected_components(n, m, p_link, seed):
    rng = np.random.default_rng(seed)
    indices = rng.integers(0, n, (n, m))
    linked = rng.random((n, m)) < p_link
    np.testing.assert_array_equal(
        compiled.ComponentSizes(indices, linked),
        _ReferenceSizes(indices, linked),
    )


@pytest.fixture(scope="module")
def rendered_frame():
    """paper_bend's first depth frame from the simulated station (real
    render and D415 noise), with what the extractor needs."""
    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sim.station import MakeSimulatedStation
    from drake_shapeservo.targets.shapes import MakeRodCloudExtractor

    scenario = LoadScenario("paper_bend")
    station, parts = MakeSimulatedStation(scenario)
    context = station.CreateDefaultContext()
    # The noisy render the hold samples at the first capture.
    noise = station.GetSubsystemByName("camera0_noise")
    image = noise.get_output_port().Eval(noise.GetMyContextFromRoot(context))
    return dict(
        extractor=MakeRodCloudExtractor(scenario),
        depth=np.asarray(image.data).squeeze(),
        X_WC=station.GetOutputPort("camera0.X_WC").Eval(context),
        X_WG=parts.X_WE0,
        q=np.asarray(scenario.robot.q0),
    )


def test_a_rendered_frame_gives_the_same_rod_points(
    rendered_frame, monkeypatch
):
    f = rendered_frame
    ex = f["extractor"]
    assert compiled.Enabled()
    fast = ex.Extract(f["depth"], f["X_WC"], f["X_WG"], f["q"])
    monkeypatch.setenv(compiled.ENVIRONMENT_VARIABLE, "0")
    assert not compiled.Enabled()
    slow = ex.Extract(f["depth"], f["X_WC"], f["X_WG"], f["q"])
    assert len(fast) > 1000
    np.testing.assert_array_equal(fast, slow)
    # And the table under the filters, neighbours included.
    cropped = ex.CroppedPoints(f["depth"], f["X_WC"], f["X_WG"])
    monkeypatch.delenv(compiled.ENVIRONMENT_VARIABLE)
    _AssertSameTable(cropped, 6)


def test_the_switch_and_the_dispatch(monkeypatch):
    points = np.random.default_rng(0).random((50, 3))
    calls = []
    original = compiled.NearestNeighbours

    def Counting(*args):
        calls.append(1)
        return original(*args)

    monkeypatch.setattr(compiled, "NearestNeighbours", Counting)
    cloud_processing.NearestNeighbours(points, 6)
    assert calls == [1]
    monkeypatch.setenv(compiled.ENVIRONMENT_VARIABLE, "0")
    cloud_processing.NearestNeighbours(points, 6)
    assert calls == [1]  # scipy answered.
    monkeypatch.setenv(compiled.ENVIRONMENT_VARIABLE, "1")
    cloud_processing.NearestNeighbours(points, 6)
    assert calls == [1, 1]


def test_without_numba_it_says_how_to_get_it(monkeypatch):
    monkeypatch.setattr(compiled, "_NUMBA_INSTALLED", False)
    assert not compiled.Available()
    assert not compiled.Enabled()
    compiled.Warm()  # Nothing to compile: no error.
    with pytest.raises(RuntimeError, match=r"drake_shapeservo\[fast\]"):
        compiled.NearestNeighbours(np.zeros((3, 3)), 2)
    with pytest.raises(RuntimeError, match=r"drake_shapeservo\[fast\]"):
        compiled.ComponentSizes(np.zeros((3, 1), int), np.ones((3, 1), bool))
    # cloud_processing falls back to scipy.
    d, _ = cloud_processing.NearestNeighbours(np.eye(3), 1)
    np.testing.assert_array_equal(d[:, 1], np.sqrt(2.0))


def test_a_numba_that_does_not_import_names_the_way_out(monkeypatch):
    def Failing():
        raise ImportError("numpy 9 is not supported")

    monkeypatch.setattr(compiled, "_ImportKernels", Failing)
    with pytest.raises(RuntimeError) as error:
        compiled.NearestNeighbours(np.zeros((3, 3)), 2)
    assert "numpy 9 is not supported" in str(error.value)
    assert "DRAKE_SHAPESERVO_COMPILED=0" in str(error.value)
