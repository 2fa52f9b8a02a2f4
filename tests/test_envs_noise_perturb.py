"""Sensor noise (E19-E21) and physics perturbations (E22), SPEC section 6. No physics compiled here:
noise acts on observation arrays; perturbation checks read the models (the batched-model dynamics are
checked in test_envs_parity.py and test_envs_wrapper.py)."""

import warnings

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import envs
from envs.noise import SensorNoise, apply_sensor_noise, stack_noise

OBS_DIM = 5
M = np.array([0.09, 2.0, 10.0, 0.5, 3.0], np.float32)


def test_magnitudes_round_down_e19():
    np.testing.assert_allclose(envs.round_down_first_digit([0.0974, 2.37, 13.5, 0.3, 7.0, 0.0]),
                               [0.09, 2.0, 10.0, 0.3, 7.0, 0.0])
    # float32 means (as evaluate.py stores them) of decimal values keep their digit: 0.7f is 0.69999999 in float64
    np.testing.assert_allclose(envs.round_down_first_digit(np.float32([0.7, 0.29999998, 0.0974, 2.37])),
                               [0.7, 0.3, 0.09, 2.0])
    obs = np.array([[0.0974, -2.37, 13.5, 0.0], [-0.0974, 2.37, -13.5, 0.0]])
    np.testing.assert_allclose(envs.magnitudes(obs), [0.09, 2.0, 10.0, 0.0])
    np.testing.assert_allclose(envs.magnitudes(obs[None]), [0.09, 2.0, 10.0, 0.0])  # any leading axes


def _obs(n=200000, seed=0):
    return jax.random.normal(jax.random.PRNGKey(seed), (n, OBS_DIM)) * 3.0 + 1.0


def test_awgn_statistics_e20():
    obs = _obs()
    c = 0.1
    noise = SensorNoise.awgn([1, 3], c, OBS_DIM)
    noisy = np.asarray(jax.jit(apply_sensor_noise)(jax.random.PRNGKey(1), obs, noise, M))
    z = noisy - np.asarray(obs)
    for i in (1, 3):  # variance c * M_i (c scales the variance)
        assert abs(z[:, i].mean()) < 5 * np.sqrt(c * M[i] / len(z))
        np.testing.assert_allclose(z[:, i].var(), c * M[i], rtol=0.02)
    np.testing.assert_array_equal(z[:, [0, 2, 4]], 0.0)  # unaffected indices untouched
    assert np.corrcoef(z[:, 1], z[:, 3])[0, 1] < 0.01  # independent per index


@pytest.mark.parametrize("p", [0.1, 0.4])
def test_impulse_statistics_e21(p):
    obs = np.asarray(_obs(100000, seed=2))
    c = 10.0
    noise = SensorNoise.impulse([0, 2], c, p, OBS_DIM)
    noisy = np.asarray(apply_sensor_noise(jax.random.PRNGKey(3), obs, noise, M))
    for i in (0, 2):
        hit = noisy[:, i] != obs[:, i]
        assert abs(hit.mean() - p) < 0.01
        np.testing.assert_allclose(noisy[hit, i], np.sign(obs[hit, i]) * c * M[i], rtol=1e-6)
    np.testing.assert_array_equal(noisy[:, [1, 3, 4]], obs[:, [1, 3, 4]])


def test_none_and_grid_vmap_without_recompile():
    obs = _obs(4096)
    grid = [SensorNoise.none(OBS_DIM)]
    grid += [SensorNoise.awgn([1], c, OBS_DIM) for c in (1e-3, 1e-1, 10.0)]
    grid += [SensorNoise.impulse([2], c, p, OBS_DIM) for c in (1.0, 100.0) for p in (0.1, 0.5)]
    stacked = stack_noise(grid)
    keys = jax.random.split(jax.random.PRNGKey(4), len(grid))
    f = jax.jit(jax.vmap(apply_sensor_noise, in_axes=(0, None, 0, None)))
    out = np.asarray(f(keys, obs, stacked, M))
    assert out.shape == (len(grid),) + obs.shape
    np.testing.assert_array_equal(out[0], obs)  # kind 0: no noise
    for g, setting in enumerate(grid):
        single = np.asarray(apply_sensor_noise(keys[g], obs, setting, M))
        np.testing.assert_allclose(out[g], single, rtol=1e-6, atol=1e-6)
    # another grid of the same size reuses the compiled program
    out2 = f(keys, obs, stack_noise(grid[::-1]), M)
    assert out2.shape == out.shape
    if hasattr(f, "_cache_size"):
        assert f._cache_size() == 1


def test_noise_constructor_errors():
    with pytest.raises(ValueError, match="out of range"):
        SensorNoise.awgn([11], 1.0, 11)
    with pytest.raises(ValueError, match="probability"):
        SensorNoise.impulse([0], 1.0, 1.5, 11)


# ------------------------------------------------------------------------------- perturbations

@pytest.fixture(scope="module")
def hopper():
    return envs.make("hopper")


@pytest.fixture(scope="module")
def cheetah():
    return envs.make("halfcheetah")


def test_batched_model_fields_per_variant(cheetah):
    env = cheetah
    variants = [envs.PhysicsVariant(), envs.PhysicsVariant(torso_mass=2.0, scale_torso_inertia=True),
                envs.PhysicsVariant(stiffness=0.5, damping=2.0),
                envs.PhysicsVariant(friction=0.3, gravity=0.5),
                envs.PhysicsVariant(actuator_gain=(1, 0, 1, 1, 0.5, 1)),
                envs.PhysicsVariant(torso_mass=2.0)]  # E22 as written: the mass alone
    bm = envs.make_batched_model(env, variants)
    base = env.mj_model
    t = env.torso_id
    assert envs.num_variants(bm) == 6 and bm.body_mass.shape == (6, base.nbody)
    mass = np.asarray(bm.body_mass)
    np.testing.assert_allclose(mass[1, t], 2 * base.body_mass[t], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.body_inertia)[1, t], 2 * base.body_inertia[t], rtol=1e-6)
    np.testing.assert_allclose(mass[5], mass[1], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.body_inertia)[5], base.body_inertia, rtol=1e-6)
    np.testing.assert_allclose(np.delete(mass[1], t), np.delete(base.body_mass, t), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.jnt_stiffness)[2], 0.5 * base.jnt_stiffness, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.dof_damping)[2], 2 * base.dof_damping, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.geom_friction)[3], 0.3 * base.geom_friction, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.opt.gravity)[3], 0.5 * base.opt.gravity, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.actuator_gainprm)[4, :, 0], [1, 0, 1, 1, 0.5, 1])
    # the identity variant equals the base model leaf by leaf
    for a, b in zip(jax.tree.leaves(envs.model_slice(bm, 0)), jax.tree.leaves(env.mjx_model)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="6 actuators"):
        envs.make_batched_model(env, [envs.PhysicsVariant(actuator_gain=(1.0, 2.0))])


def test_derived_constants_recomputed(hopper):
    """mj_setConst after scaling (SPEC section 6): not the stale constants of the base model."""
    v = envs.PhysicsVariant(torso_mass=5.0)
    fresh = envs.perturbed_mj_model(hopper, v)
    stale = envs.perturbed_mj_model(hopper, v, set_const=False)
    assert np.allclose(stale.body_invweight0, hopper.mj_model.body_invweight0)  # stale = unchanged
    for field in ("body_invweight0", "dof_invweight0", "actuator_acc0", "body_subtreemass"):
        assert not np.allclose(getattr(fresh, field), getattr(stale, field)), field
    np.testing.assert_allclose(fresh.body_subtreemass[0], hopper.mj_model.body_subtreemass[0]
                               + 4.0 * hopper.mj_model.body_mass[hopper.torso_id], rtol=1e-9)
    bm = envs.make_batched_model(hopper, [envs.PhysicsVariant(), v])
    np.testing.assert_allclose(np.asarray(bm.dof_invweight0)[1], fresh.dof_invweight0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bm.actuator_acc0)[1], fresh.actuator_acc0, rtol=1e-5)


def test_hopper_stiffness_is_a_noop_and_warns(hopper, cheetah):
    v = envs.PhysicsVariant(stiffness=10.0)
    assert np.all(hopper.mj_model.jnt_stiffness == 0)
    assert envs.variant_noop_fields(hopper, v) == ["stiffness"]
    assert envs.variant_is_noop(hopper, v)
    with pytest.warns(UserWarning, match="stiffness scaling is a no-op for hopper"):
        assert envs.warn_if_noop(hopper, [envs.PhysicsVariant(stiffness=c) for c in (1e-4, 1.0, 10.0)])
    np.testing.assert_array_equal(envs.perturbed_mj_model(hopper, v).jnt_stiffness, 0.0)
    # HalfCheetah's joints are stiff: a real change, no warning
    assert not envs.variant_is_noop(cheetah, v)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert envs.warn_if_noop(cheetah, [v]) == []
    assert not envs.variant_is_noop(hopper, envs.PhysicsVariant(torso_mass=2.0))


def test_invalid_factors(hopper):
    with pytest.raises(ValueError, match="torso_mass"):
        envs.perturbed_mj_model(hopper, envs.PhysicsVariant(torso_mass=0.0))
    with pytest.raises(ValueError, match="friction"):
        envs.perturbed_mj_model(hopper, envs.PhysicsVariant(friction=-1.0))


def test_grid_solver_caps_converge_under_e22_where_trainings_do_not(cheetah, hopper):
    """CPU MuJoCo (float64, no MJX): one control step from each state of a rollout at MuJoCo's own solver
    iterations (100 / 50), taken again at fewer. Under perturbed physics training's cap of 4 stops short (errors
    up to 1e0 found at these points), the grids' cap (jsnn.robustness.EVAL_SOLVER_ITERATIONS, 8) does not; on the
    unperturbed robots both are exact."""
    from envs.parity import one_step_errors, reference_mj_model
    from jsnn.robustness import EVAL_LS_ITERATIONS, EVAL_SOLVER_ITERATIONS

    cases = [(cheetah, envs.PhysicsVariant(stiffness=0.95), 3), (cheetah, envs.PhysicsVariant(torso_mass=10.0), 0),
             (hopper, envs.PhysicsVariant(torso_mass=1.25), 1)]  # (env, variant, seed of a start that stops short)
    for env, variant, seed in cases:
        rng = np.random.default_rng(seed)
        actions = rng.uniform(-1.2, 1.2, (300, env.action_size))
        qpos0, qvel0 = map(np.asarray, env.sample_initial_state(jax.random.PRNGKey(seed)))
        full = reference_mj_model(env, variant)
        for v, must_converge in ((variant, False), (envs.PhysicsVariant(), True)):
            ref = reference_mj_model(env, v)
            training = one_step_errors(env, ref, reference_mj_model(env, v, 4, 8), qpos0, qvel0, actions)
            grids = one_step_errors(env, ref, reference_mj_model(env, v, EVAL_SOLVER_ITERATIONS, EVAL_LS_ITERATIONS),
                                    qpos0, qvel0, actions)
            assert grids.max() < 1e-9, (env.spec.name, v, grids.max())
            if must_converge:
                assert training.max() < 1e-9, (env.spec.name, v, training.max())
            else:
                assert training.max() > 1e-4, (env.spec.name, v, training.max())  # the cap that stops short
        assert full.opt.iterations == 100 and full.opt.ls_iterations == 50
