"""Checkpoints: orbax pytree checkpoints plus a small JSON of host-side progress, committed atomically.

Layout under a run directory:
    checkpoints/step_<N>/state/     orbax (written to a temporary name and renamed by orbax itself)
    checkpoints/step_<N>/host.json  host-side progress (steps, best returns, metrics rows)
    checkpoints/LATEST              the name of the newest complete checkpoint, replaced atomically last

A checkpoint exists only once LATEST names it, so a run killed mid-save resumes from the previous one.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or does not match the run."""


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    """Write a file via a temporary sibling and os.replace (readers never see a half-written file)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_pytree(path: pathlib.Path, tree: Any) -> None:
    """Save a pytree of arrays with orbax (blocking)."""
    path = pathlib.Path(path).absolute()
    if path.exists():
        shutil.rmtree(path)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, jax.tree.map(np.asarray, tree))
    ckptr.wait_until_finished()


def restore_pytree(path: pathlib.Path, like: Any) -> Any:
    """Restore a pytree saved by `save_pytree` into the structure (and dtypes/shapes) of `like`."""
    path = pathlib.Path(path).absolute()
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}")
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), like)
    restored = ocp.StandardCheckpointer().restore(path, abstract)
    return jax.tree.map(lambda r, x: np.asarray(r, dtype=np.asarray(x).dtype), restored, like)


class CheckpointDir:
    """The checkpoints of one run, keeping the newest `keep`."""

    def __init__(self, root: pathlib.Path, keep: int = 2):
        self.root = pathlib.Path(root) / "checkpoints"
        self.keep = keep

    def latest(self) -> pathlib.Path | None:
        pointer = self.root / "LATEST"
        if not pointer.is_file():
            return None
        path = self.root / pointer.read_text().strip()
        if not (path / "host.json").is_file():
            raise CheckpointError(f"LATEST names {path}, which is incomplete")
        return path

    def save(self, step: int, tree: Any, host: dict[str, Any]) -> pathlib.Path:
        path = self.root / f"step_{step:09d}"
        if path.exists():
            shutil.rmtree(path)
        save_pytree(path / "state", tree)
        atomic_write_text(path / "host.json", json.dumps(host))
        atomic_write_text(self.root / "LATEST", path.name + "\n")
        for old in sorted(p for p in self.root.glob("step_*") if p != path)[: -self.keep + 1 or None]:
            shutil.rmtree(old, ignore_errors=True)
        return path

    def restore(self, like: Any) -> tuple[Any, dict[str, Any]]:
        path = self.latest()
        if path is None:
            raise CheckpointError(f"no checkpoint to resume from in {self.root}")
        host = json.loads((path / "host.json").read_text())
        return restore_pytree(path / "state", like), host
