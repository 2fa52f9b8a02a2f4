"""Sensor noise for the robustness evaluation (SPEC section 6, E19-E21). Observation-only: these
functions map an observation to what the agent sees; the simulator state is never touched.

    E19 magnitude : m_i = mean |S_i| over unperturbed rollouts; M_i = m_i rounded DOWN to its first
                    significant digit (0.0974 -> 0.09, 2.37 -> 2, 13.5 -> 10)
    E20 AWGN      : S~_i = S_i + Z, Z ~ N(0, sigma_i^2), sigma_i^2 = c * M_i   (c scales the VARIANCE)
    E21 impulse   : with probability p, S~_i = sign(S_i) * c * M_i, else S~_i = S_i

Noise is drawn independently per affected index, per step, per episode (a fresh key per call).
A :class:`SensorNoise` holds only arrays (kind, mask, c, p), so a grid of settings is a stacked
``SensorNoise`` and ``jax.vmap(apply_sensor_noise, in_axes=(0, 0, 0, None))`` evaluates all of it in one
compiled program (no recompilation per grid point).
"""

from __future__ import annotations

from typing import Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

NONE, AWGN, IMPULSE = 0, 1, 2


@struct.dataclass
class SensorNoise:
    """One sensor-noise setting (a pytree of arrays; stack several to make a grid).

    Attributes:
      kind: int32 scalar: 0 none, 1 AWGN (E20), 2 impulse (E21).
      mask: float32 [obs_dim], 1 on the affected observation indices (SPEC section 5 order).
      c: float32 scalar, the E20/E21 coefficient (variance scale for AWGN, amplitude for impulse).
      p: float32 scalar, the impulse probability (unused by AWGN).
    """

    kind: jax.Array
    mask: jax.Array
    c: jax.Array
    p: jax.Array

    @staticmethod
    def _mask(indices: Sequence[int], obs_dim: int) -> np.ndarray:
        idx = np.asarray(list(indices), dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= obs_dim):
            raise ValueError(f"noise indices {idx.tolist()} out of range for obs_dim={obs_dim}")
        mask = np.zeros(obs_dim, np.float32)
        mask[idx] = 1.0
        return mask

    @classmethod
    def none(cls, obs_dim: int) -> "SensorNoise":
        """No noise (the unperturbed reference point of a grid)."""
        return cls(kind=jnp.asarray(NONE, jnp.int32), mask=jnp.zeros(obs_dim, jnp.float32),
                   c=jnp.asarray(0.0, jnp.float32), p=jnp.asarray(0.0, jnp.float32))

    @classmethod
    def awgn(cls, indices: Sequence[int], c: float, obs_dim: int) -> "SensorNoise":
        """E20 on ``indices``: sigma_i^2 = c * M_i."""
        if c < 0:
            raise ValueError(f"AWGN variance coefficient c must be >= 0, got {c}")
        return cls(kind=jnp.asarray(AWGN, jnp.int32), mask=jnp.asarray(cls._mask(indices, obs_dim)),
                   c=jnp.asarray(c, jnp.float32), p=jnp.asarray(0.0, jnp.float32))

    @classmethod
    def impulse(cls, indices: Sequence[int], c: float, p: float, obs_dim: int) -> "SensorNoise":
        """E21 on ``indices``: with probability p, S~_i = sign(S_i) * c * M_i."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"impulse probability p must be in [0, 1], got {p}")
        return cls(kind=jnp.asarray(IMPULSE, jnp.int32), mask=jnp.asarray(cls._mask(indices, obs_dim)),
                   c=jnp.asarray(c, jnp.float32), p=jnp.asarray(p, jnp.float32))


def stack_noise(settings: Sequence[SensorNoise]) -> SensorNoise:
    """Stack settings into a grid with a leading axis (``jax.vmap`` over it)."""
    if not settings:
        raise ValueError("stack_noise needs at least one setting")
    return jax.tree.map(lambda *x: jnp.stack(x), *settings)


def apply_sensor_noise(key: jax.Array, obs: jax.Array, noise: SensorNoise,
                       magnitudes: jax.Array) -> jax.Array:
    """What the agent sees: ``obs`` [..., obs_dim] with E20/E21 noise on the masked indices.

    Pure and jit/vmap friendly: ``kind`` selects the branch with ``jnp.where`` (no Python control
    flow), so a stacked grid of ``SensorNoise`` vmaps without recompiling. One draw per element of
    ``obs`` (independent per index, per step, per environment when ``obs`` is batched).
    ``sign(0) = 0``: an impulse on an exactly-zero reading yields 0, as E21 is written.
    ``magnitudes`` M [obs_dim] (E19, :func:`magnitudes`).
    """
    obs = jnp.asarray(obs)
    mags = jnp.asarray(magnitudes, obs.dtype)
    k_gauss, k_hit = jax.random.split(key)
    sigma = jnp.sqrt(jnp.maximum(noise.c * mags, 0.0))  # E20: variance c * M_i
    gaussian = obs + sigma * jax.random.normal(k_gauss, obs.shape, obs.dtype)
    hit = jax.random.uniform(k_hit, obs.shape) < noise.p
    impulse = jnp.where(hit, jnp.sign(obs) * noise.c * mags, obs)  # E21
    noisy = jnp.where(noise.kind == AWGN, gaussian, jnp.where(noise.kind == IMPULSE, impulse, obs))
    return jnp.where(noise.mask > 0, noisy, obs).astype(obs.dtype)


def round_down_first_digit(m: Union[float, np.ndarray]) -> np.ndarray:
    """E19 rounding: m rounded DOWN to its first significant digit (0.0974 -> 0.09, 2.37 -> 2,
    13.5 -> 10). Zeros (and non-finite entries) map to 0."""
    m = np.asarray(m, np.float64)
    out = np.zeros_like(m)
    ok = np.isfinite(m) & (m > 0)
    e = np.floor(np.log10(m[ok]))
    scale = 10.0 ** e
    # relative epsilon so that decimal values keep their digit: 0.3 is 2.9999...e-1 in binary, and a float32
    # mean (evaluate.py's) 0.7 is 0.69999999 in float64; 1e-6 is above float32's rounding (6e-8)
    digit = np.floor(m[ok] / scale * (1.0 + 1e-6))
    digit = np.clip(digit, 1.0, 9.0)
    out[ok] = digit * scale
    return out


def magnitudes(observations: jax.Array) -> np.ndarray:
    """E19: M_i from observations [..., obs_dim] of unperturbed rollouts (all leading axes are
    averaged: steps, episodes, seeds). Returns float64 numpy [obs_dim]; an index whose mean |S_i| is 0
    gets M_i = 0 (noise on it then does nothing) rather than NaN."""
    obs = np.asarray(observations, np.float64)
    if obs.ndim < 1 or obs.shape[-1] == 0:
        raise ValueError(f"observations must be [..., obs_dim], got shape {obs.shape}")
    m = np.mean(np.abs(obs.reshape(-1, obs.shape[-1])), axis=0)
    return round_down_first_digit(m)


def collect_observations(benv, policy, key: jax.Array, num_steps: int, params=None) -> jax.Array:
    """Observations [num_steps, num_envs, obs_dim] of ``policy(params, obs) -> actions`` rolled out in
    a :class:`envs.wrappers.BatchedEnv` (auto-resets included), for :func:`magnitudes`. One jit."""

    @jax.jit
    def run(key):
        state = benv.reset(key)

        def body(state, _):
            actions = policy(params, state.obs)
            nxt = benv.step(state, actions)
            return nxt, state.obs

        _, obs = jax.lax.scan(body, state, None, length=num_steps)
        return obs

    return run(key)
