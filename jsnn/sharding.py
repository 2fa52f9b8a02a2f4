"""Data parallelism over all devices: a 1-D device mesh and the helpers that shard a leading batch axis.

What is sharded (issue 9): the seed axis of training (every leaf of the seed-vmapped TrainState), the slot
axis of the training-time evaluator and the condition axis of the robustness grids. Each of these programs
is a vmap over independent rows, so it is run as ``jit(shard_map(f))``: every device runs the SAME vmapped
program on its own block of rows, with no communication (the grid's early-stopping ``while_loop`` stops per
device; under plain GSPMD its ``any(alive)`` would become a cross-device reduction).

    mesh = data_mesh()                     # None on one device (or JSNN_SHARDING=0): the old code path runs
    f = data_parallel(fn, mesh)            # pads the leading axis of every argument, shards it, unpads outputs
    x = put_sharded(pad_leading(tree, padded_size(n, mesh)), mesh)

Padding (choice): a leading axis that does not divide by the device count is padded with copies of its last
row (5 seeds on 4 devices -> 8 rows, 2 per device) and the copies are dropped afterwards. The rows are
independent, so the real rows compute exactly what they compute unpadded; per device this is the same work as
ceil(n / devices) rows, never more (replication would make every device run all n rows). Training builds the
initial state with the one-device init program and places it seed-sharded (``Trainer.init_seeds``), keeps it
padded between chunks (the replay buffers are not copied every chunk) and drops the padding only where the
host reads the state (checkpoints, evaluation snapshots, metrics), so checkpoints hold exactly
``config.seeds`` rows and resume on any number of devices.

Numbers: one device runs the previous, unsharded code path unchanged. With N devices each device runs the
vmapped program on a smaller batch, and XLA may pick other kernels for another batch size, which changes float
rounding only (as ``max_batch`` does in jsnn.robustness). Measured on 4 virtual CPU devices
(tests/test_sharding.py): robustness grids bitwise equal, training state within 2e-7 after two chunks.

Switch off with the environment variable ``JSNN_SHARDING=0`` (or ``shard=False`` in jsnn.run.train_run and
jsnn.robustness.evaluate_grid); a subset of GPUs is chosen as usual with ``CUDA_VISIBLE_DEVICES``.

Several hosts: call :func:`maybe_initialize_distributed` before any JAX computation (``data_mesh`` does it).
It calls ``jax.distributed.initialize()`` when ``JSNN_DISTRIBUTED=1`` (cluster auto-detection: SLURM, Open MPI,
...) or when ``JAX_COORDINATOR_ADDRESS`` is set (then also ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``); a
single host needs nothing. The mesh then spans every host's devices, :func:`put_sharded` builds global arrays
from host data every process holds, and :func:`to_host` gathers them back. The host loop of jsnn.run writes
files from every process, so a multi-host run needs a per-process output directory; this path is untested
(no multi-host machine).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "batch"
ENV_SWITCH = "JSNN_SHARDING"

_distributed_done = False


# ---------------------------------------------------------------------------------------------- devices
def maybe_initialize_distributed() -> bool:
    """``jax.distributed.initialize()`` when the environment asks for several processes; True if it ran.

    ``JSNN_DISTRIBUTED=1``: initialize with cluster auto-detection. ``JAX_COORDINATOR_ADDRESS`` set: initialize
    from it, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``. Otherwise (one host) nothing happens."""
    global _distributed_done
    if _distributed_done:
        return True
    address = os.environ.get("JAX_COORDINATOR_ADDRESS")
    if os.environ.get("JSNN_DISTRIBUTED", "") not in ("1", "true", "yes") and not address:
        return False
    kwargs: dict[str, Any] = {}
    if address:
        kwargs["coordinator_address"] = address
        if "JAX_NUM_PROCESSES" in os.environ:
            kwargs["num_processes"] = int(os.environ["JAX_NUM_PROCESSES"])
        if "JAX_PROCESS_ID" in os.environ:
            kwargs["process_id"] = int(os.environ["JAX_PROCESS_ID"])
    try:
        jax.distributed.initialize(**kwargs)
    except RuntimeError as err:  # already initialized (fine) or called after JAX started computing (not)
        if "already" not in str(err).lower():
            raise RuntimeError(f"jax.distributed.initialize() failed ({err}); it must run before any JAX "
                               f"computation: call jsnn.sharding.maybe_initialize_distributed() first") from err
    _distributed_done = True
    return True


def sharding_enabled(shard: bool = True) -> bool:
    return bool(shard) and os.environ.get(ENV_SWITCH, "1").lower() not in ("0", "false", "no", "off")


def make_mesh(devices=None) -> Mesh:
    """A 1-D mesh with axis ``AXIS`` over ``devices`` (default: every device of every process)."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devices, dtype=object), (AXIS,))


def data_mesh(shard: bool = True, devices=None) -> Optional[Mesh]:
    """The mesh to shard over, or None (one device, or sharding switched off): callers then run unsharded."""
    if not sharding_enabled(shard):
        return None
    maybe_initialize_distributed()
    mesh = make_mesh(devices)
    return mesh if mesh.size > 1 else None


def mesh_size(mesh: Optional[Mesh]) -> int:
    return 1 if mesh is None else int(mesh.size)


def describe(mesh: Optional[Mesh]) -> str:
    if mesh is None:
        return f"1 device ({jax.devices()[0].device_kind})"
    kinds = sorted({d.device_kind for d in mesh.devices.flat})
    hosts = len({d.process_index for d in mesh.devices.flat})
    return f"{mesh.size} devices ({', '.join(kinds)}{f', {hosts} hosts' if hosts > 1 else ''})"


# ---------------------------------------------------------------------------------------------- padding
def padded_size(n: int, mesh: Optional[Mesh]) -> int:
    """n rounded up to a multiple of the device count."""
    d = mesh_size(mesh)
    return int(math.ceil(n / d) * d)


def _leading(tree) -> int:
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        raise ValueError("a pytree with no leaves has no leading axis")
    sizes = {int(np.shape(x)[0]) for x in leaves}
    if len(sizes) != 1:
        raise ValueError(f"leaves disagree on the leading axis: sizes {sorted(sizes)}")
    return sizes.pop()


def pad_leading(tree, n: int):
    """Pad every leaf's leading axis to ``n`` rows with copies of its last row (no-op when already ``n``)."""
    m = _leading(tree)
    if m == n:
        return tree
    if m > n:
        raise ValueError(f"cannot pad {m} rows to {n}")

    def pad(x):
        xp = jnp if isinstance(x, jax.Array) else np
        x = xp.asarray(x)
        return xp.concatenate([x, xp.broadcast_to(x[-1:], (n - m,) + x.shape[1:])], axis=0)

    return jax.tree.map(pad, tree)


def unpad_leading(tree, n: int):
    """The first ``n`` rows of every leaf (host numpy arrays; a no-op when there is nothing to drop)."""
    if _leading(tree) == n:
        return tree
    return jax.tree.map(lambda x: to_host(x)[:n], tree)


# ---------------------------------------------------------------------------------------------- placement
def leading_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Shard dimension ``axis`` over the mesh, replicate the others."""
    return NamedSharding(mesh, P(*([None] * axis + [AXIS])))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def _put(x, sharding: NamedSharding):
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    x = np.asarray(x)  # several hosts: every process holds the whole value; each places its own shards
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def put_sharded(tree, mesh: Optional[Mesh], axis: int = 0):
    """Place every leaf with dimension ``axis`` sharded over ``mesh`` (it must divide by the device count);
    with no mesh, the leaves become ordinary device arrays."""
    if mesh is None:
        return jax.tree.map(jnp.asarray, tree)
    return jax.tree.map(lambda x: _put(x, leading_sharding(mesh, axis)), tree)


def put_replicated(tree, mesh: Optional[Mesh]):
    if mesh is None:
        return jax.tree.map(jnp.asarray, tree)
    return jax.tree.map(lambda x: _put(x, replicated(mesh)), tree)


def to_host(x) -> np.ndarray:
    """A (possibly sharded, possibly multi-host) array as one numpy array on this host."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def is_sharded(x) -> bool:
    """True when ``x`` is split over more than one device (not merely replicated)."""
    s = getattr(x, "sharding", None)
    return s is not None and len(s.device_set) > 1 and not s.is_fully_replicated


# ---------------------------------------------------------------------------------------------- programs
def shard_jit(fn: Callable, mesh: Mesh, in_specs, out_specs, **jit_kwargs) -> Callable:
    """``jit(shard_map(fn))``: every device runs ``fn`` on its block (specs as in jax.shard_map; P(AXIS) shards
    the leading axis, P() replicates). Keyword ``static_argnums`` etc. go to jit; static arguments are passed
    to ``fn`` as they are and must come after the array arguments."""
    static = jit_kwargs.get("static_argnums", ())
    static = (static,) if isinstance(static, int) else tuple(static)
    n_arrays = len(in_specs)

    def run(*args):
        arrays, rest = args[:n_arrays], args[n_arrays:]
        inner = lambda *a: fn(*a, *rest)
        # check_vma=False: MJX's lax.cond branches mix per-device and replicated values
        return jax.shard_map(inner, mesh=mesh, in_specs=tuple(in_specs), out_specs=out_specs,
                             check_vma=False)(*arrays)

    if static and min(static) < n_arrays:
        raise ValueError("static arguments must come after the sharded ones")
    return jax.jit(run, **jit_kwargs)


def data_parallel(fn: Callable, mesh: Optional[Mesh]) -> Callable:
    """``fn(*arrays)`` with every argument's leading axis split over the devices: pads that axis (copies of
    the last row) to a multiple of the device count, runs ``fn`` per device, returns outputs with the padding
    dropped (host numpy arrays when padded). Without a mesh, ``fn`` itself. For stateless batched calls (the
    evaluator); ``fn`` must map rows independently and return arrays with the same leading axis."""
    if mesh is None:
        return fn
    cache: dict[int, Callable] = {}

    def call(*args):
        n = _leading(args)
        if len(args) not in cache:
            cache[len(args)] = shard_jit(fn, mesh, in_specs=(P(AXIS),) * len(args), out_specs=P(AXIS))
        n_pad = padded_size(n, mesh)
        args = tuple(put_sharded(pad_leading(a, n_pad), mesh) for a in args)
        return unpad_leading(cache[len(args)](*args), n)

    return call
