"""jsnn's DDPG update against the study's own stack: Stable-Baselines3's DDPG train step (PyTorch), update for
update, from the same parameters on the same batches (SPEC section 4: E15-E18, RMSProp with PyTorch
semantics, critic before actor, Polyak after both). Skipped where the peers (torch, SB3) are not installed:
`pip install -e ".[dev,peers]"`."""

from __future__ import annotations

import numpy as np
import pytest

from scripts import load_script

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("gymnasium.envs.mujoco")

UPDATES = 25


def _linears(sequential):
    return [m for m in sequential if isinstance(m, torch.nn.Linear)]


def _to_torch(flax_params, sequential):
    """Copy a jsnn MLP's TorchDense_k layers into the Linear layers of an SB3 nn.Sequential (weight = kernel.T)."""
    with torch.no_grad():
        for k, linear in enumerate(_linears(sequential)):
            dense = flax_params[f"TorchDense_{k}"]["Dense_0"]
            linear.weight.copy_(torch.as_tensor(np.asarray(dense["kernel"]).T.copy()))
            linear.bias.copy_(torch.as_tensor(np.asarray(dense["bias"]).copy()))


def _flat_torch(sequential):
    return np.concatenate([np.concatenate([lin.weight.detach().numpy().T.ravel(), lin.bias.detach().numpy()])
                           for lin in _linears(sequential)])


def _flat_jsnn(flax_params):
    layers = sorted(flax_params, key=lambda name: int(name.split("_")[1]))
    return np.concatenate([np.concatenate([np.asarray(flax_params[n]["Dense_0"]["kernel"]).ravel(),
                                           np.asarray(flax_params[n]["Dense_0"]["bias"])]) for n in layers])


def test_ddpg_updates_match_stable_baselines3():
    import gymnasium as gym
    import jax
    import jax.numpy as jnp
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.replay import Transition
    from jsnn.train import TrainState, make_train

    cfg = config_lib.load("ddpg", "hopper", overrides=["envs_per_seed=1"])
    agent = make_agent(cfg, 3)
    trainer = make_train(cfg, None, agent)
    actor, critic = agent.init(jax.random.PRNGKey(3), 11)
    state = TrainState(actor=actor, critic=critic, target_actor=actor, target_critic=critic,
                       actor_opt=trainer.optimizer.init(actor), critic_opt=trainer.optimizer.init(critic),
                       replay=None, env_state=None, noise=None, key=None, steps=jnp.zeros((), jnp.int32),
                       updates=jnp.zeros((), jnp.int32))
    update = jax.jit(trainer.update_on_batch)

    env = gym.make("Hopper-v4")
    peer = load_script("experiments/peers/sb3_ddpg.py")
    model = peer.make_model(env, buffer_size=1000, learning_starts=0, device="cpu", seed=0)
    model.set_logger(configure(None, []))  # train() logs its losses; no output
    torch.set_num_threads(1)
    _to_torch(actor, model.actor.mu)
    _to_torch(actor, model.actor_target.mu)
    _to_torch(critic, model.critic.qf0)
    _to_torch(critic, model.critic_target.qf0)
    np.testing.assert_array_equal(_flat_torch(model.critic.qf0), _flat_jsnn(critic))

    rng = np.random.default_rng(0)
    b = cfg.batch_size
    batches = []
    for _ in range(UPDATES):
        obs, next_obs = (rng.normal(0, 1, (b, 11)).astype(np.float32) for _ in range(2))
        batches.append(dict(obs=obs, next_obs=next_obs, action=rng.uniform(-1, 1, (b, 3)).astype(np.float32),
                            reward=rng.normal(1, 1, b).astype(np.float32),
                            terminated=(rng.uniform(size=b) < 0.2).astype(np.float32)))

    served = []

    def sample(batch_size, env=None):
        d = batches[len(served)]
        served.append(batch_size)
        t = lambda x: torch.as_tensor(x)
        fields = dict(observations=t(d["obs"]), actions=t(d["action"]), next_observations=t(d["next_obs"]),
                      dones=t(d["terminated"][:, None]), rewards=t(d["reward"][:, None]))
        if "discounts" in ReplayBufferSamples._fields:
            fields["discounts"] = None
        return ReplayBufferSamples(**fields)

    model.replay_buffer.sample = sample
    start = {"actor": _flat_jsnn(actor), "critic": _flat_jsnn(critic)}
    for d in batches:
        state, _ = update(state, Transition(**{k: jnp.asarray(v) for k, v in d.items()}))
        model.train(gradient_steps=1, batch_size=b)
    assert served == [b] * UPDATES
    for name, ours, theirs in (("actor", state.actor, model.actor.mu), ("critic", state.critic, model.critic.qf0),
                               ("target actor", state.target_actor, model.actor_target.mu),
                               ("target critic", state.target_critic, model.critic_target.qf0)):
        ours, theirs = _flat_jsnn(ours), _flat_torch(theirs)
        moved = np.max(np.abs(theirs - start[name.split()[-1]]))
        print(f"{name}: max |jsnn - sb3| {np.max(np.abs(ours - theirs)):.3g}, max change over the updates {moved:.3g}")
        assert moved > 1e-3, (name, moved)  # the updates did move the parameters
        # the two stacks agree to 0.1 % of how far the parameters moved over the updates
        assert np.max(np.abs(ours - theirs)) <= 1e-3 * moved, (name, np.max(np.abs(ours - theirs)), moved)
