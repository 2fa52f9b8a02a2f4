"""Parity of envs (MJX, float32) with Gymnasium v4's CPU MuJoCo (float64), SPEC section 5, issue 3.

One compiled program per robot (envs.parity.make_rollout_fn) runs, as one batch:
  0: free-running from the same start with the same actions as Gymnasium,
  1: resynced to Gymnasium's state before every step (one-step parity at 60 states; immune to chaos),
  2: the identity PhysicsVariant (mj_setConst'ed copy) with the same actions,
  3: a perturbed variant with the same actions,
  4/5: zero actions on the base model / a 3x heavier torso.
Actions are U(-1.2, 1.2), so clipping to the ctrlrange and the raw-action control cost are exercised.

Measured (CPU, caps iterations=4 / ls_iterations=8, identical with MuJoCo's 100/50):
  Hopper: resync obs rel err ~2e-6, reward ~3e-7; free-running 60 steps ~6e-6.
  HalfCheetah: resync obs ~5e-5, reward ~1e-6; free-running ~1e-5..5e-4 over 15-35 steps depending on the start, then float32 chaos
  (1e-2 by step 45; float64 MJX stays at 1e-7 over 60 steps, so this is rounding, not a model error).
"""

import warnings

import numpy as np
import pytest
import jax

import envs
from envs.core import put_model
from envs.parity import gymnasium_rollout, make_rollout_fn

T = 60
TOL = 5e-4  # |mjx - gym| <= TOL * (1 + |gym|): ~10x the measured error, far below a wrong frame skip
FREE_STEPS = {"hopper": T, "halfcheetah": 15}
PERTURBED = {"hopper": envs.PhysicsVariant(friction=0.5), "halfcheetah": envs.PhysicsVariant(stiffness=0.1)}
# ends of E22's grid (SPEC section 6: 1e-4 ... 10), checked step by step against CPU MuJoCo with the same model and
# solver caps, where training's caps converge on this rollout. Where they stop short (HalfCheetah's torso x10: MJX
# 1.7e-3 from MuJoCo, each 4-iteration solve off the converged one) the grids use 8 (jsnn.robustness;
# tests/test_envs_noise_perturb.py), checked below against MuJoCo's own 100 / 50 (slow: a second compile).
EXTREMES = {"hopper": [envs.PhysicsVariant(torso_mass=1e-4), envs.PhysicsVariant(torso_mass=10.0)],
            "halfcheetah": [envs.PhysicsVariant(torso_mass=1e-4), envs.PhysicsVariant(stiffness=10.0)]}


def _rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.abs(a - b) / (1.0 + np.abs(b))


@pytest.fixture(scope="module", params=["hopper", "halfcheetah"])
def parity(request):
    name = request.param
    env = envs.make(name)
    rng = np.random.default_rng(123)
    actions = rng.uniform(-1.2, 1.2, (T, env.action_size)).astype(np.float32)
    qpos0, qvel0 = map(np.asarray, env.sample_initial_state(jax.random.PRNGKey(7)))
    ref = gymnasium_rollout(env, qpos0, qvel0, actions)

    models = [env.mjx_model, env.mjx_model,
              put_model(envs.perturbed_mj_model(env, envs.PhysicsVariant())),
              put_model(envs.perturbed_mj_model(env, PERTURBED[name])),
              env.mjx_model,
              put_model(envs.perturbed_mj_model(env, envs.PhysicsVariant(torso_mass=3.0)))]
    extreme_refs = [gymnasium_rollout(env, qpos0, qvel0, actions, envs.perturbed_mj_model(env, v))
                    for v in EXTREMES[name]]
    models += [put_model(envs.perturbed_mj_model(env, v)) for v in EXTREMES[name]]  # rows 6...: resynced to them
    model = envs.stack_models(models)
    B = len(models)
    qpos = np.broadcast_to(qpos0, (B, T, env.mj_model.nq)).copy()
    qvel = np.broadcast_to(qvel0, (B, T, env.mj_model.nv)).copy()
    qpos[1], qvel[1] = ref["qpos"], ref["qvel"]
    for i, r in enumerate(extreme_refs):
        qpos[6 + i], qvel[6 + i] = r["qpos"], r["qvel"]
    acts = np.broadcast_to(actions, (B, T, env.action_size)).copy()
    acts[4:6] = 0.0
    resync = np.array([False, True, False, False, False, False] + [True] * len(extreme_refs))
    out = make_rollout_fn(env)(qpos.astype(np.float32), qvel.astype(np.float32), acts, resync, model)
    out = jax.tree.map(np.asarray, out)
    return name, env, actions, ref, out, extreme_refs


def test_dt_and_frame_skip_match_gymnasium(parity):
    import gymnasium as gym
    name, env, *_ = parity
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = gym.make(env.spec.gym_id).unwrapped
    assert env.frame_skip == u.frame_skip
    assert env.dt == pytest.approx(u.dt, rel=1e-12)
    assert env.dt == pytest.approx({"hopper": 4 * 0.002, "halfcheetah": 5 * 0.01}[name])
    assert env.observation_size == u.observation_space.shape[0]
    assert env.action_size == u.action_space.shape[0]


def test_resynced_steps_match_gymnasium(parity):
    name, env, actions, ref, out, _ = parity
    obs_err = _rel_err(out["obs"][1], ref["obs"]).max()
    rew_err = _rel_err(out["reward"][1], ref["reward"]).max()
    xv_err = _rel_err(out["x_velocity"][1], ref["x_velocity"]).max()
    print(f"{name}: resync max rel err obs {obs_err:.2e} reward {rew_err:.2e} x_vel {xv_err:.2e}")
    assert obs_err < TOL and rew_err < TOL and xv_err < TOL
    np.testing.assert_array_equal(out["done"][1] > 0, ref["terminated"])


def test_free_running_matches_gymnasium(parity):
    name, env, actions, ref, out, _ = parity
    n = FREE_STEPS[name]
    obs_err = _rel_err(out["obs"][0][:n], ref["obs"][:n]).max()
    rew_err = _rel_err(out["reward"][0][:n], ref["reward"][:n]).max()
    print(f"{name}: free-running {n} steps max rel err obs {obs_err:.2e} reward {rew_err:.2e}")
    assert obs_err < TOL and rew_err < TOL
    np.testing.assert_array_equal(out["done"][0][:n] > 0, ref["terminated"][:n])


def test_ctrl_cost_uses_raw_action(parity):
    name, env, actions, ref, out, _ = parity
    expected = -env.spec.ctrl_cost_weight * np.sum(np.square(actions.astype(np.float64)), axis=-1)
    assert np.abs(actions).max() > 1.0  # some actions were clipped for the simulator
    np.testing.assert_allclose(out["reward_ctrl"][1], expected, rtol=1e-5, atol=1e-7)


def test_identity_variant_equals_base_model(parity):
    name, env, actions, ref, out, _ = parity
    for key in ("obs", "reward", "qpos", "qvel"):
        np.testing.assert_allclose(out[key][2], out[key][0], rtol=0, atol=1e-6, err_msg=key)


def test_perturbed_variants_differ(parity):
    name, env, actions, ref, out, _ = parity
    assert np.abs(out["obs"][3] - out["obs"][0]).max() > 1e-2  # friction / stiffness variant
    # zero actions: the 3x heavier torso sinks faster (torso height qpos[1])
    z_base, z_heavy = out["qpos"][4][:, 1], out["qpos"][5][:, 1]
    assert np.abs(z_heavy - z_base).max() > 1e-3
    assert z_heavy[:20].mean() < z_base[:20].mean()


def test_extreme_physics_steps_match_cpu_mujoco(parity):
    name, env, actions, ref, out, extreme_refs = parity
    for i, (variant, r) in enumerate(zip(EXTREMES[name], extreme_refs)):
        row = 6 + i
        obs_err = _rel_err(out["obs"][row], r["obs"]).max()
        rew_err = _rel_err(out["reward"][row], r["reward"]).max()
        print(f"{name} {variant}: resync max rel err obs {obs_err:.2e} reward {rew_err:.2e}")
        assert obs_err < TOL and rew_err < TOL, (variant, obs_err, rew_err)
        np.testing.assert_array_equal(out["done"][row] > 0, r["terminated"])
        assert np.abs(r["obs"] - ref["obs"]).max() > 1e-2  # the variant changed the motion


@pytest.mark.slow  # a second HalfCheetah program (other solver caps): ~1 min on 2 cores
def test_halfcheetah_heavy_torso_at_the_grids_solver_caps_matches_mujoco():
    from envs.parity import reference_mj_model
    from jsnn.robustness import EVAL_LS_ITERATIONS, EVAL_SOLVER_ITERATIONS

    env = envs.make("halfcheetah", solver_iterations=EVAL_SOLVER_ITERATIONS, ls_iterations=EVAL_LS_ITERATIONS)
    variant = envs.PhysicsVariant(torso_mass=10.0)
    rng = np.random.default_rng(123)
    actions = rng.uniform(-1.2, 1.2, (T, env.action_size)).astype(np.float32)
    qpos0, qvel0 = map(np.asarray, env.sample_initial_state(jax.random.PRNGKey(7)))
    ref = gymnasium_rollout(env, qpos0, qvel0, actions, reference_mj_model(env, variant))  # MuJoCo's 100 / 50
    model = envs.stack_models([put_model(envs.perturbed_mj_model(env, variant))])
    out = make_rollout_fn(env)(ref["qpos"][None].astype(np.float32), ref["qvel"][None].astype(np.float32),
                               actions[None], np.array([True]), model)
    obs_err = _rel_err(np.asarray(out["obs"][0]), ref["obs"]).max()
    rew_err = _rel_err(np.asarray(out["reward"][0]), ref["reward"]).max()
    print(f"halfcheetah torso x10 at caps {env.solver_iterations}/{env.ls_iterations}: obs {obs_err:.2e} reward {rew_err:.2e}")
    assert obs_err < TOL and rew_err < TOL


def test_hopper_healthy_rule_matches_gymnasium_on_boundary_states():
    """Hopper-v4's termination (SPEC section 5): every boundary of is_healthy (z, angle, the +-100 state range, NaN)
    against Gymnasium's own is_healthy on the same states; the parity rollouts above only end through the angle."""
    import types

    import gymnasium as gym
    import jax.numpy as jnp

    from envs.robots import healthy_hopper

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = gym.make("Hopper-v4").unwrapped
    ref.reset(seed=0)
    cases = [("qpos", i, v) for i, v in [(1, 0.7), (1, 0.70001), (1, 150.0), (2, 0.2), (2, -0.2), (2, 0.19999),
                                         (0, 500.0), (3, 100.0), (3, -99.9), (5, np.nan)]]
    cases += [("qvel", i, v) for i, v in [(0, 100.0), (5, -100.0), (5, 99.99), (0, -500.0), (0, np.nan)]]
    got, want = [], []
    for field, i, value in cases:
        qpos, qvel = ref.init_qpos.copy(), ref.init_qvel.copy()
        (qpos if field == "qpos" else qvel)[i] = value
        ref.data.qpos[:], ref.data.qvel[:] = qpos, qvel  # set_state would run mj_forward on a NaN state
        want.append(bool(ref.is_healthy))
        state = types.SimpleNamespace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))
        got.append(bool(healthy_hopper(state)))
    assert got == want, [(c, g, w) for c, g, w in zip(cases, got, want) if g != w]
    assert want.count(False) >= 8  # the cases do cross the boundaries
