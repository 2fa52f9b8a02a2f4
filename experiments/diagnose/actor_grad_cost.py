"""XLA's cost analysis (FLOPs) of FS-DDPG's actor gradient (E17, through the spiking critic) at the preset's sizes.

    python experiments/diagnose/actor_grad_cost.py [--env hopper] [--batch 100]

One seed, placeholder bounds [-1, 1] (they do not change the program). Used to measure what the critic's join
layer costs (BENCHMARKS.md, session 3): run it on two checkouts to compare them.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def _flops(compiled) -> float:
    cost = compiled.cost_analysis()
    return (cost[0] if isinstance(cost, list) else cost)["flops"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--batch", type=int, default=100)
    args = p.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.losses import actor_loss

    cfg = config_lib.load("fsddpg", args.env)
    env = envs.make(args.env)
    d = env.observation_size
    agent = make_agent(cfg, env.action_size, (np.full(d, -1.0), np.full(d, 1.0)))
    actor, critic = agent.init(jax.random.PRNGKey(0), d)
    obs = jnp.zeros((args.batch, d))
    grad = jax.jit(jax.grad(lambda a: actor_loss(a, agent, critic, obs)[0])).lower(actor).compile()
    forward = jax.jit(lambda a: agent.q(critic, obs, agent.act(a, obs)[1])).lower(actor).compile()
    print(f"{args.env}, batch {args.batch}, T {cfg.t_sim}: actor gradient {_flops(grad) / 1e9:.2f} GFLOP, "
          f"actor + critic forward {_flops(forward) / 1e9:.2f} GFLOP (XLA cost analysis, {jax.default_backend()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
