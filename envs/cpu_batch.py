"""The most environments one program may step at once on XLA's CPU backend (a jaxlib 0.10 deadlock).

MJX factors each environment's nv x nv mass matrix and Newton Hessian with ``jax.scipy.linalg.cho_factor``
and solves with ``cho_solve``; vmapped over B environments these are single batched LAPACK calls (potrf,
trsm) of jaxlib's CPU FFI. jaxlib 0.10's kernels cut a batch into chunks of at least ceil(200000 / cost)
matrices (``kMinWorkPerTask`` 200000 FLOP; cost n^3 / 3 for potrf, n^2 for a one-column trsm), so a batch
larger than that becomes tasks on XLA's intra-op thread pool, and the calling pool thread blocks until they
finish (``lapack_kernels.cc``: ``GetLapackBatchChunkSize``, ``ParallelBatchMap``). When every pool thread is
such a caller (two factorisations at once on a 2-core machine) nobody runs the tasks: the program hangs at
0 % CPU. Seen on this project's 2-core CI machine: HalfCheetah (nv = 9), 20 steps, ran at 824 environments
and hung at 825 and 1080 (``experiments/diagnose/cpu_batch_hang.py``), both ``tf_XLAEigen`` threads in
``BlockingCounter::Wait`` under ``ParallelBatchMap`` <- ``CholeskyFactorization``;
``--xla_cpu_multi_thread_eigen=false`` does not help. Up to the limit the kernels run inline on the calling
thread, so at most :func:`cpu_batch_limit` environments can never hang this way. GPUs (cuSolver) are unaffected.
"""

from __future__ import annotations

import jax

# jaxlib/cpu/lapack_kernels.cc kMinWorkPerTask: a batch of more than ceil(this / cost) is split into tasks
LAPACK_MIN_WORK_PER_TASK = 200_000


class CpuBatchLimitError(ValueError):
    """More environments in one CPU program than :func:`cpu_batch_limit` allows."""


def _unwrapped(env):
    return getattr(env, "env", env)  # an envs.BatchedEnv wraps the MjxEnv


def _nv(env) -> int | None:
    model = getattr(_unwrapped(env), "mj_model", None)
    return None if model is None else int(model.nv)


def cpu_batch_limit(env) -> int:
    """Largest batch B of ``env``'s environments whose LAPACK calls jaxlib 0.10 runs inline (module docstring):
    B <= ceil(200000 / cost) for potrf (cost nv^3 // 3) and one-column trsm (nv^2). Hopper (nv 6): 2778,
    HalfCheetah (nv 9): 824."""
    nv = _nv(env)
    if nv is None:
        raise TypeError(f"cpu_batch_limit needs an MJX env (envs.make or envs.BatchedEnv), got {type(env).__name__}")
    costs = (nv ** 3 // 3, nv * nv)
    return min(-(-LAPACK_MIN_WORK_PER_TASK // max(1, c)) for c in costs)


def on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def applicable_batch_limit(env) -> int | None:
    """:func:`cpu_batch_limit` where it applies (the CPU backend and an MJX env), else None: other backends, and
    envs that are not MJX (no LAPACK calls of ours), have no limit."""
    return cpu_batch_limit(env) if on_cpu() and _nv(env) is not None else None


def check_cpu_batch(env, batch: int, what: str, hint: str = "") -> None:
    """Raise CpuBatchLimitError (a ValueError) if ``batch`` environments of ``env`` in one program could deadlock
    the CPU backend (above :func:`applicable_batch_limit`). ``what`` names the program, ``hint`` the fix."""
    limit = applicable_batch_limit(env)
    if limit is not None and int(batch) > limit:
        name = getattr(_unwrapped(env), "name", "this robot")
        raise CpuBatchLimitError(
            f"{what}: {int(batch)} {name} environments in one program exceed {limit}, the most the CPU backend "
            f"can step at once without jaxlib 0.10's batched-LAPACK deadlock (see envs/cpu_batch.py)"
            + (f"; {hint}" if hint else ""))
