"""Choices for `graphs_then_train.sh` from `bench_train.py --json` rows (one JSON object per line):

    python experiments/diagnose/ab_choice.py flags AB.jsonl [--max-ms 5]    # XLA_FLAGS of the fastest 5-seed row
    python experiments/diagnose/ab_choice.py layout AB.jsonl --minutes M    # 5, 1 or partial (below)
    python experiments/diagnose/ab_choice.py seeds AB.jsonl                 # the most seeds of any row (0: none)

`flags` prints the XLA_FLAGS of the row with the fewest ms per update among the rows of the most seeds, or
"unusable" when even that one takes `--max-ms` or more (FS-DDPG would train nothing worth the card's time).
`layout` projects 1M steps per seed from the rows' env-steps/s per seed (plus `--eval-overhead` for evaluations
and compilation) and prints "5" if all seeds in one run finish within `--minutes`, else "1" if a one-seed run
does (one run per seed, each finished for good: a run's replay cannot outlive its machine), else "partial"
(nothing finishes; the 5-seed run goes as far as it can). Every projection is printed on stderr.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys


def read_rows(path: str) -> list[dict]:
    p = pathlib.Path(path)
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.is_file() else []


def fastest_per_seed_count(rows: list[dict]) -> dict[int, dict]:
    """{seeds: the row of that many seeds with the fewest ms per update}."""
    best: dict[int, dict] = {}
    for r in rows:
        if r["seeds"] not in best or r["ms_per_update"] < best[r["seeds"]]["ms_per_update"]:
            best[r["seeds"]] = r
    return best


def fastest(rows: list[dict]) -> dict | None:
    """The fastest row among those of the most seeds (the A/B's 5-seed rows); None without rows."""
    best = fastest_per_seed_count(rows)
    return best[max(best)] if best else None


def projected_minutes(row: dict, steps: float = 1e6, eval_overhead: float = 0.1) -> float:
    return steps / row["sps"] / 60.0 * (1.0 + eval_overhead)


def choose_layout(rows: list[dict], minutes: float, eval_overhead: float = 0.1) -> str:
    """"5" only on a row of several seeds: a one-seed row says nothing about a run of all seeds."""
    by_seeds = fastest_per_seed_count(rows)
    needed = {seeds: projected_minutes(row, 1e6, eval_overhead) for seeds, row in sorted(by_seeds.items())}
    for seeds, m in needed.items():
        print(f"ab_choice: {seeds} seed(s): 1M steps per seed in ~{m:.1f} min "
              f"(XLA_FLAGS='{by_seeds[seeds]['xla_flags']}')", file=sys.stderr)
    many = max(needed, default=1)
    if many > 1 and needed[many] <= minutes:
        return "5"
    if 1 in needed and needed[1] <= minutes:
        return "1"
    return "partial"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("flags", "layout", "seeds"))
    p.add_argument("ab", help="bench_train.py --json output")
    p.add_argument("--max-ms", type=float, default=5.0, help="flags: slowest usable ms per update (all seeds)")
    p.add_argument("--minutes", type=float, default=None, help="layout: card minutes a run may take")
    p.add_argument("--eval-overhead", type=float, default=0.1, help="layout: evaluations + compilation, fraction")
    args = p.parse_args(argv)
    rows = read_rows(args.ab)
    if args.what == "seeds":
        print(max(fastest_per_seed_count(rows), default=0))
        return 0
    if args.what == "flags":
        for r in rows:
            print(f"ab_choice: {r['seeds']} seed(s), {r['ms_per_update']:.3f} ms per update, {r['sps']:.0f} env-steps/s"
                  f" per seed, compile {r['compile_s']:.0f} s, XLA_FLAGS='{r['xla_flags']}'", file=sys.stderr)
        best = fastest(rows)
        if best is None or best["ms_per_update"] >= args.max_ms:
            print("unusable")
        else:
            print(best["xla_flags"])
        return 0
    if args.minutes is None:
        p.error("layout needs --minutes")
    print(choose_layout(rows, args.minutes, args.eval_overhead))
    return 0


if __name__ == "__main__":
    sys.exit(main())
