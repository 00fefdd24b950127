"""Importing the repository's scripts and examples (not packages) as modules in the tests."""

import importlib.util
import sys
from pathlib import Path


def load_file(path: Path, name: str | None = None):
    """The module of the Python file ``path``, imported as ``name`` (default its stem) without running ``main()``."""
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    # Registered first: dataclasses look their module up while a class is made.
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module
