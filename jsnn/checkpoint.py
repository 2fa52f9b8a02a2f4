"""Checkpoints: orbax pytree checkpoints plus a small JSON of host-side progress, committed atomically.

Layout under a run directory:
    checkpoints/step_<N>/state/     orbax (written to a temporary name and renamed by orbax itself)
    checkpoints/step_<N>/host.json  host-side progress (steps, best returns, metrics rows)
    checkpoints/LATEST              the name of the newest complete checkpoint, replaced atomically last

A checkpoint exists only once LATEST names it, so a run killed mid-save resumes from the previous one.
"""

from __future__ import annotations

import contextlib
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


# the modes of a file and a directory made by open() and mkdir() under the usual umask (022)
_FILE_MODE, _DIR_MODE = 0o644, 0o755


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    """Write a file via a temporary sibling and os.replace (readers never see a half-written file)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.chmod(tmp, _FILE_MODE)  # mkstemp's 0600 would outlive the rename: others could not read the run's files
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_directory(dest: pathlib.Path):
    """Yield an empty temporary sibling of `dest` to fill; when the block succeeds it replaces `dest` (an old
    `dest` is removed first), when it fails it is deleted, so `dest` is never left half-written."""
    dest = pathlib.Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}."))
    os.chmod(tmp, _DIR_MODE)  # mkdtemp's 0700, likewise
    try:
        yield tmp
        if dest.exists():
            shutil.rmtree(dest)
        tmp.replace(dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _flat_leaves(tree: Any) -> dict[str, np.ndarray]:
    """The non-empty leaves of a pytree keyed by position (orbax refuses zero-size arrays, which mjx.Data has;
    those carry no data and are rebuilt from the template on restore)."""
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves) if np.size(x) > 0}


def _shape_dtype(x: Any) -> jax.ShapeDtypeStruct:
    """The shape and dtype of an array, a jax.ShapeDtypeStruct or a scalar, without copying a device array."""
    return jax.ShapeDtypeStruct(np.shape(x), x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)


def save_pytree(path: pathlib.Path, tree: Any) -> None:
    """Save a pytree of arrays with orbax (blocking), replacing `path` atomically: the new files are written beside
    it and renamed into place, so a run killed mid-save keeps the previous version."""
    path = pathlib.Path(path).absolute()
    tmp, old = path.with_name(path.name + ".saving"), path.with_name(path.name + ".old")
    _recover_previous(path)
    for stale in (tmp, old):
        if stale.exists():
            shutil.rmtree(stale)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(tmp, _flat_leaves(tree))
    ckptr.wait_until_finished()
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    if old.exists():
        shutil.rmtree(old)


def _recover_previous(path: pathlib.Path) -> None:
    """A save killed between its two renames leaves only `<path>.old`, the previous version: put it back."""
    old = path.with_name(path.name + ".old")
    if not path.exists() and old.exists():
        old.rename(path)


def restore_pytree(path: pathlib.Path, like: Any) -> Any:
    """Restore a pytree saved by `save_pytree` into the structure (and dtypes/shapes) of `like`, whose leaves
    may be arrays or jax.ShapeDtypeStruct (only their shapes and dtypes are read). Leaves come back as NumPy
    arrays."""
    path = pathlib.Path(path).absolute()
    _recover_previous(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}")
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(like)
    specs = [_shape_dtype(x) for _, x in leaves_with_path]
    abstract = {f"leaf_{i:05d}": spec for i, spec in enumerate(specs) if spec.size > 0}
    try:
        restored = ocp.StandardCheckpointer().restore(path, abstract)
    except (ValueError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} does not match this run's state: {e}") from None
    out = []
    for i, ((leaf_path, x), spec) in enumerate(zip(leaves_with_path, specs)):
        if spec.size == 0:
            out.append(np.zeros(spec.shape, spec.dtype))
            continue
        r = np.asarray(restored[f"leaf_{i:05d}"], dtype=spec.dtype)
        if r.shape != spec.shape:
            raise CheckpointError(f"checkpoint {path} does not match this run's state: "
                                  f"{jax.tree_util.keystr(leaf_path)} has shape {r.shape}, expected {np.shape(x)}")
        out.append(r)
    return jax.tree_util.tree_unflatten(treedef, out)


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

    def latest_host(self) -> dict[str, Any] | None:
        """The host-side progress of the newest checkpoint (steps, ...), None without one."""
        path = self.latest()
        return None if path is None else json.loads((path / "host.json").read_text())

    def restore(self, like: Any) -> tuple[Any, dict[str, Any]]:
        path = self.latest()
        if path is None:
            raise CheckpointError(f"no checkpoint to resume from in {self.root}")
        host = json.loads((path / "host.json").read_text())
        return restore_pytree(path / "state", like), host
