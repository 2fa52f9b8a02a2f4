"""Training throughput of DDPG and FS-DDPG (issue 4 "Speed"): env-steps/s and time per update, all seeds vmapped.

For each (algo, envs_per_seed): build the study's config for the robot, compile one training chunk, then time
`--chunks` chunks of `--chunk-steps` environment steps per seed after learning starts (compile excluded;
block_until_ready). Prints a markdown table with the projected wall-clock of 1M steps per seed.

    python experiments/bench_train.py                         # GPU: hopper, 5 seeds, envs_per_seed 40
    python experiments/bench_train.py --quick                 # CPU smoke run (tiny networks)
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--algos", nargs="+", default=["ddpg", "fsddpg"])
    p.add_argument("--envs-per-seed", nargs="+", type=int, default=[40])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--chunk-steps", type=int, default=4000, help="env steps per seed in one timed chunk")
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--set", action="append", default=[], help="config override key=value")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)

    import jax
    import numpy as np

    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.run import make_env
    from jsnn.train import make_train

    extra = list(args.set)
    if args.quick:
        extra += ["actor_hidden=[32,32]", "critic_hidden=[32,32]", "critic_state_hidden=32", "t_sim=8", "scan_unroll=1"]
        args.chunk_steps, args.chunks, args.seeds = 400, 1, 2
    dev = jax.devices()[0]
    print(f"## training throughput: {args.env}, {args.seeds} seeds vmapped; JAX {jax.__version__}, "
          f"{jax.default_backend()} `{dev.device_kind}`")
    print("| algo | envs/seed | updates/vector step | batch | env-steps/s per seed | env-steps/s all seeds |"
          " ms per update (all seeds) | compile s | projected 1M steps/seed (min) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for algo in args.algos:
        for n in args.envs_per_seed:
            overrides = [f"seeds={args.seeds}", f"envs_per_seed={n}", f"learning_starts={n}",
                         f"eval_every={args.chunk_steps}", f"total_steps={args.chunk_steps * (args.chunks + 1)}"] + extra
            cfg = config_lib.load(algo, args.env, overrides=overrides)
            env, benv = make_env(cfg)
            d = env.observation_size
            bounds = (np.full(d, -1.0, np.float32), np.full(d, 1.0, np.float32)) if algo == "fsddpg" else None
            trainer = make_train(cfg, benv, make_agent(cfg, env.action_size, bounds))
            state = trainer.init_seeds(jax.random.split(jax.random.PRNGKey(0), cfg.seeds))
            vector_steps = cfg.eval_every // n
            t0 = time.perf_counter()
            state, _ = trainer.chunk_seeds(state, vector_steps)  # compile + first chunk (learning from step n)
            jax.block_until_ready(state)
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(args.chunks):
                state, metrics = trainer.chunk_seeds(state, vector_steps)
            jax.block_until_ready(state)
            dt = (time.perf_counter() - t0) / args.chunks
            sps = cfg.eval_every / dt
            updates = vector_steps * cfg.updates_per_step
            print(f"| {algo} | {n} | {cfg.updates_per_step} | {cfg.batch_size} | {sps:,.0f} | {sps * cfg.seeds:,.0f} | "
                  f"{1e3 * dt / updates:.3f} | {compile_s:.1f} | {1e6 / sps / 60:.1f} |", flush=True)


if __name__ == "__main__":
    main()
