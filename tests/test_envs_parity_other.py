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
    # Ant needs envs.contact's plane-capsule frames (test_ant_plane_capsule_frames), the RKMK quaternion
    # stages of envs.integrate and its solver cap of 16 (with 4 the resync obs error is 6e-2)
    "ant",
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
          "free obs (10 steps)", err(out["obs"][0][:10], ref["obs"][:10]),
          "free reward (10 steps)", err(out["reward"][0][:10], ref["reward"][:10]))
    assert err(out["obs"][1], ref["obs"]) < TOL
    if env.spec.x_fn is envs.robots.x_from_torso_xpos:
        # Ant: Gymnasium's x_before is the torso xpos of the previous step's last mj_forward (one substep
        # stale, as in MjxEnv's free run); a resync restarts from qpos with fresh kinematics, so the
        # forward term is compared on the free run
        assert err(out["reward"][0][:10], ref["reward"][:10]) < TOL
    else:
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


@pytest.mark.slow
def test_ant_plane_capsule_frames():
    """All four shins on the floor, 65 degrees steep (projected capsule axis shorter than 0.5, where
    stock MJX falls back to a fixed tangent; at such rollout states its qacc was off by 0.8 to 22
    relative, float64, 100 iterations): contact frames and qacc of
    ``reset_to`` (MJX forward under envs.contact's collider) match CPU MuJoCo's mj_forward."""
    import mujoco

    env = envs.make("ant")
    assert env.mj_model.opt.iterations == 16  # Ant's own solver cap (envs.robots)
    a = np.deg2rad(65.0)
    qpos = np.array([0, 0, 0.57, 1, 0, 0, 0, 0.1, a, -0.2, -a, 0.3, -a, 0.0, a])
    qvel = np.random.default_rng(0).normal(0.0, 0.1, env.mj_model.nv)
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    assert d.ncon == 4
    for i in range(d.ncon):
        axis = d.geom_xmat[d.contact[i].geom2].reshape(3, 3)[:, 2]
        assert np.linalg.norm(axis[:2]) < 0.5  # the case stock MJX gets wrong

    data = jax.jit(env.reset_to)(qpos.astype(np.float32), qvel.astype(np.float32)).pipeline_state
    contact = data._impl.contact
    dist, frame, geom = map(np.asarray, (contact.dist, contact.frame, contact.geom))
    for i in range(d.ncon):
        c = d.contact[i]
        hit = np.where((geom[:, 1] == c.geom2) & (np.abs(dist - c.dist) < 1e-5))[0]
        assert hit.size == 1
        np.testing.assert_allclose(frame[hit[0]], c.frame.reshape(3, 3), atol=1e-5)
    qacc = np.asarray(data.qacc)
    err = (np.abs(qacc - d.qacc) / (1 + np.abs(d.qacc))).max()
    print("ant steep-shin qacc rel err", err)
    assert err < 1e-3
