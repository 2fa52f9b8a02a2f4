"""Gymnasium parity for the other table robots (Walker2d, Ant, InvertedPendulum). Slow (one MJX
compile each on CPU): ``pytest -m slow tests/test_envs_parity_other.py``."""

import numpy as np
import pytest
import jax

import envs
from envs.parity import gymnasium_rollout, make_rollout_fn

T = 30
TOL = 5e-4


@pytest.mark.slow
@pytest.mark.parametrize("name", [
    "walker2d",
    pytest.param("ant", marks=pytest.mark.xfail(
        reason="known gap: MJX Ant contact steps deviate from CPU MuJoCo (one-step qvel errors up to "
               "~0.3 relative at some states, also with MuJoCo's default solver iterations)",
        strict=False)),
    "inverted_pendulum",
])
def test_parity_other_robots(name):
    env = envs.make(name)
    lo, hi = env.action_range
    rng = np.random.default_rng(5)
    actions = rng.uniform(lo, hi, (T, env.action_size)).astype(np.float32)
    qpos0, qvel0 = map(np.asarray, env.sample_initial_state(jax.random.PRNGKey(2)))
    ref = gymnasium_rollout(env, qpos0, qvel0, actions)
    model = envs.stack_models([env.mjx_model, env.mjx_model])
    qpos = np.stack([np.broadcast_to(qpos0, ref["qpos"].shape), ref["qpos"]]).astype(np.float32)
    qvel = np.stack([np.broadcast_to(qvel0, ref["qvel"].shape), ref["qvel"]]).astype(np.float32)
    out = make_rollout_fn(env)(qpos, qvel, np.stack([actions, actions]), np.array([False, True]), model)
    out = jax.tree.map(np.asarray, out)
    err = lambda a, b: (np.abs(a - b) / (1 + np.abs(b))).max()
    print(name, "resync obs", err(out["obs"][1], ref["obs"]), "reward", err(out["reward"][1], ref["reward"]),
          "free obs (10 steps)", err(out["obs"][0][:10], ref["obs"][:10]))
    assert err(out["obs"][1], ref["obs"]) < TOL
    assert err(out["reward"][1], ref["reward"]) < TOL
    np.testing.assert_array_equal(out["done"][1] > 0, ref["terminated"])
    assert err(out["obs"][0][:10], ref["obs"][:10]) < TOL
    assert env.dt == pytest.approx(gymnasium_dt(env))


def gymnasium_dt(env):
    import warnings
    import gymnasium as gym
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env.spec.gym_id).unwrapped.dt
