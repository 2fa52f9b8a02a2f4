"""Deterministic, batched policy evaluation (SPEC section 4 protocol; reused by the robustness grids).

`rollout` runs ONE episode of at most `episode_length` steps with no exploration noise and no auto-reset,
masking rewards after termination; callers vmap it over episodes, seeds, parameter snapshots, sensor-noise
settings and physics variants, so a whole evaluation is one program. It also accumulates per-dimension
observation statistics of the unperturbed true observations (min, max: the bounds of E11; sum |S|: the
magnitudes of E19).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
from flax import struct

Params = Any
Observe = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]  # (key, obs, t) -> what the agent sees


@struct.dataclass
class EpisodeResult:
    episode_return: jax.Array
    length: jax.Array
    obs_min: jax.Array  # [d], over the steps of the episode (true observations)
    obs_max: jax.Array
    obs_abs_sum: jax.Array
    obs_count: jax.Array


def rollout(env, policy: Callable[[Params, jax.Array], jax.Array], params: Params, key: jax.Array,
            episode_length: int, observe: Optional[Observe] = None, model: Any = None) -> EpisodeResult:
    """One deterministic episode of `policy(params, obs[1, d]) -> action[1, n_act]` on the unbatched `env`.

    `observe(key, obs, t)` transforms what the agent sees (sensor noise, SPEC section 6) without touching the
    simulator; `model` is an optional physics variant (one slice of a batched mjx.Model).
    """
    k_reset, k_obs = jax.random.split(key)
    state = env.reset(k_reset, model=model) if model is not None else env.reset(k_reset)
    d = env.observation_size
    init = (state, jnp.ones((), jnp.float32), jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32),
            jnp.full((d,), jnp.inf), jnp.full((d,), -jnp.inf), jnp.zeros((d,)), jnp.zeros((), jnp.int32))

    def step(carry, t):
        state, alive, ret, length, lo, hi, abs_sum, count = carry
        obs = state.obs
        seen = observe(jax.random.fold_in(k_obs, t), obs, t) if observe is not None else obs
        action = policy(params, seen[None])[0]
        live = alive > 0
        lo = jnp.where(live, jnp.minimum(lo, obs), lo)
        hi = jnp.where(live, jnp.maximum(hi, obs), hi)
        abs_sum = abs_sum + jnp.where(live, jnp.abs(obs), 0.0)
        count = count + live.astype(jnp.int32)
        nxt = env.step(state, action, model=model) if model is not None else env.step(state, action)
        ret = ret + alive * jnp.where(live, nxt.reward, 0.0)
        length = length + live.astype(jnp.int32)
        alive = alive * (1.0 - nxt.done)
        return (nxt, alive, ret, length, lo, hi, abs_sum, count), None

    (_, _, ret, length, lo, hi, abs_sum, count), _ = jax.lax.scan(step, init, jnp.arange(episode_length))
    return EpisodeResult(ret, length, lo, hi, abs_sum, count)


def make_evaluator(env, agent, episode_length: int):
    """A jitted `evaluate(actor_params [..., leaves], keys [..., episodes, 2]) -> EpisodeResult [..., episodes]`.

    The leading axes of `keys` beyond the last are matched with the leading axes of the parameters (e.g.
    [snapshots, seeds]); every episode of every parameter set runs in one batched rollout (on the CPU at most
    ``envs.cpu_batch_limit(env)`` of them, else a clear error: envs/cpu_batch.py).
    """
    policy = lambda p, obs: agent.act(p, obs)[0]

    def one_params(params, keys):
        return jax.vmap(lambda k: rollout(env, policy, params, k, episode_length))(keys)

    def evaluate(params, keys):
        from envs import check_cpu_batch

        typed = jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)
        check_cpu_batch(env, math.prod(keys.shape if typed else keys.shape[:-1]), "evaluation",
                        "evaluate fewer episodes or seeds at once")
        fn = one_params
        for _ in range(keys.ndim - 2):
            fn = jax.vmap(fn)
        return fn(params, keys)

    return jax.jit(evaluate)


def summarise_bounds(results: EpisodeResult) -> dict[str, jax.Array]:
    """Per-dimension min, max and mean |S| over all episodes in `results` (E11 bounds, E19 magnitudes m_i)."""
    d = results.obs_min.shape[-1]
    lo = jnp.min(results.obs_min.reshape(-1, d), axis=0)
    hi = jnp.max(results.obs_max.reshape(-1, d), axis=0)
    mean_abs = jnp.sum(results.obs_abs_sum.reshape(-1, d), axis=0) / jnp.maximum(jnp.sum(results.obs_count), 1)
    return {"s_min": lo, "s_max": hi, "mean_abs": mean_abs}
