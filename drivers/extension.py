"""Loading one of the package's optional C extensions (built by ``pip install`` where a C
compiler is found): by its module name, or from the file an environment variable names (a
sanitizer build, as ``make daqcore-san`` and ``make gripcore-san`` load)."""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import os
import sys
from types import ModuleType


def load_extension(name: str, lib_env: str) -> ModuleType | None:
    """The extension module ``name``; from the file in ``$lib_env`` when that is set (an error
    there is raised); None when it is not built."""
    lib = os.environ.get(lib_env)
    if lib:
        spec = importlib.util.spec_from_loader(
            name, importlib.machinery.ExtensionFileLoader(name, lib))
        assert spec is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)  # type: ignore[union-attr]
        return mod
    try:  # by name: ``from gripperd import ...`` would read as an import of the package's API
        return importlib.import_module(name)
    except ImportError:
        return None
