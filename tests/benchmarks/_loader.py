"""Load the benchmark scripts (not a package) for their tests without editing ``sys.path``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def load_benchmark_module(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` as the top-level module ``name``, registered in ``sys.modules`` so that the scripts'
    own ``from _common import ...`` find it (no ``sys.path`` edit; the scripts are not a package)."""
    path = BENCHMARKS / f"{name}.py"
    if name in sys.modules:
        if Path(getattr(sys.modules[name], "__file__", "") or "") != path:
            raise ImportError(f"another module named {name!r} is already imported; {path} cannot take its name")
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
