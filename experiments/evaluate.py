"""Evaluate every best model of a run: `python experiments/evaluate.py RUN_DIR [--gymnasium] [--episodes N] [--seed K]`.

RUN_DIR is a training run directory (runs/<algo>-<env>) or a shipped model (models/<robot>-<agent>, or just
<robot>-<agent>). Each seed's best model runs N deterministic episodes (default 15, the study's protocol) in
MJX, all in one batched rollout; with --gymnasium also in Gymnasium's CPU MuJoCo (v4, float64) through
jsnn.gym_adapter. By default the Gymnasium episodes start from exactly the MJX episodes' initial states
(paired comparison; --gym-own-starts uses Gymnasium's own reset noise instead). A seed's starts come from --seed
and its seed id alone (`episode_keys`): its numbers do not change when other seeds join it. Prints per-seed and overall
mean +- std (over all episodes of all seeds), MJX and Gymnasium side by side, and writes RUN_DIR/evaluation.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="training run directory or shipped model directory")
    p.add_argument("--gymnasium", action="store_true", help="also evaluate in Gymnasium's CPU MuJoCo")
    p.add_argument("--episodes", type=int, default=15, help="episodes per best model (default 15)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (start states)")
    p.add_argument("--episode-length", type=int, help="time limit in steps (default: the run's, 1000)")
    p.add_argument("--gym-own-starts", action="store_true",
                   help="Gymnasium episodes use Gymnasium's reset noise instead of the MJX episodes' starts")
    p.add_argument("--out", help="output JSON (default RUN_DIR/evaluation.json)")
    return p.parse_args(argv)


def _stats(returns, lengths) -> dict:
    import numpy as np

    returns = np.asarray(returns, np.float64)
    return {"mean": float(returns.mean()), "std": float(returns.std()),
            "per_seed_mean": returns.mean(axis=1).tolist(), "per_seed_std": returns.std(axis=1).tolist(),
            "returns": returns.tolist(), "lengths": np.asarray(lengths).tolist(),
            "mean_length": float(np.mean(lengths))}


def episode_keys(seed: int, seed_ids, episodes: int):
    """The start keys [S, E, 2] of each model's episodes: from `seed` and the model's own seed id only, so a seed's
    episodes are the same whichever other seeds the directory holds (a merged run, one seed alone). Until session
    45 one split of `seed` over all S x E episodes gave a seed other starts when seeds were added."""
    import jax

    root = jax.random.PRNGKey(seed)
    return jax.numpy.stack([jax.random.split(jax.random.fold_in(root, k), episodes) for k in seed_ids])


def evaluate_mjx(models, episodes: int, seed: int, episode_length: int):
    """Returns (returns [S, E], lengths [S, E], keys [S, E, 2]) of a batched MJX evaluation."""
    import jax
    import numpy as np

    from jsnn.evaluate import make_evaluator

    env = models.make_env()
    keys = episode_keys(seed, models.seed_ids, episodes)
    evaluate = make_evaluator(env, models.agent, episode_length)
    res = evaluate(jax.tree.map(jax.numpy.asarray, models.actor_params), keys)
    return np.asarray(res.episode_return, np.float64), np.asarray(res.length), keys, env


def format_table(result: dict) -> str:
    mjx, gym = result["mjx"], result.get("gymnasium")
    head = f"{result['algo']} on {result['env']}: {result['episodes']} episodes per best model ({result['path']})"
    cols = ["seed", "MJX mean +- std"] + (["Gymnasium mean +- std", "Gym - MJX"] if gym else [])
    rows = []
    for i, sid in enumerate(result["seed_ids"]):
        r = [str(sid), f"{mjx['per_seed_mean'][i]:9.1f} +- {mjx['per_seed_std'][i]:7.1f}"]
        if gym:
            r.append(f"{gym['per_seed_mean'][i]:9.1f} +- {gym['per_seed_std'][i]:7.1f}")
            r.append(f"{gym['per_seed_mean'][i] - mjx['per_seed_mean'][i]:+9.1f}")
        rows.append(r)
    r = ["all", f"{mjx['mean']:9.1f} +- {mjx['std']:7.1f}"]
    if gym:
        r += [f"{gym['mean']:9.1f} +- {gym['std']:7.1f}", f"{gym['mean'] - mjx['mean']:+9.1f}"]
    rows.append(r)
    widths = [max(len(c), *(len(x[j]) for x in rows)) for j, c in enumerate(cols)]
    line = lambda xs: "  ".join(x.rjust(w) for x, w in zip(xs, widths))
    out = [head, line(cols), line(["-" * w for w in widths])] + [line(x) for x in rows[:-1]]
    out += [line(["-" * w for w in widths]), line(rows[-1])]
    if gym:
        out.append(f"mean episode length: MJX {mjx['mean_length']:.1f}, Gymnasium {gym['mean_length']:.1f}"
                   f" (starts: {result['gymnasium_starts']})")
    return "\n".join(out)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.episodes < 1:
        print("error: --episodes must be >= 1", file=sys.stderr)
        return 2
    if args.episode_length is not None and args.episode_length < 1:
        print("error: --episode-length must be >= 1", file=sys.stderr)
        return 2
    if args.out and pathlib.Path(args.out).is_dir():
        print(f"error: --out {args.out} is a directory; name the JSON file to write", file=sys.stderr)
        return 2
    import jax
    import numpy as np

    from jsnn.checkpoint import atomic_write_text
    from jsnn.models import ModelLoadError, load_models

    try:
        models = load_models(args.run_dir)
    except ModelLoadError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    T = int(models.config.episode_length if args.episode_length is None else args.episode_length)
    t0 = time.time()
    from envs import CpuBatchLimitError

    try:
        returns, lengths, keys, env = evaluate_mjx(models, args.episodes, args.seed, T)
    except CpuBatchLimitError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    result = {
        "path": str(models.path), "env": models.env_name, "algo": models.algo, "seed_ids": list(models.seed_ids),
        "episodes": args.episodes, "seed": args.seed, "episode_length": T,
        "device": jax.devices()[0].device_kind,
        "mjx": {**_stats(returns, lengths), "wall_seconds": time.time() - t0},
    }
    if args.gymnasium:
        from jsnn.gym_adapter import gym_id, gymnasium_episodes, mjx_starts

        t0 = time.time()
        starts = None if args.gym_own_starts else mjx_starts(env, keys)
        gym = gymnasium_episodes(models, args.episodes, args.seed, starts=starts, episode_length=T)
        result["gymnasium_id"] = gym_id(models.env_name)
        result["gymnasium_starts"] = "gymnasium reset noise" if starts is None else "same as MJX"
        result["gymnasium"] = {**_stats(gym.returns, gym.lengths), "wall_seconds": time.time() - t0}
        if starts is not None:
            diff = gym.returns - returns
            result["paired_difference"] = {"mean": float(diff.mean()), "std": float(diff.std()),
                                           "max_abs": float(np.abs(diff).max()),
                                           "same_length_fraction": float(np.mean(gym.lengths == lengths))}
    out = pathlib.Path(args.out) if args.out else models.path / "evaluation.json"
    atomic_write_text(out, json.dumps(result, indent=2) + "\n")
    print(format_table(result))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
