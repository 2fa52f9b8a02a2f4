"""envs.BatchedEnv (truncation, final_obs, fresh auto-reset, episode statistics, physics variants) and
the base env's error handling. Uses InvertedPendulum (quick episodes); one compiled step program."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import envs

N, LIMIT, STEPS = 4, 6, 24


@pytest.fixture(scope="module")
def rollout():
    env = envs.make("inverted_pendulum")
    model = envs.make_batched_model(env, [envs.PhysicsVariant(), envs.PhysicsVariant(gravity=3.0)])
    benv = envs.BatchedEnv(env, N, episode_length=LIMIT, model=model)
    reset = jax.jit(benv.reset)
    step = jax.jit(benv.step)
    state = reset(jax.random.PRNGKey(0))
    # env 0/2: no force (variant 0/1); env 1/3: full force -> the pole falls and terminates
    actions = jnp.array([[0.0], [3.0], [0.0], [3.0]])
    states = [state]
    for _ in range(STEPS):
        state = step(state, actions)
        states.append(state)
    nan_actions = actions.at[0, 0].set(jnp.nan)
    nan_state = step(state, nan_actions)
    data = state.pipeline_state  # env 0's simulation blown up (a NaN velocity), the others untouched
    blown_up = step(state.replace(pipeline_state=data.replace(qvel=data.qvel.at[0, 0].set(jnp.nan))), actions)
    again = reset(jax.random.PRNGKey(0))
    other = reset(jax.random.PRNGKey(1))
    host = lambda s: jax.tree.map(np.asarray, s)
    return dict(env=env, benv=benv, states=[host(s) for s in states], nan_state=host(nan_state),
                blown_up=host(blown_up),
                again=host(again), other=host(other))


def test_reset_shapes_and_keys(rollout):
    s0, again, other = rollout["states"][0], rollout["again"], rollout["other"]
    assert s0.obs.shape == (N, 4) and s0.obs.dtype == np.float32
    assert s0.reward.shape == (N,) and s0.done.shape == (N,)
    np.testing.assert_array_equal(s0.obs, again.obs)  # same key: deterministic
    assert not np.allclose(s0.obs, other.obs)  # another key: other starts
    assert len({tuple(o) for o in s0.obs}) == N  # every env its own start
    assert np.all(s0.info["episode_length"] == 0) and np.all(s0.info["episode_return"] == 0)


def test_episode_bookkeeping(rollout):
    states = rollout["states"]
    length = np.zeros(N, int)
    ret = np.zeros(N)
    starts = [[tuple(states[0].obs[i])] for i in range(N)]
    saw_trunc = saw_term = 0
    for prev, s in zip(states[:-1], states[1:]):
        length += 1
        ret += s.reward
        term = s.done > 0
        trunc = s.info["truncation"] > 0
        ep_done = s.info["episode_done"] > 0
        # done is termination only: the pole angle (obs[1]) of the true next obs left [-0.2, 0.2]
        np.testing.assert_array_equal(term, np.abs(s.info["final_obs"][:, 1]) > 0.2)
        np.testing.assert_array_equal(trunc, (length >= LIMIT) & ~term)
        np.testing.assert_array_equal(ep_done, term | trunc)
        # final_obs is the transition's next obs; obs only differs where a new episode started
        np.testing.assert_array_equal(s.obs[~ep_done], s.info["final_obs"][~ep_done])
        for i in np.nonzero(ep_done)[0]:
            assert np.all(np.abs(s.obs[i]) <= 0.0101)  # a fresh start: U(-0.01, 0.01) reset noise
            assert not np.allclose(s.obs[i], s.info["final_obs"][i])
            assert s.metrics["completed_length"][i] == length[i]
            assert s.metrics["completed_return"][i] == pytest.approx(ret[i], rel=1e-5)
            assert tuple(s.obs[i]) != starts[i][-1]  # fresh random start, not the cached first one
            starts[i].append(tuple(s.obs[i]))
        assert np.all(s.metrics["completed_length"][~ep_done] == 0)
        saw_trunc += trunc.sum()
        saw_term += term.sum()
        length[ep_done] = 0
        ret[ep_done] = 0.0
        np.testing.assert_array_equal(s.info["episode_length"], length)
        np.testing.assert_allclose(s.info["episode_return"], ret, rtol=1e-5, atol=1e-5)
    assert saw_trunc > 0 and saw_term > 0
    assert all(len(st) >= 3 for st in starts)  # several episodes per env, all starts distinct
    assert all(len(set(st)) == len(st) for st in starts)


def test_physics_variants_in_blocks(rollout):
    benv, states = rollout["benv"], rollout["states"]
    np.testing.assert_array_equal(benv.variant_index(), [0, 0, 1, 1])
    # env 0 (g) and env 2 (3g) get no force; under 3x gravity the pole tips over faster
    ang0 = np.abs(np.array([s.info["final_obs"][0, 1] for s in states[1:LIMIT + 1]]))
    ang2 = np.abs(np.array([s.info["final_obs"][2, 1] for s in states[1:LIMIT + 1]]))
    ratio0 = ang0[-1] / max(abs(states[0].obs[0, 1]), 1e-6)
    ratio2 = ang2[-1] / max(abs(states[0].obs[2, 1]), 1e-6)
    assert not np.allclose(ang0, ang2)
    assert ratio2 > ratio0


def test_nan_action_terminates_and_is_flagged(rollout):
    s = rollout["nan_state"]
    assert s.done[0] == 1 and s.info["nonfinite_action"][0] == 1 and s.info["episode_done"][0] == 1
    assert np.all(s.info["nonfinite_action"][1:] == 0)
    assert np.isfinite(s.reward).all() and np.isfinite(s.obs).all()
    assert np.isfinite(s.pipeline_state.qpos).all()


def test_blown_up_simulation_terminates_with_finite_reward_and_obs(rollout):
    s = rollout["blown_up"]
    assert s.done[0] == 1 and s.info["nonfinite_state"][0] == 1 and s.info["episode_done"][0] == 1
    assert np.all(s.info["nonfinite_state"][1:] == 0)
    assert s.reward[0] == 0 and np.isfinite(s.reward).all()
    assert np.all(s.info["final_obs"][0] == 0) and np.isfinite(s.info["final_obs"]).all()
    assert np.isfinite(s.obs).all()  # env 0 auto-reset to a fresh start


def test_wrong_action_shapes_raise(rollout):
    env, benv, s = rollout["env"], rollout["benv"], rollout["states"][0]
    with pytest.raises(ValueError, match=r"\(4, 1\).*got \(4, 2\)"):
        benv.step(s, jnp.zeros((4, 2)))
    single = jax.tree.map(lambda x: x[0], s)
    with pytest.raises(ValueError, match=r"shape \(1,\), got \(3,\)"):
        env.step(single, jnp.zeros(3))
    with pytest.raises(ValueError, match="multiple"):
        envs.BatchedEnv(env, 3, model=benv.model)


def test_make_names():
    for name in ("hopper", "Hopper-v4", "HALFCHEETAH", "HalfCheetah-v4", "half_cheetah"):
        assert envs.make(name).spec.name in ("hopper", "halfcheetah")
    with pytest.raises(ValueError, match="known environments: ant, halfcheetah, hopper"):
        envs.make("humanoid")
    with pytest.raises(TypeError, match="unknown options"):
        envs.make("hopper", frame_skip=3)
    env = envs.make("hopper", solver_iterations=None, ls_iterations=None)
    assert env.mj_model.opt.iterations == 100 and env.mj_model.opt.ls_iterations == 50
    env = envs.make("hopper")
    assert env.mj_model.opt.iterations == envs.DEFAULT_SOLVER_ITERATIONS
    assert env.mj_model.opt.ls_iterations == envs.DEFAULT_LS_ITERATIONS
    assert (env.observation_size, env.action_size, env.backend) == (11, 3, "mjx")
    assert envs.make("halfcheetah").observation_size == 17


@pytest.mark.parametrize("name", ["hopper", "halfcheetah"])
def test_reset_noise_statistics(name):
    """SPEC section 5: Hopper qpos, qvel + U(-5e-3, 5e-3); HalfCheetah qpos + U(-0.1, 0.1),
    qvel + 0.1 N(0, 1)."""
    env = envs.make(name)
    keys = jax.random.split(jax.random.PRNGKey(3), 20000)
    qpos, qvel = jax.vmap(env.sample_initial_state)(keys)
    dq = np.asarray(qpos) - env.mj_model.qpos0
    dv = np.asarray(qvel)
    s = env.spec.qpos_noise_scale
    assert np.all(np.abs(dq) <= s) and np.abs(dq).max() > 0.95 * s
    np.testing.assert_allclose(dq.mean(0), 0.0, atol=0.03 * s)
    np.testing.assert_allclose(dq.var(0), (2 * s) ** 2 / 12, rtol=0.05)
    if name == "hopper":
        assert np.all(np.abs(dv) <= 5e-3)
        np.testing.assert_allclose(dv.var(0), (1e-2) ** 2 / 12, rtol=0.05)
    else:
        np.testing.assert_allclose(dv.std(0), 0.1, rtol=0.05)
        assert np.abs(dv).max() > 0.3  # Gaussian tails, not uniform


@pytest.mark.parametrize("name", ["hopper", "halfcheetah"])
def test_start_without_forward_keeps_the_trajectory_bit_for_bit(name):
    # reset_for_step (BatchedEnv's automatic reset) skips the start's mj_forward, as obs and x come from
    # qpos/qvel: the next step's forward recomputes everything, so two steps from either start are equal
    env = envs.make(name)
    assert env.spec.obs_from_state

    def two_steps(key, actions):
        out = []
        for start in (env.reset_for_step, env.reset):
            s0 = start(key)
            s1 = env.step(s0, actions[0])
            s2 = env.step(s1, actions[1])
            out.append([(s.obs, s.reward, s.done, s.metrics["x_position"], s.pipeline_state.qpos,
                         s.pipeline_state.qvel, s.pipeline_state.qacc_warmstart) for s in (s0, s1, s2)])
        return out

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (3, 2, env.action_size), minval=-1.0, maxval=1.0)
    lazy, full = jax.tree.map(np.asarray, jax.jit(jax.vmap(two_steps))(keys, actions))
    for a, b in zip(jax.tree.leaves(lazy), jax.tree.leaves(full)):
        np.testing.assert_array_equal(a, b)
    assert np.abs(lazy[2][4] - lazy[0][4]).max() > 1e-4  # the two steps moved the robot (qpos)


def test_start_keeps_mj_forward_where_x_needs_kinematics():
    env = envs.make("ant")
    assert not env.spec.obs_from_state  # x is the torso's xpos
    env.reset = lambda rng, model=None: "forwarded start"
    assert env.reset_for_step(jax.random.PRNGKey(0)) == "forwarded start"
