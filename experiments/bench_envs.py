"""Env-steps/s of the MJX robots (issue 3 "Speed"), printed as a markdown table.

For each robot and batch size B: random actions, ``steps`` control steps inside one jitted
``lax.scan`` of ``BatchedEnv.step`` (auto-reset included), timed after a warm-up call (compile time
excluded) with ``block_until_ready``; then the same batch stepping a grid of ``--variants`` physics
variants (torso-mass factors, a batched mjx.Model). Also Gymnasium's CPU env (one env) for comparison.

    python experiments/bench_envs.py                       # GPU: batches 1 16 1024 4096 16384
    python experiments/bench_envs.py --quick               # CPU smoke run
    python experiments/bench_envs.py --batches 1 1024 --robots hopper --steps 200
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax
import numpy as np

import envs


def bench_mjx(env, batch, steps, model=None):
    benv = envs.BatchedEnv(env, batch, episode_length=1000, model=model)
    lo, hi = env.action_range

    @jax.jit
    def run(state, key):
        def body(carry, _):
            state, key = carry
            key, sub = jax.random.split(key)
            actions = jax.random.uniform(sub, (batch, env.action_size), minval=lo, maxval=hi)
            return (benv.step(state, actions), key), None

        (state, key), _ = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key

    state = jax.jit(benv.reset)(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    state, key = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))  # compile + warm-up
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(run(state, key))
    elapsed = time.perf_counter() - t0
    return batch * steps / elapsed, compile_s


def bench_gymnasium(gym_id, steps):
    import gymnasium as gym

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(gym_id)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        acts = rng.uniform(-1, 1, (steps,) + env.action_space.shape)
        t0 = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        elapsed = time.perf_counter() - t0
    return steps / elapsed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--robots", nargs="+", default=["hopper", "halfcheetah"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 16, 1024, 4096, 16384])
    parser.add_argument("--steps", type=int, default=1000, help="control steps per timed call")
    parser.add_argument("--variants", type=int, default=64, help="physics variants in the grid runs")
    parser.add_argument("--gym-steps", type=int, default=5000)
    parser.add_argument("--no-variants", action="store_true", help="skip the physics-variant runs")
    parser.add_argument("--quick", action="store_true", help="CPU smoke run: small batches and steps")
    args = parser.parse_args(argv)
    if args.quick:
        args.batches, args.steps, args.variants, args.gym_steps = [16], 20, 4, 500

    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, "
          f"steps per call {args.steps}\n")
    print("| robot | batch | env-steps/s | with %d physics variants | compile s |" % args.variants)
    print("|---|---:|---:|---:|---:|")
    for name in args.robots:
        env = envs.make(name)
        for b in args.batches:
            sps, comp = bench_mjx(env, b, args.steps)
            var = "-"
            if not args.no_variants and b % args.variants == 0:
                grid = np.geomspace(0.5, 2.0, args.variants)
                model = envs.make_batched_model(env, [envs.PhysicsVariant(torso_mass=float(c))
                                                      for c in grid])
                vsps, _ = bench_mjx(env, b, args.steps, model=model)
                var = f"{vsps:,.0f}"
            elif not args.no_variants:
                var = f"(batch < {args.variants})" if b < args.variants else "(not a multiple)"
            print(f"| {name} | {b} | {sps:,.0f} | {var} | {comp:.1f} |", flush=True)
        gsps = bench_gymnasium(env.spec.gym_id, args.gym_steps)
        print(f"| {name} (Gymnasium CPU, 1 env) | 1 | {gsps:,.0f} | - | - |", flush=True)


if __name__ == "__main__":
    main()
