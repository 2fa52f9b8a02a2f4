"""How much gradient FS-DDPG's networks get at initialisation under SPEC's SuperSpike (beta 100) and under the one
Norse 1.1 computes (its alpha is ignored: beta 1, tests/test_norse_parity.py), at the preset's sizes.

    python experiments/diagnose/surrogate_width.py [--env hopper] [--betas 100 1] [--gains 1 3] [--batch 100]

For each (init_gain, surrogate_beta): the spike rate and surrogate window (jsnn.networks' diagnostics) of each
spiking layer, and the norm of each layer's kernel gradient of the actor loss (E17, through the critic) and of the
critic loss (E16 against y = 0), on observations uniform within the shipped DDPG model's bounds (E11,
models/<env>-ddpg/bounds.npz) and the actor's own actions. One seed, CPU is fine (about a minute).
A second table gives, per init_gain, the initial actor's saturation (the fraction of action components with
|a| > 0.99, E13's tanh; jsnn.losses' `actor/saturation`) and mean |a| over --saturation-seeds initialisations.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def _kernel_norms(grads) -> dict[str, float]:
    import jax
    import numpy as np

    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(grads)[0]:
        names = [getattr(k, "key", str(k)) for k in path]
        if names[-1] == "kernel":
            out["/".join(n for n in names[:-1] if not n.startswith(("Dense_", "TorchDense_")))] = \
                float(np.linalg.norm(np.asarray(leaf)))
    return out


def _setup(env_name: str, batch: int, seed: int, tiny: bool):
    """(env, bounds, observations, preset) shared by both tables: `batch` observations uniform within the shipped
    DDPG model's bounds (E11) and the FS-DDPG preset config (16-unit layers and T = 5 if `tiny`)."""
    import jax.numpy as jnp
    import numpy as np

    import envs
    from jsnn import config as config_lib
    from jsnn.models import resolve_model_path
    from jsnn.run import load_bounds

    env = envs.make(env_name)
    bounds = load_bounds(resolve_model_path(f"{env_name}-ddpg"))
    obs = jnp.asarray(np.random.default_rng(seed).uniform(*bounds, (batch, env.observation_size)), jnp.float32)
    small = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), critic_state_hidden=16, t_sim=5) if tiny else {}
    return env, bounds, obs, config_lib.load("fsddpg", env_name).replace(scan_unroll=1, **small)


def measure(env_name: str, gains, betas, batch: int, seed: int = 0, tiny: bool = False) -> list[dict]:
    """One row per (init_gain, beta, layer): spike rate and surrogate window (None for LI layers) and the norm of
    the layer's kernel gradient (E17 for actor layers, E16 against y = 0 for critic layers)."""
    import jax
    import jax.numpy as jnp

    from jsnn.agents import make_agent
    from jsnn.losses import actor_loss, critic_loss
    from jsnn.replay import Transition

    env, bounds, obs, preset = _setup(env_name, batch, seed, tiny)
    rows = []
    for gain in gains:
        for beta in betas:
            agent = make_agent(preset.replace(init_gain=gain, surrogate_beta=beta), env.action_size, bounds)
            actor, critic = agent.init(jax.random.PRNGKey(seed), env.observation_size)

            @jax.jit
            def gradients(actor, critic):
                rep, actor_diag = agent.act_with_diagnostics(actor, obs)
                _, critic_diag = agent.q_with_diagnostics(critic, obs, rep)
                g_actor = jax.grad(lambda a: actor_loss(a, agent, critic, obs)[0])(actor)
                zeros = jnp.zeros(batch)
                pairs = Transition(obs=obs, action=rep, reward=zeros, next_obs=obs, terminated=zeros)
                g_critic = jax.grad(lambda c: critic_loss(c, agent, pairs, zeros)[0])(critic)
                return {**actor_diag, **critic_diag}, g_actor, g_critic

            diag, g_actor, g_critic = gradients(actor, critic)
            norms = {**{f"actor/{k}": v for k, v in _kernel_norms(g_actor).items()},
                     **{f"critic/{k}": v for k, v in _kernel_norms(g_critic).items()}}
            for layer, norm in norms.items():
                net, name = layer.split("/", 1)
                rate, window = (diag.get(f"{net}/diagnostics/{name}/{kind}") for kind in ("rate", "window"))
                rows.append(dict(gain=gain, beta=beta, layer=layer, grad_norm=norm,
                                 rate=None if rate is None else float(rate),
                                 window=None if window is None else float(window)))
    return rows


def initial_saturation(env_name: str, gains, seeds: int, batch: int, seed: int = 0,
                       tiny: bool = False) -> list[dict]:
    """One row per init_gain: the initial actors' action saturation (`losses.action_saturation`, the training
    metric `actor/saturation`) and mean |a|, each a list over `seeds` initialisations (keys 0 .. seeds - 1), on
    the observations of `measure` for `seed`."""
    import jax
    import jax.numpy as jnp

    from jsnn.agents import make_agent
    from jsnn.losses import action_saturation

    env, bounds, obs, preset = _setup(env_name, batch, seed, tiny)
    rows = []
    for gain in gains:
        agent = make_agent(preset.replace(init_gain=gain), env.action_size, bounds)
        saturation, mean_abs = [], []
        for k in range(seeds):
            actor, _ = agent.init(jax.random.PRNGKey(k), env.observation_size)
            rep = agent.act(actor, obs)[1]
            saturation.append(float(action_saturation(agent, rep)))
            mean_abs.append(float(jnp.mean(jnp.abs(agent.action_of(rep)))))
        rows.append(dict(gain=gain, saturation=saturation, mean_abs=mean_abs))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--betas", type=float, nargs="+", default=[100.0, 1.0])
    p.add_argument("--gains", type=float, nargs="+", default=[1.0, 3.0])
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--saturation-seeds", type=int, default=3, help="initialisations for the saturation table")
    p.add_argument("--tiny", action="store_true", help="16-unit layers and T = 5 (a smoke run)")
    args = p.parse_args(argv)
    if args.batch < 1:
        p.error("--batch must be >= 1")
    rows = measure(args.env, args.gains, args.betas, args.batch, args.seed, args.tiny)
    print(f"{args.env}, batch {args.batch}, observations uniform within models/{args.env}-ddpg's bounds; "
          f"kernel-gradient norms of E17 (actor) and E16 against y = 0 (critic)")
    print("| init_gain | beta | layer | spike rate | surrogate window | grad norm |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cells = ["-" if r[k] is None else f"{r[k]:.4f}" for k in ("rate", "window")]
        print(f"| {r['gain']:g} | {r['beta']:g} | {r['layer']} | {cells[0]} | {cells[1]} | {r['grad_norm']:.3g} |")
    if args.saturation_seeds > 0:
        print(f"\nInitial actors ({args.saturation_seeds} seeds, the batch above): action saturation (|a| > 0.99) "
              "and mean |a|, per seed")
        print("| init_gain | saturation | mean abs(a) |")
        print("|---|---|---|")
        for r in initial_saturation(args.env, args.gains, args.saturation_seeds, args.batch, args.seed, args.tiny):
            print(f"| {r['gain']:g} | {', '.join(f'{v:.3f}' for v in r['saturation'])} "
                  f"| {', '.join(f'{v:.3f}' for v in r['mean_abs'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
