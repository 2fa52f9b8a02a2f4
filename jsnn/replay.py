"""A circular replay buffer held on the device as a pytree of arrays, with uniform sampling (SPEC section 4)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One transition. `action` is what the critic consumes: the executed action (DDPG) or the noisy
    temporal action content [T, n_act] (FS-DDPG, SPEC section 3). `terminated` excludes time-limit
    truncation, which bootstraps (E15)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


@struct.dataclass
class ReplayBuffer:
    data: Transition  # every leaf has leading axis [capacity]
    position: jax.Array  # next row to write
    size: jax.Array  # rows filled so far (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def replay_init(capacity: int, example: Transition) -> ReplayBuffer:
    """An empty buffer of `capacity` rows shaped like the single (unbatched) transition `example`."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def replay_add(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Insert a batch of transitions (leading axis n <= capacity), overwriting the oldest rows when full."""
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    cap = buffer.capacity
    chex.assert_tree_shape_prefix(batch, (n,))
    if n > cap:
        raise ValueError(f"replay_add: a batch of {n} transitions exceeds the buffer capacity {cap}")
    rows = (buffer.position + jnp.arange(n)) % cap
    data = jax.tree.map(lambda d, b: d.at[rows].set(b.astype(d.dtype)), buffer.data, batch)
    return ReplayBuffer(data, (buffer.position + n) % cap, jnp.minimum(buffer.size + n, cap))


def replay_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` transitions drawn uniformly with replacement from the filled rows."""
    rows = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[rows], buffer.data)
