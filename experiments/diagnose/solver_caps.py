"""Do MuJoCo's solver caps converge under E22's physics factors? CPU MuJoCo (float64, no MJX): random-action
rollouts at MuJoCo's own solver iterations (the model file's 100 / 50), and from each of their states one control
step again at each cap (`envs.parity.one_step_errors`). Prints, per robot and factor kind, the grid points (the
robustness grids' c values) where a cap's worst one-step relative error exceeds 1e-6, and the steps that did.

    python experiments/diagnose/solver_caps.py [--robots halfcheetah hopper] [--caps 4 8 16] [--starts 4] [--steps 300]
    python experiments/diagnose/solver_caps.py --models models/halfcheetah-ddpg --caps 4 8 --starts 1 --steps 1000
(the second: the unperturbed robot along the trained actors' own episodes)
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", nargs="+", default=["halfcheetah", "hopper"])
    p.add_argument("--caps", type=int, nargs="+", default=[4, 8, 16], help="solver iteration caps to check")
    p.add_argument("--ls-iterations", type=int, default=8, help="line-search cap used with every solver cap")
    p.add_argument("--starts", type=int, default=4, help="rollouts per grid point (seeds 0 ... starts-1)")
    p.add_argument("--steps", type=int, default=300, help="control steps per rollout")
    p.add_argument("--unperturbed", action="store_true", help="check the unperturbed robots only")
    p.add_argument("--models", metavar="DIR", help="instead: the unperturbed robot driven by these trained models"
                   " (each seed's deterministic actor, one episode of --steps per seed and start)")
    args = p.parse_args(argv)
    if args.models:
        return _trained_gaits(args)
    import jax
    import numpy as np

    import envs
    from envs.parity import one_step_errors, reference_mj_model
    from jsnn.robustness import PHYSICS_C

    t0 = time.time()
    for robot in args.robots:
        env = envs.make(robot)
        if args.unperturbed:
            kinds = [("unperturbed", [envs.PhysicsVariant()])]
        else:
            kinds = [("torso_mass (mass alone)", [envs.PhysicsVariant(torso_mass=c) for c in PHYSICS_C]),
                     ("torso_mass (inertia too)",
                      [envs.PhysicsVariant(torso_mass=c, scale_torso_inertia=True) for c in PHYSICS_C])]
            if np.any(env.mj_model.jnt_stiffness):
                kinds.append(("stiffness", [envs.PhysicsVariant(stiffness=c) for c in PHYSICS_C]))
        for kind, variants in kinds:
            bad = {cap: [] for cap in args.caps}
            for v in variants:
                full = reference_mj_model(env, v)
                capped = {cap: reference_mj_model(env, v, cap, args.ls_iterations) for cap in args.caps}
                worst = {cap: 0.0 for cap in args.caps}
                steps = {cap: 0 for cap in args.caps}
                for seed in range(args.starts):
                    actions = np.random.default_rng(seed).uniform(-1.2, 1.2, (args.steps, env.action_size))
                    qpos0, qvel0 = map(np.asarray, env.sample_initial_state(jax.random.PRNGKey(seed)))
                    for cap, m in capped.items():
                        e = one_step_errors(env, full, m, qpos0, qvel0, actions)
                        worst[cap], steps[cap] = max(worst[cap], float(e.max())), steps[cap] + int((e > 1e-6).sum())
                c = v.torso_mass if v.torso_mass != 1.0 else v.stiffness
                for cap in args.caps:
                    if worst[cap] > 1e-6:
                        bad[cap].append(f"{c:g}: {worst[cap]:.0e} ({steps[cap]} steps)")
            for cap in args.caps:
                print(f"{robot} {kind}, cap {cap}/{args.ls_iterations}: {len(bad[cap])} of {len(variants)} points stop "
                      f"short ({args.starts * args.steps} steps each)" + (": " + ", ".join(bad[cap]) if bad[cap] else ""),
                      flush=True)
    print(f"{time.time() - t0:.0f} s")
    return 0


def _trained_gaits(args) -> int:
    """One-step errors along the trained actors' own episodes in Gymnasium (MuJoCo's 100 / 50), per cap: each
    seed's episode is played once at MuJoCo's caps, its actions recorded, and replayed by `one_step_errors`
    (deterministic CPU MuJoCo: the same states)."""
    import jax
    import mujoco
    import numpy as np

    import envs
    from envs.parity import one_step_errors, reference_mj_model
    from jsnn.gym_adapter import make_act, make_gym_env
    from jsnn.models import load_models

    models = load_models(args.models)
    env = envs.make(models.config.env)
    act = make_act(models)
    full = reference_mj_model(env, envs.PhysicsVariant())
    episodes = []  # (qpos0, qvel0, actions [T, act]) per seed and start
    for k, seed in enumerate(models.seed_ids):
        params = jax.tree.map(lambda x, k=k: x[k], models.actor_params)
        for start in range(args.starts):
            genv = make_gym_env(models.config.env)
            genv.reset(seed=start)
            u = genv.unwrapped
            u.model, u.data = full, mujoco.MjData(full)
            qpos0, qvel0 = (np.asarray(x, np.float64) for x in env.sample_initial_state(jax.random.PRNGKey(start)))
            u.set_state(qpos0, qvel0)
            obs, actions = u._get_obs(), []
            for _ in range(args.steps):
                actions.append(np.asarray(act(params, obs[None]), np.float64)[0])
                obs, _, terminated, _, _ = u.step(actions[-1])
                if terminated:
                    break
            genv.close()
            episodes.append((qpos0, qvel0, np.stack(actions)))
    for cap in args.caps:
        capped = reference_mj_model(env, envs.PhysicsVariant(), cap, args.ls_iterations)
        errors = np.concatenate([one_step_errors(env, full, capped, *episode) for episode in episodes])
        print(f"{models.config.env}, {args.models} ({len(models.seed_ids)} seeds x {args.starts} episodes), cap "
              f"{cap}/{args.ls_iterations}: {int((errors > 1e-6).sum())} of {errors.size} steps stop short, worst "
              f"{errors.max():.0e}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
