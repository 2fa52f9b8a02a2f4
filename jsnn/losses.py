"""Pure loss functions and the parameter updates of the off-policy actor-critic (SPEC section 4, E15-E18)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax

from jsnn.agents import Agent
from jsnn.replay import Transition

Params = Any
SATURATED = 0.99  # |action| above which tanh'(x) < 0.02: the actor's gradient through it has all but vanished


def td_target(agent: Agent, target_actor: Params, target_critic: Params, batch: Transition, gamma: float) -> jax.Array:
    """E15: y = r + gamma (1 - terminated) Q'(s', mu'(s')). Truncated transitions bootstrap (terminated = 0)."""
    _, next_rep = agent.act(target_actor, batch.next_obs)
    next_q = agent.q(target_critic, batch.next_obs, next_rep)
    return jax.lax.stop_gradient(batch.reward + gamma * (1.0 - batch.terminated) * next_q)


def critic_loss(critic_params: Params, agent: Agent, batch: Transition, target: jax.Array):
    """E16: mean (Q(s, a) - y)^2. Returns (loss, aux with the mean Q and the critic's diagnostics)."""
    q, diag = agent.q_with_diagnostics(critic_params, batch.obs, batch.action)
    return jnp.mean((q - target) ** 2), {"q_mean": jnp.mean(q), **diag}


def actor_loss(actor_params: Params, agent: Agent, critic_params: Params, obs: jax.Array):
    """E17: -mean Q(s, mu(s)). Returns (loss, the actor's diagnostics and `actor/saturation`: the fraction of
    action components with |a| > 0.99, where tanh's gradient has all but vanished)."""
    rep, diag = agent.act_with_diagnostics(actor_params, obs)
    saturation = jnp.mean(jnp.abs(jax.lax.stop_gradient(agent.action_of(rep))) > SATURATED)
    return -jnp.mean(agent.q(critic_params, obs, rep)), {**diag, "actor/saturation": saturation}


def polyak(params: Params, target: Params, tau: float) -> Params:
    """E18: theta' <- tau theta + (1 - tau) theta'."""
    return optax.incremental_update(params, target, tau)


def torch_rmsprop(learning_rate: float, decay: float = 0.99, eps: float = 1e-8) -> optax.GradientTransformation:
    """RMSProp with PyTorch semantics (SPEC section 4): v <- decay v + (1 - decay) g^2, starting at v = 0;
    step = -lr g / (sqrt(v) + eps), eps outside the square root; no momentum, not centred."""
    return optax.rmsprop(learning_rate, decay=decay, eps=eps, initial_scale=0.0, eps_in_sqrt=False,
                         centered=False, momentum=None)
