"""Centreline targets from a file and sequences (targets.centreline_sources)
and their scenario fields (scenario.target, scenario loading)."""

import dataclasses as dc

import numpy as np
import pytest

from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.scenario import LoadScenario, LoadScenarioFromString
from drake_shapeservo.scenario.schema import ScenarioError
from drake_shapeservo.scenario.target import (
    TARGET_KINDS,
    CentrelineShape,
    TargetConfig,
    TargetConfigError,
)
from drake_shapeservo.targets.centreline_sources import (
    CentrelineTargetFromFile,
    CentrelineTargetFromPoints,
    LoadCentrelinePoints,
    PolylineLength,
    ResampleCentreline,
    ResolveCentrelineSequence,
)
from drake_shapeservo.targets.shapes import TargetError

M = 10


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


def _Arc(p_WF, length, curvature=3.0, num=200):
    """A planar arc of the given length from F (in the x-z plane)."""
    s = np.linspace(0.0, length, num)
    r = 1.0 / curvature
    return p_WF + np.column_stack(
        [r * np.sin(s / r), 0 * s, r * (1 - np.cos(s / r))]
    )


def _WriteCsv(path, points, header=True):
    lines = ["# a test centreline", "x,y,z"] if header else []
    lines += [",".join(f"{v:.9f}" for v in p) for p in points]
    path.write_text("\n".join(lines) + "\n")
    return path


def _P_WF(scenario):
    return scenario.X_WF.GetDeterministicValue().translation()


def test_csv_and_yaml_files_give_the_same_points(tmp_path):
    points = np.arange(12.0).reshape(4, 3) / 10
    csv = _WriteCsv(tmp_path / "c.csv", points)
    np.testing.assert_allclose(LoadCentrelinePoints(csv), points)
    plain = _WriteCsv(tmp_path / "p.txt", points, header=False)
    np.testing.assert_allclose(LoadCentrelinePoints(plain), points)
    listed = tmp_path / "l.yaml"
    listed.write_text("".join(f"- {p.tolist()}\n" for p in points))
    np.testing.assert_allclose(LoadCentrelinePoints(listed), points)
    keyed = tmp_path / "k.yml"
    keyed.write_text(f"points: {points.tolist()}\n")
    np.testing.assert_allclose(LoadCentrelinePoints(keyed), points)


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("a.csv", "0,0,0\n1,2\n", r"\(4,\) values|not N x 3"),
        ("b.csv", "x,y,z\n0,0,0\n1,a,2\n", "line 3"),
        ("c.csv", "0,0,0\n1,nan,2\n", "point 2 .* not finite"),
        ("d.csv", "0,0,0\n", "1 point.*at least 2"),
        ("e.yaml", "points: [[0, 0, 0]]\nother: 1\n", "one key 'points'"),
        ("f.yaml", "just text\n", "not a list"),
        ("g.yaml", "[[0, 0, 0], [1, 2]]\n", "not N x 3"),
        ("h.yaml", "[[0, 0, 0], [1, 2, inf]]\n", "not finite"),
        ("i.json", "[]", "unknown type '.json'"),
        ("j.yaml", "[: bad\n", "not valid YAML"),
    ],
)
def test_malformed_files_are_refused_with_the_format(
    tmp_path, name, text, match
):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(TargetError, match=match) as e:
        LoadCentrelinePoints(path)
    assert isinstance(e.value, ShapeServoError)


def test_a_missing_file_is_refused(tmp_path):
    with pytest.raises(TargetError, match="does not exist.*current directory"):
        LoadCentrelinePoints(tmp_path / "nope.csv")


def test_resampling_is_by_arc_length_and_ends_at_the_last_point():
    # An L-shaped polyline 0.3 + 0.2 long, a repeated point inside.
    points = np.array(
        [[0, 0, 0], [0.3, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0]], dtype=float
    )
    assert PolylineLength(points) == pytest.approx(0.5)
    dut = ResampleCentreline(points, 5)
    expected = [
        [0.1, 0, 0],
        [0.2, 0, 0],
        [0.3, 0, 0],
        [0.3, 0.1, 0],
        [0.3, 0.2, 0],
    ]
    np.testing.assert_allclose(dut, expected, atol=1e-12)
    with pytest.raises(TargetError, match="coincide"):
        ResampleCentreline(np.zeros((3, 3)), 5)


def test_an_arc_file_resamples_to_points_on_the_arc(tmp_path, scenario):
    L, p_WF = scenario.rod.length, _P_WF(scenario)
    arc = _Arc(p_WF, L)
    path = _WriteCsv(tmp_path / "arc.csv", arc)
    dut = CentrelineTargetFromFile(scenario, path, M)
    assert dut.shape == (M, 3)
    # On the arc, at s_k = k L / M (the 200-point polyline's length is the
    # arc's to 1e-6 relative).
    s = L * np.arange(1, M + 1) / M
    r = 1 / 3.0
    exact = p_WF + np.column_stack(
        [r * np.sin(s / r), 0 * s, r * (1 - np.cos(s / r))]
    )
    np.testing.assert_allclose(dut, exact, atol=2e-5)


def test_a_curve_not_at_the_clamp_or_of_another_length_is_refused(scenario):
    L, p_WF = scenario.rod.length, _P_WF(scenario)
    kw = dict(
        p_WF=p_WF,
        rod_length=L,
        num_points=M,
        clamp_tolerance=0.005,
        length_tolerance=0.02,
    )
    arc = _Arc(p_WF, L)
    with pytest.raises(TargetError, match="reverse them"):
        CentrelineTargetFromPoints(arc[::-1], **kw)
    with pytest.raises(TargetError, match=r"mm from the clamp F.*frame W"):
        CentrelineTargetFromPoints(arc + [0.0, 0.01, 0.0], **kw)
    with pytest.raises(TargetError, match=r"\+3\.0 %.*inextensible"):
        CentrelineTargetFromPoints(_Arc(p_WF, 1.03 * L), **kw)
    with pytest.raises(TargetError, match=r"-5\.0 %"):
        CentrelineTargetFromPoints(_Arc(p_WF, 0.95 * L), **kw)
    # Within both tolerances: accepted.
    near = _Arc(p_WF, 1.015 * L) + [0.0, 0.004, 0.0]
    assert CentrelineTargetFromPoints(near, **kw).shape == (M, 3)


def test_a_sequence_resolves_files_and_taught_shapes_in_order(
    tmp_path, scenario
):
    L, p_WF = scenario.rod.length, _P_WF(scenario)
    a = _WriteCsv(tmp_path / "a.csv", _Arc(p_WF, L, curvature=2.0))
    b = _WriteCsv(tmp_path / "b.csv", _Arc(p_WF, L, curvature=4.0))
    taught = np.full((M, 3), 0.25)
    sequence = [
        CentrelineShape(centreline_file=str(a)),
        CentrelineShape(q_taught=[0.0] * 6),
        CentrelineShape(centreline_file=str(b)),
    ]
    with_sequence = dc.replace(
        scenario, target=TargetConfig(kind="sequence", sequence=sequence)
    )
    asked = []

    def Measure(shape):
        asked.append(shape)
        return taught.ravel()

    dut = ResolveCentrelineSequence(with_sequence, M, measure_taught=Measure)
    assert dut.shape == (3, M, 3)
    np.testing.assert_allclose(dut[0], CentrelineTargetFromFile(scenario, a, M))
    np.testing.assert_array_equal(dut[1], taught)
    np.testing.assert_allclose(dut[2], CentrelineTargetFromFile(scenario, b, M))
    assert asked == [sequence[1]]
    with pytest.raises(TargetError, match="no measurement"):
        ResolveCentrelineSequence(with_sequence, M)
    with pytest.raises(TargetError, match="needs 10 finite points"):
        ResolveCentrelineSequence(
            with_sequence, M, measure_taught=lambda s: np.zeros(3)
        )
    with pytest.raises(TargetError, match="kind 'sequence'"):
        ResolveCentrelineSequence(scenario, M)


def _Load(target_yaml):
    # Centreline targets need the centreline feature (ValidateScenario).
    return LoadScenarioFromString(
        "s:\n  controller: {feature: centerline, jacobian: model}\n"
        f"  target: {target_yaml}\n",
        "s",
    ).target


def test_the_scenario_takes_the_new_kinds_with_their_defaults(tmp_path):
    assert TARGET_KINDS[:3] == ("initial", "explicit", "taught")
    dut = _Load("{kind: centreline_file, centreline_file: shape.csv}")
    assert dut.centreline_file == "shape.csv"
    assert dut.clamp_tolerance == TargetConfig.clamp_tolerance == 0.005
    assert dut.length_tolerance == TargetConfig.length_tolerance == 0.02
    dut = _Load(
        "{kind: sequence, sequence_tolerance: 0.002, sequence_dwell: 1.0, "
        "sequence: [{centreline_file: a.csv}, "
        "{q_taught: [0, -1.2, 1.4, -1.8, -1.57, 0]}, "
        "{X_WG: {translation: [0.3, 0.1, 0.2]}}]}"
    )
    assert [s.Given() for s in dut.sequence] == [
        ["centreline_file"],
        ["q_taught"],
        ["X_WG"],
    ]
    assert dut.sequence_tolerance == 0.002 and dut.sequence_dwell == 1.0
    assert TargetConfig().sequence_tolerance == 0.003
    assert TargetConfig().sequence_dwell == 0.5


@pytest.mark.parametrize(
    "target, match",
    [
        ("{kind: centreline_file}", r"target\.centreline_file: .*path"),
        ("{kind: sequence}", r"target\.sequence: .*at least one"),
        (
            "{kind: sequence, sequence: [{}]}",
            r"target\.sequence\[0\]: gives nothing",
        ),
        (
            "{kind: sequence, sequence: [{centreline_file: a.csv, "
            "q_taught: [0, 0, 0, 0, 0, 0]}]}",
            r"sequence\[0\]: gives \['q_taught', 'centreline_file'\]",
        ),
        (
            "{kind: sequence, sequence: [{q_taught: [0, 0]}]}",
            r"sequence\[0\]\.q_taught: needs 6",
        ),
        (
            "{kind: sequence, sequence: [{X_WG: {translation: !UniformVector"
            " {min: [0, 0, 0], max: [1, 1, 1]}}}]}",
            r"sequence\[0\]\.X_WG: must be a fixed pose",
        ),
        ("{clamp_tolerance: 0}", r"target\.clamp_tolerance: 0\.0 must be"),
        ("{length_tolerance: .nan}", r"target\.length_tolerance"),
        ("{sequence_tolerance: -1}", r"target\.sequence_tolerance"),
        ("{sequence_dwell: -0.1}", r"target\.sequence_dwell: .*>= 0"),
        ("{kind: pointy}", r"target\.kind: 'pointy' is not one of"),
    ],
)
def test_bad_centreline_target_fields_are_refused(target, match):
    with pytest.raises(ScenarioError, match=match):
        _Load(target)


def test_the_dataclass_check_raises_a_config_error():
    with pytest.raises(TargetConfigError, match="TargetConfig.sequence:"):
        TargetConfig(kind="sequence").ValidateCentrelineFields()
    TargetConfig().ValidateCentrelineFields()
