"""Time one FS-DDPG update (Hopper sizes, batch 100, T 30) with each neuron kernel, seeds vmapped, printing each
row as soon as it is measured (a short GPU check of jsnn.neuron_kernels before a full experiments/bench.py run):

    python experiments/diagnose/kernel_probe.py [--kernels pallas scan] [--seeds 5] [--scan 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kernels", nargs="+", default=["pallas", "scan"])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--scan", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="tiny networks (CPU check of the script)")
    args = p.parse_args(argv)
    import jax

    from bench import time_jsnn_update, update_config

    print(f"{jax.devices()[0].device_kind}, JAX {jax.__version__}", flush=True)
    print("| neuron kernel | seeds | ms per update (all seeds) | compile s | finite loss |", flush=True)
    print("|---|---|---|---|---|", flush=True)
    for kernel in args.kernels:
        cfg = update_config(args.quick, args.seeds).replace(neuron_kernel=kernel)
        try:
            r = time_jsnn_update(cfg, args.seeds, args.scan, args.repeats, 10_000 if args.quick else 100_000)
            print(f"| {kernel} | {args.seeds} | {r['ms']:.3f} | {r['compile_s']:.1f} | {r['finite']} |", flush=True)
        except Exception as e:  # report and go on to the next kernel
            print(f"| {kernel} | {args.seeds} | failed: {type(e).__name__}: {str(e)[:300]} | | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
