"""Robustness grids (SPEC section 6, issue 6) on CPU: a tiny grid end to end through the CLI's main(), the CSV
schema, zero noise = unperturbed exactly, common random numbers across agents, reproducibility from --seed.

One grid program is compiled for the whole module (InvertedPendulum, tiny networks, 25-step episodes): both
custom experiments have 3 conditions x 2 episodes, so they share it, and the reruns reuse it too.
"""

import csv
import json
import pathlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scripts import load_script

import envs
from jsnn import robustness as rb
from jsnn.agents import make_agent
from jsnn.config import TrainConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
ROBOT = "inverted_pendulum"
T = 25
SEED = 3
AWGN = f"id=tiny-awgn robot={ROBOT} kind=awgn indices=0,2 c=0,10 episodes=2 episode_length={T}"
IMPULSE = f"id=tiny-impulse robot={ROBOT} kind=impulse indices=1 c=1,10 p=0.5 episodes=2 episode_length={T}"


@pytest.fixture(scope="module")
def cli():
    return load_script("experiments/robustness.py")


@pytest.fixture(scope="module")
def agents():
    d, n_act = 4, 1
    out = []
    for i, algo in enumerate(("ddpg", "fsddpg")):
        cfg = TrainConfig(env=ROBOT, algo=algo, actor_hidden=(16, 16), critic_hidden=(16, 16),
                          critic_state_hidden=16, t_sim=4, total_steps=1000, eval_every=1000, learning_starts=0,
                          batch_size=10)
        agent = make_agent(cfg, n_act, (-np.ones(d), np.ones(d)))
        rows = [agent.init(jax.random.PRNGKey(10 * i + s), d)[0] for s in range(2)]
        out.append(rb.EvalAgent(algo, agent, jax.tree.map(lambda *x: np.stack(x), *rows), (0, 1)))
    return out


@pytest.fixture(scope="module")
def run1(cli, agents, tmp_path_factory):
    out = tmp_path_factory.mktemp("robustness")
    results = cli.main(["--custom", AWGN, "--custom", IMPULSE, "--out", str(out), "--seed", str(SEED),
                        "--gymnasium", "--gymnasium-episodes", "1"], agents={ROBOT: agents})
    return out, {r.experiment.id: r for r in results}


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _returns(row):
    return np.array([float(x) for x in row["episode_returns"].split(";")])


# ---------------------------------------------------------------------------------------------- end to end
def test_end_to_end_csv_schema_and_figures(run1):
    out, res = run1
    for name in ("tiny-awgn.csv", "tiny-awgn_summary.csv", "tiny-awgn.png", "tiny-impulse.csv",
                 "tiny-impulse_heatmap.png", "tiny-impulse.png", f"magnitudes_{ROBOT}.json", "timing.json"):
        assert (out / name).is_file(), name
    with open(out / "tiny-awgn.csv") as f:
        assert tuple(next(csv.reader(f))) == rb.CSV_COLUMNS
    rows = _rows(out / "tiny-awgn.csv")
    assert len(rows) == 2 * 2 * 3  # agents x seeds x (reference + 2 grid points)
    assert {r["agent"] for r in rows} == {"ddpg", "fsddpg"} and {r["seed"] for r in rows} == {"0", "1"}
    assert [r["c"] for r in rows[:3]] == ["0", "0", "10"] and [r["unperturbed"] for r in rows[:3]] == ["1", "0", "0"]
    for r in rows:
        R = _returns(r)
        assert R.shape == (2,) and r["episodes"] == "2" and r["kind"] == "awgn" and r["p"] == ""
        np.testing.assert_allclose(float(r["return_mean"]), R.mean(), rtol=1e-6)
        np.testing.assert_allclose(float(r["return_std"]), R.std(), rtol=1e-6, atol=1e-6)
        ref = next(q for q in rows if q["agent"] == r["agent"] and q["seed"] == r["seed"] and q["unperturbed"] == "1")
        np.testing.assert_allclose(float(r["relative"]), R.mean() / _returns(ref).mean(), rtol=1e-6)
    summary = _rows(out / "tiny-awgn_summary.csv")
    assert tuple(summary[0]) == rb.SUMMARY_COLUMNS and len(summary) == 2 * 3
    imp = _rows(out / "tiny-impulse.csv")
    assert {(r["c"], r["p"]) for r in imp} == {("0", "0"), ("1", "0.5"), ("10", "0.5")}
    # the grid matches the results object, and the noise did change something
    g = res["tiny-awgn"].grid
    assert g.returns["ddpg"].shape == (2, 3, 2) and g.num_chunks == 1
    assert np.any(g.noise_sum["ddpg"][:, 2] != 0) and np.all(g.noise_sum["ddpg"][:, :2] == 0)
    timing = json.loads((out / "timing.json").read_text())
    assert timing["tiny-awgn"]["live_env_steps"] == sum(int(v.sum()) for v in g.lengths.values())
    assert timing["tiny-awgn"]["numerics"]["device_kind"] == jax.devices()[0].device_kind  # which card timed it
    assert timing["tiny-awgn"]["numerics"]["devices"] == g.devices == 1
    # compilation is timed apart from the run: the first grid compiles, the second (same shapes) reuses it
    assert timing["tiny-awgn"]["timed_after_compile"] and timing["tiny-awgn"]["compile_seconds"] > 0
    assert res["tiny-impulse"].grid.compile_seconds == 0 and timing["tiny-impulse"]["compile_seconds"] == 0
    assert 0 < g.seconds and timing["tiny-awgn"]["seconds"] == g.seconds
    assert timing["tiny-awgn"]["neuron_kernels"] == {"fsddpg": "scan"}  # which kernel ran the spiking models


def test_overview_figure_from_the_summaries(cli, run1, tmp_path):
    out, res = run1
    rows = rb.read_summary(out / "tiny-awgn_summary.csv")  # typed back as summary_rows made them
    assert rows[0]["unperturbed"] is True and rows[1]["unperturbed"] is False and np.isnan(rows[0]["p"])
    assert rows[2]["c"] == 10.0 and rows[2]["seeds"] == 2
    np.testing.assert_allclose(rows[2]["relative_mean"], np.nanmean(rb.relative_returns(
        res["tiny-awgn"].grid.returns[rows[2]["agent"]])[:, 2]), rtol=1e-6)
    assert rb.curve_points(res["tiny-awgn"].experiment, rows)["ddpg"]["c"].tolist() == [0.0, 10.0]
    # the run drew the overview of both grids; --overview redraws it from the CSVs alone, without models
    assert (out / "overview.png").is_file()
    (out / "overview.png").unlink()
    assert cli.main(["--custom", AWGN, "--custom", IMPULSE, "--out", str(out), "--overview"]) == 0
    assert (out / "overview.png").is_file()
    with pytest.raises(SystemExit, match="fewer than two"):
        cli.main(["--overview", "--out", str(tmp_path)])
    (tmp_path / "bad_summary.csv").write_text("agent,c\nddpg,1\n")
    with pytest.raises(rb.ExperimentError, match="not a robustness summary"):
        rb.read_summary(tmp_path / "bad_summary.csv")


def test_deterministic_reaches_xla_flags_before_jax_starts():
    """From the command line, by default (and with --deterministic, an abbreviation too, as argparse takes one)
    the flag is in XLA_FLAGS before JAX starts, not with --no-deterministic; loading the script imports no JAX."""
    import os
    import subprocess
    import sys

    code = "\n".join([
        "import os, runpy, sys",
        "g = runpy.run_path('experiments/robustness.py')",
        "assert 'jax' not in sys.modules, 'loading the script imported JAX'",
        "wants = g['_wants_determinism']",
        "assert wants(['--determ']) and wants(['--list']) and not wants(['--no-determ', '--list'])",
        "sys.argv = ['robustness.py', '--list']",
        "try:",
        "    runpy.run_path('experiments/robustness.py', run_name='__main__')",
        "except SystemExit as e:",
        "    assert not e.code, e.code",
        "print(os.environ['XLA_FLAGS'])"])
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "--xla_gpu_deterministic_ops=true"
    # --no-deterministic takes them out of an inherited XLA_FLAGS too
    off = code.replace("'robustness.py', '--list']", "'robustness.py', '--list', '--no-deterministic']")
    off = off.replace("print(os.environ['XLA_FLAGS'])", "print(repr(os.environ['XLA_FLAGS']))")
    env["XLA_FLAGS"] = "--xla_gpu_deterministic_ops=true --xla_foo=1"
    r = subprocess.run([sys.executable, "-c", off], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "'--xla_foo=1'"


def test_deterministic_flag_is_added_once_and_only_before_jax_starts(cli, agents, tmp_path, monkeypatch):
    flag = cli.DETERMINISTIC_FLAG
    assert cli.deterministic_xla_flags("") == flag
    assert cli.deterministic_xla_flags("--xla_foo=1") == f"--xla_foo=1 {flag}"
    assert cli.deterministic_xla_flags(f"--xla_foo=1 {flag}") == f"--xla_foo=1 {flag}"  # not twice
    assert cli.deterministic_xla_flags(f"{flag} --xla_foo=1", on=False) == "--xla_foo=1"  # --no-deterministic
    # in a process whose JAX has started without it, --deterministic cannot take effect: a clear error, no grid
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1")
    with pytest.raises(SystemExit, match="XLA_FLAGS lacks"):
        cli.main(["--custom", AWGN, "--out", str(tmp_path), "--deterministic"], agents={ROBOT: agents})
    assert not list(tmp_path.iterdir())
    # by default: nothing to say on a CPU, whose ops repeat anyway; a warning on a GPU
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cli._check_determinism(None)
        cli._check_determinism(False)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.warns(UserWarning, match="will not repeat bit for bit"):
        cli._check_determinism(None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cli._check_determinism(False)  # --no-deterministic: asked for


def test_gymnasium_spot_check(run1):
    out, _ = run1
    rows = _rows(out / "tiny-awgn_gymnasium.csv")
    assert tuple(rows[0]) == rb.GYM_COLUMNS
    assert {r["condition"] for r in rows} == {"0", "1", "2"} and {r["agent"] for r in rows} == {"ddpg", "fsddpg"}
    for r in rows:  # same starts, same noise draws: short pendulum episodes agree with CPU MuJoCo
        assert abs(int(r["mjx_length"]) - int(r["gymnasium_length"])) <= 2, r


def test_gymnasium_spot_check_counts_a_nan_actions_step_as_mjx_does(cli, agents, tmp_path):
    """A non-finite action steps as 0 and ends the episode (envs.core): that step's reward counts in both."""
    broken = [rb.EvalAgent(a.name, a.agent, jax.tree.map(lambda x: np.full_like(x, np.nan), a.params), a.seed_ids)
              for a in agents]
    cli.main(["--custom", AWGN, "--out", str(tmp_path), "--seed", str(SEED), "--gymnasium", "--gymnasium-episodes",
              "1"], agents={ROBOT: broken})
    rows = _rows(tmp_path / "tiny-awgn_gymnasium.csv")
    assert rows
    for r in rows:
        assert r["mjx_length"] == r["gymnasium_length"] == "1", r
        np.testing.assert_allclose(float(r["gymnasium_return"]), float(r["mjx_return"]), rtol=1e-5)
        assert float(r["mjx_return"]) > 0  # InvertedPendulum's alive reward


def test_zero_noise_reproduces_unperturbed_exactly(run1):
    out, res = run1
    for exp_id in ("tiny-awgn", "tiny-impulse"):
        g = res[exp_id].grid
        for name in g.agents:
            np.testing.assert_array_equal(g.returns[name][:, 1] if exp_id == "tiny-awgn" else g.returns[name][:, 0],
                                          g.returns[name][:, 0])
        # the reference is the same in both experiments (shared episode keys)
        for name in g.agents:
            np.testing.assert_array_equal(g.returns[name][:, 0], res["tiny-awgn"].grid.returns[name][:, 0])
    # and matches jsnn.evaluate.rollout (the magnitude rollouts of the DDPG models use the grid's keys)
    mags = json.loads((out / f"magnitudes_{ROBOT}.json").read_text())
    assert mags["episodes"] == 15 and mags["episode_length"] == T and mags["seeds"] == [0, 1]
    np.testing.assert_allclose(np.asarray(mags["unperturbed_returns"])[:, :2],
                               res["tiny-awgn"].grid.returns["ddpg"][:, 0], rtol=1e-5)
    M = np.asarray(mags["magnitudes"])
    np.testing.assert_array_equal(M, envs.round_down_first_digit(mags["mean_abs"]))


def test_both_agents_see_identical_noise_draws(run1):
    out, res = run1
    r = res["tiny-awgn"]
    g = r.grid
    M = np.asarray(json.loads((out / f"magnitudes_{ROBOT}.json").read_text())["magnitudes"], np.float32)
    lanes = np.concatenate([g.noise_sum[a] for a in g.agents])  # [4 models, G, E, d]
    steps = np.concatenate([g.steps_run[a] for a in g.agents])
    assert np.all(steps == steps[0])
    # manual: sum over the loop's steps of sigma_i * z_t, z from the episode key (never from agent or seed)
    keys = rb.episode_keys(SEED, 3, 2)
    cond = r.conditions[2]
    sigma = np.sqrt(cond.c * M) * np.asarray(cond.noise.mask)
    draws = jax.jit(lambda k, t: jax.vmap(lambda s: jax.random.normal(
        jax.random.split(jax.random.fold_in(k, s))[0], (4,)))(jnp.arange(t)), static_argnums=1)
    for e in range(2):
        k_obs = jax.random.split(keys[2, e])[1]
        expected = sigma * np.asarray(draws(k_obs, int(steps[0, 2, e]))).sum(0)
        for lane in lanes[:, 2, e]:
            np.testing.assert_allclose(lane, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    assert not np.allclose(lanes[0, 2, 0], lanes[0, 2, 1])  # different episodes, different draws
    # initial states and draws come from these keys alone: shared by every condition (default) ...
    np.testing.assert_array_equal(np.asarray(keys[0]), np.asarray(keys[2]))
    # ... or per condition on request, still never from agent or seed
    ind = np.asarray(rb.episode_keys(SEED, 3, 2, independent_conditions=True))
    assert not np.array_equal(ind[0], ind[2])
    np.testing.assert_array_equal(ind, np.asarray(rb.episode_keys(SEED, 3, 2, independent_conditions=True)))


def test_reproducible_from_seed(cli, agents, run1, tmp_path):
    out, res = run1
    mags = str(out / f"magnitudes_{ROBOT}.json")
    again = cli.main(["--custom", AWGN, "--out", str(tmp_path / "a"), "--seed", str(SEED), "--magnitudes", mags,
                      "--no-figures"], agents={ROBOT: agents})
    assert (tmp_path / "a" / "tiny-awgn.csv").read_text() == (out / "tiny-awgn.csv").read_text()
    other = cli.main(["--custom", AWGN, "--out", str(tmp_path / "b"), "--seed", str(SEED + 1), "--magnitudes", mags,
                      "--no-figures"], agents={ROBOT: agents})
    assert not np.array_equal(other[0].grid.returns["fsddpg"], again[0].grid.returns["fsddpg"]) or \
        not np.array_equal(other[0].grid.noise_sum["ddpg"], again[0].grid.noise_sum["ddpg"])


# ---------------------------------------------------------------------------------------------- registry (no compile)
SPEC_TABLE = {
    "hc-awgn-fronttip": ("halfcheetah", "awgn", (1,)), "hc-awgn-back-vel": ("halfcheetah", "awgn", (11, 12, 13)),
    "hc-awgn-back-angle": ("halfcheetah", "awgn", (2, 3)),
    "hc-impulse-back-angle": ("halfcheetah", "impulse", (2, 3)),
    "hc-impulse-front-vel": ("halfcheetah", "impulse", (14, 15, 16)),
    "hc-mass": ("halfcheetah", "torso_mass", ()), "hc-stiffness": ("halfcheetah", "stiffness", ()),
    "hop-awgn-top-vel": ("hopper", "awgn", (7,)), "hop-awgn-height-angle": ("hopper", "awgn", (0, 1)),
    "hop-awgn-joint-angles": ("hopper", "awgn", (2, 3, 4)), "hop-impulse-height": ("hopper", "impulse", (0,)),
    "hop-impulse-top-vel": ("hopper", "impulse", (7,)), "hop-impulse-height-angle": ("hopper", "impulse", (0, 1)),
    "hop-mass": ("hopper", "torso_mass", ()),
}


def test_registry_is_spec_table():
    assert set(rb.EXPERIMENTS) == set(SPEC_TABLE)
    for eid, (robot, kind, idx) in SPEC_TABLE.items():
        e = rb.EXPERIMENTS[eid]
        assert (e.robot, e.kind, e.indices, e.episodes, e.episode_length) == (robot, kind, idx, 15, 1000)
        if kind == "awgn":
            assert {1e-3, 1e-2, 1e-1, 1.0, 10.0} < set(e.c)
        elif kind == "impulse":
            assert e.c == (1.0, 10.0, 100.0, 1000.0) and e.p == (0.1, 0.2, 0.3, 0.4, 0.5)
            assert len(e.grid()) == 20 and e.num_conditions() == 21
        else:
            assert min(e.c) == 1e-4 and max(e.c) == 10.0 and sum(0.5 <= c <= 2 for c in e.c) >= 6


def test_custom_yaml_and_validation():
    e = rb.parse_custom("robot=hopper kind=impulse indices=0,1 c=1,10 p=0.1 physics=torso_mass:2")
    assert e.indices == (0, 1) and e.grid() == [(1.0, 0.1), (10.0, 0.1)] and e.physics == (("torso_mass", 2.0),)
    assert rb.parse_custom("robot=hopper kind=awgn indices=7").c == rb.AWGN_C  # SPEC grid by default
    exps = rb.load_experiments_file(ROOT / "experiments" / "configs" / "robustness_experiments.yaml")
    by_id = {x.id: x for x in exps}
    assert by_id["hop-mass-impulse-height"].noise_kind == "impulse"
    assert by_id["hop-awgn-top-vel-heavy"].physics == (("torso_mass", 1.5),)
    for bad in ("robot=hopper kind=awgn", "robot=hopper kind=laser c=1", "robot=nope kind=mass c=1",
                "robot=hopper kind=awgn indices=0 c=-1", "robot=hopper kind=impulse indices=0 c=1 p=2",
                "robot=hopper kind=torso_mass c=1 physics=torso_mass:2", "robot=hopper kind=awgn indices=0 c=1 x=1",
                "robot=hopper kind=awgn indices=0 c=abc", "robot=hopper kind=awgn indices=x c=1",
                "robot=hopper kind=awgn indices=nan c=1"):
        with pytest.raises(rb.ExperimentError):
            rb.parse_custom(bad)


def test_bad_experiments_files_are_named(tmp_path):
    for name, text in (("broken.yaml", "- robot: [hopper\n"), ("ints.yaml", "[1, 2]\n"), ("scalar.yaml", "3\n")):
        (tmp_path / name).write_text(text)
        with pytest.raises(rb.ExperimentError, match=name):
            rb.load_experiments_file(tmp_path / name)


def test_conditions_and_noop_warning():
    env = envs.make("hopper")
    with pytest.warns(UserWarning, match="stiffness scaling is a no-op for hopper"):
        conds = rb.build_conditions(rb.parse_custom("robot=hopper kind=stiffness c=0.5,2"), env)
    assert conds[0].unperturbed and conds[0].variant.is_identity() and conds[1].variant.stiffness == 0.5
    combined = rb.build_conditions(rb.parse_custom("robot=hopper kind=awgn indices=7 c=0.1 physics=torso_mass:2"), env)
    assert combined[0].variant.is_identity() and combined[1].variant.torso_mass == 2.0
    assert float(combined[1].noise.c) == pytest.approx(0.1) and np.asarray(combined[1].noise.mask)[7] == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rb.build_conditions(rb.EXPERIMENTS["hop-mass"], env)  # torso mass is no no-op
    with pytest.raises(rb.ExperimentError, match="out of range"):
        rb.build_conditions(rb.parse_custom("robot=hopper kind=awgn indices=11 c=1"), env)
    # torso mass: the mass alone (E22 as written) unless torso_inertia=true (its inertia scaled with it)
    literal = rb.build_conditions(rb.parse_custom("robot=hopper kind=torso_mass c=2"), env)[1].variant
    denser_exp = rb.parse_custom("robot=hopper kind=torso_mass c=2 torso_inertia=true")
    denser = rb.build_conditions(denser_exp, env)[1].variant
    assert denser.scale_torso_inertia and not literal.scale_torso_inertia and literal.torso_mass == 2.0
    assert "torso inertia scaled" in denser_exp.fixed_description() and not rb.EXPERIMENTS["hop-mass"].torso_inertia
    with pytest.raises(rb.ExperimentError, match="torso_inertia must be true or false"):
        rb.parse_custom("robot=hopper kind=torso_mass c=2 torso_inertia=maybe")


def test_chunking():
    assert rb.chunking(21, 10, 15, None) == (21, 1)
    assert rb.chunking(21, 10, 15, 16384) == (21, 1)
    chunk, n = rb.chunking(21, 10, 15, 1000)  # 150 envs per condition -> at most 6 per chunk
    assert chunk * 150 <= 1000 and chunk * n >= 21 and n == 4 and chunk == 6
    assert rb.chunking(3, 10, 15, 10) == (1, 3)  # at least one condition per chunk


def test_load_agents_from_model_dirs(cli, agents, tmp_path):
    """The CLI's model loading (jsnn.models layout: config.json, bounds.npz, best/seed_<k>/), no compile."""
    from jsnn import config as config_lib
    from jsnn.checkpoint import save_pytree

    dirs = []
    for a in agents:
        d = tmp_path / f"{ROBOT}-{a.name}"
        (d / "best").mkdir(parents=True)
        cfg = TrainConfig(env=ROBOT, algo=a.name, actor_hidden=(16, 16), critic_hidden=(16, 16),
                          critic_state_hidden=16, t_sim=4, total_steps=1000, eval_every=1000, learning_starts=0,
                          batch_size=10, seeds=2)
        config_lib.save(cfg, d / "config.json")
        np.savez(d / "bounds.npz", s_min=-np.ones(4, np.float32), s_max=np.ones(4, np.float32))
        for s in range(2):
            save_pytree(d / "best" / f"seed_{s}", jax.tree.map(lambda x: x[s], a.params))
        dirs.append(str(d))
    loaded, config, source = cli.load_agents(ROBOT, dirs)
    assert [a.name for a in loaded] == ["ddpg", "fsddpg"] and config.env == ROBOT and source.endswith("ddpg")
    for a, b in zip(loaded, agents):
        assert a.seed_ids == (0, 1) and a.agent.spiking == b.agent.spiking
        for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the spiking layers run as asked (default: the host's kernel); an unknown kernel is named, before any loading
    assert next(a for a in loaded if a.agent.spiking).agent.kernel == "scan"
    chosen, _, _ = cli.load_agents(ROBOT, dirs, "pallas_prefetch")
    assert next(a for a in chosen if a.agent.spiking).agent.kernel == "pallas_prefetch"
    with pytest.raises(SystemExit, match="--neuron-kernel 'palas' is unknown"):
        cli.main(["--custom", AWGN, "--models", *dirs, "--neuron-kernel", "palas", "--out", str(tmp_path / "x")])


def _summary_rows(agent: str, cs, unperturbed_mean=100.0):
    ref = {"agent": agent, "unperturbed": True, "c": 1.0, "p": 0.0, "return_mean": unperturbed_mean,
           "return_std": 1.0, "relative_mean": 1.0, "relative_std": 0.0}
    return [ref] + [{**ref, "unperturbed": False, "c": c, "return_mean": 10.0 * c, "relative_mean": c / 10}
                    for c in cs]


def test_physics_curves_include_the_reference_only_where_it_is_a_point_of_the_sweep():
    summary = _summary_rows("ddpg", [0.5, 2.0]) + _summary_rows("fsddpg", [0.5, 2.0], 50.0)
    plain = rb.curve_points(rb.parse_custom("robot=hopper kind=torso_mass c=0.5,2"), summary)
    assert plain["ddpg"]["c"].tolist() == [0.5, 1.0, 2.0] and plain["ddpg"]["mean"].tolist() == [5.0, 100.0, 20.0]
    assert plain["fsddpg"]["reference"] == (50.0, 1.0)
    # under fixed noise (or other fixed factors) the unperturbed reference is not the sweep's point at factor 1
    for fixed in ("noise_kind=awgn noise_indices=7 noise_c=0.1", "physics=friction:0.5"):
        combined = rb.curve_points(rb.parse_custom(f"robot=hopper kind=torso_mass c=0.5,2 {fixed}"), summary)
        assert combined["ddpg"]["c"].tolist() == [0.5, 2.0], fixed
    noise = rb.curve_points(rb.parse_custom("robot=hopper kind=awgn indices=0 c=0.5,2"), summary)
    assert noise["ddpg"]["c"].tolist() == [0.5, 2.0]


def test_magnitudes_cache_is_reused_only_for_the_same_models_and_rollouts(tmp_path, monkeypatch):
    calls = []

    def fake_compute(env, agent, params, *, episodes, episode_length, seed):
        calls.append(episodes)
        m = np.full(env.observation_size, 0.5 + float(np.asarray(params["w"]).sum()))
        return {"magnitudes": m, "mean_abs": m, "returns": np.zeros((1, episodes)), "return_mean": 0.0}

    monkeypatch.setattr(rb, "compute_magnitudes", fake_compute)
    env = envs.make("hopper")
    ddpg = rb.EvalAgent("ddpg", None, {"w": np.zeros((2, 3), np.float32)}, (0, 1))
    load = lambda agent, **kw: rb.load_or_compute_magnitudes(tmp_path, "hopper", env, agent, source="models/x",
                                                             log=lambda *_: None, **{"episodes": 15, **kw})
    first = load(ddpg)
    np.testing.assert_array_equal(load(ddpg), first)
    assert calls == [15]  # the second call read the cache
    retrained = rb.EvalAgent("ddpg", None, {"w": np.full((2, 3), 0.1, np.float32)}, (0, 1))  # same path, new models
    assert not np.array_equal(load(retrained), first) and calls == [15, 15]
    load(retrained, episodes=5)  # fewer (or more) rollouts than the cache's: recomputed
    assert calls == [15, 15, 5]
    assert json.loads(rb.magnitudes_path(tmp_path, "hopper").read_text())["params_sha256"] == \
        rb.params_digest(retrained.params)
    np.testing.assert_array_equal(load(None, episodes=5), load(retrained, episodes=5))  # no DDPG: the cache
    assert calls == [15, 15, 5]
    capped = envs.make("hopper", solver_iterations=8)  # rollouts at other solver caps: recomputed
    rb.load_or_compute_magnitudes(tmp_path, "hopper", capped, retrained, episodes=5, log=lambda *_: None)
    assert calls == [15, 15, 5, 5]
    assert json.loads(rb.magnitudes_path(tmp_path, "hopper").read_text())["solver"] == [8, 8]


def test_impulse_draws_e21_and_the_simulator_keeps_the_true_state():
    """The grid program's impulse noise (E21) against a NumPy transcription on the episode keys' draws, fresh per
    step and per episode, on the listed index only; and noise acts on what the policy sees, never on the simulator:
    a policy blind to its input runs the same true trajectories and returns under every condition (SPEC section 6)."""
    env = envs.make(ROBOT)
    d, n_act = env.observation_size, env.action_size

    class Linear:  # sees its input
        spiking = False

        def act(self, params, obs):
            return (jnp.tanh(obs @ params["w"]),)

    class Blind:  # ignores it
        spiking = False

        def act(self, params, obs):
            return (jnp.tanh(jnp.zeros((obs.shape[0], n_act)) + params["b"]),)

    agents = [rb.EvalAgent("linear", Linear(), {"w": 0.3 * jax.random.normal(jax.random.PRNGKey(0), (1, d, n_act))},
                           (0,)),
              rb.EvalAgent("blind", Blind(), {"b": jnp.full((1, n_act), 0.2)}, (0,))]
    steps, episodes, index = 10, 2, 1
    exp = rb.Experiment("imp", ROBOT, "impulse", (index,), c=(10.0, 1000.0), p=(0.5,), episode_length=steps,
                        episodes=episodes)
    conditions = rb.build_conditions(exp, env)
    M = np.array([0.5, 2.0, 0.3, 1.0], np.float32)
    res = rb.evaluate_grid(env, agents, conditions, M, episodes=episodes, episode_length=steps, seed=SEED, trace=True)
    keys = rb.episode_keys(SEED, len(conditions), episodes)
    true, seen = (np.asarray(res.trace["linear"][k], np.float64)[:, 0] for k in ("true_obs", "seen_obs"))  # [T,G,E,d]
    hits = 0
    for g, cond in enumerate(conditions):
        for e in range(episodes):
            k_obs = jax.random.split(keys[g, e])[1]
            for t in range(steps):
                u = np.asarray(jax.random.uniform(jax.random.split(jax.random.fold_in(k_obs, t))[1], (d,)))
                want = true[t, g, e].copy()
                if not cond.unperturbed and u[index] < cond.p:
                    want[index] = np.sign(want[index]) * cond.c * M[index]
                    hits += 1
                np.testing.assert_allclose(seen[t, g, e], want, rtol=1e-6, atol=1e-6)
    assert 0 < hits < 2 * episodes * steps  # both outcomes of the p = 0.5 draw occur
    impulses = seen[:, 1, :, index] != true[:, 1, :, index]
    assert not np.array_equal(impulses[:, 0], impulses[:, 1])  # episodes draw afresh
    blind = np.asarray(res.trace["blind"]["true_obs"])[:, 0]
    for g in range(1, len(conditions)):
        np.testing.assert_array_equal(blind[:, g], blind[:, 0])
        np.testing.assert_array_equal(res.returns["blind"][:, g], res.returns["blind"][:, 0])
    assert not np.allclose(true[:, 2], true[:, 0])  # a policy that sees the noise moves the simulator differently
