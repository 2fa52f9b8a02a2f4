"""Import the programs under experiments/ by path: they are scripts, not a package, so tests load them here
instead of each putting experiments/ on sys.path."""

from __future__ import annotations

import importlib.util
import pathlib
import sys
from types import ModuleType

ROOT = pathlib.Path(__file__).resolve().parent.parent


def load_script(relative_path: str) -> ModuleType:
    """The module of ROOT/relative_path (e.g. "experiments/train.py"), imported once per test session."""
    path = ROOT / relative_path
    if not path.is_file():
        raise FileNotFoundError(f"no script {relative_path} under {ROOT}")
    name = "jsnn_script_" + relative_path.removesuffix(".py").replace("/", "_")
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]
