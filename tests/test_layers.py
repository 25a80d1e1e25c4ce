"""The package's layering (pyproject.toml's import-linter contracts)."""

import ast
import pathlib
import shutil
import subprocess
import sys

import pytest

import drake_shapeservo

PACKAGE_DIR = pathlib.Path(drake_shapeservo.__file__).parent
REPO_DIR = PACKAGE_DIR.parent

# The layers below hardware/ (see pyproject.toml): none of them may talk LCM.
NO_LCM_SUBPACKAGES = [
    "sim",
    "control",
    "perception",
    "mechanics",
    "analysis",
    "scenario",
    "robot",
    "common",
]
LCM_MODULES = ("lcm", "drake", "pydrake.lcm", "pydrake.systems.lcm")


def _ImportedModules(path: pathlib.Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
    return modules


def _IsLcm(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in LCM_MODULES)


@pytest.mark.skipif(
    not (REPO_DIR / "pyproject.toml").is_file(),
    reason="needs the source tree (pyproject.toml holds the contracts)",
)
def test_import_contracts_are_kept():
    lint_imports = shutil.which("lint-imports") or str(
        pathlib.Path(sys.executable).parent / "lint-imports"
    )
    result = subprocess.run(
        [lint_imports, "--config", str(REPO_DIR / "pyproject.toml")],
        cwd=REPO_DIR,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize("subpackage", NO_LCM_SUBPACKAGES)
def test_nothing_below_hardware_imports_lcm(subpackage):
    offenders = {}
    for path in sorted((PACKAGE_DIR / subpackage).rglob("*.py")):
        lcm = sorted(m for m in _ImportedModules(path) if _IsLcm(m))
        if lcm:
            offenders[str(path.relative_to(PACKAGE_DIR))] = lcm
    assert not offenders, f"LCM imported below hardware/: {offenders}"


def test_the_lcm_check_sees_lcm_imports(tmp_path):
    # The check above must be able to fail: a file with each kind of import.
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import lcm\nfrom pydrake.lcm import DrakeLcm\n"
        "from drake import lcmt_image\nimport numpy\n"
    )
    found = sorted(m for m in _ImportedModules(probe) if _IsLcm(m))
    assert found == ["drake", "lcm", "pydrake.lcm"]
