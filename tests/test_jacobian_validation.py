import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_shapeservo.experiments.jacobian_validation import (
    AXES,
    EXCITED_AXES,
    JacobianValidationError,
    MeasuredPoseIncrements,
    PoseExcursion,
    RotationVector,
    RunJacobianValidation,
)
from drake_shapeservo.scenario import LoadScenario

_ANGLES = st.floats(-np.pi, np.pi, allow_nan=False)


@settings(max_examples=30, deadline=None)
@given(
    rpy=st.tuples(_ANGLES, _ANGLES, _ANGLES),
    w=st.tuples(*[st.floats(-1, 1)] * 3),
)
def test_measured_increments_recover_a_known_rotation(rpy, w):
    # R_1 = exp([w]) R_0 with |w| < pi: the increment's rotation vector is w.
    w = np.asarray(w)
    R0 = RollPitchYaw(rpy).ToRotationMatrix().matrix()
    angle = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    # Rodrigues' formula, independently of Drake's AngleAxis.
    E = np.eye(3)
    if angle > 0:
        E = (
            np.eye(3)
            + np.sin(angle) / angle * K
            + (1 - np.cos(angle)) / angle**2 * K @ K
        )
    R = np.stack([R0, E @ R0])
    p = np.array([[0.1, 0.2, 0.3], [0.1, 0.25, 0.2]])
    dut = MeasuredPoseIncrements(R, p, 1)
    assert dut.shape == (1, 6)
    np.testing.assert_allclose(dut[0, :3], w, atol=1e-9)
    np.testing.assert_allclose(dut[0, 3:], [0.0, 0.05, -0.1], atol=1e-15)
    np.testing.assert_allclose(RotationVector(E), w, atol=1e-9)


def test_excursion_starts_at_rest_and_has_its_amplitudes():
    dut = PoseExcursion(ramp=0.5)
    np.testing.assert_array_equal(dut.Offset(0.0), np.zeros(6))
    # Velocity at t = 0 is zero too (smoothstep envelope).
    np.testing.assert_allclose(dut.Offset(1e-4) / 1e-4, 0.0, atol=1e-3)
    t = np.linspace(0.5, 20.0, 20001)
    peak = np.max(np.abs([dut.Offset(ti) for ti in t]), axis=0)
    expected = np.concatenate(
        [np.radians(dut.rotation_amplitude_deg), dut.translation_amplitude]
    )
    np.testing.assert_allclose(peak, expected, rtol=1e-3)
    X_c = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.1, 0.2, 0.3])
    X = dut.Pose(X_c, 0.9)
    d = dut.Offset(0.9)
    np.testing.assert_allclose(X.translation() - X_c.translation(), d[3:])
    np.testing.assert_allclose(
        RotationVector(X.rotation().matrix() @ X_c.rotation().matrix().T),
        d[:3],
        atol=1e-12,
    )


def test_bad_arguments():
    scenario = LoadScenario("paper_bend")
    with pytest.raises(JacobianValidationError, match="duration"):
        RunJacobianValidation(scenario, duration=0.0)
    with pytest.raises(JacobianValidationError, match="step"):
        RunJacobianValidation(scenario, step=0)
    with pytest.raises(JacobianValidationError, match="frames"):
        RunJacobianValidation(scenario, duration=0.1, step=3)


def test_short_run_exact_beats_paper(tmp_path):
    scenario = LoadScenario("paper_bend")
    dut = RunJacobianValidation(
        scenario, duration=2.0, step=3, output_dir=tmp_path
    )
    for name in ("jacobian_validation.png", "jacobian_validation.json"):
        assert (tmp_path / name).stat().st_size > 0
    saved = json.loads((tmp_path / "jacobian_validation.json").read_text())
    assert saved["exact"] == dut["exact"] and saved["paper"] == dut["paper"]
    names = ["jacobian_validation.png", "jacobian_validation.json"]
    names.append("jacobian_validation_log.npz")
    expected = [str(tmp_path / name) for name in names]
    assert saved["output_files"] == dut["output_files"] == expected
    log = np.load(tmp_path / "jacobian_validation_log.npz")
    assert list(log) == [
        "t",
        "y",
        "y_true",
        "R_WE",
        "p_WE",
        "measured",
        "computed_exact",
        "computed_paper",
    ]
    assert log["y"].shape == log["y_true"].shape == (60, 7)
    assert log["R_WE"].shape == (60, 3, 3)
    assert log["measured"].shape == log["computed_exact"].shape == (57, 6)
    np.testing.assert_allclose(np.diff(log["t"]), 1 / 30)
    assert dut["valid_fraction"] > 0.95
    assert dut["num_increments"] == 60 - 3
    exact, paper = dut["exact"], dut["paper"]
    # Measured on paper_bend (2 s): exact 0.99 mean sign agreement on the
    # excited axes (rot_x, x, y, z), paper form 0.95 (its z row: 0.83).
    assert exact["mean_sign_agreement_excited"] > 0.9
    assert (
        exact["mean_sign_agreement_excited"]
        > paper["mean_sign_agreement_excited"]
    )
    for axis in EXCITED_AXES:
        assert exact["correlation"][axis] > 0.9, axis
    # The exact Jacobian's z row: measured corr 1.00 vs the paper's 0.81.
    # Measured: 0.996 (exact) vs 0.957 (paper form) on this run.
    assert exact["correlation"]["z"] > paper["correlation"]["z"] + 0.02
    # The noise-free reference (true centreline) agrees at least as well.
    assert dut["truth_exact"]["mean_sign_agreement_excited"] > 0.9
    assert set(exact["sign_agreement"]) == set(AXES)
