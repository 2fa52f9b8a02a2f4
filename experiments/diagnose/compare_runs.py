"""Runs that differ in one setting, side by side: evaluation return per step (mean +- std over seeds) as one
markdown table, and per run the mean over its evaluations (the area under its learning curve per step, less
noisy than any single evaluation) and each seed's best evaluation.

    python experiments/diagnose/compare_runs.py RUN [RUN ...] [--every 50000] [--names NAME ...]

A RUN may pool several runs' seeds as one column, comma-joined (`a/seed_0,a/seed_1`: single-seed runs trained
one at a time, `--set seed=k`); with two columns of equal seed count, seed k of one is paired with seed k of the
other (the same initial parameters when both were trained with the same `seed`) and the per-seed differences of
their curves' means are printed below the table.

E.g. whether the 40-environment layout (train.py --layout gpu) learns HalfCheetah DDPG as the study's one
environment per seed does (RESULTS.md; ~2 h per run on a 2-core CPU, where 5 seeds x 150k steps is 750k seed-steps
at ~100 per second and core; a few minutes on a GPU):

    python experiments/train.py --env halfcheetah --algo ddpg --seeds 5 --steps 150000 --set buffer_size=150000 \\
        --set eval_group=5 --out runs/diag-hc-layout/envs1
    python experiments/train.py --env halfcheetah --algo ddpg --layout gpu --seeds 5 --steps 150000 \\
        --set buffer_size=150000 --set eval_group=5 --out runs/diag-hc-layout/envs40
    python experiments/diagnose/compare_runs.py runs/diag-hc-layout/envs1 runs/diag-hc-layout/envs40
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import statistics
import sys


def eval_curve(run: pathlib.Path) -> dict[int, list[float]]:
    """{evaluation step: [eval_return_mean of each seed, by seed]} from a run's metrics.csv."""
    file = run / "metrics.csv"
    if not file.is_file():
        raise ValueError(f"{run} has no metrics.csv (not a training run directory?)")
    by_step: dict[int, dict[int, float]] = {}
    for r in csv.DictReader(file.open()):
        if r.get("eval_return_mean", "") != "":
            by_step.setdefault(int(r["step"]), {})[int(r["seed"])] = float(r["eval_return_mean"])
    if not by_step:
        raise ValueError(f"{file} has no evaluation rows")
    return {step: [seeds[k] for k in sorted(seeds)] for step, seeds in sorted(by_step.items())}


def pooled_curve(runs: list[pathlib.Path]) -> dict[int, list[float]]:
    """The seeds of several runs as one curve (in the order given), at the evaluation steps all of them have."""
    curves = [eval_curve(r) for r in runs]
    shared = sorted(set.intersection(*(set(c) for c in curves)))
    if not shared:
        raise ValueError(f"the pooled runs {', '.join(map(str, runs))} share no evaluation step")
    return {step: [v for c in curves for v in c[step]] for step in shared}


def _mean_std(values: list[float]) -> str:
    std = statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.0f} +- {std:.0f}"


def compare_table(curves: dict[str, dict[int, list[float]]], every: int | None = None) -> str:
    """The markdown comparison of `curves` ({name: eval_curve(run)}): one row per evaluation step that every
    run has (those at multiples of `every` when given, always the last), then the per-run summaries."""
    names = list(curves)
    shared = sorted(set.intersection(*(set(c) for c in curves.values())))
    if not shared:
        raise ValueError("the runs share no evaluation step")
    steps = [s for s in shared if every is None or s % every == 0 or s == shared[-1]]
    lines = ["| step | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    lines += [f"| {s} | " + " | ".join(_mean_std(curves[n][s]) for n in names) + " |" for s in steps]
    # per seed: the mean over the shared evaluations (the curve's area per step), then over seeds
    area = {n: [statistics.fmean(v) for v in zip(*(curves[n][s] for s in shared))] for n in names}
    best = {n: [max(v) for v in zip(*(curves[n][s] for s in shared))] for n in names}
    lines.append(f"| mean over the {len(shared)} shared evaluations (per seed, then mean +- std over seeds) | "
                 + " | ".join(_mean_std(area[n]) for n in names) + " |")
    lines.append("| best evaluation per seed (mean +- std over seeds) | "
                 + " | ".join(_mean_std(best[n]) for n in names) + " |")
    lines.append("| seeds | " + " | ".join(str(len(curves[n][shared[0]])) for n in names) + " |")
    if len(names) == 2 and len(area[names[0]]) == len(area[names[1]]) > 1:
        diff = [a - b for a, b in zip(area[names[0]], area[names[1]])]
        lines += ["", f"paired by seed, {names[0]} - {names[1]} of the means over the shared evaluations: "
                  + ", ".join(f"{d:+.0f}" for d in diff) + f" ({_mean_std(diff)}; {sum(d > 0 for d in diff)} of "
                  f"{len(diff)} seeds above)"]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories; comma-join several to pool their seeds")
    p.add_argument("--every", type=int, default=None, help="only evaluation steps at multiples of this (and the last)")
    p.add_argument("--names", nargs="+", default=None, help="column names (default: the run directories' names)")
    args = p.parse_args(argv)
    runs = [[pathlib.Path(r) for r in arg.split(",")] for arg in args.runs]
    names = args.names or [",".join(r.name for r in pooled) for pooled in runs]
    if len(names) != len(args.runs):
        print(f"error: {len(names)} names for {len(args.runs)} runs", file=sys.stderr)
        return 2
    try:
        print(compare_table({n: pooled_curve(r) for n, r in zip(names, runs)}, args.every))
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
