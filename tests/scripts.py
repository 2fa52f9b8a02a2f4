"""Import the programs under experiments/ by path: they are scripts, not a package, so tests load them here
instead of each putting experiments/ on sys.path. And run the shell scripts there with this test's Python."""

from __future__ import annotations

import importlib.util
import os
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


def path_with_this_python(tmp_path: pathlib.Path) -> str:
    """A PATH whose `python3` is the interpreter running the tests (the shell scripts call `python3`, as the GPU
    image has it; without this, a test run from an unactivated virtual environment gets the system's)."""
    bin_dir = tmp_path / "this-python"
    bin_dir.mkdir(exist_ok=True)
    wrapper = bin_dir / "python3"  # a script, not a symlink: Python finds its venv from the path it is run by
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    wrapper.chmod(0o755)
    return f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"
