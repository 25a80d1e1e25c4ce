"""Tests of the scenario-based subcommands' options and output
(drake_shapeservo/cli/simulate.py, identify.py, validate_jacobian.py).

The hardware paths (simulate --hardware, sim-driver, measure) run in
subprocesses in tests/test_hardware_loop.py.
"""

import json

from cli_testing import AssertOneLineError, RunMain


def test_identify_prints_table1(capsys, tmp_path):
    rc, out, err = RunMain(capsys, ["identify", "--output", tmp_path])
    assert rc == 0, err
    assert "Table 1" in out and "residual mean" in out and "q_taught" in out
    assert (tmp_path / "identification.png").exists()
    saved = json.loads((tmp_path / "table1.json").read_text())
    assert len(saved["cases"]) == 4
    for case in saved["cases"]:
        assert f"{case['residual_mean']:.4g}" in out


def test_validate_jacobian_prints_agreement(capsys, tmp_path):
    rc, out, err = RunMain(
        capsys,
        [
            "validate-jacobian",
            "--duration",
            1.5,
            "--output",
            tmp_path,
            "--json",
        ],
    )
    assert rc == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["duration_s"] == 1.5
    saved = json.loads((tmp_path / "jacobian_validation.json").read_text())
    assert saved["exact"] == result["exact"]
    assert (tmp_path / "jacobian_validation.png").exists()


def test_experiment_subcommands_reject_bad_scenarios(capsys, tmp_path):
    for command in ("identify", "validate-jacobian"):
        rc, out, err = RunMain(
            capsys,
            [command, "--scenario", "no_such_scenario", "--output", tmp_path],
        )
        assert rc == 2 and out == ""
        assert err.count("\n") == 1, err
        assert err.startswith(f"drake-shapeservo {command}: error: ")
        assert "no scenario named 'no_such_scenario'" in err
    assert not any(tmp_path.iterdir())
    rc, out, err = RunMain(capsys, ["validate-jacobian", "--duration", "-1"])
    assert rc == 2 and "--duration" in err
    rc, out, err = RunMain(capsys, ["validate-jacobian", "--step", "0"])
    assert rc == 2 and "--step" in err


def test_simulate_rejects_hardware_options_without_hardware(capsys):
    AssertOneLineError(
        capsys,
        ["simulate", "--lcm-url", "memq://"],
        "--lcm-url needs --hardware.",
    )
    AssertOneLineError(
        capsys,
        ["simulate", "--link-timeout", "1"],
        "--link-timeout needs --hardware.",
    )
    AssertOneLineError(
        capsys,
        ["simulate", "--hardware", "--meshcat"],
        "--meshcat shows a simulation; not with --hardware.",
    )


def test_simulate_rejects_a_link_timeout_below_the_hold(capsys):
    # paper_bend holds from hardware.status_timeout = 0.1 s on; a run
    # ending sooner is refused before any LCM traffic.
    AssertOneLineError(
        capsys,
        ["simulate", "--hardware", "--quiet", "--link-timeout", "0.05"],
        "link_lost_timeout (0.05 s;",
        "must exceed hardware.status_timeout (0.1 s)",
    )
