"""Training throughput of DDPG and FS-DDPG (issue 4 "Speed"): env-steps/s and time per update, all seeds vmapped.

For each (algo, envs_per_seed): build the study's config for the robot, compile one training chunk, then time
`--chunks` chunks of `--chunk-steps` environment steps per seed after learning starts (compile excluded;
block_until_ready). Prints a markdown table with the projected wall-clock of 1M steps per seed.

    python experiments/bench_train.py                         # GPU: hopper, 5 seeds, envs_per_seed 8 and 40
    python experiments/bench_train.py --quick                 # CPU smoke run (tiny networks)
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))


def measure_training(algo: str, env_name: str, seeds: int, envs_per_seed: int, chunk_steps: int, chunks: int,
                     overrides: list[str] | None = None, neuron_kernel: str | None = None) -> dict:
    """Compile one training chunk of `chunk_steps` env steps per seed (learning from the first vector step),
    then time `chunks` more. Returns env-steps/s per seed (`sps`) and all seeds (`sps_all`), ms per update
    (all seeds together), compile s (compile + first chunk) and the config used. `neuron_kernel` None: train.py's
    default for this machine (`jsnn.neurons.host_kernel`); `xla_options` too is train.py's unless `overrides` set
    it (`jsnn.train.host_xla_options`; `xla_options=""` for XLA's defaults)."""
    import jax
    import numpy as np

    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.neurons import host_kernel
    from jsnn.run import make_env
    from jsnn.train import host_xla_options, make_train

    n = envs_per_seed
    preset_env = env_name if config_lib.preset_path(algo, env_name).is_file() else "hopper"
    cfg_overrides = [f"env={env_name}", f"seeds={seeds}", f"envs_per_seed={n}", f"learning_starts={n}",
                     f"eval_every={chunk_steps}", f"total_steps={chunk_steps * (chunks + 1)}",
                     f"neuron_kernel={neuron_kernel or host_kernel()}"]
    cfg_overrides += [f"xla_options={host_xla_options(algo)}"] if host_xla_options(algo) else []
    cfg_overrides += list(overrides or [])
    cfg = config_lib.load(algo, preset_env, overrides=cfg_overrides)
    env, benv = make_env(cfg)
    d = env.observation_size
    bounds = (np.full(d, -1.0, np.float32), np.full(d, 1.0, np.float32)) if algo == "fsddpg" else None
    trainer = make_train(cfg, benv, make_agent(cfg, env.action_size, bounds))
    label = f"{algo} {n} envs/seed" + (f", {cfg.neuron_kernel} kernel" if algo == "fsddpg" else "")
    t_start = time.perf_counter()

    def progress(what: str):  # to stderr as it happens, so a command stopped by a time limit still says how far
        print(f"[bench_train] {label}: {what} at {time.perf_counter() - t_start:.1f} s", file=sys.stderr, flush=True)

    state = trainer.init_seeds(jax.random.split(jax.random.PRNGKey(0), cfg.seeds))
    jax.block_until_ready(state)
    progress("initialised")
    vector_steps = cfg.eval_every // n
    t0 = time.perf_counter()
    state, _ = trainer.chunk_seeds(state, vector_steps)  # compile + first chunk (learning from step n)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    progress("compiled and ran the first chunk")
    t0 = time.perf_counter()
    for i in range(chunks):
        state, metrics = trainer.chunk_seeds(state, vector_steps)
        jax.block_until_ready(state)
        progress(f"timed chunk {i + 1} of {chunks}")
    dt = (time.perf_counter() - t0) / chunks
    sps = cfg.eval_every / dt
    updates = vector_steps * cfg.updates_per_step
    return {"algo": algo, "env": env_name, "neuron_kernel": cfg.neuron_kernel, "xla_options": cfg.xla_options,
            "seeds": cfg.seeds, "envs_per_seed": n, "sps": sps, "sps_all": sps * cfg.seeds,
            "ms_per_update": 1e3 * dt / updates, "compile_s": compile_s,
            "updates_per_step": cfg.updates_per_step, "batch_size": cfg.batch_size, "config": cfg}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--algos", nargs="+", default=["ddpg", "fsddpg"])
    p.add_argument("--envs-per-seed", nargs="+", type=int, default=[8, 40],
                   help="layouts to time (default: train.py's GPU default 8, and 40)")
    p.add_argument("--neuron-kernels", nargs="+",
                   choices=("scan", "pallas", "pallas_prefetch", "pallas_lean"), default=None,
                   help="FS-DDPG's neuron kernels to time side by side (default: train.py's, Pallas on a GPU)")
    p.add_argument("--seeds", type=int, default=None, help="seeds vmapped (default 5; --quick: 2)")
    p.add_argument("--chunk-steps", type=int, default=None,
                   help="env steps per seed in one timed chunk (default 4000; --quick: 400)")
    p.add_argument("--chunks", type=int, default=None, help="timed chunks (default 2; --quick: 1)")
    p.add_argument("--set", action="append", default=[], help="config override key=value")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None, metavar="PATH",
                   help="also append each row to PATH as one JSON object per line (for scripts that pick a layout)")
    args = p.parse_args(argv)
    quick_or = lambda value, quick, full: value if value is not None else (quick if args.quick else full)
    args.chunk_steps, args.chunks = quick_or(args.chunk_steps, 400, 4000), quick_or(args.chunks, 1, 2)
    if args.chunks < 1 or args.chunk_steps < 1:
        p.error("--chunks and --chunk-steps must be >= 1")

    import jax

    extra = list(args.set)
    if args.quick:
        extra += ["actor_hidden=[32,32]", "critic_hidden=[32,32]", "critic_state_hidden=32", "t_sim=8", "scan_unroll=1"]
    if args.seeds is None:
        args.seeds = 2 if args.quick else 5
    dev = jax.devices()[0]
    print(f"## training throughput: {args.env}, {args.seeds} seeds vmapped; JAX {jax.__version__}, "
          f"{jax.default_backend()} `{dev.device_kind}`")
    print("| algo | neuron kernel | envs/seed | updates/vector step | batch | env-steps/s per seed |"
          " env-steps/s all seeds | ms per update (all seeds) | compile s | projected 1M steps/seed (min) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for algo in args.algos:
        kernels = (args.neuron_kernels or [None]) if algo == "fsddpg" else [None]  # DDPG has no neurons
        for n, kernel in ((n, k) for n in args.envs_per_seed for k in kernels):
            r = measure_training(algo, args.env, args.seeds, n, args.chunk_steps, args.chunks, extra, kernel)
            shown = r["neuron_kernel"] if algo == "fsddpg" else "-"
            print(f"| {algo} | {shown} | {n} | {r['updates_per_step']} | {r['batch_size']} | {r['sps']:,.0f} | "
                  f"{r['sps_all']:,.0f} | {r['ms_per_update']:.3f} | {r['compile_s']:.1f} | "
                  f"{1e6 / r['sps'] / 60:.1f} |", flush=True)
            if args.json:
                row = {k: v for k, v in r.items() if k != "config"} | {"device": dev.device_kind,
                                                                       "xla_flags": os.environ.get("XLA_FLAGS", "")}
                with open(args.json, "a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    from jsnn.config import ConfigError

    try:
        main()
    except (ConfigError, ValueError) as e:  # a bad --env / --set / count: the message names it
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
