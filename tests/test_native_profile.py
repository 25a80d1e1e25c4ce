"""benchmarks/native_profile.py: perf's report parsed into the loop's parts,
on report text in perf's format, and one real profile where perf can run."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from script_modules import LoadScript

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "native_profile.py"

_MBP = "drake::multibody::"
_PAD = " " * 5
_SAP = _MBP + "contact_solvers::internal::SapSolver<double>::"
# Lines as `perf report --stdio -g none --children --sort sym` prints them
# (perf pads rows with trailing spaces).
CHILDREN = f"""\
# Samples: 15K of event 'cpu-clock:pppH'
#
# Children      Self  Symbol
# ........  ........  ......
#
    35.42%     0.02%  [.] drake::systems::Simulator<double>::AdvanceTo
    26.90%     0.01%  [.] {_MBP}MultibodyPlant<double>::CalcStepDiscrete{_PAD}
     9.76%     0.03%  [.] {_SAP}SolveWithGuess
     6.89%     0.04%  [.] {_SAP}SolveWithGuessImpl
     2.34%     0.76%  [.] drake::systems::DependencyTracker::NotifySubscribers
     0.92%     0.92%  [.] drake::systems::DependencyTracker::NotifySubscribers
     0.50%     0.50%  [k] exc_page_fault

"""
# Lines as `perf report --stdio -g none --no-children -n --sort dso` prints.
OBJECTS = f"""\
# Overhead       Samples  Shared Object
# ........  ............  .............
#
    36.55%          5760  libdrake.so{_PAD}
    11.80%          1860  swrast_dri.so
     7.60%          1198  libpython3.11.so.1.0
     4.18%           659  [JIT] tid 30907
     0.17%            27  libLLVM-15.so.1
"""


@pytest.fixture(scope="module")
def profile():
    return LoadScript(SCRIPT)


def test_report_rows_keep_the_first_share_and_drop_perfs_marker(profile):
    rows = profile.ParseReport(CHILDREN, children=True)
    assert rows[0] == (
        35.42,
        "drake::systems::Simulator<double>::AdvanceTo",
    )
    assert rows[1][1].endswith("CalcStepDiscrete")  # Padding stripped.
    assert rows[-1] == (0.5, "exc_page_fault")
    assert len(rows) == 7  # Comments and the blank line skipped.
    objects = profile.ParseReport(OBJECTS, children=False, counts=True)
    assert objects == [
        (36.55, "libdrake.so"),
        (11.8, "swrast_dri.so"),
        (7.6, "libpython3.11.so.1.0"),
        (4.18, "[JIT] tid 30907"),
        (0.17, "libLLVM-15.so.1"),
    ]
    assert profile.SampleCount(OBJECTS) == 5760 + 1860 + 1198 + 659 + 27
    # A one-column (self-only) row is not a children report's row.
    assert profile.ParseReport(OBJECTS, children=True) == []


def test_inclusive_shares_take_each_symbols_largest_row(profile):
    shares = {
        label: share
        for label, share, _ in profile.InclusiveShares(
            profile.ParseReport(CHILDREN, children=True)
        )
    }
    assert shares["plant step (MultibodyPlant, SAP)"] == 26.9
    # SolveWithGuessImpl also contains the pattern; the outer call wins.
    assert shares["SAP solve"] == 9.76
    # A recursive function's outermost row, not the sum of its rows.
    assert shares["cache invalidation (framework)"] == 2.34
    assert shares["contact query"] is None  # Not in this report.


def test_self_shares_sum_the_objects_of_a_group(profile):
    shares = dict(
        profile.SelfShares(
            profile.ParseReport(OBJECTS, children=False, counts=True)
        )
    )
    assert shares["software rasterizer (Mesa)"] == pytest.approx(
        11.8 + 4.18 + 0.17
    )
    assert shares["Python interpreter"] == 7.6
    assert shares["numpy"] == 0.0


def test_without_perf_it_says_what_to_install(profile, monkeypatch, capsys):
    monkeypatch.setattr(profile.shutil, "which", lambda name: None)
    assert profile.main([]) == 2
    assert "needs Linux perf" in capsys.readouterr().err


def _PerfCanRecord() -> bool:
    if shutil.which("perf") is None:
        return False
    probe = subprocess.run(
        ["perf", "stat", "-e", "task-clock", "true"],
        capture_output=True,
    )
    return probe.returncode == 0


@pytest.mark.skipif(
    not _PerfCanRecord(), reason="perf is missing or may not profile here"
)
def test_a_real_profile_of_the_loop_names_its_parts():
    env = dict(os.environ, MPLBACKEND="Agg")
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--duration", "0.3"],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    samples, cpu_s = re.search(
        r"(\d+) samples over ([0-9.]+) CPU s", result.stdout
    ).groups()
    # perf sampled the simulation only, at about 999 Hz of CPU time: the
    # imports and the Diagram's build (seconds of CPU) are not in it.
    assert 0.5 * 999 * float(cpu_s) < int(samples) < 1.5 * 999 * float(cpu_s)
    shares = {}
    for line in result.stdout.splitlines():
        if line.endswith("%"):
            label, share = line.rsplit(None, 1)
            shares[label.strip()] = float(share.rstrip("%"))
    # The plant steps and the camera renders in every run; each part is a
    # share of one profile, so none exceeds the whole.
    plant = shares["plant step (MultibodyPlant, SAP)"]
    assert 0.0 < plant < 100.0
    assert 0.0 < shares["SAP solve"] < plant
    assert shares["software rasterizer (Mesa)"] > 0.0
    assert shares["Python interpreter"] > 0.0
