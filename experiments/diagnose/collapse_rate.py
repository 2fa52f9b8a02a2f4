"""How many seeds of DDPG runs collapsed into a pinned actor (a = +-1 on every component, RESULTS.md issue 5):
per seed, the logged `actor/saturation` (fraction of action components with |a| > 0.99) and the evaluation
return at one step, from each run's metrics.csv.

    python experiments/train.py --env hopper --algo ddpg --seeds 20 --steps 10000 --set envs_per_seed=40 \\
        --set eval_episodes=2 --set final_eval_episodes=2 --set eval_group=1 --set buffer_size=10000 --out RUN
    python experiments/diagnose/collapse_rate.py RUN [RUN ...] [--step 10000] [--pinned 0.99]

A seed counts as pinned when its saturation is at least --pinned. The study's own stack on the same question:
`experiments/diagnose/sb3_saturation.py --steps 10000 --seeds 0 ... 19`.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import sys


def collapse_rows(run: pathlib.Path, step: int | None) -> tuple[int, list[dict]]:
    """(the step used, the metrics rows of every seed at it); the run's last step when `step` is None."""
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    if not rows:
        raise ValueError(f"{run}/metrics.csv has no rows")
    steps = sorted({int(r["step"]) for r in rows})
    at = steps[-1] if step is None else step
    if at not in steps:
        raise ValueError(f"{run} has no evaluation at step {at} (it has {steps[0]}..{steps[-1]})")
    return at, sorted((r for r in rows if int(r["step"]) == at), key=lambda r: int(r["seed"]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=pathlib.Path)
    p.add_argument("--step", type=int, help="evaluation step (default: each run's last)")
    p.add_argument("--pinned", type=float, default=0.99, help="saturation from which a seed counts as pinned")
    args = p.parse_args(argv)
    for run in args.runs:
        try:
            at, rows = collapse_rows(run, args.step)
        except (OSError, ValueError, KeyError) as e:
            print(f"error: {run}: {e}", file=sys.stderr)
            return 2
        pinned = [int(r["seed"]) for r in rows if float(r["actor/saturation"]) >= args.pinned]
        print(f"{run} at step {at}: {len(pinned)} of {len(rows)} seeds pinned (saturation >= {args.pinned}):"
              f" {pinned}")
        print("  saturation: " + " ".join(f"{float(r['actor/saturation']):.2f}" for r in rows))
        print("  eval return: " + " ".join(f"{float(r['eval_return_mean']):.0f}" for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
