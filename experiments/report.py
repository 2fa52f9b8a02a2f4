"""The reproduction table and learning curves of RESULTS.md from training runs (issue 5).

    python experiments/report.py [--runs runs] [--robots hopper halfcheetah] [--figures docs]

For each robot with runs `<runs>/ddpg-<robot>` and/or `<runs>/fsddpg-<robot>`: one figure with both agents'
learning curves (mean over seeds, shaded std; `<figures>/<robot>_learning_curves.png`) and one markdown row:
final evaluation (mean +- std over 15 episodes of each of the 5 best models, MJX) beside the study's, the
Gymnasium CPU MuJoCo evaluation of the same models (from `experiments/evaluate.py --gymnasium`, when it ran),
wall-clock and the device.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from jsnn.models import FINAL_EVAL_FILE, METRICS_FILE  # noqa: E402

# The study's headline table (issue 5): mean +- std over 15 episodes of each of 5 best models.
STUDY = {("halfcheetah", "fsddpg"): (2188, 1158), ("halfcheetah", "ddpg"): (6599, 1007),
         ("hopper", "fsddpg"): (871, 278), ("hopper", "ddpg"): (2910, 456)}
ALGOS = ("fsddpg", "ddpg")


def read_rows(path: pathlib.Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: (float(v) if k not in ("step", "seed") else int(float(v))) for k, v in r.items() if v != ""}
                for r in csv.DictReader(f)]


def run_summary(run: pathlib.Path) -> dict | None:
    """What one run directory says about itself (None if it has no metrics yet)."""
    if not (run / METRICS_FILE).is_file():
        return None
    try:
        rows = read_rows(run / METRICS_FILE)
    except (ValueError, KeyError) as e:
        raise SystemExit(f"{run / METRICS_FILE} is not a metrics file written by train.py: {e}") from None
    if not rows:
        return None
    out = {"rows": rows, "steps": max(r["step"] for r in rows), "final": None, "gym": None}
    for key, name in (("final", FINAL_EVAL_FILE), ("gym", "evaluation.json")):
        if (run / name).is_file():
            try:
                out[key] = json.loads((run / name).read_text())
            except ValueError as e:
                raise SystemExit(f"{run / name} is not valid JSON: {e}") from None
    return out


def _pm(mean, std) -> str:
    return f"{mean:.0f} +- {std:.0f}"


def _per_run(value, fmt=str) -> str | None:
    """A final_eval.json field of one run (a value) or of merged runs (a list, one entry per run:
    jsnn.run.merge_runs), as text: entries joined by " / " ("-" for a run without it), repeats shown once;
    None where no run has it."""
    values = value if isinstance(value, list) else [value]
    if all(v is None for v in values):
        return None
    texts = ["-" if v is None else fmt(v) for v in values]
    return texts[0] if len(set(texts)) == 1 else " / ".join(texts)


def table_rows(robot: str, runs: dict[str, dict | None]) -> list[str]:
    lines = []
    for algo in ALGOS:
        s = runs.get(algo)
        study = _pm(*STUDY[(robot, algo)]) if (robot, algo) in STUDY else "-"
        if s is None:
            lines.append(f"| {robot} | {algo} | not run | | {study} | | |")
            continue
        if s["final"] is None:
            last = [r["eval_return_mean"] for r in s["rows"] if r["step"] == s["steps"]]
            lines.append(f"| {robot} | {algo} | in progress: {s['steps']} steps, last eval {sum(last) / len(last):.0f}"
                         f" | | {study} | | |")
            continue
        f = s["final"]
        gym = "-"
        if s["gym"] is not None and s["gym"].get("gymnasium") is not None:
            g = s["gym"]["gymnasium"]
            gym = _pm(g["mean"], g["std"])
        wall = "n/a" if f["wall_seconds"] is None else f"{f['wall_seconds'] / 60:.1f} min"
        steps = _per_run(f.get("steps_trained"), lambda v: f"{v:,}")
        stopped = "" if steps is None else f" (training stopped at {steps} steps)"
        device = _per_run(f.get("training_device")) or f.get("device") or "n/a"
        lines.append(f"| {robot} | {algo} | {_pm(f['mean'], f['std'])}{stopped} | {gym} | {study} | {wall} | "
                     f"{device} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", default="runs")
    p.add_argument("--robots", nargs="+", default=["hopper", "halfcheetah"])
    p.add_argument("--figures", default="docs", help="folder for <robot>_learning_curves.png")
    args = p.parse_args(argv)
    from jsnn.plotting import learning_curve_figure, plt

    root = pathlib.Path(args.runs)
    if not root.is_dir():
        p.error(f"--runs {root}: not a directory (the folder holding <algo>-<robot> run directories)")
    figs = pathlib.Path(args.figures)
    lines = ["| robot | agent | jsnn (MJX) | jsnn best models in Gymnasium | study | wall-clock | device |",
             "|---|---|---|---|---|---|---|"]
    for robot in args.robots:
        runs = {algo: run_summary(root / f"{algo}-{robot}") for algo in ALGOS}
        if not any(runs.values()):
            continue
        lines += table_rows(robot, runs)
        fig = learning_curve_figure({a.upper().replace("FSDDPG", "FS-DDPG"): s["rows"] for a, s in runs.items() if s},
                                    title=f"{robot}: evaluation return, mean +- std over seeds")
        figs.mkdir(parents=True, exist_ok=True)
        fig.savefig(figs / f"{robot}_learning_curves.png", dpi=120)
        plt.close(fig)
        print(f"wrote {figs / f'{robot}_learning_curves.png'}", file=sys.stderr)
    if len(lines) == 2:
        print(f"no runs under {root}: expected <algo>-<robot> directories with metrics.csv "
              f"({', '.join(f'{a}-{r}' for r in args.robots for a in ALGOS)})", file=sys.stderr)
        return 1
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
