"""The study's own DDPG (Stable-Baselines3, Gymnasium Hopper-v4, the study's hyperparameters) after N steps:
actor saturation and Q, to compare with jsnn's DDPG at the same step (experiments/diagnose/inspect_run.py).

    python experiments/diagnose/sb3_saturation.py [--steps 10000] [--seeds 0 1 2 3 4]     # needs the [peers] extra

Per seed: the fraction of the deterministic policy's action components with |a| > 0.99 on 2,000 observations
from its replay buffer, the mean Q(s, a) of 2,000 replay transitions, and the mean return of 2 noiseless episodes.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import warnings

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "peers"))

SATURATED = 0.99  # as jsnn.losses.SATURATED


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = p.parse_args(argv)
    import gymnasium as gym
    import numpy as np
    import torch

    from sb3_ddpg import make_model, versions

    torch.set_num_threads(1)
    print(versions())
    for seed in args.seeds:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make("Hopper-v4")
            model = make_model(env, buffer_size=args.steps, device="cpu", seed=seed)
            model.learn(total_timesteps=args.steps, progress_bar=False)
        rb = model.replay_buffer
        size = rb.size()
        idx = np.random.default_rng(0).integers(0, size, 2000)
        obs = rb.observations[idx, 0]
        actions, _ = model.predict(obs, deterministic=True)
        with torch.no_grad():
            q = model.critic.q1_forward(torch.as_tensor(obs, dtype=torch.float32),
                                        torch.as_tensor(rb.actions[idx, 0], dtype=torch.float32))
        returns = []
        for ep in range(2):
            o, _ = env.reset(seed=10_000 + ep)
            done, ret = False, 0.0
            while not done:
                a, _ = model.predict(o, deterministic=True)
                o, r, term, trunc, _ = env.step(a)
                ret += r
                done = term or trunc
            returns.append(ret)
        print(f"seed {seed} at {args.steps} steps: policy |a| > {SATURATED}: "
              f"{np.mean(np.abs(actions) > SATURATED):.3f} of components, a mean {actions.mean(0).round(3)}; "
              f"replay Q mean {float(q.mean()):.1f}; eval return {np.mean(returns):.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
