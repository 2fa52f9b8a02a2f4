"""How a trained actor's action answers small sensor noise (RESULTS.md, "the seven Hopper grids on the 620k FS-DDPG
models": tiny joint-angle noise topples the standing spiking seeds).

    python experiments/diagnose/action_sensitivity.py models/hopper-ddpg models/hopper-fsddpg --indices 2 3 4 \\
        --c 0.001 0.01 --magnitudes docs/gpu-runs/session50-h100/robustness-hopper/magnitudes_hopper.json

Along one clean episode per seed (the deterministic policy, as the grids' reference), every --every-th live state is
perturbed --draws times with E20's noise on --indices (variance c * M_i; `envs.noise.apply_sensor_noise`), and the
action's change max_j |a_j(s~) - a_j(s)| is tabulated per model and c: the fraction of draws that leave the action
exactly unchanged, its median, 99th percentile and mean. A policy continuous in its input (DDPG's MLP) moves a
little at every draw; a spiking one (E11-E13) moves only when the noise changes a spike, and then by a step. CPU is
fine (57 s for the two shipped Hopper sets at one c, session 50).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def clean_states(models, steps: int, seed: int):
    """Observations [S, steps, d] and alive masks [S, steps] of one deterministic episode per seed."""
    import jax
    import jax.numpy as jnp

    env = models.make_env()

    def episode(params, key):
        def step(carry, _):
            state, alive = carry
            nxt = env.step(state, models.act(params, state.obs[None])[0])
            return (nxt, alive * (1.0 - nxt.done)), (state.obs, alive)

        _, (obs, alive) = jax.lax.scan(step, (env.reset(key), jnp.ones(())), None, length=steps)
        return obs, alive

    keys = jax.random.split(jax.random.PRNGKey(seed), models.num_seeds)
    return jax.jit(jax.vmap(episode))(models.actor_params, keys)


def action_changes(models, obs, alive, indices, c: float, magnitudes, every: int, draws: int, seed: int):
    """max_j |a_j(s~) - a_j(s)| for `draws` E20 draws at every `every`-th live state: one numpy array per seed."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.noise import SensorNoise, apply_sensor_noise

    noise = SensorNoise.awgn(indices, c, models.obs_size)
    out = []
    for s in range(models.num_seeds):
        live = np.asarray(obs[s])[np.asarray(alive[s]) > 0][::every]
        act = models.policy(s)  # jitted; clean and noisy batches share one shape, so one compile
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), s), draws)
        seen = jax.vmap(lambda k: apply_sensor_noise(k, jnp.asarray(live), noise, magnitudes))(keys)  # [K, P, d]
        # the clean actions in the noisy batch's shape: a batch of another size may round differently (last bits)
        clean = act(jnp.tile(jnp.asarray(live), (draws, 1)))
        noisy = act(seen.reshape(-1, models.obs_size))
        out.append(np.asarray(jnp.max(jnp.abs(noisy - clean), axis=-1)))
    return out


def summarise(changes) -> dict[str, float]:
    import numpy as np

    return {"unchanged": float(np.mean(changes == 0.0)), "median": float(np.median(changes)),
            "p99": float(np.quantile(changes, 0.99)), "mean": float(np.mean(changes)), "n": int(changes.size)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", help="model directories (models/<robot>-<agent> or run directories)")
    p.add_argument("--indices", nargs="+", type=int, required=True, help="observation indices the noise hits")
    p.add_argument("--c", nargs="+", type=float, default=[0.001, 0.01], help="E20 variance coefficients")
    p.add_argument("--magnitudes", required=True, help="a magnitudes JSON of robustness.py (E19's M)")
    p.add_argument("--steps", type=int, default=1000, help="length of the clean episode")
    p.add_argument("--every", type=int, default=10, help="perturb every n-th live state")
    p.add_argument("--draws", type=int, default=20, help="noise draws per state")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-seed", action="store_true", help="a row per seed as well as the pooled one")
    args = p.parse_args(argv)
    import numpy as np

    from jsnn.models import ModelLoadError, load_models

    mags = json.loads(pathlib.Path(args.magnitudes).read_text())["magnitudes"]
    print("| model | c | draws | action unchanged | median max-abs change | 99th percentile | mean |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for path in args.models:
        try:
            models = load_models(path)
        except ModelLoadError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if len(mags) != models.obs_size:
            print(f"error: {args.magnitudes} has {len(mags)} magnitudes, {path} observes {models.obs_size}",
                  file=sys.stderr)
            return 2
        obs, alive = clean_states(models, args.steps, args.seed)
        for c in args.c:
            per_seed = action_changes(models, obs, alive, args.indices, c, mags, args.every, args.draws, args.seed)
            rows = [(path, np.concatenate(per_seed))]
            if args.per_seed:
                rows += [(f"{path} seed {models.seed_ids[s]}", x) for s, x in enumerate(per_seed)]
            for name, changes in rows:
                r = summarise(changes)
                print(f"| {name} | {c:g} | {r['n']} | {r['unchanged']:.3f} | {r['median']:.2e} | {r['p99']:.2e} | "
                      f"{r['mean']:.2e} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
