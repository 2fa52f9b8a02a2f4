"""Learner pieces against independent references: replay buffer, RMSProp (PyTorch's formula), OU noise
statistics, E15 targets (truncation vs termination), E18 Polyak averaging, and config validation."""

from __future__ import annotations

import dataclasses
import json
import math

from flax import struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxprs import all_eqns
from jsnn import config as config_lib
from jsnn.agents import make_agent
from jsnn.config import ConfigError
from jsnn.exploration import NoiseParams, noise_init, noise_reset, noise_sample
from jsnn.losses import polyak, td_target, torch_rmsprop
from jsnn.replay import Transition, replay_add, replay_init, replay_sample


def _transition(n, d=3, offset=0.0):
    base = offset + jnp.arange(n, dtype=jnp.float32)
    return Transition(obs=jnp.tile(base[:, None], (1, d)), action=base[:, None], reward=base,
                      next_obs=jnp.tile(base[:, None] + 0.5, (1, d)), terminated=jnp.zeros(n))


def test_replay_wraps_around_and_overwrites_oldest():
    example = jax.tree.map(lambda x: x[0], _transition(1))
    buf = replay_init(5, example)
    buf = replay_add(buf, _transition(3))  # rows 0,1,2
    assert int(buf.size) == 3 and int(buf.position) == 3
    buf = replay_add(buf, _transition(4, offset=10.0))  # 10,11 -> rows 3,4; 12,13 -> rows 0,1
    assert int(buf.size) == 5 and int(buf.position) == 2
    np.testing.assert_array_equal(np.asarray(buf.data.reward), [12, 13, 2, 10, 11])
    np.testing.assert_array_equal(np.asarray(buf.data.next_obs[:, 0]), [12.5, 13.5, 2.5, 10.5, 11.5])


def test_replay_samples_only_filled_rows_uniformly():
    example = jax.tree.map(lambda x: x[0], _transition(1))
    buf = replay_add(replay_init(100, example), _transition(10, offset=1.0))  # rewards 1..10; unfilled rows 0
    batch = replay_sample(buf, jax.random.PRNGKey(0), 20000)
    rewards = np.asarray(batch.reward)
    assert set(np.unique(rewards)) == set(range(1, 11))  # the 90 unfilled rows are never drawn
    counts = np.bincount(rewards.astype(int), minlength=11)[1:]
    assert counts.min() > 1700 and counts.max() < 2300  # ~2000 each
    np.testing.assert_array_equal(np.asarray(batch.next_obs[:, 0]), rewards + 0.5)  # rows stay aligned


def test_replay_rejects_batches_larger_than_capacity():
    example = jax.tree.map(lambda x: x[0], _transition(1))
    with pytest.raises(ValueError, match="exceeds the buffer capacity"):
        replay_add(replay_init(2, example), _transition(3))


def test_rmsprop_matches_pytorch_formula():
    """torch.optim.RMSprop(alpha=0.99, eps=1e-8): v = a v + (1-a) g^2; p -= lr g / (sqrt(v) + eps)."""
    lr, alpha, eps = 1e-2, 0.99, 1e-8
    opt = torch_rmsprop(lr, alpha, eps)
    rng = np.random.default_rng(0)
    p = rng.normal(size=5)
    params = jnp.asarray(p, jnp.float32)
    state = opt.init(params)
    v = np.zeros(5)
    for _ in range(20):
        g = rng.normal(size=5) * 10 ** rng.uniform(-6, 1)
        v = alpha * v + (1 - alpha) * g**2
        p = p - lr * g / (np.sqrt(v) + eps)
        updates, state = opt.update(jnp.asarray(g, jnp.float32), state, params)
        params = optax.apply_updates(params, updates)
    np.testing.assert_allclose(np.asarray(params), p, rtol=1e-4, atol=1e-6)


def test_ou_noise_statistics_and_reset():
    theta, sigma, dt = 0.15, 0.2, 0.01
    params = NoiseParams(sigma=sigma, theta=theta, dt=dt, kind="ou")
    n = 4000
    state = noise_init(n, 1)
    step = jax.jit(lambda k, s: noise_sample(k, s, params))
    keys = jax.random.split(jax.random.PRNGKey(0), 3000)
    lag_pairs = []
    for i, k in enumerate(keys):
        prev = state
        state, sample = step(k, state)
        np.testing.assert_array_equal(np.asarray(sample), np.asarray(state))
        if i >= 2000:
            lag_pairs.append((np.asarray(prev[:, 0]), np.asarray(state[:, 0])))
    x = np.asarray(state[:, 0])
    a = 1 - theta * dt
    var_stationary = sigma**2 * dt / (1 - a**2)  # exact for the discrete recursion
    var_t = var_stationary * (1 - a ** (2 * 3000))
    assert abs(x.mean()) < 4 * math.sqrt(var_t / n)
    assert abs(x.var() / var_t - 1) < 0.08
    prev, cur = map(np.concatenate, zip(*lag_pairs))
    assert abs(np.corrcoef(prev, cur)[0, 1] - a) < 0.01  # one-step autocorrelation 1 - theta dt
    reset = noise_reset(state, jnp.asarray([1.0] + [0.0] * (n - 1)))
    assert float(reset[0, 0]) == 0.0 and np.array_equal(np.asarray(reset[1:]), np.asarray(state[1:]))


def test_gaussian_noise_statistics():
    params = NoiseParams(sigma=0.1729, kind="gaussian")
    state = noise_init(100000, 2)
    state2, sample = noise_sample(jax.random.PRNGKey(1), state, params)
    s = np.asarray(sample)
    assert abs(s.std() - 0.1729) < 0.002 and abs(s.mean()) < 0.002
    np.testing.assert_array_equal(np.asarray(state2), np.asarray(state))  # stateless


def _tiny_config(algo, **kw):
    values = dict(env="inverted_pendulum", algo=algo, seeds=1, total_steps=1000, eval_every=500, batch_size=4,
                  buffer_size=100, learning_starts=10, actor_hidden=[8, 8], critic_hidden=[8, 8],
                  critic_state_hidden=8, t_sim=5, noise="gaussian", noise_sigma=0.1)
    values.update(kw)
    return config_lib.from_dict(values)


@pytest.mark.parametrize("algo", ["ddpg", "fsddpg"])
def test_td_target_bootstraps_through_truncation_not_termination(algo):
    cfg = _tiny_config(algo)
    bounds = (np.full(4, -1.0), np.full(4, 1.0))
    agent = make_agent(cfg, 1, bounds if algo == "fsddpg" else None)
    actor, critic = agent.init(jax.random.PRNGKey(0), 4)
    next_obs = jax.random.uniform(jax.random.PRNGKey(1), (3, 4), minval=-1, maxval=1)
    _, next_rep = agent.act(actor, next_obs)
    q_next = np.asarray(agent.q(critic, next_obs, next_rep))
    rep_shape = agent.representation_shape()
    batch = Transition(obs=jnp.zeros((3, 4)), action=jnp.zeros((3,) + rep_shape), reward=jnp.asarray([1.0, 2.0, 3.0]),
                       next_obs=next_obs, terminated=jnp.asarray([0.0, 1.0, 0.0]))
    y = np.asarray(td_target(agent, actor, critic, batch, 0.9))
    expected = np.array([1.0 + 0.9 * q_next[0], 2.0, 3.0 + 0.9 * q_next[2]])  # row 2: a truncation, bootstraps
    np.testing.assert_allclose(y, expected, rtol=1e-6, atol=1e-6)
    assert abs(q_next[1]) > 1e-6  # the terminated row really dropped a nonzero bootstrap


def test_polyak_e18():
    params = {"w": jnp.asarray([1.0, 2.0])}
    target = {"w": jnp.asarray([0.0, 4.0])}
    out = polyak(params, target, 0.1)
    np.testing.assert_allclose(np.asarray(out["w"]), [0.1, 0.1 * 2 + 0.9 * 4], rtol=1e-6)


def test_fsddpg_exploration_adds_noise_to_every_step_of_the_content():
    cfg = _tiny_config("fsddpg")
    agent = make_agent(cfg, 2, (np.full(4, -1.0), np.full(4, 1.0)))
    content = jax.random.normal(jax.random.PRNGKey(0), (3, cfg.t_sim, 2))
    noise = jnp.asarray([[0.1, -0.2], [0.0, 0.3], [1.0, 1.0]])
    action, stored = agent.explore(content, noise)
    np.testing.assert_allclose(np.asarray(stored), np.asarray(content + noise[:, None, :]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(action), np.tanh(np.asarray(content + noise[:, None]).mean(1)), rtol=1e-5)
    rand = jnp.asarray([[0.5, -0.99]])
    rep = agent.random_representation(rand)
    assert rep.shape == (1, cfg.t_sim, 2)
    np.testing.assert_allclose(np.tanh(np.asarray(rep).mean(1)), np.asarray(rand), rtol=1e-5)


def test_ddpg_exploration_clips_like_sb3():
    agent = make_agent(_tiny_config("ddpg"), 2)
    action, stored = agent.explore(jnp.asarray([[0.95, -0.5]]), jnp.asarray([[0.2, 0.1]]))
    np.testing.assert_allclose(np.asarray(action), [[1.0, -0.4]], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(action), np.asarray(stored))


# ---------------------------------------------------------------------------------------------- config
def test_presets_hold_spec_table():
    hop_fs = config_lib.load("fsddpg", "hopper")
    assert (hop_fs.batch_size, hop_fs.gamma, hop_fs.learning_starts, hop_fs.learning_rate, hop_fs.buffer_size,
            hop_fs.tau, hop_fs.noise, hop_fs.noise_sigma, hop_fs.noise_theta, hop_fs.t_sim) == (
        100, 0.995, 1000, 4.6e-4, 2_000_000, 0.008, "ou", 0.2, 0.15, 30)
    hop = config_lib.load("ddpg", "hopper")
    assert (hop.batch_size, hop.noise, hop.noise_sigma) == (64, "gaussian", 0.1729)
    hc_fs = config_lib.load("fsddpg", "halfcheetah")
    assert (hc_fs.batch_size, hc_fs.gamma, hc_fs.learning_starts, hc_fs.learning_rate, hc_fs.buffer_size,
            hc_fs.tau, hc_fs.noise) == (100, 0.99, 10000, 1e-3, 1_000_000, 0.005, "ou")
    hc = config_lib.load("ddpg", "halfcheetah")
    assert (hc.batch_size, hc.noise, hc.noise_sigma) == (100, "gaussian", 0.1)
    for cfg in (hop_fs, hop, hc_fs, hc):
        assert (cfg.total_steps, cfg.eval_every, cfg.eval_episodes, cfg.seeds) == (1_000_000, 10_000, 5, 5)


@pytest.mark.parametrize("override, field", [
    (["no_such_key=1"], "no_such_key"),
    (["batch_size=abc"], "batch_size"),
    (["gamma=nan"], "gamma"),
    (["batch_size=5000", "buffer_size=100"], "batch_size"),
    (["tau=0"], "tau"),
    (["noise=pink"], "noise"),
    (["envs_per_seed=3"], "eval_every"),
    (["surrogate=sigmoid"], "surrogate"),
    (["matmul_precision=fp8"], "matmul_precision"),
    (["update_schedule=fast"], "update_schedule"),
    (["early_steps=15000"], "early_steps"),  # not a multiple of eval_every
    (["early_steps=1000000"], "early_steps"),  # no main phase left
    (["early_steps=10000", "early_envs_per_seed=3"], "early_envs_per_seed"),
    (["early_steps=-10000"], "early_steps"),
    (["envs_per_seed=80"], "learning_starts"),  # 1000 is not a multiple of 80 and no early phase covers it
    (["xla_options=force_split_k=1"], "xla_options"),  # not an XLA option's name
    (["xla_options=xla_gpu_experimental_force_split_k"], "xla_options"),  # no value
])
def test_bad_config_names_the_field(override, field):
    with pytest.raises(ConfigError, match=field):
        config_lib.load("fsddpg", "hopper", overrides=override)


def test_an_early_phase_that_covers_learning_starts_lifts_its_alignment_to_the_main_layout():
    """learning_starts (1000) falls in the early phase's layout (8 envs), so the main layout's 80 envs per seed
    need not divide it: the main phase starts at early_steps, past it."""
    cfg = config_lib.load("ddpg", "hopper", overrides=["envs_per_seed=80", "early_steps=10000"])
    assert cfg.layout_at(0).envs_per_seed == 8 and cfg.layout_at(10000).envs_per_seed == 80
    with pytest.raises(ConfigError, match="early_envs_per_seed"):  # the early layout still has to divide it
        config_lib.load("ddpg", "hopper", overrides=["envs_per_seed=80", "early_steps=10000", "early_envs_per_seed=16"])


def test_matmul_precision_reaches_the_traced_dots():
    """config.matmul_precision is applied where the learner is traced: every dot_general of a wrapped function
    carries the requested precision, and "default" leaves the function untouched."""
    from jsnn.train import with_matmul_precision

    f = lambda x, w: jnp.tanh(x @ w) @ w.T
    x, w = jnp.ones((4, 8)), jnp.ones((8, 8))
    assert with_matmul_precision(f, "default") is f
    dots = [e for e in jax.make_jaxpr(with_matmul_precision(f, "float32"))(x, w).eqns if e.primitive.name == "dot_general"]
    assert len(dots) == 2
    assert all(str(e.params["precision"]) == "(Precision.HIGHEST, Precision.HIGHEST)" for e in dots), \
        [e.params["precision"] for e in dots]
    plain = [e for e in jax.make_jaxpr(f)(x, w).eqns if e.primitive.name == "dot_general"]
    assert all(e.params["precision"] is None for e in plain)


def test_config_file_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("batch_size: 32\nactor_hidden: [64, 64]\n")
    cfg = config_lib.load("ddpg", "hopper", str(f), ["tau=0.01"])
    assert (cfg.batch_size, cfg.actor_hidden, cfg.tau) == (32, (64, 64), 0.01)
    j = tmp_path / "c.json"
    j.write_text('{"gamma": 0.9}')
    assert config_lib.load("ddpg", "hopper", str(j)).gamma == 0.9
    with pytest.raises(ConfigError, match="not found"):
        config_lib.load("ddpg", "hopper", str(tmp_path / "missing.yaml"))
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not valid YAML"):
        config_lib.load("ddpg", "hopper", str(binary))
    with pytest.raises(ConfigError, match="--set actor_hidden"):
        config_lib.load("ddpg", "hopper", overrides=["actor_hidden=[64,"])


def test_checkpoint_round_trip_and_shape_mismatch(tmp_path):
    from jsnn.checkpoint import CheckpointError, restore_pytree, save_pytree

    tree = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "empty": np.zeros((0,), np.float32),
            "n": np.asarray(3, np.int32)}
    save_pytree(tmp_path / "ck", tree)
    back = restore_pytree(tmp_path / "ck", tree)
    np.testing.assert_array_equal(back["w"], tree["w"])
    assert back["empty"].shape == (0,) and int(back["n"]) == 3
    wrong = dict(tree, w=np.zeros((3, 2), np.float32))
    with pytest.raises(CheckpointError, match="shape"):
        restore_pytree(tmp_path / "ck", wrong)
    with pytest.raises(CheckpointError, match="not found"):
        restore_pytree(tmp_path / "missing", tree)


def test_atomic_writes_leave_files_others_can_read(tmp_path):
    """atomic_write_text and atomic_directory go through mkstemp / mkdtemp (modes 0600 / 0700); what they leave
    must have the modes of an ordinary file and folder (0644 / 0755), or a run's metrics and checkpoints are
    unreadable to everyone but their writer (session 38 found 0600 timing files in docs/)."""
    import stat

    from jsnn.checkpoint import atomic_directory, atomic_write_text

    atomic_write_text(tmp_path / "a.json", "{}\n")
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    with atomic_directory(tmp_path / "d") as d:
        (d / "x").write_text("1")
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755 and (tmp_path / "d" / "x").read_text() == "1"


def test_actor_saturation_metric():
    """actor/saturation (losses.actor_loss) is the fraction of action components beyond |a| > 0.99: ~0 at init,
    1 once the actor's output layer is scaled up so far that tanh saturates everywhere."""
    from jsnn import losses

    cfg = config_lib.load("ddpg", "hopper", overrides=["actor_hidden=[16,16]", "critic_hidden=[16,16]"])
    agent = make_agent(cfg, 3)
    actor, critic = agent.init(jax.random.PRNGKey(0), 11)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 11))
    _, aux = losses.actor_loss(actor, agent, critic, obs)
    assert float(aux["actor/saturation"]) < 0.05
    big = jax.tree.map(lambda x: x * 100.0, actor)
    _, aux = losses.actor_loss(big, agent, critic, obs)
    assert float(aux["actor/saturation"]) > 0.95


def test_adopt_carries_learning_and_replay_into_the_new_layout():
    """Trainer.adopt (the switch out of the early phase): parameters, optimiser states, replay and counters are
    the old state's, bit for bit; environments and noise take the new layout's shapes. The environment is a
    stand-in (adopt only resets it); the early-phase training run test uses the real one."""
    from jsnn.train import _LEARNED_FIELDS, make_train

    class StandInEnv:
        observation_size = 4

        def __init__(self, num_envs):
            self.num_envs = num_envs

        def reset(self, key):
            return {"obs": jax.random.normal(key, (self.num_envs, 4))}

    cfg = _tiny_config("ddpg", envs_per_seed=4, early_steps=500, early_envs_per_seed=2, learning_starts=12)
    early = cfg.early_config()
    assert (early.envs_per_seed, early.updates_per_step, early.early_steps) == (2, 2, 0)
    assert cfg.layout_at(0) == early and cfg.layout_at(499) == early and cfg.layout_at(500) is cfg
    agent = make_agent(cfg, 1)
    small, big = make_train(early, StandInEnv(2), agent), make_train(cfg, StandInEnv(4), agent)
    state = small.init(jax.random.PRNGKey(3))
    rows = Transition(obs=jnp.ones((40, 4)), action=jnp.ones((40, 1)), reward=jnp.arange(40.0),
                      next_obs=jnp.ones((40, 4)), terminated=jnp.zeros(40))
    state = state.replace(replay=replay_add(state.replay, rows), steps=jnp.asarray(40, jnp.int32),
                          updates=jnp.asarray(30, jnp.int32))
    adopted = jax.jit(big.adopt)(state)
    for field in _LEARNED_FIELDS + ("replay", "steps"):
        jax.tree.map(np.testing.assert_array_equal, getattr(adopted, field), getattr(state, field))
    assert int(adopted.steps) == 40 and int(adopted.replay.size) == 40 and int(adopted.updates) == 30
    assert adopted.env_state["obs"].shape == (4, 4) and adopted.noise.shape == (4, 1)
    assert state.env_state["obs"].shape == (2, 4) and state.noise.shape == (2, 1)
    assert not np.array_equal(np.asarray(adopted.key), np.asarray(state.key))
    with pytest.raises(ValueError, match="envs_per_seed"):
        make_train(cfg, StandInEnv(2), agent)


# FS-DDPG's twin compiles ~27 s cold on 2 cores: slow (CI's 15 minutes); DDPG's stays in the default run
@pytest.mark.parametrize("algo", ["ddpg", pytest.param("fsddpg", marks=pytest.mark.slow)])
def test_paired_update_schedule_gives_the_sequential_numbers(algo):
    """update_schedule="paired" (losses.paired_gradients: independent passes batched in pairs) against the
    sequential E15-E18 update of the same state and batch: new parameters, optimiser states and metrics."""
    from jsnn.train import make_train

    class StandInEnv:  # update_on_batch never touches the environment
        observation_size, num_envs = 4, 1

        def reset(self, key):
            return {}

    bounds = (np.full(4, -1.0), np.full(4, 1.0))
    key = jax.random.PRNGKey(7)
    batch = Transition(obs=jax.random.uniform(key, (6, 4), minval=-1, maxval=1),
                       action=None, reward=jnp.linspace(-1.0, 2.0, 6),
                       next_obs=jax.random.uniform(jax.random.fold_in(key, 1), (6, 4), minval=-1, maxval=1),
                       terminated=jnp.asarray([0.0, 1.0, 0.0, 0.0, 1.0, 0.0]))
    results = {}
    for schedule in ("sequential", "paired"):
        cfg = _tiny_config(algo, update_schedule=schedule, init_gain=8.0, t_sim=10)  # a spiking actor that learns
        agent = make_agent(cfg, 1, bounds if algo == "fsddpg" else None)
        trainer = make_train(cfg, StandInEnv(), agent)
        state = trainer.init(jax.random.PRNGKey(0))
        # distinct target networks, so a mix-up of online and target parameters shows
        state = state.replace(target_actor=jax.tree.map(lambda x: 0.9 * x, state.actor),
                              target_critic=jax.tree.map(lambda x: 1.1 * x, state.critic))
        action = jax.random.normal(jax.random.fold_in(key, 2), (6,) + agent.representation_shape())
        results[schedule] = jax.jit(trainer.update_on_batch)(state, batch.replace(action=action))
    (seq, seq_m), (par, par_m) = results["sequential"], results["paired"]
    assert set(seq_m) == set(par_m)
    for name in seq_m:
        np.testing.assert_allclose(np.asarray(par_m[name]), np.asarray(seq_m[name]), rtol=1e-5, atol=1e-6,
                                   err_msg=name)
    for field in ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt"):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-6),
                     getattr(seq, field), getattr(par, field))
    for field in ("actor", "critic"):  # the update moved both networks: the comparison above is not vacuous
        moved = jax.tree.leaves(jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), getattr(seq, field),
                                             getattr(state, field)))
        assert max(moved) > 1e-6, field


@struct.dataclass
class _LinearState:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict
    metrics: dict


class _LinearEnv:
    """A batched stand-in for envs.BatchedEnv with the fields `Trainer` reads (it compiles in a moment, MJX in
    tens of seconds): obs' = 0.9 obs + action, reward -|obs'|^2, an episode ends when |obs'_0| > 0.5 and restarts
    from a random start."""

    observation_size, action_size = 3, 1

    def __init__(self, num_envs):
        self.num_envs = num_envs

    def _start(self, key):
        return jax.random.uniform(key, (self.num_envs, 3), minval=-0.3, maxval=0.3)

    def reset(self, key):
        obs, zero = self._start(key), jnp.zeros(self.num_envs)
        info = {"final_obs": obs, "episode_done": zero, "rng": key, "episode_return": zero}
        return _LinearState(obs, zero, zero, info, {"completed_return": zero})

    def step(self, state, action):
        key, k_reset = jax.random.split(state.info["rng"])
        nxt = 0.9 * state.obs + action
        reward = -jnp.sum(nxt ** 2, axis=-1)
        done = (jnp.abs(nxt[:, 0]) > 0.5).astype(jnp.float32)
        ret = state.info["episode_return"] + reward
        info = {"final_obs": nxt, "episode_done": done, "rng": key, "episode_return": ret * (1 - done)}
        obs = jnp.where(done[:, None] > 0, self._start(k_reset), nxt)
        return _LinearState(obs, reward, done, info, {"completed_return": ret * done})


def test_chunk_equals_the_step_by_step_loop_and_skips_updates_before_learning_starts():
    """A training chunk straddling learning_starts (2 seeds vmapped, 8 vector steps of 2 envs, learning after
    step 10) gives the state of the plain loop `vector_step`, then `learn` when steps > learning_starts, seed by
    seed; and the warm-up vector steps branch around the updates (a lax.cond that vmap keeps) instead of
    computing them and dropping the result."""
    from jsnn.train import _LEARNED_FIELDS, make_train

    cfg = _tiny_config("ddpg", seeds=2, envs_per_seed=2, learning_starts=10, total_steps=16, eval_every=16)
    trainer = make_train(cfg, _LinearEnv(2), make_agent(cfg, 1))
    state0 = trainer.init_seeds(jax.random.split(jax.random.PRNGKey(5), 2))
    seed_state = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    expected = []
    vector_step, learn = jax.jit(trainer.vector_step), jax.jit(trainer.learn)
    for i in range(2):
        s = seed_state(state0, i)
        for _ in range(8):
            s, _ = vector_step(s)
            if int(s.steps) > cfg.learning_starts:
                s, _ = learn(s)
        expected.append(s)
    jaxpr = jax.make_jaxpr(trainer.chunk_seeds, static_argnums=1)(state0, 8)
    state, metrics = trainer.chunk_seeds(state0, 8)
    assert np.asarray(metrics["learn_steps"]).tolist() == [3, 3]  # after steps 12, 14, 16
    assert np.all(np.asarray(metrics["train_episodes"]) > 0)  # episodes ended (and restarted) inside the chunk
    for i in range(2):
        got = seed_state(state, i)
        assert int(got.updates) == 3 * cfg.updates_per_step == int(expected[i].updates)
        for field in _LEARNED_FIELDS + ("replay", "env_state", "noise", "key", "steps"):
            jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
                         getattr(got, field), getattr(expected[i], field))
    conds = [e for e in all_eqns(jaxpr.jaxpr) if e.primitive.name == "cond"]
    update_conds = [e for e in conds if any(x.primitive.name == "scan" and x.params["length"] == cfg.updates_per_step
                                             for b in e.params["branches"] for x in all_eqns(b.jaxpr))]
    assert len(update_conds) == 1, f"{len(conds)} conds, {len(update_conds)} around the updates"


def test_xla_options_reach_the_chunk_program_and_unknown_ones_fail_before_it(monkeypatch):
    """config.xla_options are the training chunk's jax.jit compiler_options, typed; an option this XLA does not
    know, or a value of the wrong type, stops make_train with a ConfigError naming the field."""
    from jsnn.train import make_train

    cfg = _tiny_config("ddpg", xla_options="xla_gpu_experimental_force_split_k=1, xla_gpu_dot_merger_threshold_mb=0")
    assert cfg.compiler_options() == {"xla_gpu_experimental_force_split_k": 1, "xla_gpu_dot_merger_threshold_mb": 0}
    assert _tiny_config("ddpg").compiler_options() == {}
    trainer = make_train(cfg, _LinearEnv(1), make_agent(cfg, 1))
    seen = []
    jit = jax.jit
    monkeypatch.setattr(jax, "jit", lambda fn, **kw: seen.append(kw) or jit(fn, **kw))
    trainer.chunk_seeds  # builds the jitted chunk (no trace, no compile)
    assert seen and seen[-1]["compiler_options"] == cfg.compiler_options()
    monkeypatch.setattr(jax, "jit", jit)
    for bad in ("xla_gpu_no_such_option=1", "xla_gpu_experimental_force_split_k=two"):
        with pytest.raises(ConfigError, match="xla_options"):
            make_train(cfg.replace(xla_options=bad), _LinearEnv(1), make_agent(cfg, 1))


def test_a_checkpoint_keeps_the_filled_replay_rows_and_restores_the_whole_state(tmp_path):
    """run._save_checkpoint writes only the replay rows filled so far (host.json's replay_rows; the rest were
    never written) and run.restore_checkpoint gives back the whole state, the unwritten rows as zeros; a
    checkpoint of every row (no replay_rows, as before session 56) restores as it was, and `like` may be abstract."""
    from jsnn.checkpoint import CheckpointDir, CheckpointError, restore_pytree, save_pytree
    from jsnn.run import REPLAY_ROWS, _save_checkpoint, restore_checkpoint
    from jsnn.train import make_train

    cfg = _tiny_config("ddpg", seeds=2, envs_per_seed=2, learning_starts=2, total_steps=100, eval_every=20)
    trainer = make_train(cfg, _LinearEnv(2), make_agent(cfg, 1))
    state, _ = trainer.chunk_seeds(trainer.init_seeds(jax.random.split(jax.random.PRNGKey(5), 2)), 7)
    assert np.asarray(state.replay.size).tolist() == [14, 14] and state.replay.data.obs.shape[:2] == (2, 100)
    ckpt = CheckpointDir(tmp_path)
    _save_checkpoint(ckpt, 14, state, state.actor, {"steps": 14}, [])
    assert json.loads((ckpt.latest() / "host.json").read_text())[REPLAY_ROWS] == 14
    like = {"train": jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state), "best_actor": state.actor}
    restored, host = restore_checkpoint(ckpt, like)
    assert host == {"steps": 14}
    jax.tree.map(np.testing.assert_array_equal, restored["train"], jax.tree.map(np.asarray, state))
    assert restored["train"].replay.data.obs.shape == (2, 100, 3)
    on_disk = ckpt.latest() / "state"  # the replay there: 14 of 100 rows
    cut = state.replace(replay=state.replay.replace(data=jax.tree.map(lambda d: d[:, :14], state.replay.data)))
    assert restore_pytree(on_disk, {"train": cut, "best_actor": state.actor})["train"].replay.data.obs.shape[1] == 14
    with pytest.raises(CheckpointError, match="shape"):
        restore_pytree(on_disk, {"train": state, "best_actor": state.actor})
    save_pytree(on_disk, {"train": state, "best_actor": state.actor})  # every row, and no replay_rows
    (ckpt.latest() / "host.json").write_text(json.dumps({"steps": 14}))
    restored, _ = restore_checkpoint(ckpt, like)
    jax.tree.map(np.testing.assert_array_equal, restored["train"], jax.tree.map(np.asarray, state))


def test_learning_draws_no_key_of_the_next_vector_step(monkeypatch):
    """The replay batches of `learn` (updates and the diagnostics' probe) and the exploration noise of the next
    `vector_step` use different keys (under JAX's partitionable threefry fold_in(k, j) == split(k, n)[j], so
    keys folded from the carry collided with the next step's split)."""
    import jsnn.train as train_mod
    from jsnn.train import make_train

    drawn = {"learn": [], "noise": []}
    as_bytes = lambda k: np.asarray(jax.random.key_data(k) if jnp.issubdtype(k.dtype, jax.dtypes.prng_key)
                                    else k).tobytes()
    sample, noise = train_mod.replay_sample, train_mod.noise_sample
    monkeypatch.setattr(train_mod, "replay_sample", lambda r, k, b: drawn["learn"].append(as_bytes(k)) or
                        sample(r, k, b))
    monkeypatch.setattr(train_mod, "noise_sample", lambda k, *a: drawn["noise"].append(as_bytes(k)) or noise(k, *a))
    cfg = _tiny_config("ddpg", seeds=1, envs_per_seed=2, learning_starts=2, total_steps=16, eval_every=16)
    trainer = make_train(cfg, _LinearEnv(2), make_agent(cfg, 1))
    s = jax.tree.map(lambda x: x[0], trainer.init_seeds(jax.random.split(jax.random.PRNGKey(5), 1)))
    with jax.disable_jit():
        for _ in range(4):
            s, _ = trainer.vector_step(s)
            s, _ = trainer.learn(s)
        s, _ = trainer.vector_step(s)
    assert len(drawn["learn"]) == 4 * (cfg.updates_per_step + 1) and len(drawn["noise"]) == 5
    assert not set(drawn["learn"]) & set(drawn["noise"])


@pytest.mark.parametrize("bounds, message", [
    ((np.zeros(3), np.ones(2)), "two \\[d\\] arrays"),
    ((np.array([0.0, np.nan, 0.0]), np.ones(3)), "NaN or inf"),
    ((np.array([0.0, 2.0, 0.0]), np.ones(3)), "s_min > s_max at observation indices \\[1\\]"),
])
def test_fsddpg_refuses_bad_bounds_by_name(bounds, message):
    with pytest.raises(ValueError, match=message):
        make_agent(_tiny_config("fsddpg"), 1, bounds)


@pytest.mark.parametrize("overlay", ["fast.yaml", "norse11_surrogate.yaml"])
def test_overlay_configs_validate_on_every_preset(overlay):
    """experiments/configs' overlays (for --config) load on top of each (algo, env) preset and validate; the
    Norse 1.1 overlay changes only the surrogate's beta (to 1, what Norse 1.1's SuperSpike computes)."""
    path = config_lib.CONFIG_DIR / overlay
    for algo, env in [("ddpg", "hopper"), ("fsddpg", "hopper"), ("ddpg", "halfcheetah"), ("fsddpg", "halfcheetah")]:
        base, cfg = config_lib.load(algo, env), config_lib.load(algo, env, str(path))
        changed = {f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) != getattr(base, f.name)}
        assert changed and changed <= set(config_lib.read_file(path))
        if overlay == "norse11_surrogate.yaml":
            assert changed == {"surrogate_beta"} and cfg.surrogate_beta == 1.0
