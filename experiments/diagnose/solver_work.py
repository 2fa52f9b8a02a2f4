"""How much contact MuJoCo's constraint solver meets per control step under random actions (`bench_envs.py`'s raw
throughput) and under a trained policy (a robustness grid's): the mean number of active (penetrating) contacts per
environment, the fraction of environment-steps with any, and the fraction of batch steps where some environment of
the batch has one. Session 44's HalfCheetah grids ran 1.1-1.6x faster than `bench_envs.py`'s random-action figure
at the same batch (BENCHMARKS.md). MJX's solver is a `while_loop` that stops once converged, at once where there
are no constraints, and a vmapped `while_loop` runs until every lane of the batch has stopped: fewer contacts under
a trained gait would mean fewer iterations for the batch. (MJX keeps its iteration count inside the solver, not in
`Data`, so contacts are what this can count.)

    python experiments/diagnose/solver_work.py                      # both robots, the shipped DDPG models
    python experiments/diagnose/solver_work.py --robots halfcheetah --batch 64 --steps 1000

Counts, not times: they do not depend on the machine (beyond float rounding).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))  # the repository: envs, jsnn
import envs  # noqa: E402
from jsnn.models import ModelLoadError, load_models  # noqa: E402


def contact_counts(env, act, key, batch: int, steps: int) -> tuple[float, float, float]:
    """(mean active contacts per environment-step, fraction of environment-steps with one, fraction of batch
    steps with one in some environment) over `steps` control steps of `envs.BatchedEnv(env, batch)` (a finished
    episode restarts); `act(key, obs [B, d]) -> actions [B, n]` in [-1, 1]."""
    k_reset, k_act = jax.random.split(key)
    benv = envs.BatchedEnv(env, batch)  # a fallen Hopper restarts (auto-reset), as in training

    def step(s, t):
        nxt = benv.step(s, act(jax.random.fold_in(k_act, t), s.obs))
        return nxt, jnp.sum(nxt.pipeline_state._impl.contact.dist < 0, axis=-1)  # the step's last substep

    _, ncon = jax.jit(lambda s: jax.lax.scan(step, s, jnp.arange(steps)))(benv.reset(k_reset))
    ncon = np.asarray(ncon, float)  # [steps, batch]
    return float(ncon.mean()), float((ncon > 0).mean()), float((ncon > 0).any(axis=1).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", nargs="+", default=["hopper", "halfcheetah"])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=300, help="control steps (default 300)")
    p.add_argument("--models", default="models/{robot}-ddpg", help="trained models (default: the shipped DDPG)")
    args = p.parse_args(argv)
    if args.batch < 1 or args.steps < 1:
        p.error("--batch and --steps must be positive")
    print(f"{jax.devices()[0].device_kind}, batch {args.batch}, {args.steps} control steps, solver caps 8 / 8\n")
    print("| robot | actions | active contacts per env-step | env-steps with contact | batch steps with contact |")
    print("|---|---|---:|---:|---:|")
    for robot in args.robots:
        env = envs.make(robot, solver_iterations=8, ls_iterations=8)
        try:
            models = load_models(args.models.format(robot=robot))
        except ModelLoadError as e:
            p.error(str(e))
        policy = models.policy(0)
        n = env.action_size
        for name, act in (("uniform random", lambda k, o: jax.random.uniform(k, (o.shape[0], n), minval=-1.0,
                                                                               maxval=1.0)),
                          (f"{models.name} seed {models.seed_ids[0]}", lambda k, o: policy(o))):
            mean, any_env, any_batch = contact_counts(env, act, jax.random.PRNGKey(0), args.batch, args.steps)
            print(f"| {robot} | {name} | {mean:.2f} | {any_env:.0%} | {any_batch:.0%} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
