"""Locating the project's models/ package and parsing from it.

The project's robot and scene models live in ``models/`` at the repository
root, which is a ROS-style package named ``drake_shapeservo`` (it holds a
``package.xml``), so model files refer to each other, and scenarios refer to
them, as ``package://drake_shapeservo/...``. Example::

    plant = MultibodyPlant(time_step=0.002)
    parser = MakeParser(plant)
    parser.AddModelsFromUrl("package://drake_shapeservo/ur3/ur3.urdf")

``models/`` is found in one of two places: inside the installed package as
``drake_shapeservo/models`` (a wheel or sdist install: pyproject.toml maps
the repository's ``models/`` to the package ``drake_shapeservo.models`` as
package data), or beside the package in a source checkout (an editable
install).
"""

from pathlib import Path

from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_shapeservo.common.errors import ShapeServoError

PACKAGE_NAME = "drake_shapeservo"
"""The name of the models package: URLs read package://drake_shapeservo/."""


class ModelsNotFoundError(ShapeServoError, RuntimeError):
    """The models/ package directory could not be found on disk."""


class PackageConflictError(ShapeServoError, ValueError):
    """A package map already names another ``drake_shapeservo`` package."""


def _CandidateModelsDirs() -> list[Path]:
    package_dir = Path(__file__).resolve().parent.parent
    # Shipped inside the python package (non-editable install) first, then
    # the repository layout (editable install: models/ beside the package).
    return [package_dir / "models", package_dir.parent / "models"]


def ModelsDir() -> Path:
    """Returns the absolute path of the project's models/ directory.

    Returns:
        The directory that holds ``package.xml`` of the ``drake_shapeservo``
        models package.

    Raises:
        ModelsNotFoundError: If no candidate directory holds a package.xml
            (for example a non-editable install that did not ship models/).
    """
    candidates = _CandidateModelsDirs()
    for candidate in candidates:
        if (candidate / "package.xml").is_file():
            return candidate
    raise ModelsNotFoundError(
        "Could not find the drake_shapeservo models package (a package.xml) "
        f"in any of {[str(c) for c in candidates]}. Install the project "
        "editable (pip install -e .) from a checkout that has models/, or "
        "ship models/ as package data."
    )


def AddProjectPackage(package_map: PackageMap) -> None:
    """Registers the ``drake_shapeservo`` models package with a PackageMap.

    Idempotent: calling it again on a map that already holds the same package
    path does nothing.

    Args:
        package_map: The map to add to, e.g. ``parser.package_map()``.

    Raises:
        ModelsNotFoundError: If the models directory cannot be found.
        PackageConflictError: If the map already holds a ``drake_shapeservo``
            package at a different path (two checkouts mixed up).
    """
    models_dir = ModelsDir()
    if package_map.Contains(PACKAGE_NAME):
        existing = Path(package_map.GetPath(PACKAGE_NAME)).resolve()
        if existing == models_dir.resolve():
            return
        raise PackageConflictError(
            f"The package map already maps '{PACKAGE_NAME}' to {existing}, "
            f"not to this project's {models_dir}. Remove the other entry "
            "(e.g. from ROS_PACKAGE_PATH) or use a fresh PackageMap."
        )
    package_map.AddPackageXml(str(models_dir / "package.xml"))


def MakeParser(
    plant: MultibodyPlant, *, model_name_prefix: str | None = None
) -> Parser:
    """Makes a Parser for ``plant`` that resolves package://drake_shapeservo.

    Args:
        plant: The (not yet finalized) plant to add models to. If it is
            registered with a SceneGraph, geometry is registered too.
        model_name_prefix: Optional scope prefix for the parsed model names.

    Returns:
        A Parser whose package map includes the project's models package.
    """
    if model_name_prefix is None:
        parser = Parser(plant)
    else:
        parser = Parser(plant, model_name_prefix)
    AddProjectPackage(parser.package_map())
    return parser
