"""Lower and compile one training chunk at full size, without running it: StableHLO size, compile time, and
the compiled program's memory (XLA's `memory_analysis`: temporaries beside the donated state, and how many
`copy` instructions move a replay-sized array, which would mean the replay is copied every chunk).

    python experiments/diagnose/compile_chunk.py [--algo fsddpg] [--env hopper] [--unroll 0] [--vector-steps 250]
        [--seeds N] [--envs-per-seed 40] [--buffer-size N]

Uses the preset config with `envs_per_seed=40` and `scan_unroll` from --unroll (0 = full); seeds and replay
rows default to the preset's. FS-DDPG gets placeholder bounds [-1, 1] (they do not change the program).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="fsddpg")
    p.add_argument("--env", default="hopper")
    p.add_argument("--unroll", type=int, default=0)
    p.add_argument("--vector-steps", type=int, default=250)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--envs-per-seed", type=int, default=40)
    p.add_argument("--buffer-size", type=int, default=None)
    args = p.parse_args(argv)
    import jax
    import numpy as np

    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.run import make_env
    from jsnn.train import make_train

    overrides = [f"scan_unroll={args.unroll}", f"envs_per_seed={args.envs_per_seed}"]
    overrides += [f"seeds={args.seeds}"] * (args.seeds is not None)
    overrides += [f"buffer_size={args.buffer_size}"] * (args.buffer_size is not None)
    cfg = config_lib.load(args.algo, args.env, overrides=overrides, preset=True)
    env, batched = make_env(cfg)
    n = env.observation_size
    bounds = (np.full(n, -1.0, np.float32), np.full(n, 1.0, np.float32)) if cfg.algo == "fsddpg" else None
    trainer = make_train(cfg, batched, make_agent(cfg, env.action_size, bounds))
    state = jax.eval_shape(trainer.init_seeds, jax.random.split(jax.random.PRNGKey(0), cfg.seeds))
    t = time.time()
    lowered = trainer.chunk_seeds.lower(state, args.vector_steps)
    t_lower = time.time() - t
    t = time.time()
    compiled = lowered.compile()
    print(f"{cfg.algo} {cfg.env} scan_unroll={args.unroll} on {jax.devices()[0].device_kind}: lowered in "
          f"{t_lower:.1f} s ({len(lowered.as_text()) / 1e6:.1f} MB StableHLO), compiled in {time.time() - t:.1f} s")
    mem = compiled.memory_analysis()
    rows = f"[{cfg.seeds},{state.replay.data.obs.shape[1]},"  # the replay's leading dims in HLO shapes
    copies = sum(1 for line in compiled.as_text().splitlines() if " copy(" in line and rows in line)
    print(f"memory: arguments {mem.argument_size_in_bytes / 1e6:.1f} MB (aliased {mem.alias_size_in_bytes / 1e6:.1f}), "
          f"temporaries {mem.temp_size_in_bytes / 1e6:.1f} MB; replay-sized copies {copies}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
