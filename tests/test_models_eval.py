"""Trained-model loading/shipping (jsnn.models), the Gymnasium adapter (jsnn.gym_adapter) and
experiments/evaluate.py, on fake run directories (issue 5). CPU, InvertedPendulum-v4, tiny networks.

The DDPG fake run's seed 0 is a hand-set actor computing tanh(K . obs), a controller that balances the pendulum
for the whole 1000 steps (so the time limit and long-horizon MJX/Gymnasium agreement are exercised); seed 1 is
randomly initialised and falls within ~10 steps.
"""

import json
import pathlib
import shutil

import jax
import numpy as np
import pytest

from scripts import load_script

from jsnn import config as config_lib
from jsnn.agents import make_agent
from jsnn.checkpoint import save_pytree
from jsnn.gym_adapter import (evaluate_gymnasium, gym_id, gymnasium_episodes, make_act, make_gym_env, mjx_starts,
                              run_episode)
from jsnn.models import ModelLoadError, TrainedModels, export_models, load_models
from jsnn.run import save_bounds


evaluate_cli = load_script("experiments/evaluate.py")

OBS, ACT = 4, 1  # InvertedPendulum-v4
K = np.array([1.0, 10.0, 1.0, 1.0], np.float32)  # balances InvertedPendulum-v4 (found by a small grid search)
BOUNDS = (np.array([-1.0, -0.2, -3.0, -3.0], np.float32), np.array([1.0, 0.2, 3.0, 3.0], np.float32))


def _config(algo, **kw):
    return config_lib.from_dict({"env": "inverted_pendulum", "algo": algo, "seeds": 2, "actor_hidden": [16, 16],
                                 "critic_hidden": [16, 16], "critic_state_hidden": 16, "t_sim": 8, **kw})


def _controller_params(params):
    """Overwrite a [4 -> 16 -> 16 -> 1] MLP actor so that it computes tanh(K . obs) exactly:
    h1 = relu(+-K . obs), h2 = h1 (on two units), out = h2[0] - h2[1]."""
    p = jax.tree.map(lambda x: np.zeros_like(np.asarray(x)), params)
    p["TorchDense_0"]["Dense_0"]["kernel"][:, 0] = K
    p["TorchDense_0"]["Dense_0"]["kernel"][:, 1] = -K
    p["TorchDense_1"]["Dense_0"]["kernel"][0, 0] = 1.0
    p["TorchDense_1"]["Dense_0"]["kernel"][1, 1] = 1.0
    p["TorchDense_2"]["Dense_0"]["kernel"][0, 0] = 1.0
    p["TorchDense_2"]["Dense_0"]["kernel"][1, 0] = -1.0
    return p


def _fake_run(root: pathlib.Path, algo: str, controller: bool = False, **kw):
    cfg = _config(algo, **kw)
    root.mkdir(parents=True)
    config_lib.save(cfg, root / "config.json")
    save_bounds(root / "bounds.npz", s_min=BOUNDS[0], s_max=BOUNDS[1], mean_abs=np.ones(OBS, np.float32))
    agent = make_agent(cfg, ACT, BOUNDS if algo == "fsddpg" else None)
    saved = []
    init = jax.jit(lambda k: agent.init(k, OBS)[0])  # one compile instead of eager op-by-op tracing
    for s in range(cfg.seeds):
        params = jax.tree.map(np.asarray, init(jax.random.PRNGKey(100 + s)))
        if controller and s == 0:
            params = _controller_params(params)
        save_pytree(root / "best" / f"seed_{s}", params)
        saved.append(params)
    (root / "checkpoints").mkdir()
    (root / "checkpoints" / "LATEST").write_text("step_000000001\n")  # stands in for training state
    (root / "metrics.csv").write_text("step,seed\n")
    return saved


@pytest.fixture(scope="module")
def ddpg_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs") / "ddpg-inverted_pendulum"
    return root, _fake_run(root, "ddpg", controller=True)


@pytest.fixture(scope="module")
def fsddpg_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs") / "fsddpg-inverted_pendulum"
    return root, _fake_run(root, "fsddpg")


@pytest.fixture(scope="module")
def ddpg_models(ddpg_run):
    return load_models(ddpg_run[0])


@pytest.fixture(scope="module")
def fsddpg_models(fsddpg_run):
    return load_models(fsddpg_run[0])


def _assert_params_equal(stacked, saved):
    for s, tree in enumerate(saved):
        got = jax.tree.map(lambda x: x[s], stacked)
        assert jax.tree.structure(got) == jax.tree.structure(tree)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(tree)):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype


# ---------------------------------------------------------------------------------------------- loading
def test_load_round_trip_ddpg(ddpg_run, ddpg_models):
    m = ddpg_models
    assert isinstance(m, TrainedModels)
    assert (m.algo, m.env_name, m.num_seeds, m.seed_ids, m.obs_size, m.action_size) == \
        ("ddpg", "inverted_pendulum", 2, (0, 1), OBS, ACT)
    assert m.name == "inverted_pendulum-ddpg"
    assert not m.agent.spiking
    _assert_params_equal(m.actor_params, ddpg_run[1])
    assert all(x.shape[0] == 2 for x in jax.tree.leaves(m.actor_params))
    np.testing.assert_array_equal(m.bounds["mean_abs"], np.ones(OBS))  # DDPG bounds kept where present
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32) * 0.1
    np.testing.assert_allclose(np.asarray(m.policy(0)(obs)), np.tanh(obs @ K)[:, None], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(m.act(m.actor_params_of(1), obs)), np.asarray(m.policy(1)(obs)),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.act_all(np.stack([obs, obs])))[0], np.asarray(m.policy(0)(obs)),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(IndexError):
        m.actor_params_of(2)


def test_load_round_trip_fsddpg(fsddpg_run, fsddpg_models, tmp_path):
    m = fsddpg_models
    assert m.agent.spiking and m.algo == "fsddpg" and m.agent.encoder.t_sim == 8
    # a model trained with the GPU's fused kernels loads with this machine's (the same numbers: a schedule)
    gpu_trained = tmp_path / "gpu-trained"
    shutil.copytree(fsddpg_run[0], gpu_trained)
    cfg = json.loads((gpu_trained / "config.json").read_text())
    (gpu_trained / "config.json").write_text(json.dumps({**cfg, "neuron_kernel": "pallas"}))
    assert load_models(gpu_trained).config.neuron_kernel == "scan" == m.config.neuron_kernel
    _assert_params_equal(m.actor_params, fsddpg_run[1])
    np.testing.assert_array_equal(m.bounds["s_min"], BOUNDS[0])
    np.testing.assert_array_equal(np.asarray(m.agent.bounds[1]), BOUNDS[1])
    a = np.asarray(m.policy(1)(np.zeros((3, OBS), np.float32)))
    assert a.shape == (3, ACT) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)


def test_load_errors(tmp_path, ddpg_run, fsddpg_run):
    import shutil

    with pytest.raises(ModelLoadError, match="model directory not found"):
        load_models(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelLoadError, match="no config.json"):
        load_models(tmp_path / "empty")

    no_bounds = tmp_path / "no_bounds"
    shutil.copytree(fsddpg_run[0], no_bounds)
    (no_bounds / "bounds.npz").unlink()
    with pytest.raises(ModelLoadError, match="FS-DDPG model but has no bounds.npz"):
        load_models(no_bounds)
    ddpg_no_bounds = tmp_path / "ddpg_no_bounds"  # DDPG does not need bounds
    shutil.copytree(ddpg_run[0], ddpg_no_bounds)
    (ddpg_no_bounds / "bounds.npz").unlink()
    assert load_models(ddpg_no_bounds).bounds is None

    no_best = tmp_path / "no_best"
    shutil.copytree(ddpg_run[0], no_best)
    shutil.rmtree(no_best / "best")
    with pytest.raises(ModelLoadError, match="train first or pass a run directory"):
        load_models(no_best)

    missing_seed = tmp_path / "missing_seed"  # best/ must hold exactly seed_0 ... seed_{seeds-1}
    shutil.copytree(ddpg_run[0], missing_seed)
    seeds = json.loads((missing_seed / "config.json").read_text())["seeds"]
    shutil.copytree(missing_seed / "best" / "seed_0", missing_seed / "best" / f"seed_{seeds}")
    with pytest.raises(ModelLoadError, match=rf"holds seeds \[0, .*{seeds}\], but config.json has seeds={seeds}"):
        load_models(missing_seed)
    shutil.rmtree(missing_seed / "best" / f"seed_{seeds}")
    shutil.rmtree(missing_seed / "best" / "seed_0")
    with pytest.raises(ModelLoadError, match="is not one run's"):
        load_models(missing_seed)

    wrong = tmp_path / "wrong_arch"
    shutil.copytree(ddpg_run[0], wrong)
    config_lib.save(_config("ddpg", actor_hidden=[8, 8]), wrong / "config.json")
    with pytest.raises(ModelLoadError, match="does not match config.json"):
        load_models(wrong)

    # broken files are named, not traced back from numpy, orbax or envs
    def broken(name, src, edit):
        d = tmp_path / name
        shutil.copytree(src, d)
        edit(d)
        return d

    cfg_of = lambda d: json.loads((d / "config.json").read_text())
    cases = [
        ("list_config", ddpg_run[0], lambda d: (d / "config.json").write_text("[1, 2]"), "expected a mapping"),
        ("bad_env", ddpg_run[0],
         lambda d: (d / "config.json").write_text(json.dumps({**cfg_of(d), "env": "nosuchbot"})),
         "unknown environment 'nosuchbot'"),
        ("garbage_bounds", fsddpg_run[0], lambda d: (d / "bounds.npz").write_bytes(b"garbage"),
         "not a readable bounds file"),
        ("nan_bounds", fsddpg_run[0],
         lambda d: np.savez(d / "bounds.npz", s_min=np.full(4, np.nan), s_max=np.ones(4)), "NaN or inf"),
        ("empty_seed", ddpg_run[0],
         lambda d: [f.unlink() if f.is_file() else shutil.rmtree(f) for f in (d / "best" / "seed_0").iterdir()],
         "not a readable checkpoint"),
    ]
    for name, src, edit, message in cases:
        with pytest.raises(ModelLoadError, match=message):
            load_models(broken(name, src, edit))

    bad_cfg = tmp_path / "bad_cfg"
    shutil.copytree(ddpg_run[0], bad_cfg)
    (bad_cfg / "config.json").write_text(json.dumps({"env": "inverted_pendulum", "bogus": 1}))
    with pytest.raises(ModelLoadError, match="not a valid training config"):
        load_models(bad_cfg)


def test_export_models(tmp_path, fsddpg_run, monkeypatch):
    import jsnn.models as models_lib

    monkeypatch.setattr(models_lib, "MODELS_DIR", tmp_path / "models")
    dest = export_models(fsddpg_run[0])  # default: models/<robot>-<agent>
    assert dest == tmp_path / "models" / "inverted_pendulum-fsddpg"
    names = sorted(p.name for p in dest.iterdir())
    assert names == ["best", "bounds.npz", "config.json"]  # no checkpoints/, logs or temporary directories
    assert sorted(p.name for p in (dest / "best").iterdir()) == ["seed_0", "seed_1"]
    assert not [p for p in dest.parent.iterdir() if p.name.startswith(".")]
    size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())
    assert size < 1_000_000
    shipped = load_models("inverted_pendulum-fsddpg")  # looked up under models/
    assert shipped.path == dest
    _assert_params_equal(shipped.actor_params, fsddpg_run[1])
    with pytest.raises(FileExistsError, match="overwrite"):
        export_models(fsddpg_run[0], dest)
    assert export_models(fsddpg_run[0], dest, overwrite=True) == dest
    with pytest.raises(ModelLoadError):
        export_models(tmp_path / "missing", tmp_path / "x")
    assert models_lib._main(["show", str(dest)]) == 0


# ---------------------------------------------------------------------------------------------- Gymnasium
def _numpy_mlp(params, obs):
    """NumPy forward pass of the DDPG actor (independent of jsnn/JAX)."""
    x = np.asarray(obs, np.float64)
    layers = [params[f"TorchDense_{i}"]["Dense_0"] for i in range(3)]
    for layer in layers[:-1]:
        x = np.maximum(x @ layer["kernel"] + layer["bias"], 0.0)
    return np.tanh(x @ layers[-1]["kernel"] + layers[-1]["bias"])


def _numpy_episode(params, seed, T=1000):
    genv = make_gym_env("inverted_pendulum")
    obs, _ = genv.reset(seed=seed)
    total = 0.0
    for t in range(T):
        obs, r, term, _, _ = genv.unwrapped.step(_numpy_mlp(params, obs))
        total += r
        if term:
            return total, t + 1
    return total, T


def test_gym_adapter_ddpg_matches_numpy_policy(ddpg_run, ddpg_models):
    from jsnn.gym_adapter import episode_seeds

    assert gym_id("inverted_pendulum") == "InvertedPendulum-v4" and gym_id("hopper") == "Hopper-v4"
    assert gym_id("halfcheetah") == "HalfCheetah-v4"
    res = gymnasium_episodes(ddpg_models, episodes=2, seed=5)
    assert res.returns.shape == (2, 2) and res.lengths.shape == (2, 2)
    seeds = episode_seeds(5, 2, 2)
    for s in range(2):
        for e in range(2):
            ret, length = _numpy_episode(ddpg_run[1][s], int(seeds[s, e]))
            assert res.lengths[s, e] == length
            assert abs(res.returns[s, e] - ret) < 1e-9
    # the balancing controller survives to the 1000-step time limit (truncation, not termination)
    np.testing.assert_array_equal(res.returns[0], [1000.0, 1000.0])
    assert not res.terminated[0].any() and res.terminated[1].all()
    assert 1 <= res.lengths[1].max() < 100
    # per-step act(params, obs[1, d]) agrees with the lockstep batch
    act = make_act(ddpg_models)
    ret, length, term = run_episode(make_gym_env("inverted_pendulum"), act, ddpg_models.actor_params_of(1),
                                    seed=int(seeds[1, 0]))
    assert (ret, length, term) == (res.returns[1, 0], res.lengths[1, 0], True)
    ret, length, term = run_episode(make_gym_env("inverted_pendulum"), act, ddpg_models.actor_params_of(0),
                                    seed=1, episode_length=50)
    assert (ret, length, term) == (50.0, 50, False)


def test_gym_adapter_fsddpg(fsddpg_models):
    returns = evaluate_gymnasium(fsddpg_models, episodes=3, seed=1)
    assert isinstance(returns, np.ndarray) and returns.shape == (2, 3)
    assert np.all(np.isfinite(returns)) and np.all(returns >= 1)
    one_by_one = gymnasium_episodes(fsddpg_models, episodes=3, seed=1, lockstep=False)
    np.testing.assert_allclose(one_by_one.returns, returns, atol=1.0)  # batch vs [1, d] calls: same episodes
    again = evaluate_gymnasium(fsddpg_models, episodes=3, seed=1)
    np.testing.assert_array_equal(again, returns)  # deterministic


def test_mjx_starts_are_the_rollout_starts(ddpg_models):
    env = ddpg_models.make_env()
    keys = jax.random.split(jax.random.PRNGKey(3), 4).reshape(2, 2, -1)
    qpos, qvel = mjx_starts(env, keys)
    assert qpos.shape == (2, 2, 2) and qvel.shape == (2, 2, 2)
    q, v = env.sample_initial_state(jax.random.split(keys[1, 0])[0])
    np.testing.assert_array_equal(qpos[1, 0], np.asarray(q))
    np.testing.assert_array_equal(qvel[1, 0], np.asarray(v))


# ---------------------------------------------------------------------------------------------- CLI
def test_evaluate_cli_mjx_vs_gymnasium(ddpg_run, capsys):
    root = ddpg_run[0]
    assert evaluate_cli.main([str(root), "--gymnasium", "--episodes", "3", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "MJX mean +- std" in out and "Gymnasium mean +- std" in out and "all" in out
    result = json.loads((root / "evaluation.json").read_text())
    assert result["episodes"] == 3 and result["seed_ids"] == [0, 1] and result["algo"] == "ddpg"
    mjx, gym = np.array(result["mjx"]["returns"]), np.array(result["gymnasium"]["returns"])
    assert mjx.shape == gym.shape == (2, 3)
    assert np.all(np.isfinite(mjx)) and np.all(np.isfinite(gym))
    # same policy, same start states: the balancing controller lasts 1000 steps in both simulators, and the
    # falling random policy falls at the same step (or within one) in both
    np.testing.assert_array_equal(mjx[0], 1000.0)
    np.testing.assert_array_equal(gym[0], 1000.0)
    assert np.abs(mjx[1] - gym[1]).max() <= 1.0
    assert result["paired_difference"]["max_abs"] <= 1.0
    assert abs(result["mjx"]["mean"] - mjx.mean()) < 1e-9 and abs(result["mjx"]["std"] - mjx.std()) < 1e-9
    np.testing.assert_allclose(result["gymnasium"]["per_seed_mean"], gym.mean(axis=1))


def test_evaluate_cli_errors(tmp_path, capsys):
    assert evaluate_cli.main([str(tmp_path / "missing")]) == 2
    assert "model directory not found" in capsys.readouterr().err
    assert evaluate_cli.main([str(tmp_path), "--episodes", "0"]) == 2
    for length in ("0", "-1"):  # 0 was read as "the run's" and -1 gave returns of 0
        assert evaluate_cli.main([str(tmp_path), "--episode-length", length]) == 2
        assert "--episode-length must be >= 1" in capsys.readouterr().err


def test_report_and_encoder_entropy_refuse_bad_input(tmp_path, capsys):
    report_cli, entropy_cli = load_script("experiments/report.py"), load_script("experiments/encoder_entropy.py")
    with pytest.raises(SystemExit):
        report_cli.main(["--runs", str(tmp_path / "missing")])
    assert "not a directory" in capsys.readouterr().err
    assert report_cli.main(["--runs", str(tmp_path)]) == 1  # no runs there
    assert "no runs under" in capsys.readouterr().err
    (tmp_path / "ddpg-hopper").mkdir()
    (tmp_path / "ddpg-hopper" / "metrics.csv").write_text("step,seed,eval_return_mean\n1000,0,abc\n")
    with pytest.raises(SystemExit, match="is not a metrics file"):
        report_cli.main(["--runs", str(tmp_path), "--figures", str(tmp_path / "figs")])
    assert evaluate_cli.main([str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        entropy_cli.main(["--quick", "--n", "0"])
    assert "--n must be >= 1" in capsys.readouterr().err


def test_evaluate_cli_fsddpg_spiking_in_both_simulators(fsddpg_run, tmp_path):
    out = tmp_path / "eval.json"
    assert evaluate_cli.main([str(fsddpg_run[0]), "--gymnasium", "--episodes", "2", "--episode-length", "200",
                              "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["algo"] == "fsddpg" and result["episode_length"] == 200
    assert result["gymnasium_starts"] == "same as MJX"
    mjx, gym = np.array(result["mjx"]["returns"]), np.array(result["gymnasium"]["returns"])
    assert mjx.shape == gym.shape == (2, 2) and np.all(mjx >= 1) and np.all(gym >= 1)
    assert np.abs(mjx - gym).max() <= 1.0
    assert not (fsddpg_run[0] / "evaluation.json").exists()  # --out respected


def test_save_pytree_recovers_from_a_save_killed_between_its_renames(tmp_path):
    """save_pytree renames the old version aside before moving the new one in; killed in between, only
    <path>.old exists: restore and the next save take it back instead of losing it."""
    from jsnn.checkpoint import restore_pytree

    path = tmp_path / "seed_0"
    tree = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    save_pytree(path, tree)
    path.rename(path.with_name("seed_0.old"))  # the state such a kill leaves
    np.testing.assert_array_equal(restore_pytree(path, tree)["w"], tree["w"])
    path.rename(path.with_name("seed_0.old"))
    save_pytree(tmp_path / "seed_0", {"w": tree["w"] + 1})
    assert not path.with_name("seed_0.old").exists()
    np.testing.assert_array_equal(restore_pytree(path, tree)["w"], tree["w"] + 1)


def test_solver_caps_along_trained_gaits(ddpg_run, capsys):
    solver_caps = load_script("experiments/diagnose/solver_caps.py")
    assert solver_caps.main(["--models", str(ddpg_run[0]), "--caps", "4", "--starts", "1", "--steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "inverted_pendulum" in out and "cap 4/8: 0 of" in out and "steps stop short" in out


def test_report_rows_of_a_merged_run_name_each_run_s_steps_and_device():
    """A merged run's final_eval.json keeps steps_trained and training_device per run (jsnn.run.merge_runs)."""
    report_cli = load_script("experiments/report.py")
    final = {"mean": 1977.2, "std": 553.6, "wall_seconds": None, "device": "cpu",
             "steps_trained": [200000, 170000], "training_device": ["cpu", "cpu"]}
    row = report_cli.table_rows("halfcheetah", {"fsddpg": {"final": final, "gym": None}, "ddpg": None})[0]
    assert "1977 +- 554 (training stopped at 200,000 / 170,000 steps)" in row and row.endswith("| n/a | cpu |")
    one = report_cli.table_rows("hopper", {"ddpg": {"final": dict(final, steps_trained=640000,
                                                                   training_device="NVIDIA H100"), "gym": None}})
    assert "(training stopped at 640,000 steps)" in one[1] and one[1].endswith("| NVIDIA H100 |")
    finished = dict(final, steps_trained=[None, None], training_device=None)
    assert "stopped" not in report_cli.table_rows("hopper", {"ddpg": {"final": finished, "gym": None}})[1]


def test_a_seed_s_evaluation_starts_do_not_depend_on_the_other_seeds():
    """evaluate.py's start keys come from --seed and each model's seed id alone (a merged run's seed 0 starts as
    it did alone), distinct across seeds and episodes."""
    keys = np.asarray(evaluate_cli.episode_keys(0, (0, 1), 15))
    assert keys.shape == (2, 15, 2)
    np.testing.assert_array_equal(keys[:1], np.asarray(evaluate_cli.episode_keys(0, (0,), 15)))
    np.testing.assert_array_equal(keys[1:], np.asarray(evaluate_cli.episode_keys(0, (1,), 15)))
    assert len({tuple(k) for k in keys.reshape(-1, 2)}) == 30
    assert not np.array_equal(keys, np.asarray(evaluate_cli.episode_keys(1, (0, 1), 15)))  # --seed matters


def test_action_sensitivity_counts_live_states_and_scales_with_the_noise(ddpg_models, fsddpg_models):
    """experiments/diagnose/action_sensitivity.py's measure on stated states: no noise changes no action (either
    agent); the hand-set controller tanh(K . obs) moves at every draw, by sqrt(c)-proportional steps while the noise
    is small (E20: std sqrt(c * M_i); the same keys draw the same z); dead states are not perturbed."""
    sens = load_script("experiments/diagnose/action_sensitivity.py")
    rng = np.random.default_rng(0)
    obs = rng.uniform(BOUNDS[0], BOUNDS[1], (2, 30, OBS)).astype(np.float32) * 0.1
    alive = np.ones((2, 30), np.float32)
    alive[1, 20:] = 0.0  # seed 1 fell at step 20
    mags = [1.0] * OBS
    for models in (ddpg_models, fsddpg_models):
        quiet = sens.action_changes(models, obs, alive, [1, 2], 0.0, mags, every=5, draws=3, seed=0)
        assert [x.size for x in quiet] == [6 * 3, 4 * 3]  # live states 0, 5, ..., 25 and 0, 5, 10, 15
        assert sens.summarise(np.concatenate(quiet))["unchanged"] == 1.0
    small, four = (sens.action_changes(ddpg_models, obs, alive, [1, 2], c, mags, every=5, draws=3, seed=0)[0]
                   for c in (1e-8, 4e-8))
    assert np.all(small > 0) and sens.summarise(small)["unchanged"] == 0.0
    np.testing.assert_allclose(four / small, 2.0, rtol=0.05)
