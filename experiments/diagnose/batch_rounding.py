"""Does an MJX episode depend on the batch it runs in? (RESULTS.md, HalfCheetah DDPG at 8 environments.)

1. Identical lanes: `--steps` calls of `vmap(env.step)` on a batch of identical states and actions, for each of
   `--batches`; prints how far lane 0 ends from the unbatched step and how far the lanes end from each other
   (on the CPU, XLA rounds a vmapped step's lanes differently by batch size and by a lane's place).
2. With `--run DIR`: the run's best models on the training's final-evaluation keys, once all in one batch of
   final_eval_episodes per seed and once in the training's layout (`eval_group` slots x eval_episodes, as
   `jsnn.run.final_episodes` runs them), next to DIR/final_eval.json.

    python experiments/diagnose/batch_rounding.py [--env halfcheetah] [--batches 1 15 125] [--steps 10]
    python experiments/diagnose/batch_rounding.py --run runs/ddpg-halfcheetah-gpu8/seed_1 --batches
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def identical_lanes(env_name: str, batches: list[int], steps: int) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs

    env = envs.make(env_name)
    state = env.reset(jax.random.PRNGKey(3))
    action = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, env.action_size), jnp.float32)
    step = jax.jit(jax.vmap(env.step))

    def qvel_after(n):
        s, a = jax.tree.map(lambda x: jnp.stack([x] * n), (state, action))
        for _ in range(steps):
            s = step(s, a)
        return np.asarray(s.pipeline_state.qvel)

    unbatched = qvel_after(1)[0]
    for n in batches:
        q = qvel_after(n)
        print(f"batch {n:4d}: lane 0 vs batch 1 max |dqvel| {np.abs(q[0] - unbatched).max():.3g}; "
              f"lanes among themselves {np.abs(q - q[0]).max():.3g}", flush=True)


def final_evaluation_layouts(run_dir) -> dict:
    """The run's best models on its final-evaluation keys: {"one batch": EpisodeResult [S, final_eval_episodes]
    of one batched call, "training layout": the same episodes as the training ran them (`jsnn.run.final_episodes`,
    whose returns final_eval.json holds)}."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jsnn import run
    from jsnn.models import load_models

    models = load_models(run_dir)
    cfg = models.config
    evaluate = run.models_evaluator(models)  # the training's program (and matmul precision)
    params = jax.tree.map(jnp.asarray, models.actor_params)
    keys = jnp.concatenate(run.final_eval_key_slots(cfg), axis=1)[:, :cfg.final_eval_episodes]
    return {"one batch": jax.tree.map(np.asarray, evaluate(params, keys)),
            "training layout": run.final_episodes(cfg, evaluate, params)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--batches", nargs="*", type=int, default=[15, 125], help="batch sizes of part 1 (none: skip)")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--run", help="a run or model directory for part 2")
    args = p.parse_args(argv)
    import numpy as np

    if any(b < 1 for b in args.batches) or args.steps < 1:
        p.error("--batches and --steps must be positive")
    if args.batches:
        identical_lanes(args.env, args.batches, args.steps)
    if args.run:
        rows = {name: res.episode_return for name, res in final_evaluation_layouts(args.run).items()}
        final_file = pathlib.Path(args.run) / "final_eval.json"
        if final_file.is_file():
            rows["final_eval.json"] = np.asarray(json.loads(final_file.read_text())["returns"])
        for name, returns in rows.items():
            print(f"{name}: mean {returns.mean():.1f}; returns {np.round(returns).astype(int).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
