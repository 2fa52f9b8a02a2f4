"""Batched training/evaluation wrapper (SPEC section 5: 1000-step limit as truncation).

:class:`BatchedEnv` vmaps an :class:`envs.core.MjxEnv` over ``num_envs`` copies and adds

* the time limit as TRUNCATION: ``info["truncation"] = 1`` where this step reached ``episode_length``
  without terminating; ``state.done`` stays termination-only (so learners bootstrap through
  truncations); ``info["episode_done"] = terminated or truncated``;
* ``info["final_obs"]``: the true next observation of this transition, before any auto-reset (what a
  replay buffer needs as s');
* auto-reset to a FRESH random start for each new episode, from a per-environment PRNG key kept in
  ``info["rng"]`` (unlike brax's AutoResetWrapper, which reuses the cached first state);
* running ``info["episode_return"]`` / ``info["episode_length"]`` (0 at the start of an episode) and
  ``metrics["completed_return"]`` / ``metrics["completed_length"]``: return and length of the episode that
  ended at this step where ``episode_done``, else 0.

After an auto-reset, ``state.obs`` and ``state.pipeline_state`` are those of the new episode while
``state.reward``, ``state.done``, ``metrics`` (reward terms) and ``info["final_obs"]`` describe the
transition that just ended.

Physics variants: ``model`` (at construction or per call) is an ``mjx.Model`` that is either unbatched
(shared by all environments) or batched with a leading axis of V variants
(:func:`envs.perturb.make_batched_model`); with V variants ``num_envs`` must be a multiple of V and
environment ``i`` runs variant ``i // (num_envs // V)`` (contiguous blocks, see :meth:`variant_index`).
Nothing is gathered per environment: an outer vmap runs over the variants and an inner one over the
environments of each variant.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from mujoco import mjx

WRAPPER_INFO_KEYS = ("rng", "truncation", "final_obs", "episode_done", "episode_return",
                     "episode_length")


def num_variants(model: Optional[mjx.Model]) -> Optional[int]:
    """V for a batched model (leading axis), None for an unbatched one or None."""
    if model is None:
        return None
    mass = model.body_mass
    if mass.ndim == 1:
        return None
    if mass.ndim == 2:
        return int(mass.shape[0])
    raise ValueError(f"model.body_mass has shape {mass.shape}: expected an unbatched model or one "
                     "batched along a single leading axis")


class BatchedEnv:
    """``num_envs`` environments stepped together, with truncation and fresh auto-reset.

    Args:
      env: an :class:`envs.core.MjxEnv` (``envs.make(...)``).
      num_envs: batch size B; states and actions carry a leading [B] axis.
      episode_length: time limit in steps (SPEC section 5: 1000); reaching it is a truncation.
      model: default physics for all calls (unbatched, or batched with V | B variants).
    """

    def __init__(self, env, num_envs: int, episode_length: int = 1000,
                 model: Optional[mjx.Model] = None):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if int(episode_length) < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        self.env = env
        self.num_envs = int(num_envs)
        self.episode_length = int(episode_length)
        self.model = model
        self._check_model(model)

    # ------------------------------------------------------------------ interface
    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def dt(self) -> float:
        return self.env.dt

    @property
    def backend(self) -> str:
        return self.env.backend

    @property
    def unwrapped(self):
        return self.env

    def variant_index(self, model: Optional[mjx.Model] = None) -> np.ndarray:
        """[num_envs] index of the physics variant each environment runs (0 without variants)."""
        v = num_variants(self._resolve(model))
        if v is None:
            return np.zeros(self.num_envs, np.int32)
        return np.repeat(np.arange(v, dtype=np.int32), self.num_envs // v)

    # ------------------------------------------------------------------ helpers
    def _resolve(self, model):
        return self.model if model is None else model

    def _check_model(self, model):
        v = num_variants(model)
        if v is not None and self.num_envs % v:
            raise ValueError(f"num_envs={self.num_envs} is not a multiple of the {v} physics variants")
        return v

    def _map(self, fn, model, *batched):
        """Apply fn(*per_env_args, model_slice) over the batch, per variant block."""
        v = self._check_model(model)
        if v is None:
            return jax.vmap(lambda *a: fn(*a, model))(*batched)
        k = self.num_envs // v
        split = lambda x: x.reshape((v, k) + x.shape[1:])
        merge = lambda x: x.reshape((v * k,) + x.shape[2:])
        blocks = jax.tree.map(split, batched)
        inner = jax.vmap(lambda m, *a: jax.vmap(lambda *b: fn(*b, m))(*a))
        out = inner(model, *blocks)
        return jax.tree.map(merge, out)

    # ------------------------------------------------------------------ reset / step
    def _reset_one(self, key, model):
        key, sub = jax.random.split(key)
        state = self.env.reset(sub, model)
        info = dict(state.info)
        info.update(rng=key, truncation=jnp.zeros((), jnp.float32), final_obs=state.obs,
                    episode_done=jnp.zeros((), jnp.float32),
                    episode_return=jnp.zeros((), jnp.float32),
                    episode_length=jnp.zeros((), jnp.int32))
        metrics = dict(state.metrics)
        metrics.update(completed_return=jnp.zeros((), jnp.float32),
                       completed_length=jnp.zeros((), jnp.int32))
        return state.replace(info=info, metrics=metrics)

    def reset(self, key: jax.Array, model: Optional[mjx.Model] = None) -> State:
        """[num_envs] fresh random starts (each environment gets its own key)."""
        keys = jax.random.split(key, self.num_envs)
        return self._map(self._reset_one, self._resolve(model), keys)

    def _step_one(self, state, action, model):
        key, reset_key = jax.random.split(state.info["rng"])
        nstate = self.env.step(state, action, model)
        ep_return = state.info["episode_return"] + nstate.reward
        ep_length = state.info["episode_length"] + 1
        terminated = nstate.done > 0
        truncated = (ep_length >= self.episode_length) & ~terminated
        episode_done = terminated | truncated

        # MjxEnv.reset_for_step (no mj_forward where it is not needed); an env with reset alone (a toy) resets
        fresh = getattr(self.env, "reset_for_step", self.env.reset)(reset_key, model)
        pick = lambda new, old: jnp.where(episode_done, new, old)
        pipeline_state = jax.tree.map(pick, fresh.pipeline_state, nstate.pipeline_state)
        info = dict(nstate.info)
        info.update(rng=key, truncation=truncated.astype(jnp.float32), final_obs=nstate.obs,
                    episode_done=episode_done.astype(jnp.float32),
                    episode_return=jnp.where(episode_done, 0.0, ep_return).astype(jnp.float32),
                    episode_length=jnp.where(episode_done, 0, ep_length).astype(jnp.int32))
        metrics = dict(nstate.metrics)
        metrics.update(completed_return=jnp.where(episode_done, ep_return, 0.0).astype(jnp.float32),
                       completed_length=jnp.where(episode_done, ep_length, 0).astype(jnp.int32))
        return nstate.replace(pipeline_state=pipeline_state, obs=pick(fresh.obs, nstate.obs),
                              info=info, metrics=metrics)

    def step(self, state: State, actions: jax.Array, model: Optional[mjx.Model] = None) -> State:
        """Step all environments with ``actions`` [num_envs, action_size]."""
        actions = jnp.asarray(actions)
        expected = (self.num_envs, self.env.action_size)
        if actions.shape != expected:
            raise ValueError(f"BatchedEnv.step: actions must have shape {expected} "
                             f"(num_envs, action_size), got {tuple(actions.shape)}")
        return self._map(self._step_one, self._resolve(model), state, actions)
