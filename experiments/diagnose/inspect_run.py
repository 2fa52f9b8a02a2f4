"""Per-seed state of a run's latest checkpoint: actor saturation and what the replay buffer holds.

    python experiments/diagnose/inspect_run.py RUN_DIR [--samples 2000]

For each seed: the fraction of the deterministic policy's action components with |a| > 0.99 (tanh saturated,
jsnn.losses.SATURATED) on observations drawn from its replay buffer, the mean / std of those actions, the
mean / std of the last 4,000 stored (noisy) actions, the mean reward and the fraction of terminal transitions.
DDPG runs only (FS-DDPG's replay stores spike contents; use its metrics' actor/saturation instead).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--samples", type=int, default=2000)
    args = p.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.checkpoint import CheckpointDir
    from jsnn.losses import SATURATED
    from jsnn.run import make_env, restore_checkpoint
    from jsnn.train import make_train

    out = pathlib.Path(args.run_dir)
    cfg = config_lib.from_dict(json.loads((out / "config.json").read_text()))
    if cfg.algo != "ddpg":
        print("inspect_run.py reads DDPG runs only", file=sys.stderr)
        return 2
    env, batched = make_env(cfg)
    agent = make_agent(cfg, env.action_size)
    trainer = make_train(cfg, batched, agent)
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.seeds)
    like = jax.eval_shape(jax.vmap(trainer.init), keys)  # shapes and dtypes: all a restore reads of it
    restored, host = restore_checkpoint(CheckpointDir(out), {"train": like, "best_actor": like.actor})
    state = restored["train"]
    print(f"{out}: checkpoint at step {host['steps']}")
    data = state.replay.data
    rng = np.random.default_rng(0)
    for s in range(cfg.seeds):
        size = int(state.replay.size[s])
        obs = data.obs[s][rng.integers(0, size, args.samples)]
        actions = np.asarray(agent.act(jax.tree.map(lambda x: x[s], state.actor), jnp.asarray(obs))[0])
        stored = data.action[s][:size][-4000:]
        print(f"seed {s}: policy |a| > {SATURATED}: {np.mean(np.abs(actions) > SATURATED):.3f} of components; "
              f"policy a mean {actions.mean(0).round(3)} std {actions.std(0).round(3)}; last stored actions mean "
              f"{stored.mean(0).round(3)} std {stored.std(0).round(3)}; reward mean {data.reward[s][:size].mean():.3f};"
              f" terminal fraction {data.terminated[s][:size].mean():.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
