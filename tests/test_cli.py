"""Tests of the command line's dispatch, exit codes and entry points
(drake_shapeservo/cli/app.py, errors.py, __main__.py)."""

import importlib
import json
import os
import pkgutil
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from cli_testing import AssertOneLineError, RunMain

import drake_shapeservo
import drake_shapeservo.cli
from drake_shapeservo.cli import SUBCOMMANDS, ConsoleMain, app
from drake_shapeservo.closed_loop import HardwareLinkLostError
from drake_shapeservo.common.errors import ShapeServoError
from drake_shapeservo.hardware.realsense import RealsenseDeviceError
from drake_shapeservo.hardware.ur_interface import HardwareTimeoutError
from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.perception.cloud_io import LoadPointCloud

_REPO = Path(__file__).resolve().parents[1]
_SAMPLE = _REPO / "examples" / "data" / "arc_cloud.npy"


def test_usage_errors(capsys):
    rc, out, err = RunMain(capsys, [])
    assert rc == 2 and "a command is required" in err
    rc, out, err = RunMain(capsys, ["nonsense"])
    assert rc == 2 and "invalid choice" in err


def test_help_and_version(capsys):
    rc, out, _ = RunMain(capsys, ["--help"])
    assert rc == 0
    for subcommand in SUBCOMMANDS:
        assert subcommand.name in out
    rc, out, _ = RunMain(capsys, ["fit", "--help"])
    assert rc == 0 and "--tube-radius" in out and "--ransac" in out
    rc, out, _ = RunMain(capsys, ["--version"])
    assert rc == 0 and out.strip() == (
        f"drake-shapeservo {drake_shapeservo.__version__}"
    )


def test_every_subcommand_module_is_listed():
    found = []
    for info in pkgutil.iter_modules(drake_shapeservo.cli.__path__):
        module = importlib.import_module(f"drake_shapeservo.cli.{info.name}")
        command = getattr(module, "COMMAND", None)
        if command is not None:
            # One module per subcommand, named after it.
            assert command.name.replace("-", "_") == info.name
            found.append(command)
    assert sorted(found, key=lambda c: c.name) == sorted(
        SUBCOMMANDS, key=lambda c: c.name
    )
    assert len(found) == 9


# ---- errors and exit codes ---------------------------------------------------


class _UserError(ShapeServoError):
    """Stands for any error a user can cause, raised by any library module."""


# Each subcommand with the library function it calls to do its work (the
# subcommands import them when they run, so a patch of the module reaches
# them).
_WORK = [
    (["fit", _SAMPLE], "drake_shapeservo.perception.arc_fit.FitArc"),
    (["simulate", "--quiet"], "drake_shapeservo.closed_loop.RunClosedLoop"),
    (["measure"], "drake_shapeservo.targets.hardware.MeasureShapeOverLcm"),
    (["sim-driver"], "drake_shapeservo.hardware.sim_driver.RunSimDriver"),
    (
        ["identify"],
        "drake_shapeservo.experiments.identify.RunIdentification",
    ),
    (
        ["validate-jacobian"],
        "drake_shapeservo.experiments.jacobian_validation."
        "RunJacobianValidation",
    ),
    (
        ["realsense-publisher"],
        "drake_shapeservo.hardware.realsense.RunRealsensePublisher",
    ),
    (
        ["sweep", "spec.yaml", "--output", "out", "--quiet"],
        "drake_shapeservo.sweep.runner.RunSweep",
    ),
    (
        ["compare-sweeps", "a", "b"],
        "drake_shapeservo.sweep.compare.ReadSweepRows",
    ),
]


_WORK_IDS = [argv[0] for argv, _ in _WORK]


def test_the_table_covers_every_subcommand():
    assert {argv[0] for argv, _ in _WORK} == {c.name for c in SUBCOMMANDS}


def _Raising(error):
    def Work(*args, **kwargs):
        raise error

    return Work


@pytest.mark.parametrize("argv, work", _WORK, ids=_WORK_IDS)
def test_a_user_error_is_one_line_and_exit_2(
    argv, work, capsys, monkeypatch, tmp_path
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        work, _Raising(_UserError("the input is wrong;\n  fix it"))
    )
    AssertOneLineError(capsys, argv, "the input is wrong; fix it")


def _NumpyBug(*args, **kwargs):
    return np.linalg.inv(np.zeros((3, 3)))  # raises LinAlgError, a ValueError


@pytest.mark.parametrize("argv, work", _WORK, ids=_WORK_IDS)
@pytest.mark.parametrize(
    "bug, error",
    [
        (_Raising(ValueError("a bug")), ValueError),
        (_NumpyBug, np.linalg.LinAlgError),
    ],
    ids=["ValueError", "numpy"],
)
def test_a_bug_propagates_with_its_traceback(
    argv, work, bug, error, capsys, monkeypatch, tmp_path
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(work, bug)
    with pytest.raises(error):
        drake_shapeservo.cli.main([str(a) for a in argv])
    assert "error:" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, work, error",
    [
        (
            ["simulate", "--hardware", "--quiet"],
            "drake_shapeservo.closed_loop.RunClosedLoop",
            HardwareLinkLostError("robot status\n 0.4 s old"),
        ),
        (
            ["simulate", "--hardware", "--quiet"],
            "drake_shapeservo.closed_loop.RunClosedLoop",
            HardwareTimeoutError("no status message"),
        ),
        (
            ["measure"],
            "drake_shapeservo.targets.hardware.MeasureShapeOverLcm",
            HardwareTimeoutError("no status message"),
        ),
        (
            ["realsense-publisher"],
            "drake_shapeservo.hardware.realsense.RunRealsensePublisher",
            RealsenseDeviceError("the camera\n went away"),
        ),
    ],
    ids=["simulate-lost", "simulate-timeout", "measure", "realsense"],
)
def test_a_link_failure_is_one_line_and_exit_3(
    argv, work, error, capsys, monkeypatch, tmp_path
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(work, _Raising(error))
    message = " ".join(str(error).split())
    AssertOneLineError(capsys, argv, message, code=3)


def test_a_bug_shows_its_traceback_from_the_console_script():
    script = textwrap.dedent(
        f"""
        import drake_shapeservo.perception.arc_fit as arc_fit
        import numpy as np
        from drake_shapeservo.cli import ConsoleMain

        arc_fit.FitArc = lambda *a, **k: np.linalg.inv(np.zeros((3, 3)))
        ConsoleMain(["fit", {str(_SAMPLE)!r}])
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
        cwd=_REPO,
    )
    assert done.returncode == 1  # Python's own code for an uncaught error
    assert done.stderr.startswith("Traceback (most recent call last):")
    assert "LinAlgError: Singular matrix" in done.stderr
    assert "drake-shapeservo fit: error" not in done.stderr


# ---- ConsoleMain ------------------------------------------------------------


def _RecordRenderThreads(monkeypatch):
    # What LP_NUM_THREADS is when the subcommand would run.
    seen = []

    def Main(argv=None):
        seen.append(os.environ.get("LP_NUM_THREADS"))
        return 0

    monkeypatch.setattr(app, "main", Main)
    return seen


def test_console_main_renders_inline_unless_told_otherwise(monkeypatch):
    monkeypatch.setenv("LP_NUM_THREADS", "restored after the test")
    monkeypatch.delenv("LP_NUM_THREADS")
    # The library's own entry point leaves the process environment alone.
    drake_shapeservo.cli.main(["--version"])
    assert "LP_NUM_THREADS" not in os.environ
    seen = _RecordRenderThreads(monkeypatch)
    with pytest.raises(SystemExit) as info:
        ConsoleMain(["fit", str(_SAMPLE)])
    assert info.value.code == 0
    assert seen == ["0"]


def test_console_main_keeps_the_users_render_threads(monkeypatch):
    monkeypatch.setenv("LP_NUM_THREADS", "4")
    seen = _RecordRenderThreads(monkeypatch)
    with pytest.raises(SystemExit):
        ConsoleMain(["fit", str(_SAMPLE)])
    assert seen == ["4"]
    assert os.environ["LP_NUM_THREADS"] == "4"


def test_console_main_exits_with_mains_code(capsys):
    with pytest.raises(SystemExit) as info:
        ConsoleMain(["fit", str(_SAMPLE), "--loss", "l1"])
    assert info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


# ---- the process entry points ------------------------------------------------


def _ConsoleScript():
    beside = Path(sys.executable).parent / "drake-shapeservo"
    if beside.exists():
        return str(beside)
    return shutil.which("drake-shapeservo")


def _CheckSubprocess(command, tmp_path):
    fit = FitArc(LoadPointCloud(_SAMPLE), tube_radius=0.005)
    done = subprocess.run(
        [*command, "fit", str(_SAMPLE), "--tube-radius", "0.005", "--json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    np.testing.assert_array_equal(result["y"], fit.y)
    missing = tmp_path / "missing.pcd"
    done = subprocess.run(
        [*command, "fit", str(missing)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        f"drake-shapeservo fit: error: {missing}: no such file."
    ]


def test_python_dash_m(tmp_path):
    _CheckSubprocess([sys.executable, "-m", "drake_shapeservo"], tmp_path)


def test_installed_console_script(tmp_path):
    script = _ConsoleScript()
    if script is None:
        pytest.skip("drake-shapeservo console script is not installed")
    _CheckSubprocess([script], tmp_path)
