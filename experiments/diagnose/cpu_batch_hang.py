"""Reproduce (or rule out) the CPU-backend hang of envs/cpu_batch.py: ``steps`` zero-action steps of ``batch``
vmapped MJX environments in one jitted loop, each call given ``--timeout`` seconds to finish:

    python experiments/diagnose/cpu_batch_hang.py --robot halfcheetah --batches 824 825 1080

On the 2-core CI machine (jaxlib 0.10.2) 824 HalfCheetah environments ran and 825 and 1080 hung (0 % CPU, both XLA
intra-op threads waiting under LAPACK's ParallelBatchMap; ``gdb -p PID -batch -ex "thread apply all bt"``).
A hung call cannot be cancelled, so the script reports it and exits without waiting (os._exit).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import threading
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="halfcheetah")
    p.add_argument("--batches", nargs="+", type=int, default=[824, 825])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--timeout", type=float, default=60.0, help="seconds a compiled call may take")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import envs

    env = envs.make(args.robot)
    print(f"{args.robot}: backend {jax.default_backend()}, {os.cpu_count()} CPUs, "
          f"cpu_batch_limit {envs.cpu_batch_limit(env)}", flush=True)
    for batch in args.batches:
        def roll(keys, batch=batch):
            states = jax.vmap(env.reset)(keys)
            step = lambda _, s: jax.vmap(env.step)(s, jnp.zeros((batch, env.action_size)))
            return jax.lax.fori_loop(0, args.steps, step, states).obs.sum()

        keys = jax.random.split(jax.random.key(0), batch)
        compiled = jax.jit(roll).lower(keys).compile()
        done = threading.Event()
        worker = threading.Thread(target=lambda: (jax.block_until_ready(compiled(keys)), done.set()), daemon=True)
        t0 = time.perf_counter()
        worker.start()
        if not done.wait(args.timeout):
            print(f"batch {batch}: HUNG (no result after {args.timeout:.0f} s)", flush=True)
            os._exit(1)
        print(f"batch {batch}: ran in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
