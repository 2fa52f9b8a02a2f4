"""Exploration noise for DDPG and FS-DDPG (SPEC section 4): Ornstein-Uhlenbeck and Gaussian.

Pure functions over an explicit state (one row per environment), reset at each episode start.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class NoiseParams:
    """kind: "ou" or "gaussian" (static). OU: x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)."""

    sigma: float
    theta: float = 0.15
    mu: float = 0.0
    dt: float = 0.01
    kind: str = struct.field(pytree_node=False, default="ou")


def noise_init(num_envs: int, action_size: int) -> jax.Array:
    """Initial noise state: zeros (SB3's OrnsteinUhlenbeckActionNoise starts at 0)."""
    return jnp.zeros((num_envs, action_size), jnp.float32)


def noise_sample(key: jax.Array, state: jax.Array, params: NoiseParams) -> tuple[jax.Array, jax.Array]:
    """Advance the noise one step. Returns (new state, noise sample), both [num_envs, action_size]."""
    eps = jax.random.normal(key, state.shape, state.dtype)
    if params.kind == "gaussian":
        sample = params.sigma * eps
        return state, sample
    if params.kind == "ou":
        x = state + params.theta * (params.mu - state) * params.dt + params.sigma * jnp.sqrt(params.dt) * eps
        return x, x
    raise ValueError(f"unknown noise kind {params.kind!r}; known: 'ou', 'gaussian'")


def noise_reset(state: jax.Array, episode_done: jax.Array) -> jax.Array:
    """Reset the rows whose episode just ended (OU restarts at zero for the next episode)."""
    return jnp.where(episode_done[:, None] > 0, jnp.zeros_like(state), state)
