"""Benchmark of the spiking actor/critic and their MLP twins (issue 2, "Speed").

Prints, in one run, markdown tables of
  1. forward and forward+backward time (ms) of the spiking actor, the spiking critic, the MLP actor and the
     MLP critic at batch 100, at batch 100 vmapped over 5 seeds' parameters (each seed with its own batch,
     as a multi-seed learner runs them), and at batch 4096, with the library's default `unroll`;
  2. the spiking actor's (and critic's) gradient with `lax.scan` unroll = 1, 5, 10 and fully unrolled, with the
     largest gradient difference from unroll = 1 (the fast setting must stay exact), to justify the default.

T = 30 steps, Hopper sizes (obs 11 -> 22 input channels, 3 actions). Every function is jitted and compiled
ahead of time (compile time reported separately); timings exclude warm-up, use block_until_ready and are the
median over repeats of a batch of back-to-back calls. Forward+backward is the gradient w.r.t. all parameters
of a scalar loss (actor: sum of actions; critic: mean of Q^2). GFLOP are XLA's cost analysis of the compiled
forward+backward, where the backend reports it.

Usage: python experiments/bench_snn.py [--quick] [--repeats 20]
  --quick: fewer repeats, batch 100 and 100 x 5 seeds only, unroll table for the actor only (for CPU checks).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jsnn import MLPActor, MLPCritic, SpikingActor, SpikingCritic
from jsnn.networks import SpikingNetworkConfig

T, OBS, ACT = 30, 11, 3
DEFAULT_UNROLL = SpikingNetworkConfig().unroll


def _block(x):
    return jax.block_until_ready(x)


def _flops(compiled) -> float | None:
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports costs
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost or "flops" not in cost:
        return None
    return float(cost["flops"])


def timed(fn, args, repeats: int, warmup: int = 2, target_s: float = 0.02):
    """(median ms per call, compile s, GFLOP or None) of jit(fn)(*args)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    for _ in range(warmup):
        _block(compiled(*args))
    t0 = time.perf_counter()
    _block(compiled(*args))
    one = max(time.perf_counter() - t0, 1e-6)
    inner = int(min(200, max(1, np.ceil(target_s / one))))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            out = compiled(*args)
        _block(out)
        samples.append((time.perf_counter() - t0) / inner)
    flops = _flops(compiled)
    return 1e3 * statistics.median(samples), compile_s, (None if flops is None else flops / 1e9)


def _stack_init(init, n_seeds, *example):
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    return jax.jit(jax.vmap(lambda k: init(k, *example)))(keys)


def make_cases(batch: int, seeds: int, unroll=DEFAULT_UNROLL):
    """{name: (forward fn, fwd+bwd fn, args)} for one (batch, seeds) setting; seeds > 1 -> vmapped."""
    key = jax.random.PRNGKey(1)
    k1, k2, k3 = jax.random.split(key, 3)
    lead = (seeds,) if seeds > 1 else ()
    spikes = jax.random.bernoulli(k1, 0.3, lead + (T, batch, 2 * OBS)).astype(jnp.float32)
    obs = jax.random.normal(k2, lead + (batch, OBS))
    actions = jnp.tanh(jax.random.normal(k3, lead + (batch, ACT)))

    actor, critic = SpikingActor(ACT, unroll=unroll), SpikingCritic(unroll=unroll)
    mlp_actor, mlp_critic = MLPActor(ACT), MLPCritic()
    one_s, one_c = jnp.zeros((1, 1, 2 * OBS)), jnp.zeros((1, 1, ACT))
    one_o, one_a = jnp.zeros((1, OBS)), jnp.zeros((1, ACT))
    if seeds > 1:
        pa, pc = _stack_init(actor.init, seeds, one_s), _stack_init(critic.init, seeds, one_s, one_c)
        ma, mc = _stack_init(mlp_actor.init, seeds, one_o), _stack_init(mlp_critic.init, seeds, one_o, one_a)
    else:
        pa, pc = jax.jit(actor.init)(key, one_s), jax.jit(critic.init)(key, one_s, one_c)
        ma, mc = jax.jit(mlp_actor.init)(key, one_o), jax.jit(mlp_critic.init)(key, one_o, one_a)
    content = (jax.vmap(actor.apply) if seeds > 1 else actor.apply)(pa, spikes)[1]

    def loss_actor(p, x):
        return jnp.sum(actor.apply(p, x)[0])

    def loss_critic(p, x, c):
        return jnp.mean(critic.apply(p, x, c) ** 2)

    def loss_mlp_actor(p, o):
        return jnp.sum(mlp_actor.apply(p, o))

    def loss_mlp_critic(p, o, a):
        return jnp.mean(mlp_critic.apply(p, o, a) ** 2)

    def v(f):
        return jax.vmap(f) if seeds > 1 else f

    return {
        "spiking actor": (v(actor.apply), v(jax.grad(loss_actor)), (pa, spikes)),
        "spiking critic": (v(critic.apply), v(jax.grad(loss_critic)), (pc, spikes, content)),
        "MLP actor": (v(mlp_actor.apply), v(jax.grad(loss_mlp_actor)), (ma, obs)),
        "MLP critic": (v(mlp_critic.apply), v(jax.grad(loss_mlp_critic)), (mc, obs, actions)),
    }


def _fmt(x, spec=".3f"):
    return "-" if x is None else format(x, spec)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args(argv)
    repeats = args.repeats or (5 if args.quick else 30)
    settings = [(100, 1), (100, 5)] + ([] if args.quick else [(4096, 1)])
    unrolls = [1, 5, 10, True]

    dev = jax.devices()[0]
    header = (f"JAX {jax.__version__}, backend `{jax.default_backend()}`, device `{dev.device_kind}` "
              f"({jax.device_count()} device(s)); T = {T}, obs {OBS} (-> {2 * OBS} input channels), act {ACT}; "
              f"median of {repeats} repeats")
    print(f"## Spiking networks vs MLP twins: {header}\n")
    print(f"Spiking networks use the library default unroll = {DEFAULT_UNROLL}.\n")
    print("| network | batch | seeds (vmap) | forward ms | fwd+bwd ms | compile s (fwd / fwd+bwd) | GFLOP fwd+bwd |")
    print("|---|---|---|---|---|---|---|")
    for batch, seeds in settings:
        for name, (fwd, bwd, fargs) in make_cases(batch, seeds).items():
            t_f, c_f, _ = timed(fwd, fargs, repeats)
            t_b, c_b, gflop = timed(bwd, fargs, repeats)
            print(f"| {name} | {batch} | {seeds} | {t_f:.3f} | {t_b:.3f} | {c_f:.1f} / {c_b:.1f} | {_fmt(gflop)} |",
                  flush=True)

    print(f"\n## `lax.scan` unroll, gradient at batch 100: {header}\n")
    print("| network | unroll | fwd+bwd ms | compile s | max abs grad diff vs unroll=1 (relative to max abs grad) |")
    print("|---|---|---|---|---|")
    nets = ["spiking actor"] + ([] if args.quick else ["spiking critic"])
    for name in nets:
        ref = None
        for unroll in unrolls:
            _, bwd, fargs = make_cases(100, 1, unroll=unroll)[name]
            t_b, c_b, _ = timed(bwd, fargs, repeats)
            grads = jax.jit(bwd)(*fargs)
            if ref is None:
                ref = grads
            leaves = list(zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(ref)))
            diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in leaves)
            scale = max(float(jnp.max(jnp.abs(b))) for _, b in leaves)
            label = "full (True)" if unroll is True else str(unroll)
            print(f"| {name} | {label} | {t_b:.3f} | {c_b:.1f} | {diff:.1e} ({diff / scale:.1e}) |", flush=True)


if __name__ == "__main__":
    main()
