"""Time one FS-DDPG update (Hopper sizes, batch 100, T 30) with each neuron kernel, seeds vmapped, printing each
row as soon as it is measured (a short GPU check of jsnn.neuron_kernels before a full experiments/bench.py run):

    python experiments/diagnose/kernel_probe.py [--kernels pallas scan] [--schedules sequential paired] [--seeds 5]
        [--precisions default bfloat16] [--scan 20] [--repeats 3] [--hlo-out DIR] [--no-vmap] [--trace-out DIR]

The op counts of the optimised program are a proxy for kernel launches, which bound an update at these sizes.
"""

from __future__ import annotations

import argparse
import gzip
import itertools
import pathlib
import re
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kernels", nargs="+", default=["pallas", "scan"])
    p.add_argument("--schedules", nargs="+", default=["sequential"], help="TrainConfig.update_schedule values")
    p.add_argument("--precisions", nargs="+", default=["default"],
                   help="matmul precisions (config.MATMUL_PRECISIONS): default (TF32 on a GPU), float32, bfloat16")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--scan", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-vmap", action="store_true",
                   help="one seed without the seed axis (training always vmaps; on an H100 this path took 794 ms"
                        " per update, BENCHMARKS.md session 9)")
    p.add_argument("--trace-out", default=None,
                   help="also profile one more call of each program (jax.profiler) into DIR/<row> and print where its "
                        "time went per thread (GPU streams vs host), as profile_chunk.py does")
    p.add_argument("--top", type=int, default=15, help="with --trace-out: names printed per thread")
    p.add_argument("--quick", action="store_true", help="tiny networks (CPU check of the script)")
    p.add_argument("--hlo-out", default=None, help="also write each program's optimised HLO (gzip) into this folder")
    args = p.parse_args(argv)
    import jax

    from bench import time_jsnn_update, update_config

    print(f"{jax.devices()[0].device_kind}, JAX {jax.__version__}", flush=True)
    print("| neuron kernel | update schedule | matmul precision | seeds | ms per update (all seeds) | compile s "
          "| finite loss | HLO ops in the program: fusions / custom calls / while loops |", flush=True)
    print("|---|---|---|---|---|---|---|---|", flush=True)
    for kernel, schedule, precision in itertools.product(args.kernels, args.schedules, args.precisions):
        cfg = update_config(args.quick, args.seeds).replace(neuron_kernel=kernel, update_schedule=schedule)
        row = f"{kernel}-{schedule}-{precision}-{args.seeds}seeds" + ("-novmap" if args.no_vmap else "")
        trace_dir = str(pathlib.Path(args.trace_out) / row) if args.trace_out else None
        try:
            r = time_jsnn_update(cfg, args.seeds, args.scan, args.repeats, 10_000 if args.quick else 100_000,
                                 precision=precision, with_hlo=True, vmapped=not args.no_vmap, trace_dir=trace_dir)
        except Exception as e:  # report and go on to the next kernel
            print(f"| {kernel} | {schedule} | {precision} | {args.seeds} | failed: {type(e).__name__}: "
                  f"{str(e)[:300]} | | | |", flush=True)
            continue
        counts = " / ".join(str(len(re.findall(pattern, r["hlo"])))
                            for pattern in (r"\sfusion\(", r"\scustom-call\(", r"\swhile\("))
        seeds = f"{args.seeds} (no vmap)" if args.no_vmap else args.seeds
        print(f"| {kernel} | {schedule} | {precision} | {seeds} | {r['ms']:.3f} | {r['compile_s']:.1f} "
              f"| {r['finite']} | {counts} |", flush=True)
        if trace_dir and r["trace_error"]:
            print(f"no trace of {row}: {r['trace_error']}", flush=True)
        elif trace_dir:
            print_trace(trace_dir, f"{row}, one call of {args.scan} updates", args.top)
        if args.hlo_out:
            pathlib.Path(args.hlo_out).mkdir(parents=True, exist_ok=True)
            name = f"update-{row}.hlo.gz"
            with gzip.open(pathlib.Path(args.hlo_out) / name, "wt") as f:
                f.write(r["hlo"])
    return 0


def print_trace(trace_dir: str, what: str, top: int) -> None:
    """Print profile_chunk.summarise of the newest trace under `trace_dir` (rows of ms per thread and name)."""
    from profile_chunk import newest_trace, summarise

    found = newest_trace(trace_dir)
    if found is None:
        print(f"no *.trace.json.gz under {trace_dir}", flush=True)
        return
    print(f"trace of {what}: {found[0]}", flush=True)
    print("\n".join(summarise(found[1], top)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
