"""Run trained jsnn policies (spiking ones included) in Gymnasium's CPU MuJoCo (float64), on NumPy observations.

This is the check of the simulator against the real thing (issue 5): the same best models evaluated in MJX
(jsnn.evaluate) and in Gymnasium v4 should give the same returns; a large gap is a physics or observation
mismatch.

    models = jsnn.models.load_models("models/hopper-fsddpg")
    returns = evaluate_gymnasium(models, episodes=15, seed=0)      # [S, 15], deterministic policies

    act = make_act(models)                                          # jitted act(params, obs [1, d]) -> [1, n_act]
    ret, length, terminated = run_episode(make_gym_env("hopper"), act, models.actor_params_of(0), seed=3)

Episodes follow SPEC section 5: at most `episode_length` (1000) steps, the time limit being a truncation.
The policy sees float32 observations (what it was trained on) and its float32 action is passed to Gymnasium
unchanged (MuJoCo clips it to the ctrlrange, the control cost uses the raw action, as in MJX). A non-finite
action ends the episode as a termination, as in envs.MjxEnv.

`evaluate_gymnasium` steps all S x episodes environments in lockstep and calls one jitted, seed-vmapped policy
per step (1000 policy calls per evaluation instead of S x episodes x 1000); `lockstep=False` runs the
episodes one by one through `act(params, obs[1, d])`. Start states come from Gymnasium's own reset noise
(`env.reset(seed=...)`), or from `starts=(qpos, qvel)`, e.g. `mjx_starts(env, keys)`: the exact initial
states of an MJX evaluation with the same keys, for a paired per-episode comparison.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Callable, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

Params = Any

# jsnn env name -> Gymnasium id. The robot table (envs.robots.ROBOTS[*].gym_id) is the source of truth; this
# copy is a fallback for names the table does not know.
GYM_IDS = {
    "hopper": "Hopper-v4",
    "halfcheetah": "HalfCheetah-v4",
    "walker2d": "Walker2d-v4",
    "ant": "Ant-v4",
    "inverted_pendulum": "InvertedPendulum-v4",
}


def gym_id(env_name: str) -> str:
    """The Gymnasium id of a jsnn environment name ("hopper" -> "Hopper-v4")."""
    try:
        import envs

        return envs.get_spec(env_name).gym_id
    except ValueError:
        if env_name in GYM_IDS:
            return GYM_IDS[env_name]
        raise ValueError(f"no Gymnasium id for environment {env_name!r}; known: {sorted(GYM_IDS)}") from None


def make_gym_env(env_name: str):
    """`gymnasium.make(<id>)` (CPU MuJoCo), deprecation warnings about v4 silenced."""
    import gymnasium

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(gym_id(env_name))


def make_act(models) -> Callable[[Params, np.ndarray], jax.Array]:
    """The jitted deterministic `act(params, obs [1, d]) -> action [1, n_act]` of one seed's parameters.

    `models` is a jsnn.models.TrainedModels (or anything with `.agent`)."""
    agent = models.agent
    fn = jax.jit(lambda p, obs: agent.act(p, obs)[0])
    return lambda params, obs: fn(params, jnp.asarray(obs, jnp.float32))


def _act_all(models) -> Callable[[Params, np.ndarray], np.ndarray]:
    """jitted (stacked params [S], obs [S, B, d]) -> actions [S, B, n_act]."""
    agent = models.agent
    fn = jax.jit(jax.vmap(lambda p, obs: agent.act(p, obs)[0]))
    return lambda params, obs: np.asarray(fn(params, jnp.asarray(obs, jnp.float32)), np.float64)


def mjx_starts(env, keys) -> Tuple[np.ndarray, np.ndarray]:
    """The initial (qpos, qvel) that jsnn.evaluate.rollout draws for each key [..., 2]: the same split as
    there (k_reset, k_obs = split(key)), then env.sample_initial_state(k_reset). Returns float64 arrays
    [..., nq], [..., nv]."""
    keys = jnp.asarray(keys)
    flat = keys.reshape(-1, keys.shape[-1])
    qpos, qvel = jax.vmap(lambda k: env.sample_initial_state(jax.random.split(k)[0]))(flat)
    lead = keys.shape[:-1]
    return (np.asarray(qpos, np.float64).reshape(lead + qpos.shape[-1:]),
            np.asarray(qvel, np.float64).reshape(lead + qvel.shape[-1:]))


def _reset(genv, seed: int, start=None) -> np.ndarray:
    obs, _ = genv.reset(seed=int(seed))
    if start is not None:
        u = genv.unwrapped
        u.set_state(np.asarray(start[0], np.float64), np.asarray(start[1], np.float64))
        obs = u._get_obs()
    return np.asarray(obs)


def run_episode(genv, act: Callable, params: Params, *, seed: int = 0, start=None,
                episode_length: int = 1000) -> Tuple[float, int, bool]:
    """One deterministic episode of `act(params, obs[1, d])` in the Gymnasium env `genv`.

    Returns (return, length, terminated); truncation at `episode_length` steps. `start=(qpos, qvel)` replaces
    Gymnasium's random start (after `reset(seed)`)."""
    obs = _reset(genv, seed, start)
    u = genv.unwrapped
    total, terminated = 0.0, False
    for t in range(episode_length):
        action = np.asarray(act(params, obs[None].astype(np.float32)), np.float64)[0]
        if not np.all(np.isfinite(action)):
            return total, t + 1, True
        obs, reward, terminated, _, _ = u.step(action)
        total += float(reward)
        if terminated:
            return total, t + 1, True
    return total, episode_length, False


@dataclasses.dataclass(frozen=True)
class GymEpisodes:
    """Per-episode results [S, E]."""

    returns: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray


def episode_seeds(seed: int, num_seeds: int, episodes: int) -> np.ndarray:
    """Distinct Gymnasium reset seeds [S, E] derived from one evaluation seed."""
    ss = np.random.SeedSequence(int(seed))
    return ss.generate_state(num_seeds * episodes, np.uint32).reshape(num_seeds, episodes).astype(np.int64)


def gymnasium_episodes(models, episodes: int = 15, seed: int = 0, *, starts: Optional[Tuple] = None,
                       episode_length: Optional[int] = None, lockstep: bool = True) -> GymEpisodes:
    """Evaluate every best model of `models` for `episodes` deterministic episodes in Gymnasium.

    `starts=(qpos [S, E, nq], qvel [S, E, nv])` fixes the initial states (see `mjx_starts`)."""
    S, E = models.num_seeds, int(episodes)
    if E < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    T = int(episode_length or models.config.episode_length)
    seeds = episode_seeds(seed, S, E)
    if starts is not None:
        qpos, qvel = (np.asarray(x, np.float64) for x in starts)
        if qpos.shape[:2] != (S, E) or qvel.shape[:2] != (S, E):
            raise ValueError(f"starts must have leading shape ({S}, {E}), got {qpos.shape} and {qvel.shape}")
    start = (lambda s, e: (qpos[s, e], qvel[s, e])) if starts is not None else (lambda s, e: None)
    returns = np.zeros((S, E))
    lengths = np.zeros((S, E), np.int64)
    terminated = np.zeros((S, E), bool)

    if not lockstep:
        act = make_act(models)
        genv = make_gym_env(models.config.env)
        for s in range(S):
            params = jax.tree.map(jnp.asarray, models.actor_params_of(s))
            for e in range(E):
                returns[s, e], lengths[s, e], terminated[s, e] = run_episode(
                    genv, act, params, seed=int(seeds[s, e]), start=start(s, e), episode_length=T)
        genv.close()
        return GymEpisodes(returns, lengths, terminated)

    act_all = _act_all(models)
    params = jax.tree.map(jnp.asarray, models.actor_params)
    genvs = [[make_gym_env(models.config.env) for _ in range(E)] for _ in range(S)]
    obs = np.stack([np.stack([_reset(genvs[s][e], seeds[s, e], start(s, e)) for e in range(E)]) for s in range(S)])
    alive = np.ones((S, E), bool)
    for t in range(T):
        actions = act_all(params, obs)  # [S, E, n_act]
        for s in range(S):
            for e in range(E):
                if not alive[s, e]:
                    continue
                a = actions[s, e]
                lengths[s, e] = t + 1
                if not np.all(np.isfinite(a)):
                    alive[s, e], terminated[s, e] = False, True
                    continue
                o, r, term, _, _ = genvs[s][e].unwrapped.step(a)
                obs[s, e] = o
                returns[s, e] += float(r)
                if term:
                    alive[s, e], terminated[s, e] = False, True
        if not alive.any():
            break
    for row in genvs:
        for g in row:
            g.close()
    return GymEpisodes(returns, lengths, terminated)


def evaluate_gymnasium(models, episodes: int = 15, seed: int = 0, **kwargs) -> np.ndarray:
    """Returns [S, episodes] of every best model in Gymnasium's CPU MuJoCo (deterministic policy, 1000-step
    limit). Keyword arguments as `gymnasium_episodes`."""
    return gymnasium_episodes(models, episodes, seed, **kwargs).returns
