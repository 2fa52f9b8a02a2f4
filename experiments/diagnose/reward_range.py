"""The largest per-step rewards a robot can give: bang-bang (+-1) random actions in MJX and in Gymnasium's CPU
MuJoCo, which bound any discounted return by r_max / (1 - gamma) (used to judge critic Q values).

    python experiments/diagnose/reward_range.py [--env hopper] [--envs 64] [--steps 1000]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=1000)
    args = p.parse_args(argv)
    import gymnasium as gym
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs

    env = envs.make(args.env)
    batched = envs.BatchedEnv(env, num_envs=args.envs, episode_length=1000)

    def rollout(key):
        def body(state, k):
            state = batched.step(state, jnp.sign(jax.random.normal(k, (args.envs, env.action_size))))
            return state, state.reward
        return jax.lax.scan(body, batched.reset(key), jax.random.split(key, args.steps))[1]

    mjx_r = np.asarray(jax.jit(rollout)(jax.random.PRNGKey(0))).ravel()
    genv = gym.make(envs.ROBOTS[args.env].gym_id)
    genv.reset(seed=0)
    rng = np.random.default_rng(0)
    gym_r = []
    for _ in range(mjx_r.size):
        _, r, term, trunc, _ = genv.step(np.sign(rng.normal(size=genv.action_space.shape)))
        gym_r.append(r)
        if term or trunc:
            genv.reset()
    for name, r in (("MJX", mjx_r), ("Gymnasium", np.asarray(gym_r))):
        q = np.quantile(r, [0.999, 0.9999])
        print(f"{name:9s} {r.size} bang-bang steps: reward max {r.max():.2f}, min {r.min():.2f}, mean {r.mean():.3f},"
              f" 99.9% {q[0]:.2f}, 99.99% {q[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
