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
    """E16: mean (Q(s, a) - y)^2. Returns (loss, aux with the mean Q)."""
    q = agent.q(critic_params, batch.obs, batch.action)
    return jnp.mean((q - target) ** 2), {"q_mean": jnp.mean(q)}


def actor_loss(actor_params: Params, agent: Agent, critic_params: Params, obs: jax.Array):
    """E17: -mean Q(s, mu(s)). Returns (loss, aux with `actor/saturation`: the fraction of action components with
    |a| > 0.99, where tanh's gradient has all but vanished)."""
    _, rep = agent.act(actor_params, obs)
    return -jnp.mean(agent.q(critic_params, obs, rep)), {"actor/saturation": action_saturation(agent, rep)}


def layer_diagnostics(agent: Agent, actor_params: Params, critic_params: Params, batch: Transition):
    """The spiking layers' diagnostics (jsnn.networks: spike rate, surrogate window) of the actor on s and the
    critic on (s, a) of `batch`, as {"actor/<layer>/rate": ..., "critic/<layer>/window": ...}; {} for DDPG.
    Measured outside the losses (once per vector step, `Trainer.learn`): inside them they cost every update a
    read of each layer's spikes and voltages."""
    _, actor_diag = agent.act_with_diagnostics(actor_params, batch.obs)
    _, critic_diag = agent.q_with_diagnostics(critic_params, batch.obs, batch.action)
    return jax.lax.stop_gradient({**actor_diag, **critic_diag})


def action_saturation(agent: Agent, rep: jax.Array) -> jax.Array:
    """The fraction of action components of `rep` with |a| > SATURATED (no gradient)."""
    return jnp.mean(jnp.abs(jax.lax.stop_gradient(agent.action_of(rep))) > SATURATED)


def sequential_gradients(agent: Agent, actor: Params, target_actor: Params, critic: Params, target_critic: Params,
                         batch: Transition, gamma: float):
    """E15-E17 one network pass after another (td_target, critic_loss, actor_loss). Returns (critic loss,
    critic aux, critic gradients, actor_step) where actor_step(updated critic) -> (actor loss, actor aux, actor
    gradients): E17 is taken against the critic after its update. `paired_gradients` has the same interface."""
    target = td_target(agent, target_actor, target_critic, batch, gamma)
    (c_loss, c_aux), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(critic, agent, batch, target)

    def actor_step(updated_critic):
        (a_loss, a_aux), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(actor, agent, updated_critic,
                                                                               batch.obs)
        return a_loss, a_aux, a_grads

    return c_loss, c_aux, c_grads, actor_step


def _pair(first: Params, second: Params) -> Params:
    """Two parameter sets (or arrays) of one shape stacked on a new leading axis of 2."""
    return jax.tree.map(lambda a, b: jnp.stack([a, b]), first, second)


def paired_gradients(agent: Agent, actor: Params, target_actor: Params, critic: Params, target_critic: Params,
                     batch: Transition, gamma: float):
    """E15-E17 with the mutually independent network passes batched in pairs, so each pair costs the kernel
    launches of one pass (a latency-bound GPU update): the target actor on s' with the actor on s (whose vjp is
    kept for E17), then the target critic on (s', mu'(s')) with the critic on (s, a). The same numbers as
    td_target + critic_loss + actor_loss to float rounding; the price is the wasted half of each paired backward.
    Returns what `sequential_gradients` returns.
    """
    obs_pair = jnp.stack([batch.next_obs, batch.obs])

    def act_pair(actor_params):
        return jax.vmap(agent.act)(_pair(target_actor, actor_params), obs_pair)[1]

    reps, act_vjp = jax.vjp(act_pair, actor)
    next_rep, rep = jax.lax.stop_gradient(reps[0]), reps[1]

    def critic_pair_loss(critic_params):
        q = jax.vmap(agent.q)(_pair(target_critic, critic_params), obs_pair, jnp.stack([next_rep, batch.action]))
        target = jax.lax.stop_gradient(batch.reward + gamma * (1.0 - batch.terminated) * q[0])  # E15
        return jnp.mean((q[1] - target) ** 2), {"q_mean": jnp.mean(q[1])}

    (c_loss, c_aux), c_grads = jax.value_and_grad(critic_pair_loss, has_aux=True)(critic)

    def actor_step(updated_critic):
        a_loss, d_rep = jax.value_and_grad(lambda r: -jnp.mean(agent.q(updated_critic, batch.obs, r)))(
            jax.lax.stop_gradient(rep))
        (a_grads,) = act_vjp(jnp.stack([jnp.zeros_like(d_rep), d_rep]))
        return a_loss, {"actor/saturation": action_saturation(agent, rep)}, a_grads

    return c_loss, c_aux, c_grads, actor_step


GRADIENTS = {"sequential": sequential_gradients, "paired": paired_gradients}  # by TrainConfig.update_schedule


def polyak(params: Params, target: Params, tau: float) -> Params:
    """E18: theta' <- tau theta + (1 - tau) theta'."""
    return optax.incremental_update(params, target, tau)


def torch_rmsprop(learning_rate: float, decay: float = 0.99, eps: float = 1e-8) -> optax.GradientTransformation:
    """RMSProp with PyTorch semantics (SPEC section 4): v <- decay v + (1 - decay) g^2, starting at v = 0;
    step = -lr g / (sqrt(v) + eps), eps outside the square root; no momentum, not centred."""
    return optax.rmsprop(learning_rate, decay=decay, eps=eps, initial_scale=0.0, eps_in_sqrt=False,
                         centered=False, momentum=None)
