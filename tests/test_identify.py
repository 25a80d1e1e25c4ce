import json

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_shapeservo.experiments.identify import (
    TABLE1_HEADERS,
    DefaultConfigurations,
    IdentificationError,
    JointsForGraspPose,
    MovedGraspPose,
    RunIdentification,
)
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.robot.ur3 import Ur3DhForwardKinematics, X_Tool0Grasp
from drake_shapeservo.scenario import LoadScenario
from drake_shapeservo.sim.station import GraspPoseAt


@pytest.fixture(scope="module")
def scenario():
    return LoadScenario("paper_bend")


def test_joints_for_grasp_pose_reaches_it(scenario):
    q0 = np.asarray(scenario.robot.q0)
    X_WE_d = MovedGraspPose(
        GraspPoseAt(scenario, q0),
        dp_W=[0.03, -0.02, 0.01],
        rpy_W_deg=[5, 10, 0],
    )
    dut = JointsForGraspPose(scenario, X_WE_d, q_seed=q0)
    # Independent forward kinematics: the plain DH chain and the tool offset.
    X_WE = Ur3DhForwardKinematics(dut).multiply(X_Tool0Grasp())
    np.testing.assert_allclose(
        X_WE.GetAsMatrix4(), X_WE_d.GetAsMatrix4(), atol=1e-8
    )


def test_joints_for_grasp_pose_out_of_reach(scenario):
    far = RigidTransform([2.0, 0.0, 0.0])
    with pytest.raises(IdentificationError, match="no joint configuration"):
        JointsForGraspPose(scenario, far, q_seed=np.asarray(scenario.robot.q0))


def test_default_configurations_differ(scenario):
    dut = DefaultConfigurations(scenario)
    assert len(dut) == 4
    assert dut[0].name == "q0" and dut[-1].name == "q_taught"
    poses = [GraspPoseAt(scenario, c.q).translation() for c in dut]
    for i in range(4):
        for j in range(i):
            assert np.linalg.norm(poses[i] - poses[j]) > 0.02


def test_run_identification_two_configurations(scenario, tmp_path):
    configs = DefaultConfigurations(scenario)[:2]
    dut = RunIdentification(
        scenario, configurations=configs, output_dir=tmp_path
    )
    for name in ("identification.png", "table1.md", "table1.json"):
        assert (tmp_path / name).stat().st_size > 0
    saved = json.loads((tmp_path / "table1.json").read_text())
    assert saved["cases"] == dut["cases"]
    expected = [
        str(tmp_path / name)
        for name in ("identification.png", "table1.md", "table1.json")
    ]
    assert saved["output_files"] == dut["output_files"] == expected
    table = (tmp_path / "table1.md").read_text()
    assert all(h in table for h in TABLE1_HEADERS)
    assert len(dut["cases"]) == 2
    for case in dut["cases"]:
        assert case["rms_distance_mm"] < 3.0
        assert case["num_points"] > 200
        assert 0 < case["residual_mean"] < 1e-3
        assert 0 < case["residual_variance"] < 1e-6
        assert np.isfinite(case["fit_time_ms"]) and case["fit_time_ms"] > 0
        # The surface fit lands near the fit of the true centreline.
        err = case["error_vs_centerline"]
        assert err["radius_mm"] < 10 and err["center_mm"] < 10
        assert err["normal_deg"] < 2
        # Independent check of the centreline reference: refit it.
        np.testing.assert_allclose(
            case["y"][0], case["y_centerline"][0], atol=0.01
        )
    # The two arcs really differ (a tighter U when G moves towards F).
    r0, r1 = (c["y"][0] for c in dut["cases"])
    assert r1 < r0 - 0.02


def test_residual_statistics_match_fitarc(scenario):
    # Table 1's columns are FitArc's statistics of the measured cloud.
    configs = DefaultConfigurations(scenario)[:1]
    dut = RunIdentification(scenario, configurations=configs)
    from drake_shapeservo.targets.shapes import MeasureShape

    shape = MeasureShape(scenario, configs[0].q, num_frames=1)
    fit = FitArc(
        shape.points,
        tube_radius=scenario.rod.radius,
        normal_hint=np.asarray(scenario.perception.normal_hint),
        loss=scenario.perception.loss,
    )
    case = dut["cases"][0]
    assert case["residual_mean"] == pytest.approx(fit.residual_mean)
    assert case["residual_variance"] == pytest.approx(fit.residual_variance)
    assert case["rms_distance_mm"] == pytest.approx(1e3 * fit.rms_distance)
    assert dut["output_files"] == []


def test_bad_configurations(scenario):
    with pytest.raises(IdentificationError, match="6 finite joint angles"):
        RunIdentification(scenario, configurations=[np.zeros(5)])
    with pytest.raises(IdentificationError, match="1 to 4"):
        RunIdentification(scenario, configurations=[scenario.robot.q0] * 5)
