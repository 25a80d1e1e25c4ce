import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_shapeservo.analysis.convergence import (
    ConvergenceTime,
    FitDecayRate,
    TrailingMedian,
)
from drake_shapeservo.analysis.inputs import AnalysisInputError
from drake_shapeservo.analysis.metrics import (
    ERROR_KEYS,
    ErrorScales,
    GripperPathLength,
    NormalisedError,
    RunMetrics,
    ShapeErrors,
)
from drake_shapeservo.analysis.statistics import (
    Correlation,
    ResidualStatistics,
    SignAgreement,
)
from drake_shapeservo.analysis.subspace import AchievableShapeSubspace
from drake_shapeservo.analysis.tables import FormatTable, MetricsToJson

# The paper's experiment (docs/design.md 5).
Y0 = np.array([0.159, -0.207, 0.444, -0.178, 0.067, 0.998, -0.012])
YD = np.array([0.209, -0.246, 0.359, -0.179, -0.207, 0.935, 0.289])


def _Unit(v):
    return v / np.linalg.norm(v)


def _ExponentialRun(k=0.2, dt=0.1, duration=40.0):
    """y(t) = y_d + (y0 - y_d) exp(-k t) in r and p_C, n rotating towards
    n_d about a fixed axis with angle a0 exp(-k t): every error is
    e0 exp(-k t) in closed form."""
    t = np.arange(0.0, duration + dt / 2, dt)
    decay = np.exp(-k * t)
    y = np.empty((t.size, 7))
    y[:, :4] = YD[:4] + np.outer(decay, Y0[:4] - YD[:4])
    n0, nd = _Unit(Y0[4:]), _Unit(YD[4:])
    axis = _Unit(np.cross(nd, n0))
    a0 = math.atan2(np.linalg.norm(np.cross(nd, n0)), nd @ n0)
    for i, s in enumerate(decay):
        a = a0 * s
        # Rodrigues rotation of n_d about axis by a (axis is normal to n_d).
        y[i, 4:] = nd * math.cos(a) + np.cross(axis, nd) * math.sin(a)
    return t, y, a0


def test_shape_errors_closed_form():
    dut = ShapeErrors(Y0, YD)
    assert set(dut) == set(ERROR_KEYS)
    assert dut["radius_m"][0] == pytest.approx(0.05)
    np.testing.assert_allclose(
        dut["center_m"][0], np.linalg.norm(Y0[1:4] - YD[1:4])
    )
    np.testing.assert_allclose(
        [dut[f"center_{a}_m"][0] for a in "xyz"], np.abs(Y0[1:4] - YD[1:4])
    )
    expected = math.degrees(math.acos(_Unit(Y0[4:]) @ _Unit(YD[4:])))
    assert dut["normal_deg"][0] == pytest.approx(expected, rel=1e-9)


def test_shape_errors_small_and_opposite_angles():
    y = YD.copy()
    axis = _Unit(np.cross(YD[4:], [1.0, 0, 0]))
    angle = 1e-7
    y[4:] = YD[4:] * math.cos(angle) + np.cross(axis, YD[4:]) * math.sin(angle)
    dut = ShapeErrors(y, YD)
    # arccos would lose this angle to rounding (1 - 5e-15).
    assert dut["normal_deg"][0] == pytest.approx(math.degrees(angle), rel=1e-6)
    y[4:] = -YD[4:]
    assert ShapeErrors(y, YD)["normal_deg"][0] == pytest.approx(180.0)


def test_shape_errors_invalid_frames_are_nan():
    y = np.vstack([Y0, Y0, Y0])
    y[2, 0] = np.nan
    dut = ShapeErrors(y, YD, valid=[True, False, True])
    for key in ERROR_KEYS:
        assert np.isfinite(dut[key][0])
        assert np.isnan(dut[key][1]) and np.isnan(dut[key][2])


def test_shape_errors_rejects_bad_shapes():
    with pytest.raises(AnalysisInputError):
        ShapeErrors(np.zeros((3, 6)), YD)
    with pytest.raises(AnalysisInputError):
        ShapeErrors(np.zeros((3, 7)), np.zeros((2, 7)))


def test_normalised_error_formula():
    scales = ErrorScales(radius_m=0.1, center_m=0.2, normal_rad=0.5)
    dut = NormalisedError(Y0, YD, scales=scales)
    errors = ShapeErrors(Y0, YD)
    expected = math.sqrt(
        (errors["radius_m"][0] / 0.1) ** 2
        + (errors["center_m"][0] / 0.2) ** 2
        + (math.radians(errors["normal_deg"][0]) / 0.5) ** 2
    )
    assert dut[0] == pytest.approx(expected)
    from_initial = ErrorScales.FromInitialError(Y0, YD)
    assert NormalisedError(Y0, YD, scales=from_initial)[0] == pytest.approx(
        math.sqrt(3.0)
    )
    with pytest.raises(AnalysisInputError):
        ErrorScales(radius_m=0.0, center_m=1.0)


@pytest.mark.parametrize("fraction", [0.05, 0.2])
def test_convergence_time_exponential(fraction):
    k, dt = 0.3, 0.05
    t = np.arange(0.0, 30.0, dt)
    e = 2.0 * np.exp(-k * t)
    dut = ConvergenceTime(t, e, fraction=fraction)
    exact = math.log(1.0 / fraction) / k
    assert exact <= dut < exact + dt + 1e-12


def test_convergence_time_nan_and_relapse():
    t = np.arange(10.0)
    e = np.array([np.nan, 1.0, 0.5, 0.01, 0.2, 0.01, np.nan, 0.01, 0.02, 0.0])
    # e0 = 1 (first valid); last frame above 0.05 is t = 4.
    assert ConvergenceTime(t, e, fraction=0.05) == 5.0
    # The NaN at t = 6 does not break convergence.
    e_last_bad = e.copy()
    e_last_bad[-1] = 0.9
    assert ConvergenceTime(t, e_last_bad, fraction=0.05) is None
    # Trailing invalid frames after the final valid one above threshold.
    e_tail = e_last_bad.copy()
    e_tail[-1] = np.nan
    e_tail[-2] = 0.3
    assert ConvergenceTime(t, e_tail, fraction=0.05) is None
    assert ConvergenceTime(t, np.full(10, np.nan)) is None
    assert ConvergenceTime(t, e, fraction=0.05, min_hold_s=4.0) == 5.0
    assert ConvergenceTime(t, e, fraction=0.05, min_hold_s=4.5) is None
    with pytest.raises(AnalysisInputError):
        ConvergenceTime(t, e, fraction=1.5)


@settings(max_examples=40, deadline=None)
@given(
    k=st.floats(0.05, 2.0),
    e0=st.floats(1e-3, 1e3),
    fraction=st.floats(0.01, 0.5),
)
def test_convergence_time_property(k, e0, fraction):
    dt = 0.02
    exact = math.log(1.0 / fraction) / k
    t = np.arange(0.0, exact * 1.5 + 1.0, dt)
    dut = ConvergenceTime(t, e0 * np.exp(-k * t), fraction=fraction)
    assert dut is not None
    assert exact - 1e-9 <= dut < exact + dt + 1e-9


def test_fit_decay_rate_exact_and_floor():
    t = np.linspace(0.0, 20.0, 401)
    e = 3.0 * np.exp(-0.4 * t)
    dut = FitDecayRate(t, e, floor_fraction=0.0)
    assert dut.rate_per_s == pytest.approx(0.4, rel=1e-9)
    assert dut.r2 == pytest.approx(1.0)
    # A noise floor would flatten an unrestricted fit; the floor removes it.
    noisy = np.maximum(e, 0.01 * 3.0)
    assert FitDecayRate(t, noisy, floor_fraction=0.0).rate_per_s < 0.3
    dut = FitDecayRate(t, noisy, floor_fraction=0.02)
    assert dut.rate_per_s == pytest.approx(0.4, rel=1e-9)
    assert dut.t_end < math.log(50.0) / 0.4 + 1e-9
    assert FitDecayRate(t[:2], e[:2]) is None


def test_run_metrics_on_closed_form_decay():
    k, dt = 0.2, 0.1
    t, y, a0 = _ExponentialRun(k=k, dt=dt)
    K = t.size
    valid = np.ones(K, dtype=bool)
    valid[::10] = False  # every tenth frame dropped
    V_WE = np.zeros((K, 6))
    V_WE[:, 3] = 0.01 * np.exp(-k * t)
    V_WE[:, 0] = 0.1
    p_WE = np.column_stack([t * 0.001, np.zeros(K), np.zeros(K)])
    held = ~valid
    saturated = np.zeros(K, dtype=bool)
    saturated[:5] = True
    dut = RunMetrics(
        t=t,
        y=y,
        y_d=YD,
        valid=valid,
        scenario="paper_all7",
        real_time_factor=1.7,
        V_WE=V_WE,
        p_WE=p_WE,
        held=held,
        saturated=saturated,
        gains=np.full(7, k),
    )
    assert dut["scenario"] == "paper_all7"
    assert dut["real_time_factor"] == 1.7
    assert dut["valid_fraction"] == pytest.approx(valid.mean())
    assert dut["held_fraction"] == pytest.approx(held.mean())
    assert dut["saturated_fraction"] == pytest.approx(5 / K)
    assert dut["max_tool_linear_speed_mps"] == pytest.approx(0.01)
    assert dut["max_tool_angular_speed_radps"] == pytest.approx(0.1)
    assert dut["gripper_path_length_m"] == pytest.approx(t[-1] * 0.001)
    # Each component decays as e0 exp(-k t): closed forms.
    final = t >= t[-1] - 1.0
    window = final & valid
    decay = np.exp(-k * t[window]).mean()
    fe = dut["final_error"]
    assert fe["radius_m"] == pytest.approx(0.05 * decay, rel=1e-9)
    assert fe["center_m"] == pytest.approx(
        np.linalg.norm(Y0[1:4] - YD[1:4]) * decay, rel=1e-9
    )
    assert fe["normal_deg"] == pytest.approx(math.degrees(a0) * decay, rel=1e-6)
    assert fe["center_x_m"] == pytest.approx(abs(Y0[1] - YD[1]) * decay)
    # Scales from the initial error: e(t) = sqrt(3) exp(-k t).
    exact = math.log(20.0) / k
    assert exact <= dut["convergence_time_s"] < exact + 2 * dt
    for name in ("normalised", "radius", "center", "normal"):
        entry = dut["decay_rate"][name]
        assert entry["achieved_per_s"] == pytest.approx(k, rel=1e-6)
        assert entry["commanded_per_s"] == pytest.approx(k)
        assert entry["ratio"] == pytest.approx(1.0, rel=1e-6)
    assert dut["initial_error"]["radius_m"] == pytest.approx(
        0.05 * math.exp(-k * dt)
    )  # frame 0 is invalid; first valid is t = dt


def test_run_metrics_measures_slower_decay_than_commanded():
    t, y, _ = _ExponentialRun(k=0.1)
    dut = RunMetrics(
        t=t,
        y=y,
        y_d=YD,
        valid=np.ones(t.size, bool),
        scenario="s",
        real_time_factor=None,
        gains=np.full(7, 0.5),
    )
    assert dut["decay_rate"]["normalised"]["ratio"] == pytest.approx(
        0.2, rel=1e-6
    )
    assert dut["held_fraction"] is None
    assert dut["gripper_path_length_m"] is None


def test_run_metrics_never_converging_and_nan_window():
    t = np.arange(0.0, 5.0, 0.1)
    y = np.tile(Y0, (t.size, 1))
    valid = t < 3.0  # the last 2 s are invalid
    dut = RunMetrics(
        t=t,
        y=y,
        y_d=YD,
        valid=valid,
        scenario="stuck",
        real_time_factor=float("inf"),
    )
    assert dut["convergence_time_s"] is None
    assert all(math.isnan(v) for v in dut["final_error"].values())
    text = MetricsToJson(dut)
    loaded = json.loads(text)
    assert loaded["final_error"]["radius_m"] is None
    assert loaded["real_time_factor"] is None
    assert loaded["convergence_time_s"] is None
    # A constant error is measured as not decaying at all.
    assert loaded["decay_rate"]["radius"]["achieved_per_s"] == pytest.approx(
        0.0, abs=1e-9
    )
    with pytest.raises(AnalysisInputError):
        RunMetrics(
            t=t,
            y=y,
            y_d=YD,
            valid=np.zeros(t.size, bool),
            scenario="x",
            real_time_factor=1.0,
        )


def test_metrics_json_keys_and_types():
    t, y, _ = _ExponentialRun(duration=10.0)
    dut = RunMetrics(
        t=t,
        y=y,
        y_d=YD,
        valid=np.ones(t.size, bool),
        scenario="s",
        real_time_factor=np.float32(2.5),
        V_WE=np.zeros((t.size, 6)),
    )
    loaded = json.loads(MetricsToJson(dut))
    for key in (
        "final_error",
        "convergence_time_s",
        "real_time_factor",
        "scenario",
        "valid_fraction",
    ):
        assert key in loaded
    assert set(loaded["final_error"]) == set(ERROR_KEYS)
    assert loaded["real_time_factor"] == 2.5
    mixed = {
        "a": np.int64(3),
        "b": np.array([1.0, np.nan, np.inf]),
        "c": (np.bool_(True), -np.inf),
        "d": {"e": np.float64(0.5)},
    }
    assert json.loads(MetricsToJson(mixed)) == {
        "a": 3,
        "b": [1.0, None, None],
        "c": [True, None],
        "d": {"e": 0.5},
    }
    with pytest.raises(AnalysisInputError):
        MetricsToJson({"bad": object()})


def test_gripper_path_length_skips_nan():
    p = np.array([[0, 0, 0], [3, 4, 0], [np.nan, 0, 0], [3, 4, 12.0]])
    assert GripperPathLength(p) == pytest.approx(17.0)


def _RandomOrthonormal(rng, n):
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return q


def test_achievable_subspace_known_structure():
    rng = np.random.default_rng(3)
    B = _RandomOrthonormal(rng, 7)
    Q = B[:, :4]  # admissible directions
    P = Q @ Q.T
    # J_S sees only 3 of the 4 admissible directions (singular values 3,2,1)
    # plus something on an inadmissible direction (which P removes).
    U = _RandomOrthonormal(rng, 6)
    V = _RandomOrthonormal(rng, 4)
    M = U[:, :3] @ np.diag([3.0, 2.0, 1.0]) @ V[:, :3].T
    J_S = M @ Q.T + 5.0 * np.outer(U[:, 5], B[:, 6])
    inside = Q @ V[:, 0]
    dead = Q @ V[:, 3]  # admissible but moves nothing
    outside = B[:, 5]
    dut = AchievableShapeSubspace(
        J_S, P, shape_error=2.0 * inside + dead + outside
    )
    assert dut.admissible_dim == 4
    assert dut.achievable_dim == 3
    np.testing.assert_allclose(dut.singular_values[:3], [3, 2, 1], atol=1e-12)
    assert abs(dut.singular_values[3]) < 1e-12
    assert dut.error_fraction == pytest.approx(4.0 / 6.0)
    np.testing.assert_allclose(dut.basis.T @ dut.basis, np.eye(3), atol=1e-12)
    for e, expected in ((inside, 1.0), (dead, 0.0), (outside, 0.0)):
        got = AchievableShapeSubspace(J_S, P, shape_error=e).error_fraction
        assert got == pytest.approx(expected, abs=1e-12)
    with pytest.raises(AnalysisInputError):
        AchievableShapeSubspace(J_S, P + 0.1 * np.eye(7))


def test_achievable_subspace_with_arc_model():
    """On the real arc model all 4 admissible directions move the gripper,
    and a constraint-violating error is not achievable at all."""
    from drake_shapeservo.control.jacobian.arc_model import ArcShapeModel

    # A quarter circle about +z: F at angle 0, G at 90 degrees (CCW).
    r = 0.2
    p_C = np.array([0.3, 0.0, 0.3])
    y = np.concatenate([[r], p_C, [0.0, 0.0, 1.0]])
    model = ArcShapeModel(
        p_WF=p_C + [r, 0.0, 0.0],
        arc_length=r * math.pi / 2,
        direction=1,
        R_BE=np.eye(3),
    )
    X_WE = model.PoseFromShape(y)
    np.testing.assert_allclose(
        X_WE.translation(), p_C + [0.0, r, 0.0], atol=1e-12
    )
    J_S = model.PoseShapeJacobian(y, X_WE)
    P = model.AdmissibleProjector(y)
    C = model.ShapeConstraintJacobian(y)
    dut = AchievableShapeSubspace(J_S, P, shape_error=C[2])
    assert dut.admissible_dim == 4
    assert dut.achievable_dim == 4
    assert dut.error_fraction == pytest.approx(0.0, abs=1e-12)
    # An admissible error is entirely achievable.
    admissible = P @ np.arange(1.0, 8.0)
    got = AchievableShapeSubspace(J_S, P, shape_error=admissible)
    assert got.error_fraction == pytest.approx(1.0, abs=1e-9)


def test_sign_agreement_and_correlation_known_data():
    rng = np.random.default_rng(1)
    measured = rng.standard_normal((200, 3))
    computed = measured.copy()
    computed[:, 1] = -measured[:, 1]
    flip = np.arange(200) < 50
    computed[flip, 2] = -computed[flip, 2]
    dut = SignAgreement(computed, measured, relative_threshold=0.0)
    np.testing.assert_allclose(dut, [1.0, 0.0, 0.75])
    corr = Correlation(computed, measured)
    assert corr[0] == pytest.approx(1.0)
    assert corr[1] == pytest.approx(-1.0)
    np.testing.assert_allclose(
        corr[2], np.corrcoef(computed[:, 2], measured[:, 2])[0, 1]
    )


def test_sign_agreement_threshold_and_nan():
    measured = np.array([1.0, -1.0, 1e-4, -1e-4, np.nan, 2.0])
    computed = np.array([1.0, -2.0, -1.0, 1.0, 1.0, -1.0])
    # |measured| <= 0.05 * 2 are ignored: 3 of the remaining 4... the NaN
    # row is skipped, leaving 3 samples of which 2 agree.
    assert SignAgreement(computed, measured) == pytest.approx(2.0 / 3.0)
    assert SignAgreement(computed, measured, threshold=0.0) == pytest.approx(
        2.0 / 5.0
    )
    assert math.isnan(SignAgreement(computed, measured, threshold=10.0))
    assert math.isnan(Correlation(np.ones(5), np.arange(5.0)))
    assert Correlation(computed[:2], measured[:2]) == pytest.approx(1.0)
    with pytest.raises(AnalysisInputError):
        SignAgreement(np.zeros((3, 2)), np.zeros((3, 3)))


def test_residual_statistics_and_table():
    r = np.array([1.0, 2.0, 3.0, np.nan])
    dut = ResidualStatistics(r)
    assert dut["mean"] == pytest.approx(2.0)
    assert dut["variance"] == pytest.approx(2.0 / 3.0)
    assert dut["within_3_sigma"] == 1.0
    assert dut["num_points"] == 3
    text = FormatTable(
        [["Residual Mean", 0.23851, 0.209], ["Count", 3, None]],
        headers=["", "Case 1", "Case 2"],
    )
    lines = text.splitlines()
    assert lines[0].startswith("| ") and lines[1].startswith("|--")
    assert "0.2385" in lines[2] and "| -" in lines[3]
    assert len({len(line) for line in lines}) == 1
    plain = FormatTable([[1, 2.5]], headers=["a", "b"], markdown=False)
    assert plain.splitlines() == ["a  b", "-  ---", "1  2.5"]
    with pytest.raises(AnalysisInputError):
        FormatTable([[1]], headers=["a", "b"])


def test_trailing_median_ignores_single_frame_spikes_and_nan():
    t = np.arange(20) * 0.1
    e = np.ones(20)
    e[7] = 50.0  # one spike
    e[12] = np.nan
    dut = TrailingMedian(t, e, window_s=0.35)
    np.testing.assert_allclose(dut, np.ones(20))
    # A relapse longer than half the window shows.
    e[14:18] = 5.0
    dut = TrailingMedian(t, e, window_s=0.35)
    assert dut[17] == 5.0
    # Zero window: unchanged.
    np.testing.assert_array_equal(TrailingMedian(t, e, window_s=0.0), e)


def test_convergence_is_not_undone_by_one_noisy_frame():
    t = np.arange(300) / 30.0
    y_d = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    y = np.tile(y_d, (300, 1))
    y[:, 0] += 0.01 * np.exp(-2.0 * t)
    y[250, 0] += 0.002  # a single noisy frame late in the run
    smooth = RunMetrics(
        t=t,
        y=y,
        y_d=y_d,
        valid=np.ones(300, bool),
        scenario="s",
        real_time_factor=1.0,
    )
    raw = RunMetrics(
        t=t,
        y=y,
        y_d=y_d,
        valid=np.ones(300, bool),
        scenario="s",
        real_time_factor=1.0,
        smoothing_s=0.0,
    )
    # ln(20) / 2 = 1.50 s to fall to 5%, plus half the 0.2 s median window.
    assert smooth["convergence_time_s"] == pytest.approx(1.6, abs=0.05)
    assert raw["convergence_time_s"] > 8.0


def test_run_metrics_checks_each_optional_array_and_keeps_the_key_order():
    t, y, _ = _ExponentialRun(duration=5.0)
    K = t.size
    base = dict(
        t=t,
        y=y,
        y_d=YD,
        valid=np.ones(K, bool),
        scenario="s",
        real_time_factor=1.0,
    )
    for name, bad, expected in (
        ("V_WE", np.zeros((K, 5)), f"V_WE must have shape \\({K}, 6\\)"),
        ("p_WE", np.zeros((K, 2)), f"p_WE must have shape \\({K}, 3\\)"),
        ("held", np.zeros(K - 1, bool), f"held must have shape \\({K},\\)"),
        ("gains", np.ones(6), "gains must be the 7 diagonal entries"),
        ("y_d", np.tile(YD, (2, 1)), "give one per frame"),
    ):
        with pytest.raises(AnalysisInputError, match=expected):
            RunMetrics(**{**base, name: bad})
    held = np.zeros(K, bool)
    held[: K // 4] = True
    dut = RunMetrics(
        **base,
        V_WE=np.tile([0.0, 0.0, 0.3, 0.0, 0.04, 0.0], (K, 1)),
        p_WE=np.outer(t, [0.01, 0.0, 0.0]),
        held=held,
        saturated=np.zeros(K, bool),
        gains=np.full(7, 0.2),
    )
    # Other tools read metrics.json by key and people by eye: the order is
    # part of the format.
    assert list(dut)[-6:] == [
        "max_tool_angular_speed_radps",
        "max_tool_linear_speed_mps",
        "held_fraction",
        "saturated_fraction",
        "gripper_path_length_m",
        "decay_rate",
    ]
    assert dut["max_tool_angular_speed_radps"] == pytest.approx(0.3)
    assert dut["max_tool_linear_speed_mps"] == pytest.approx(0.04)
    assert dut["held_fraction"] == pytest.approx(np.mean(held))
    assert dut["saturated_fraction"] == 0.0
    assert dut["gripper_path_length_m"] == pytest.approx(0.01 * t[-1])
    # Held frames are left out of the decay fit.
    radius = dut["decay_rate"]["radius"]
    assert 0 < radius["fit_frames"] <= K - int(held.sum())
    assert radius["commanded_per_s"] == 0.2


def test_each_public_analysis_name_is_defined_in_one_module():
    import importlib
    import inspect
    import pkgutil

    import drake_shapeservo.analysis as analysis

    owners = {}
    for info in pkgutil.iter_modules(analysis.__path__):
        module = importlib.import_module(f"{analysis.__name__}.{info.name}")
        for name, value in vars(module).items():
            if name.startswith("_") or not (
                inspect.isfunction(value) or inspect.isclass(value)
            ):
                continue
            if value.__module__ == module.__name__:
                owners.setdefault(name, []).append(info.name)
    repeated = {k: v for k, v in owners.items() if len(v) > 1}
    assert not repeated
    assert owners["ShapeErrors"] == ["metrics"]
    assert owners["AchievableShapeSubspace"] == ["subspace"]
    assert owners["SignAgreement"] == ["statistics"]
    assert owners["MetricsToJson"] == ["tables"]
    assert owners["ConvergenceTime"] == ["convergence"]
    assert owners["AnalysisInputError"] == ["inputs"]
