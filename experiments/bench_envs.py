"""Env-steps/s of the MJX robots (issue 3 "Speed"), printed as a markdown table.

For each robot and batch size B: random actions, ``steps`` control steps inside one jitted
``lax.scan`` of ``BatchedEnv.step`` (auto-reset included), timed after a warm-up call (compile time
excluded) with ``block_until_ready``; then the same batch stepping a grid of ``--variants`` physics
variants (torso-mass factors, a batched mjx.Model). Also Gymnasium's CPU env (one env) for comparison.

Every row's program is traced first, then all are compiled ``--compile-threads`` at a time (XLA's compile
runs outside Python's lock; tracing does not), then each is timed: on a GPU each program takes ~30 s to
compile, so the default table's 16 programs would otherwise spend ~8 minutes compiling one after the other.

    python experiments/bench_envs.py                       # GPU: batches 1 16 1024 4096 16384
    python experiments/bench_envs.py --quick               # CPU smoke run
    python experiments/bench_envs.py --batches 1 1024 --robots hopper --steps 200
    python experiments/bench_envs.py --solver-iterations 4 8   # training's cap next to the robustness grids'
    python experiments/bench_envs.py --reset-forward --no-variants   # automatic resets with mj_forward, side by side

``--reset-forward`` adds a column: the same rollout with an ``mj_forward`` at every automatic reset, as
``BatchedEnv`` ran until session 51 (:meth:`envs.core.MjxEnv.reset_for_step` skips it where the observation
comes from qpos and qvel alone), each pair timed one after the other in one process.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import os
import time
import warnings

import jax
import numpy as np

import envs


@dataclasses.dataclass
class Program:
    """One row's rollout (``steps`` random-action steps of ``batch`` environments), traced; `compile` compiles it
    and makes its start state (thread-safe: several programs compile at once)."""

    batch: int
    steps: int
    lowered: object  # jax.stages.Lowered of (state, key) -> (state, key)
    reset: object  # key -> state, jitted
    run: object = None  # jax.stages.Compiled
    state: object = None
    compile_s: float = float("nan")

    def compile(self) -> "Program":
        t0 = time.perf_counter()
        self.run = self.lowered.compile()
        self.compile_s = time.perf_counter() - t0
        self.state = self.reset(jax.random.PRNGKey(0))
        return self


class _ForwardedStarts:
    """``env`` whose automatic resets run ``mj_forward`` (``reset_for_step`` is ``reset``): the old path."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset_for_step(self, rng, model=None):
        return self._env.reset(rng, model)


def lower_mjx(env, batch, steps, model=None) -> Program:
    """Trace ``steps`` random-action steps of ``batch`` environments (of the batched ``model`` if given); on the
    CPU backend at most ``envs.cpu_batch_limit(env)`` (envs/cpu_batch.py), else ValueError."""
    envs.check_cpu_batch(env, batch, "bench_envs rollout", "use smaller --batches on the CPU")
    benv = envs.BatchedEnv(env, batch, episode_length=1000, model=model)
    lo, hi = env.action_range

    def run(state, key):
        def body(carry, _):
            state, key = carry
            key, sub = jax.random.split(key)
            actions = jax.random.uniform(sub, (batch, env.action_size), minval=lo, maxval=hi)
            return (benv.step(state, actions), key), None

        (state, key), _ = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key

    key = jax.random.PRNGKey(0)
    return Program(batch, steps, jax.jit(run).lower(jax.eval_shape(benv.reset, key), key), jax.jit(benv.reset))


def time_mjx(program: Program) -> float:
    """Env-steps/s of one call of ``program`` after a warm-up call."""
    state, key = jax.block_until_ready(program.run(program.state, jax.random.PRNGKey(1)))
    t0 = time.perf_counter()
    jax.block_until_ready(program.run(state, key))
    return program.batch * program.steps / (time.perf_counter() - t0)


def bench_mjx(env, batch, steps, model=None):
    """(env-steps/s, compile s) of one batch: `lower_mjx`, compile, `time_mjx`."""
    program = lower_mjx(env, batch, steps, model).compile()
    return time_mjx(program), program.compile_s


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


def torso_mass_grid(env, variants: int):
    """The physics-variant rows' batched model: ``variants`` torso-mass factors from 0.5 to 2 (E22)."""
    grid = np.geomspace(0.5, 2.0, variants)
    return envs.make_batched_model(env, [envs.PhysicsVariant(torso_mass=float(c)) for c in grid])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--robots", nargs="+", default=["hopper", "halfcheetah"])
    parser.add_argument("--batches", nargs="+", type=int, default=None,
                        help="batch sizes (default 1 16 1024 4096 16384; --quick: 16)")
    parser.add_argument("--steps", type=int, default=None, help="control steps per timed call (default 1000; quick 20)")
    parser.add_argument("--variants", type=int, default=None, help="physics variants in the grid runs (64; quick 4)")
    parser.add_argument("--gym-steps", type=int, default=None, help="Gymnasium steps timed (default 5000; quick 500)")
    parser.add_argument("--no-variants", action="store_true", help="skip the physics-variant runs")
    parser.add_argument("--compile-threads", type=int, default=min(16, os.cpu_count() or 1),
                        help="programs compiled at once (default: the CPU count, at most 16)")
    parser.add_argument("--solver-iterations", nargs="+", type=int, default=[envs.DEFAULT_SOLVER_ITERATIONS],
                        help="MuJoCo solver iteration caps, one set of rows each (default: training's)")
    parser.add_argument("--reset-forward", action="store_true",
                        help="also time each batch with mj_forward at every automatic reset (the old path)")
    parser.add_argument("--repeats", type=int, default=5,
                        help="with --reset-forward: timed calls of each of the pair, alternately (medians)")
    parser.add_argument("--quick", action="store_true", help="CPU smoke run: small batches and steps")
    args = parser.parse_args(argv)
    for name, quick, full in (("batches", [16], [1, 16, 1024, 4096, 16384]), ("steps", 20, 1000), ("variants", 4, 64),
                              ("gym_steps", 500, 5000)):  # --quick's sizes where not given
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else full)
    bad = [b for b in args.batches if b < 1] + ([args.variants] if args.variants < 1 else [])
    bad += [c for c in args.solver_iterations if c < 1]
    if bad or args.steps < 1 or args.compile_threads < 1 or args.gym_steps < 1 or args.repeats < 1:
        parser.error("--batches, --steps, --variants, --solver-iterations, --gym-steps, --compile-threads and "
                     "--repeats must be positive integers")
    for name in args.robots:
        try:
            envs.get_spec(name)
        except ValueError as e:
            parser.error(f"--robots: {e}")

    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, "
          f"steps per call {args.steps}\n")
    # (robot, solver cap) -> env; the row label names the cap when more than one is asked for
    robots = {(name, cap): envs.make(name, solver_iterations=cap) for cap in args.solver_iterations
              for name in args.robots}
    label = {key: key[0] if len(args.solver_iterations) == 1 else f"{key[0]}, solver {key[1]}" for key in robots}
    programs = {}  # (robot, batch, True: physics variants / False: plain / "reset forward": the old resets) -> Program
    limits = {key: envs.applicable_batch_limit(env) or float("inf") for key, env in robots.items()}
    t0 = time.perf_counter()
    for key, env in robots.items():
        model = None if args.no_variants else torso_mass_grid(env, args.variants)
        for b in args.batches:
            if b > limits[key]:
                continue  # would deadlock the CPU backend (envs/cpu_batch.py): reported in the table
            programs[key, b, False] = lower_mjx(env, b, args.steps)
            if args.reset_forward:
                programs[key, b, "reset forward"] = lower_mjx(_ForwardedStarts(env), b, args.steps)
            if model is not None and b % args.variants == 0:
                programs[key, b, True] = lower_mjx(env, b, args.steps, model)
    t1 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(args.compile_threads) as pool:
        list(pool.map(Program.compile, programs.values()))
    print(f"{len(programs)} programs traced in {t1 - t0:.1f} s, compiled in {time.perf_counter() - t1:.1f} s "
          f"({args.compile_threads} at a time; compile s below: each program's own, overlapping)\n")

    extra = " with reset forward | ratio |" if args.reset_forward else ""
    print(f"| robot | batch | env-steps/s | with {args.variants} physics variants | compile s |{extra}")
    print("|---|---:|---:|---:|---:|" + ("---:|---:|" if args.reset_forward else ""))
    for key, env in robots.items():
        for b in args.batches:
            if (key, b, False) not in programs:
                print(f"| {label[key]} | {b} | (CPU: above cpu_batch_limit {limits[key]}) | - | - |", flush=True)
                continue
            plain = programs[key, b, False]
            if (key, b, True) in programs:
                var = f"{time_mjx(programs[key, b, True]):,.0f}"
            elif args.no_variants:
                var = "-"
            else:
                var = f"(batch < {args.variants})" if b < args.variants else "(not a multiple)"
            if args.reset_forward:  # the pair alternately, --repeats times each: medians and their ratio
                pairs = [(time_mjx(programs[key, b, "reset forward"]), time_mjx(plain)) for _ in range(args.repeats)]
                old_sps, sps = np.median(pairs, axis=0)
                cells = f" {old_sps:,.0f} | {sps / old_sps:.2f} |"
            else:
                sps, cells = time_mjx(plain), ""
            print(f"| {label[key]} | {b} | {sps:,.0f} | {var} | {plain.compile_s:.1f} |{cells}", flush=True)
        if key[1] == args.solver_iterations[-1]:
            gsps = bench_gymnasium(env.spec.gym_id, args.gym_steps)
            print(f"| {key[0]} (Gymnasium CPU, 1 env) | 1 | {gsps:,.0f} | - | - |", flush=True)


if __name__ == "__main__":
    main()
