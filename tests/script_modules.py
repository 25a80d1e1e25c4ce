"""A repository script (benchmarks/, examples/) imported as a module, for
the tests of its functions: the scripts are not in the package."""

import importlib.util
from pathlib import Path
from types import ModuleType


def LoadScript(path: Path, name: str | None = None) -> ModuleType:
    """Executes the script at ``path`` as a fresh module named ``name``
    (default: the file's stem) and returns it; its ``__main__`` block does
    not run."""
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
