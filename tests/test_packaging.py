"""The package's build configuration ships every module and model file."""

import fnmatch
import pathlib

import pytest

import drake_shapeservo
from drake_shapeservo.common.models import ModelsDir

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

PACKAGE_DIR = pathlib.Path(drake_shapeservo.__file__).parent
REPO_DIR = PACKAGE_DIR.parent
PYPROJECT = REPO_DIR / "pyproject.toml"

pytestmark = pytest.mark.skipif(
    not PYPROJECT.is_file(), reason="needs the source tree"
)


def _Setuptools() -> dict:
    return tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]


def test_every_python_package_directory_is_listed():
    found = set()
    for init in PACKAGE_DIR.rglob("__init__.py"):
        relative = init.parent.relative_to(REPO_DIR)
        found.add(".".join(relative.parts))
    listed = set(_Setuptools()["packages"])
    assert found <= listed, f"not in pyproject packages: {found - listed}"
    orphans = listed - found - {"drake_shapeservo.models"}
    assert not orphans, f"listed but missing: {orphans}"


def test_every_source_directory_is_a_package():
    # A directory of modules without __init__.py would be left out of the
    # wheel silently.
    for path in PACKAGE_DIR.rglob("*.py"):
        if "__pycache__" in path.parts:
            continue
        assert (path.parent / "__init__.py").is_file(), path.parent


def test_models_are_mapped_and_every_model_file_is_package_data():
    setuptools = _Setuptools()
    assert setuptools["package-dir"]["drake_shapeservo.models"] == "models"
    patterns = setuptools["package-data"]["drake_shapeservo.models"]
    models_dir = REPO_DIR / "models"
    assert ModelsDir().resolve() == models_dir.resolve()
    for path in models_dir.rglob("*"):
        if path.is_dir() or "__pycache__" in path.parts:
            continue
        relative = path.relative_to(models_dir).as_posix()
        assert any(
            fnmatch.fnmatch(relative, p) or fnmatch.fnmatch(relative, p[3:])
            for p in patterns
        ), f"models/{relative} matches no package-data pattern {patterns}"


def test_no_models_symlink_inside_the_package():
    assert not (PACKAGE_DIR / "models").exists()
