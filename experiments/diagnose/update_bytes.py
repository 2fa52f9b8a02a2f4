"""XLA's cost analysis of one FS-DDPG update (Hopper sizes, batch 100, T 30): FLOPs and bytes accessed, and the
time those bytes take at a given memory bandwidth (is the update bandwidth-bound?).

    python experiments/diagnose/update_bytes.py [--seeds 1 5] [--kernel pallas] [--bandwidth-tbs 3.35]

The program is compiled, not run (seconds on a GPU). The count is exact for programs without loops: on a GPU
with the default full unroll or the pallas kernel (one custom call per layer and direction, counted by its
operands and outputs). A lax.scan's body is counted once, not per iteration, so on a CPU (pallas runs
interpreted there, and the full unroll compiles slowly) use `--kernel scan --unroll 1` for a lower bound.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


def update_cost(cfg, seeds: int) -> dict[str, float]:
    """{"flops", "bytes"} of one `Trainer.update` for `seeds` seeds (vmapped), as XLA's compiled cost analysis."""
    import jax

    from bench import seeds_state

    trainer, state = seeds_state(cfg, seeds, 1000)  # a seed axis, 1 included, as training runs the update
    fn = jax.vmap(trainer.update)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    cost = jax.jit(fn).lower(state, keys).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return {"flops": float(cost["flops"]), "bytes": float(cost["bytes accessed"])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 5])
    p.add_argument("--kernel", default=None, help="neuron kernel (default: the host's, jsnn.neurons.host_kernel)")
    p.add_argument("--unroll", type=int, default=0, help="scan_unroll (0: full unroll, the library default)")
    p.add_argument("--bandwidth-tbs", type=float, default=3.35, help="memory bandwidth, TB/s (H100 SXM: 3.35)")
    p.add_argument("--quick", action="store_true", help="tiny networks (CPU check of the script)")
    args = p.parse_args(argv)
    import jax

    from bench import update_config
    from jsnn.neurons import host_kernel

    kernel = args.kernel or host_kernel()
    print(f"{jax.devices()[0].device_kind}, JAX {jax.__version__}; neuron kernel {kernel}, scan_unroll {args.unroll}")
    print(f"| seeds | GFLOP per update | GB accessed per update | ms at {args.bandwidth_tbs} TB/s |\n|---|---|---|---|")
    for seeds in args.seeds:
        cfg = update_config(args.quick, seeds).replace(neuron_kernel=kernel, scan_unroll=args.unroll)
        c = update_cost(cfg, seeds)
        print(f"| {seeds} | {c['flops'] / 1e9:.2f} | {c['bytes'] / 1e9:.3f} | "
              f"{c['bytes'] / (args.bandwidth_tbs * 1e12) * 1e3:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
