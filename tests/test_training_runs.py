"""End-to-end training runs on CPU: smoke runs that check every file a run leaves, resume equivalence,
divergence handling, run-directory safety, and a DDPG run on InvertedPendulum whose return must rise."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scripts import ROOT, load_script, path_with_this_python

from jsnn import config as config_lib
from jsnn.evaluate import summarise_bounds
from jsnn.run import RunDirError, RunLock, TrainingDiverged, finalize_run, load_bounds, prepare_run_dir, train_run

TINY = dict(seeds=2, total_steps=2000, eval_every=1000, eval_episodes=2, final_eval_episodes=3, learning_starts=500,
            eval_group=2, episode_length=50, batch_size=16, actor_hidden=[16, 16], critic_hidden=[16, 16],
            critic_state_hidden=16, t_sim=6, envs_per_seed=4, scan_unroll=1)


def _bounds(env_name):
    import envs

    d = envs.make(env_name).observation_size
    return np.full(d, -1.5, np.float32), np.full(d, 1.5, np.float32)


def _check_run_files(out, cfg):
    assert json.loads((out / "config.json").read_text()) == cfg.to_dict()
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == cfg.seeds * cfg.total_steps // cfg.eval_every
    for key in ("step", "seed", "eval_return_mean", "eval_return_std", "eval_length", "critic_loss", "actor_loss",
                "q_mean", "env_steps_per_s"):
        assert key in rows[0], key
    assert all(np.isfinite(float(r["eval_return_mean"])) for r in rows)
    assert sorted({int(r["step"]) for r in rows}) == list(range(cfg.eval_every, cfg.total_steps + 1, cfg.eval_every))
    if cfg.algo == "fsddpg":
        rate_cols = [k for k in rows[0] if k.endswith("/rate")]
        window_cols = [k for k in rows[0] if k.endswith("/window")]
        assert len(rate_cols) == 2 + 3 and len(window_cols) == 5  # actor: 2 LIF layers; critic: 3
        assert all(0.0 <= float(r[k]) <= 1.0 for r in rows for k in rate_cols + window_cols)
    final = json.loads((out / "final_eval.json").read_text())
    returns = np.asarray(final["returns"])
    assert returns.shape == (cfg.seeds, cfg.final_eval_episodes)
    assert final["mean"] == pytest.approx(returns.mean(), rel=1e-6)
    assert final["std"] == pytest.approx(returns.std(), rel=1e-5)
    s_min, s_max = load_bounds(out)
    assert s_min.shape == s_max.shape and np.all(s_min <= s_max)
    assert (out / "checkpoints" / "LATEST").is_file()
    progress = json.loads((out / "progress.json").read_text())
    assert progress["steps"] == progress["total_steps"] == cfg.total_steps
    assert progress["best_step"] == final["best_step"] and progress["wall_seconds"] == final["wall_seconds"]
    for s in range(cfg.seeds):
        assert (out / "best" / f"seed_{s}").is_dir()
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))


# Each run compiles three MJX programs (~1.5 min on 2 CPU cores): the default run keeps the main path
# (FS-DDPG on Hopper; DDPG runs end to end in the InvertedPendulum tests below); `pytest -m slow` runs all four.
SMOKE = [("fsddpg", "hopper"),
         pytest.param("ddpg", "halfcheetah", marks=pytest.mark.slow),
         pytest.param("ddpg", "hopper", marks=pytest.mark.slow),
         pytest.param("fsddpg", "halfcheetah", marks=pytest.mark.slow)]


@pytest.mark.parametrize("algo, env_name", SMOKE)
def test_smoke_run_leaves_every_file(tmp_path, algo, env_name, monkeypatch):
    import jsnn.run as run_module

    cfg = config_lib.load(algo, env_name, overrides=[f"{k}={v}" for k, v in TINY.items()])
    bounds = _bounds(env_name) if algo == "fsddpg" else None
    out, order = tmp_path / "run", []  # the order of the writes a kill could come between (spied on below)
    save_checkpoint, save_bounds = run_module._save_checkpoint, run_module.save_bounds

    def checkpoint_spy(ckpt, steps, *args):  # a group's checkpoint comes after its metrics and best models
        rows = list(csv.DictReader((out / "metrics.csv").open()))
        order.append(("checkpoint", steps, max(int(r["step"]) for r in rows), (out / "best" / "seed_1").is_dir()))
        return save_checkpoint(ckpt, steps, *args)

    def bounds_spy(path, **arrays):  # final_eval.json (it marks a run finished) is written after the bounds
        order.append((path.name, (out / "final_eval.json").exists()))
        return save_bounds(path, **arrays)

    monkeypatch.setattr(run_module, "_save_checkpoint", checkpoint_spy)
    monkeypatch.setattr(run_module, "save_bounds", bounds_spy)
    result = train_run(cfg, out, bounds=bounds, progress=False)
    assert result.finished and result.steps == cfg.total_steps
    final_bounds = "bounds.npz" if algo == "ddpg" else "observed_bounds.npz"
    assert order[-2:] == [("checkpoint", cfg.total_steps, cfg.total_steps, True), (final_bounds, False)], order
    _check_run_files(tmp_path / "run", cfg)
    if algo == "fsddpg":
        s_min, s_max = load_bounds(tmp_path / "run")
        np.testing.assert_array_equal(s_min, bounds[0])
        np.testing.assert_array_equal(s_max, bounds[1])


def _pendulum_config(**kw):
    values = dict(env="inverted_pendulum", algo="ddpg", seeds=2, total_steps=3000, eval_every=1000, eval_episodes=2,
                  final_eval_episodes=2, learning_starts=400, eval_group=1, episode_length=100, batch_size=32,
                  buffer_size=10000, actor_hidden=[32, 32], critic_hidden=[32, 32], envs_per_seed=4,
                  noise="gaussian", noise_sigma=0.1, learning_rate=1e-3, gamma=0.99, tau=0.01)
    values.update(kw)
    return config_lib.from_dict(values)


@pytest.mark.slow  # ~100 s cold on 2 cores: out of the default run for CI's 15 minutes (pytest -m slow)
def test_resume_across_the_early_phase_gives_the_uninterrupted_numbers(tmp_path):
    """A run paused inside the early phase (TrainConfig.early_config: the first 2000 steps at 2 envs per seed,
    then 4) resumes in its layout; paused again right after the switch, it resumes in the main layout; the
    result equals the uninterrupted run's. Also: the checkpoint cadence. (Run-directory safety and finalize are
    checked in the default run, by the test below.)"""
    cfg = _pendulum_config(early_steps=2000, early_envs_per_seed=2)
    # the full run checkpoints only after its first group and at the end (checkpoint_minutes not reached)
    full = train_run(cfg, tmp_path / "full", progress=False, tensorboard=False, checkpoint_minutes=1e6)
    steps_saved = sorted(d.name for d in (tmp_path / "full" / "checkpoints").glob("step_*"))
    assert steps_saved == ["step_000001000", "step_000003000"]
    rows_full = list(csv.DictReader((tmp_path / "full" / "metrics.csv").open()))
    # vector steps that learned per chunk: (1000 - 400) / 2 in the first, 1000 / 2 in the second (early layout),
    # 1000 / 4 in the third
    assert [float(r["learn_steps"]) for r in rows_full if r["seed"] == "0"] == [300.0, 500.0, 250.0]

    part = tmp_path / "part"
    paused = train_run(cfg, part, progress=False, tensorboard=False, max_minutes=0.0)
    assert not paused.finished and paused.steps == cfg.eval_every  # checkpointed in the early layout
    # a paused run already leaves each seed's best model beside its metrics (written after every group)
    assert all((part / "best" / f"seed_{s}").is_dir() for s in range(cfg.seeds))
    assert not list((part / "best").glob("*.saving"))
    paused = train_run(cfg, part, progress=False, tensorboard=False, resume=True, max_minutes=0.0)
    assert not paused.finished and paused.steps == 2000  # checkpointed after the switch: the main layout
    resumed = train_run(cfg, part, progress=False, tensorboard=False, resume=True)
    assert resumed.finished
    np.testing.assert_allclose(resumed.final_eval["returns"], full.final_eval["returns"], rtol=1e-5)
    rows_part = list(csv.DictReader((part / "metrics.csv").open()))
    for a, b in zip(rows_full, rows_part, strict=True):
        for k in ("step", "seed", "eval_return_mean", "critic_loss", "actor_loss", "q_mean", "learn_steps"):
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-5, abs=1e-6), k


def test_a_run_killed_inside_a_group_resumes_from_its_last_chunk(tmp_path, monkeypatch, capsys):
    """Groups that outlast checkpoint_minutes (the CPU's one-env layout) checkpoint between chunks, with the
    snapshots awaiting evaluation; killed there, the run resumes from that chunk and evaluates its groups exactly
    as the uninterrupted run does. Also: run-directory safety (nothing to resume, no overwrite without --resume,
    a changed config refused before compiling), a resume under other numerics named (jsnn.provenance), finalize."""
    import jsnn.run as run_lib

    cfg = _pendulum_config(eval_group=3, seeds=1)
    with pytest.raises(RunDirError, match="nothing to resume"):
        train_run(cfg, tmp_path / "empty", progress=False, tensorboard=False, resume=True)
    full = train_run(cfg, tmp_path / "full", progress=False, tensorboard=False, checkpoint_minutes=1e6)
    check_finite, chunks = run_lib._check_finite, []

    def killed_in_the_third_chunk(*args):
        chunks.append(args[-1])
        if len(chunks) == 3:
            raise KeyboardInterrupt  # the process dies: nothing after this point is written
        check_finite(*args)

    monkeypatch.setattr(run_lib, "_check_finite", killed_in_the_third_chunk)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        train_run(cfg, part, progress=False, tensorboard=False, checkpoint_minutes=1e-9)
    monkeypatch.setattr(run_lib, "_check_finite", check_finite)
    assert chunks == [1000, 2000, 3000] and not (part / "metrics.csv").exists()  # no group was evaluated
    host = json.loads((part / "checkpoints" / "step_000002000" / "host.json").read_text())
    assert host["steps"] == 2000 and [e["step"] for e in host["pending"]] == [1000, 2000]
    (trained_under,) = host["numerics"]  # what decided the rounding, from step 0
    assert trained_under["from_step"] == 0 and trained_under["platform"] == "cpu" and trained_under["devices"] == 1
    # as if another machine had trained the first 2000 steps: the resume says what differs, and the run records it
    host["numerics"] = [{**trained_under, "device_kind": "another CPU", "cpu_isa": "sse2"}]
    (part / "checkpoints" / "step_000002000" / "host.json").write_text(json.dumps(host))
    with pytest.raises(RunDirError, match="--resume"):
        train_run(cfg, part, progress=False, tensorboard=False)
    with pytest.raises(RunDirError, match="batch_size"):  # refused before anything compiles
        train_run(cfg.replace(batch_size=8), part, progress=False, tensorboard=False, resume=True)
    with RunLock(part), pytest.raises(RunDirError, match="in use by another training process"):
        train_run(cfg, part, progress=False, tensorboard=False, resume=True)  # one process per directory
    capsys.readouterr()
    resumed = train_run(cfg, part, progress=False, tensorboard=False, resume=True)
    assert resumed.finished
    note = [line for line in capsys.readouterr().out.splitlines() if "other numerics" in line]
    assert len(note) == 1 and "resuming step 2000" in note[0], note
    assert f"cpu_isa: sse2 -> {trained_under['cpu_isa']}" in note[0] and "device_kind: another CPU -> cpu" in note[0]
    segments = resumed.final_eval["numerics"]
    assert [x["from_step"] for x in segments] == [0, 2000] and segments[1] == trained_under | {"from_step": 2000}
    assert json.loads((part / "progress.json").read_text())["numerics"] == segments
    assert full.final_eval["numerics"] == [trained_under]  # one machine throughout: one segment
    np.testing.assert_allclose(resumed.final_eval["returns"], full.final_eval["returns"], rtol=1e-5)
    rows_full = list(csv.DictReader((tmp_path / "full" / "metrics.csv").open()))
    rows_part = list(csv.DictReader((part / "metrics.csv").open()))
    for a, b in zip(rows_full, rows_part, strict=True):
        for k in ("step", "eval_return_mean", "critic_loss", "actor_loss", "q_mean", "learn_steps"):
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-5, abs=1e-6), k
    assert resumed.final_eval["best_step"] == full.final_eval["best_step"]

    # a requested stop (train.py: SIGINT / SIGTERM) pauses after the chunk with the same kind of checkpoint
    chunks.clear()
    monkeypatch.setattr(run_lib, "_check_finite", lambda *args: chunks.append(args[-1]))
    paused = train_run(cfg, tmp_path / "stopped", progress=False, tensorboard=False, checkpoint_minutes=1e6,
                       stop_requested=lambda: len(chunks) == 1)
    assert not paused.finished and paused.steps == 1000 and not (tmp_path / "stopped" / "metrics.csv").exists()
    monkeypatch.setattr(run_lib, "_check_finite", check_finite)
    resumed = train_run(cfg, tmp_path / "stopped", progress=False, tensorboard=False, resume=True)
    # so does a --max-minutes stop inside a group (0: after the first chunk); only after that checkpoint is the part
    # of the group evaluated, into metrics.csv and best/ (what a lost machine leaves), not into the checkpoint
    timed = tmp_path / "timed"
    paused = train_run(cfg, timed, progress=False, tensorboard=False, checkpoint_minutes=1e6, max_minutes=0.0)
    assert not paused.finished and paused.steps == 1000
    host = json.loads((timed / "checkpoints" / "step_000001000" / "host.json").read_text())
    assert [e["step"] for e in host["pending"]] == [1000] and host["rows"] == []
    assert host["best_step"] == [0] and host["best_return"] == [-math.inf]  # nothing evaluated into it
    (salvaged,) = list(csv.DictReader((timed / "metrics.csv").open()))
    assert float(salvaged["eval_return_mean"]) == pytest.approx(float(rows_full[0]["eval_return_mean"]), rel=1e-5)
    assert (timed / "best" / "seed_0").is_dir()
    resumed_timed = train_run(cfg, timed, progress=False, tensorboard=False, resume=True)
    np.testing.assert_allclose(resumed_timed.final_eval["returns"], full.final_eval["returns"], rtol=1e-5)
    assert len(list(csv.DictReader((timed / "metrics.csv").open()))) == len(rows_full)  # rewritten whole
    # a run whose directory is removed and made again while it trains (another run's now) writes nothing there
    replaced = tmp_path / "replaced"
    monkeypatch.setattr(run_lib, "_check_finite", lambda *args: (shutil.rmtree(replaced), replaced.mkdir()))
    with pytest.raises(RunDirError, match="removed or replaced"):
        train_run(cfg, replaced, progress=False, tensorboard=False, checkpoint_minutes=1e-9)
    monkeypatch.setattr(run_lib, "_check_finite", check_finite)
    assert list(replaced.iterdir()) == []
    np.testing.assert_allclose(resumed.final_eval["returns"], full.final_eval["returns"], rtol=1e-5)
    before = run_lib._evaluator.cache_info()
    _check_finalize_equals_final_evaluation(tmp_path / "full", full.final_eval)
    after = run_lib._evaluator.cache_info()  # finalize and batch_rounding reused the training's evaluator
    assert (after.hits - before.hits, after.misses) == (2, before.misses)


def test_the_evaluation_cadence_leaves_the_training_numbers_alone(tmp_path, monkeypatch):
    """eval_group only batches the evaluations (README, "Training"): evaluating every chunk or every third gives
    the same training draws, losses and evaluations (RESULTS.md, "FS-DDPG on HalfCheetah", asks it). Also: what
    the --max-minutes check expects of the next chunk (jsnn.run.time_is_up): nothing after a layout's first chunk
    (its compile), then the chunks since; checked again after an evaluation."""
    import jsnn.run as run_lib

    rows, expected_next = {}, {}
    original = run_lib.time_is_up
    for group in (1, 3):
        cfg = _pendulum_config(eval_group=group, seeds=1)
        seen = expected_next[group] = []
        monkeypatch.setattr(run_lib, "time_is_up", lambda e, m, nxt, seen=seen: seen.append(nxt) or original(e, m, nxt))
        train_run(cfg, tmp_path / f"g{group}", progress=False, tensorboard=False, checkpoint_minutes=1e6,
                  max_minutes=1e6)
        rows[group] = list(csv.DictReader((tmp_path / f"g{group}" / "metrics.csv").open()))
    # 3 chunks: after the first nothing to go by, after the second its time; after the third the run is done
    assert expected_next[1][:2] == [None, None] and len(expected_next[1]) == 4  # every chunk evaluated: twice each
    assert expected_next[1][2] == expected_next[1][3] > 0
    assert expected_next[3][0] is None and len(expected_next[3]) == 2 and expected_next[3][1] > 0
    assert len(rows[1]) == len(rows[3]) == 3
    for a, b in zip(rows[1], rows[3], strict=True):
        for k in ("step", "train_return", "critic_loss", "actor_loss", "q_mean", "eval_return_mean"):
            assert float(a[k]) == float(b[k]), (a["step"], k)


def test_run_lock_admits_one_holder_and_notices_a_replaced_directory(tmp_path):
    """RunLock (train_run's): a second holder is refused, naming the first one's pid; released (however the run
    ended) it can be taken again; check() fails once the directory was removed and made again. prepare_run_dir
    takes it before writing: a second process cannot --force its config over a running run's."""
    cfg = _pendulum_config()
    with prepare_run_dir(tmp_path, cfg, resume=False, force=False):
        with pytest.raises(RunDirError, match="in use by another training process"):
            prepare_run_dir(tmp_path, cfg.replace(tau=0.5), resume=False, force=True)
        assert config_lib.from_dict(json.loads((tmp_path / "config.json").read_text())) == cfg
    with RunLock(tmp_path) as lock:
        with pytest.raises(RunDirError, match=rf"in use by another training process \(pid {os.getpid()}\)"):
            RunLock(tmp_path)
        lock.check()
    with RunLock(tmp_path) as lock:
        shutil.rmtree(tmp_path)
        tmp_path.mkdir()
        with pytest.raises(RunDirError, match="removed or replaced"):
            lock.check()
        RunLock(tmp_path).release()  # the new directory's lock is free


def test_force_restart_clears_the_replaced_runs_outputs_and_resume_keeps_them(tmp_path):
    """--force (without --resume) over a run removes what that run wrote (RUN_OUTPUTS), so the new run can
    neither resume from its checkpoint nor be finalized, exported or loaded together with its best models."""
    from jsnn.run import RUN_OUTPUTS

    cfg = _pendulum_config()
    prepare_run_dir(tmp_path, cfg, resume=False, force=False).release()
    for name in RUN_OUTPUTS:  # stand-ins for an earlier run's files and directories
        (tmp_path / name).mkdir() if "." not in name else (tmp_path / name).write_text("old")
    (tmp_path / "notes.txt").write_text("mine")  # not a run output: kept
    prepare_run_dir(tmp_path, cfg.replace(tau=0.5), resume=True, force=True).release()  # extend/alter: kept
    assert all((tmp_path / name).exists() for name in RUN_OUTPUTS)
    prepare_run_dir(tmp_path, cfg.replace(tau=0.5), resume=False, force=True).release()
    assert not [name for name in RUN_OUTPUTS if (tmp_path / name).exists()]
    assert (tmp_path / "notes.txt").read_text() == "mine"
    assert config_lib.from_dict(json.loads((tmp_path / "config.json").read_text())) == cfg.replace(tau=0.5)


def test_resume_refuses_other_encoder_bounds(tmp_path):
    from jsnn.run import save_bounds

    cfg = _pendulum_config(algo="fsddpg", t_sim=6)
    lo, hi = _bounds("inverted_pendulum")
    save_bounds(tmp_path / "bounds.npz", s_min=lo, s_max=hi)
    with pytest.raises(RunDirError, match="trained with other encoder bounds"):
        train_run(cfg, tmp_path, bounds=(lo, hi * 2), resume=True, progress=False, tensorboard=False)


def test_best_model_rule_ignores_non_finite_returns():
    from jsnn.run import _record_if_best

    host = {"best_return": [-np.inf], "best_step": [0]}
    assert not _record_if_best(host, 0, 1000, float("nan")) and host["best_step"] == [0]
    assert not _record_if_best(host, 0, 2000, float("inf"))
    assert _record_if_best(host, 0, 3000, -5.0) and host == {"best_return": [-5.0], "best_step": [3000]}
    assert not _record_if_best(host, 0, 4000, float("nan")) and not _record_if_best(host, 0, 5000, -5.0)
    assert _record_if_best(host, 0, 6000, 1.0) and host["best_step"] == [6000]


def test_train_cli_pauses_on_sigterm():
    """train.py's signal handling: SIGTERM (or a first Ctrl-C) only requests the pause; handlers are restored."""
    import os
    import signal

    train_cli = load_script("experiments/train.py")
    before = signal.getsignal(signal.SIGTERM)
    with train_cli._pause_on_signals() as stop_requested:
        assert not stop_requested()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop_requested()
    assert signal.getsignal(signal.SIGTERM) is before


def _check_finalize_equals_final_evaluation(run, final):
    """A run that lost its checkpoints (machine taken back) gets the very final evaluation train_run gives."""
    with pytest.raises(RunDirError, match="--resume"):
        finalize_run(run)
    shutil.rmtree(run / "checkpoints")
    (run / "final_eval.json").unlink()
    (run / "bounds.npz").unlink()
    again = finalize_run(run)
    np.testing.assert_allclose(again["returns"], final["returns"], rtol=1e-6)
    assert again["best_step"] == final["best_step"]
    assert again["steps_trained"] == 3000
    assert again["wall_seconds"] == final["wall_seconds"]  # from progress.json, written with the last group
    assert again["training_device"] == final["device"]
    assert json.loads((run / "final_eval.json").read_text())["returns"] == again["returns"]
    assert load_bounds(run)[0].shape == (4,)
    # experiments/diagnose/batch_rounding.py's two layouts of the final evaluation's episodes: the training's is the
    # one final_eval.json and bounds.npz were written from (bounds: start-dependent, unlike the pendulum's returns)
    layouts = load_script("experiments/diagnose/batch_rounding.py").final_evaluation_layouts(run)
    trained = layouts["training layout"]
    np.testing.assert_allclose(trained.episode_return, final["returns"], rtol=1e-6)
    for got, saved in zip((summarise_bounds(trained)[k] for k in ("s_min", "s_max")), load_bounds(run)):
        np.testing.assert_allclose(got, saved, rtol=1e-6)
    assert layouts["one batch"].episode_return.shape == trained.episode_return.shape


@pytest.mark.slow  # ~73 s cold on 2 cores, out of the default run for CI's 15 minutes (pytest -m slow)
def test_divergence_stops_with_step_and_seed_and_keeps_last_good_checkpoint(tmp_path):
    # learning_starts = eval_every: the first chunk only collects (a good checkpoint), the second diverges.
    cfg = _pendulum_config(learning_rate=1e30, learning_starts=1000)
    with pytest.raises(TrainingDiverged, match=r"step 2000 in seed 0"):
        train_run(cfg, tmp_path / "run", progress=False, tensorboard=False)
    assert (tmp_path / "run" / "checkpoints" / "LATEST").read_text().strip() == "step_000001000"


def test_non_finite_parameters_stop_the_run_at_their_chunk_keeping_the_last_good_checkpoint(tmp_path, monkeypatch):
    """The default run's divergence check (the slow test above diverges for real): the trained actor is poisoned
    after the second chunk, as a diverged update leaves it; the real check must stop the run there, name the step
    and the seed, and leave the first chunk's checkpoint as the one to resume from. Same config as the resume test
    above, so it compiles nothing new."""
    import jsnn.run as run_lib

    check_finite = run_lib._check_finite

    def poisoned_after_the_second_chunk(state, metrics, step):
        if step == 2000:
            state = state.replace(actor=jax.tree.map(lambda x: x.at[0].set(jnp.nan), state.actor))
        check_finite(state, metrics, step)

    monkeypatch.setattr(run_lib, "_check_finite", poisoned_after_the_second_chunk)
    cfg = _pendulum_config(eval_group=3, seeds=1)
    with pytest.raises(TrainingDiverged, match=r"non-finite actor parameters at step 2000 in seed 0"):
        train_run(cfg, tmp_path / "run", progress=False, tensorboard=False, checkpoint_minutes=1e-9)
    assert (tmp_path / "run" / "checkpoints" / "LATEST").read_text().strip() == "step_000001000"


def test_check_finite_names_the_loss_or_parameters_and_the_first_bad_seed():
    """run._check_finite on host arrays: NaN losses of a chunk without updates are expected, not divergence."""
    import jsnn.run as run_lib

    ok = np.ones((3, 4), np.float32)
    state = SimpleNamespace(actor={"w": ok.copy()}, critic={"w": ok.copy()})
    quiet = {"learn_steps": np.array([0, 0, 0]), "critic_loss": np.full(3, np.nan), "actor_loss": np.full(3, np.nan)}
    run_lib._check_finite(state, quiet, 1000)
    bad_loss = {"learn_steps": np.array([5, 5, 5]), "critic_loss": np.array([1.0, np.inf, np.nan]),
                "actor_loss": np.zeros(3)}
    with pytest.raises(TrainingDiverged, match=r"non-finite critic_loss \(inf\) at step 7000 in seed 1"):
        run_lib._check_finite(state, bad_loss, 7000)
    learned = {"learn_steps": np.array([5, 5, 5]), "critic_loss": np.zeros(3), "actor_loss": np.zeros(3)}
    state.critic["w"][2, 1] = np.inf
    with pytest.raises(TrainingDiverged, match=r"non-finite critic parameters at step 3000 in seed 2"):
        run_lib._check_finite(state, learned, 3000)


def test_ddpg_learns_inverted_pendulum(tmp_path, capsys):
    # learning_starts = eval_every: the first evaluation is of the untrained actor (no update yet).
    cfg = _pendulum_config(seeds=2, total_steps=10000, eval_every=1000, eval_group=10, learning_starts=1000,
                           envs_per_seed=8, batch_size=64, episode_length=200, eval_episodes=3, final_eval_episodes=3)
    result = train_run(cfg, tmp_path / "run", progress=False, tensorboard=False)
    # without a progress bar the log has a line per chunk, not only one per evaluation group (here one group)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("step ")]
    assert [line.split(":")[0] for line in lines] == [f"step {s}/10000" for s in range(1000, 10001, 1000)], lines
    assert all("next evaluation at step 10000" in line for line in lines[:-1]) and "eval return" in lines[-1], lines
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    untrained = np.asarray([float(r["eval_return_mean"]) for r in rows if int(r["step"]) == cfg.eval_every])
    best = np.asarray(result.final_eval["per_seed_mean"])
    # untrained policies keep the pole up for tens of steps at most; learning holds it far longer.
    assert untrained.max() < 60, untrained
    assert best.min() > 60 and np.all(best > 4 * untrained), (untrained, best)


def test_cli_errors_are_clear(tmp_path, capsys):
    train_cli = load_script("experiments/train.py")

    assert train_cli.main(["--env", "hopper", "--set", "batch_size=-3", "--out", str(tmp_path / "x")]) == 2
    assert "batch_size" in capsys.readouterr().err
    assert train_cli.main(["--env", "hopper", "--algo", "ddpg", "--set", "xla_options=xla_gpu_no_such_option=1",
                           "--out", str(tmp_path / "x")]) == 2
    assert "xla_options" in (err := capsys.readouterr().err) and "xla_gpu_no_such_option" in err
    assert train_cli.main(["--env", "hopper", "--algo", "fsddpg", "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "--algo ddpg" in err and "--bounds models/hopper-ddpg" in err  # shipped: models/hopper-ddpg/bounds.npz
    for flag, value in (("--checkpoint-minutes", "-1"), ("--max-minutes", "nan")):
        with pytest.raises(SystemExit):
            train_cli.main(["--env", "hopper", flag, value])
        assert f"{flag} must be a finite number >= 0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="checkpoint_minutes"):
        train_run(_pendulum_config(), tmp_path / "z", checkpoint_minutes=float("inf"))
    (tmp_path / "afile").write_text("")
    assert train_cli.main(["--env", "hopper", "--algo", "ddpg", "--quick", "--out", str(tmp_path / "afile")]) == 1
    assert "is a file, not a run directory" in capsys.readouterr().err
    assert train_cli.main(["--env", "nosuchbot", "--algo", "ddpg", "--out", str(tmp_path / "n")]) == 2
    assert "unknown environment 'nosuchbot'" in capsys.readouterr().err
    # Gymnasium ids name the robot: the study's preset is used (it was dropped for 'hopper-v4')
    assert train_cli.build_config(train_cli.parse_args(["--env", "Hopper-v4", "--algo", "ddpg"])) == \
        train_cli.build_config(train_cli.parse_args(["--env", "hopper", "--algo", "ddpg"]))
    bad = {"missing.npz": None, "nokeys.npz": {"lo": np.zeros(11)}, "garbage.npz": b"not an npz",
           "swapped.npz": {"s_min": np.ones(11), "s_max": np.zeros(11)},
           "nan.npz": {"s_min": np.full(11, np.nan), "s_max": np.ones(11)},
           "cheetah.npz": {"s_min": np.zeros(17), "s_max": np.ones(17)}}
    for name, content in bad.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif content is not None:
            np.savez(path, **content)
        assert train_cli.main(["--env", "hopper", "--bounds", str(path), "--out", str(tmp_path / "b")]) == 2, name
        assert "--bounds:" in capsys.readouterr().err, name
        assert not (tmp_path / "b").exists(), name  # refused before anything is written
    assert train_cli.main(["--env", "hopper", "--algo", "ddpg", "--out", str(tmp_path / "none"), "--finalize"]) == 1
    assert "not a training run directory" in capsys.readouterr().err
    (tmp_path / "bare").mkdir()
    config_lib.save(_pendulum_config(), tmp_path / "bare" / "config.json")  # a run that never wrote best/
    with pytest.raises(RunDirError, match="cannot finalize"):
        finalize_run(tmp_path / "bare")


def test_gpu_default_layout(monkeypatch, capsys):
    """On a GPU train.py defaults to 8 envs/seed with 8 updates per vector step (one per environment step), no early
    phase, 25 snapshots per evaluation, the prefetching Pallas neurons and, for FS-DDPG, the chunk's XLA options
    (known to this XLA: build_config compiles with them), except Hopper's measured layouts (GPU_LAYOUTS); explicit
    settings are kept as given."""
    import jax

    from jsnn.train import GPU_FSDDPG_XLA_OPTIONS

    train_cli = load_script("experiments/train.py")
    spiking = lambda *argv: train_cli.build_config(train_cli.parse_args(["--env", "hopper", "--algo", "fsddpg",
                                                                         *argv]))
    assert spiking().xla_options == ""  # a CPU: XLA's defaults

    build = lambda *argv: train_cli.build_config(train_cli.parse_args(["--env", "hopper", "--algo", "ddpg", *argv]))
    cpu = build()
    assert (cpu.envs_per_seed, cpu.early_steps, cpu.eval_group) == (1, 0, 10)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    gpu = build()  # Hopper's measured layouts: DDPG 80 after 10k at 1, FS-DDPG 200 after 10k at 8
    assert (gpu.envs_per_seed, gpu.updates_per_step, gpu.early_steps, gpu.early_envs_per_seed) == (80, 80, 10000, 1)
    fast = spiking()
    assert (fast.envs_per_seed, fast.updates_per_step) == (200, 200)
    assert (fast.early_steps, fast.early_envs_per_seed) == (10_000, 8)
    quick = build("--quick")
    assert (quick.envs_per_seed, quick.early_steps) == (8, 0)  # a laptop-sized run: 8
    capsys.readouterr()
    short = build("--steps", "10000")  # the layout's early phase would be the whole run: 8, with a note that says so
    assert (short.envs_per_seed, short.early_steps) == (8, 0)
    assert "hopper's GPU layout (80 envs/seed after 10000 steps at 1) does not fit" in capsys.readouterr().err
    narrow = build("--set", "envs_per_seed=8")  # any layout field given: the whole layout is the user's
    assert (narrow.envs_per_seed, narrow.updates_per_step, narrow.early_steps) == (8, 8, 0)
    assert gpu.eval_group == 25 and build("--set", "eval_group=4").eval_group == 4
    assert (cpu.neuron_kernel, gpu.neuron_kernel) == ("scan", "pallas_prefetch")
    assert build("--set", "neuron_kernel=scan").neuron_kernel == "scan"
    assert gpu.xla_options == "" and spiking().xla_options == GPU_FSDDPG_XLA_OPTIONS  # DDPG's update: no gain
    assert spiking("--set", 'xla_options=""').xla_options == ""
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    forced = build("--layout", "gpu")  # the GPU's layout on a CPU (its seed merges with GPU-trained seeds)
    assert forced.replace(neuron_kernel="pallas_prefetch") == gpu and forced.neuron_kernel == "scan"
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert build("--layout", "cpu").replace(neuron_kernel="scan") == cpu
    cheetah = train_cli.build_config(train_cli.parse_args(["--env", "halfcheetah", "--algo", "ddpg"]))
    assert (cheetah.envs_per_seed, cheetah.early_steps) == (8, 0)  # no measured layout: GPU_ENVS_PER_SEED
    assert (cheetah.learning_starts % 8, cheetah.eval_every % 8) == (0, 0)
    wide = build("--set", "envs_per_seed=40", "--set", "early_steps=10000")  # the older layout, on request
    assert (wide.envs_per_seed, wide.updates_per_step, wide.early_steps, wide.early_envs_per_seed) == (40, 40, 10000, 8)


@pytest.mark.slow
def test_reproduce_script_agent_by_agent(tmp_path):
    """experiments/reproduce.sh, one agent per call (JSNN_ALGOS): DDPG, then FS-DDPG with the runs directory gone,
    so its encoder bounds come from the exported models/<robot>-ddpg; both exported and evaluated."""
    tiny = [f"--set={k}={v}" for k, v in TINY.items() if k not in ("seeds", "total_steps")]
    env = {**os.environ, "JSNN_RUNS": str(tmp_path / "runs"), "JSNN_MODELS": str(tmp_path / "models"),
           "JSNN_MIN_START_MINUTES": "0", "JSNN_SHIPPED_MODELS": str(tmp_path / "no-shipped-models"),
           "PATH": path_with_this_python(tmp_path)}

    def reproduce(algos):
        return subprocess.run(["bash", "experiments/reproduce.sh", "hopper", "--", "--seeds", "2", "--steps", "2000",
                               *tiny], cwd=ROOT, env={**env, "JSNN_ALGOS": algos}, capture_output=True, text=True)

    bad = reproduce("ppo")
    assert bad.returncode == 2 and "unknown agent 'ppo'" in bad.stderr
    none = reproduce("fsddpg")
    assert none.returncode == 2 and "needs DDPG's bounds" in none.stderr  # no DDPG bounds anywhere yet
    ddpg = reproduce("ddpg")
    assert ddpg.returncode == 0, ddpg.stderr[-3000:]
    assert (tmp_path / "models" / "hopper-ddpg" / "bounds.npz").is_file()
    shutil.rmtree(tmp_path / "runs")
    fs = reproduce("fsddpg")
    assert fs.returncode == 0, fs.stderr[-3000:]
    assert "protocol done for hopper" in fs.stdout
    assert f"--bounds {tmp_path / 'models' / 'hopper-ddpg'}" in fs.stderr
    np.testing.assert_array_equal(load_bounds(tmp_path / "runs" / "fsddpg-hopper")[0],
                                  load_bounds(tmp_path / "models" / "hopper-ddpg")[0])
    assert (tmp_path / "models" / "hopper-fsddpg" / "config.json").is_file()


@pytest.mark.slow  # ~3 min on 2 cores: five processes each compile; merge_runs itself is tested below
@pytest.mark.parametrize("split, parallel", [("runs", "1"), ("runs", "2"), ("groups", "1")])
def test_reproduce_script_seed_by_seed(tmp_path, split, parallel):
    """JSNN_SEED_RUNS=3: three one-seed runs (seeds 0, 1, 2), one after the other or side by side (JSNN_PARALLEL);
    JSNN_SEED_GROUPS="2 1": a run of seeds 0-1 vmapped, then one of seed 2. Either is joined into
    runs/ddpg-inverted_pendulum, exported and evaluated (InvertedPendulum: the fastest robot to compile)."""
    tiny = [f"--set={k}={v}" for k, v in TINY.items() if k not in ("seeds", "total_steps")]
    how = {"JSNN_SEED_RUNS": "3"} if split == "runs" else {"JSNN_SEED_GROUPS": "2 1"}
    env = {**os.environ, "JSNN_RUNS": str(tmp_path / "runs"), "JSNN_MODELS": str(tmp_path / "models"),
           "JSNN_MIN_START_MINUTES": "0", "JSNN_ALGOS": "ddpg", **how, "JSNN_PARALLEL": parallel,
           "PATH": path_with_this_python(tmp_path)}
    done = subprocess.run(["bash", "experiments/reproduce.sh", "inverted_pendulum", "--", "--steps", "2000", *tiny],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    # (directory, config seed, seeds) of each part
    want = ([("seed_0", 0, 1), ("seed_1", 1, 1), ("seed_2", 2, 1)] if split == "runs"
            else [("seeds_0-1", 0, 2), ("seed_2", 2, 1)])
    parts = [tmp_path / "runs" / "ddpg-inverted_pendulum-seeds" / name for name, _, _ in want]
    for part, (_, seed, seeds) in zip(parts, want):
        cfg = json.loads((part / "config.json").read_text())
        assert (cfg["seed"], cfg["seeds"]) == (seed, seeds)
    finals = [json.loads((p / "final_eval.json").read_text()) for p in parts]
    merged = json.loads((tmp_path / "models" / "inverted_pendulum-ddpg" / "final_eval.json").read_text())
    assert merged["returns"] == sum((f["returns"] for f in finals), [])
    assert json.loads((tmp_path / "models" / "inverted_pendulum-ddpg" / "config.json").read_text())["seeds"] == 3
    # DDPG's bounds (E11) of the joined run: those of every seed's rollouts
    with np.load(tmp_path / "models" / "inverted_pendulum-ddpg" / "bounds.npz") as b:
        lows = [np.load(p / "bounds.npz")["s_min"] for p in parts]
        np.testing.assert_array_equal(b["s_min"], np.minimum.reduce(lows))
    assert "protocol done for inverted_pendulum" in done.stdout
    # side by side, each seed's output is labelled with it
    assert ("[seed 1] " in done.stdout + done.stderr) == (parallel == "2")


@pytest.mark.parametrize("how, message", [
    ({"JSNN_SEED_GROUPS": "3 x"}, "JSNN_SEED_GROUPS must be positive seed counts"),
    ({"JSNN_SEED_GROUPS": "0 5"}, "JSNN_SEED_GROUPS must be positive seed counts"),
    ({"JSNN_SEED_GROUPS": "5"}, "one run has nothing to join"),
    ({"JSNN_SEED_RUNS": "1"}, "one run has nothing to join"),
    ({"JSNN_SEED_GROUPS": "3 2", "JSNN_SEED_RUNS": "5"}, "JSNN_SEED_RUNS and JSNN_SEED_GROUPS both set"),
    ({"JSNN_SEED_RUNS": "five"}, "JSNN_SEED_RUNS must be a number of one-seed runs"),
])
def test_reproduce_script_refuses_bad_seed_split(tmp_path, how, message):
    """A seed split reproduce.sh cannot train is refused before any run starts, naming the variable."""
    env = {**os.environ, "JSNN_RUNS": str(tmp_path / "runs"), "JSNN_MODELS": str(tmp_path / "models"), **how}
    r = subprocess.run(["bash", "experiments/reproduce.sh", "hopper"], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()


def test_reproduce_script_seed_groups(tmp_path):
    """JSNN_SEED_GROUPS="3 2": train.py runs seeds 0-2 (config seed 0, 3 seeds) into seeds_0-2/, then seeds 3-4 into
    seeds_3-4/, and the merge joins them in that order; a finished group is skipped, and a group is not started
    with less than JSNN_MIN_START_MINUTES left (the lease plan: one group per lease). train.py and the jsnn
    module calls are stubbed (the slow test above trains for real)."""
    calls = tmp_path / "calls.txt"
    fake = tmp_path / "bin" / "python3"
    fake.parent.mkdir()
    fake.write_text(f"""#!/usr/bin/env bash
[[ $1 == -c ]] && exec "{sys.executable}" "$@"
echo "$*" >> "{calls}"
while (( $# )); do [[ $1 == --out ]] && mkdir -p "$2" && echo "{{}}" > "$2/final_eval.json"; shift; done
""")
    fake.chmod(0o755)
    runs = tmp_path / "runs"
    env = {**os.environ, "JSNN_RUNS": str(runs), "JSNN_MODELS": str(tmp_path / "models"), "JSNN_ALGOS": "ddpg",
           "JSNN_SEED_GROUPS": "3 2", "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}"}
    r = subprocess.run(["bash", "experiments/reproduce.sh", "hopper", "30"], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    lines = calls.read_text().splitlines()
    parts = [runs / "ddpg-hopper-seeds" / name for name in ("seeds_0-2", "seeds_3-4")]
    assert f"--out {parts[0]} " in lines[0] and lines[0].endswith("--seeds 3 --set seed=0")
    assert f"--out {parts[1]} " in lines[1] and lines[1].endswith("--seeds 2 --set seed=3")
    assert lines[2] == f"-m jsnn.models merge {parts[0]} {parts[1]} --out {runs / 'ddpg-hopper'} --force"
    # the next lease: the first group finished, too little time left to start the second
    shutil.rmtree(runs / "ddpg-hopper")
    shutil.rmtree(parts[1])
    calls.unlink()
    r = subprocess.run(["bash", "experiments/reproduce.sh", "hopper", "10"], cwd=ROOT,
                       env={**env, "JSNN_MIN_START_MINUTES": "20"}, capture_output=True, text=True)
    assert r.returncode == 3 and f"time is up before {parts[1]}" in r.stderr, r.stderr
    assert not calls.exists()


def test_union_bounds_equals_bounds_of_all_rollouts():
    """Merged DDPG runs' bounds (run.union_bounds) are those summarise_bounds gives for all their rollouts
    together: per-dimension min / max, and mean |S| over every observed step (episodes of unequal length)."""
    import jax
    import jax.numpy as jnp

    from jsnn.evaluate import EpisodeResult, summarise_bounds
    from jsnn.run import union_bounds

    rng = np.random.default_rng(0)
    d, parts = 5, []
    for episodes in (3, 7):
        length = rng.integers(1, 50, size=episodes)
        parts.append(EpisodeResult(episode_return=jnp.zeros(episodes), length=jnp.asarray(length),
                                   obs_min=jnp.asarray(rng.normal(-2, 1, (episodes, d))),
                                   obs_max=jnp.asarray(rng.normal(2, 1, (episodes, d))),
                                   obs_abs_sum=jnp.asarray(rng.uniform(0, 3, (episodes, d)) * length[:, None]),
                                   obs_count=jnp.asarray(length)))
    together = jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
    want = {k: np.asarray(v) for k, v in summarise_bounds(together).items()}
    got = union_bounds([{k: np.asarray(v) for k, v in summarise_bounds(r).items()} for r in parts],
                       [int(np.sum(r.length)) for r in parts])
    assert got.keys() == want.keys()
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-6, err_msg=k)


def test_merge_runs_joins_single_seed_runs(tmp_path):
    """Seeds trained as separate runs (one per GPU lease) join into one run directory that loads, evaluates and
    exports like a run of all seeds; runs of another protocol, a repeated seed or other bounds are refused.
    The second run is the first one's directory relabelled seed 1, with other best parameters and returns."""
    import jax

    from jsnn.checkpoint import save_pytree
    from jsnn.models import load_models
    from jsnn.run import merge_runs

    from jsnn import notebook_utils as nb

    # the notebooks' tiny FS-DDPG run: the same compiled programs (test_notebooks.py fills the compile cache)
    cfg = nb.quickstart_config(True)
    bounds, _ = nb.find_bounds(cfg.env)
    a, b = tmp_path / "seed0", tmp_path / "seed1"
    ra = train_run(cfg, a, bounds=bounds, progress=False, tensorboard=False)
    shutil.copytree(a, b)
    # seed 1 "trained elsewhere": other execution fields (evaluation batching, neuron kernel) still merge
    config_lib.save(cfg.replace(seed=1, eval_group=cfg.eval_group + 1, neuron_kernel="pallas"), b / "config.json")
    best_b = jax.tree.map(lambda x: np.asarray(x[0]) + 1.0, load_models(a).actor_params)
    save_pytree(b / "best" / "seed_0", best_b)
    final_b = dict(ra.final_eval, returns=[[r + 100.0 for r in ra.final_eval["returns"][0]]])
    (b / "final_eval.json").write_text(json.dumps(final_b))

    merged = merge_runs([a, b], tmp_path / "merged")
    final = json.loads((merged / "final_eval.json").read_text())
    returns = ra.final_eval["returns"] + final_b["returns"]
    assert final["returns"] == returns and final["merged_runs"] == 2
    assert final["numerics"] == [ra.final_eval["numerics"]] * 2  # how each run trained, in the order given
    assert final["mean"] == pytest.approx(float(np.mean(returns))) and final["std"] == pytest.approx(np.std(returns))
    models = load_models(merged)
    assert models.seed_ids == (0, 1) and models.config.seeds == 2
    for got, want_a, want_b in zip(jax.tree_util.tree_leaves(models.actor_params),
                                   jax.tree_util.tree_leaves(load_models(a).actor_params),
                                   jax.tree_util.tree_leaves(best_b)):
        np.testing.assert_array_equal(got[0], want_a[0])
        np.testing.assert_array_equal(got[1], want_b)
    rows = list(csv.DictReader((merged / "metrics.csv").open()))
    assert sorted({r["seed"] for r in rows}) == ["0", "1"] and len(rows) == 2 * cfg.total_steps // cfg.eval_every
    sources = json.loads((merged / "merged_from.json").read_text())
    assert [(s["seed"], s["config_seed"], s["neuron_kernel"]) for s in sources] == [(0, 0, "scan"), (1, 1, "pallas")]
    # the FS-DDPG runs' own observation statistics, joined over both runs' rollouts (as DDPG's bounds.npz are)
    with np.load(a / "observed_bounds.npz") as f:
        obs_a = {k: f[k] for k in f.files}
    obs_b = {"s_min": obs_a["s_min"] - 1.0, "s_max": obs_a["s_max"] + 2.0, "mean_abs": obs_a["mean_abs"] + 3.0}
    np.savez(b / "observed_bounds.npz", **obs_b)
    merged_obs = merge_runs([a, b], tmp_path / "merged_obs")
    with np.load(merged_obs / "observed_bounds.npz") as f:
        np.testing.assert_allclose(f["s_min"], obs_b["s_min"])
        np.testing.assert_allclose(f["s_max"], obs_b["s_max"])
        np.testing.assert_allclose(f["mean_abs"], obs_a["mean_abs"] + 1.5, rtol=1e-6)  # equal lengths: the mean

    with pytest.raises(RunDirError, match="already exists"):
        merge_runs([a, b], merged)
    with pytest.raises(RunDirError, match="share a config seed"):
        merge_runs([a, a], tmp_path / "m2")
    config_lib.save(cfg.replace(seed=1, tau=0.5), b / "config.json")
    with pytest.raises(RunDirError, match="tau"):
        merge_runs([a, b], tmp_path / "m3")
    config_lib.save(cfg.replace(seed=1), b / "config.json")
    np.savez(b / "bounds.npz", s_min=bounds[0] - 1, s_max=bounds[1])
    with pytest.raises(RunDirError, match="bounds"):
        merge_runs([a, b], tmp_path / "m4")
    (b / "bounds.npz").unlink()
    with pytest.raises(RunDirError, match="has no bounds.npz"):
        merge_runs([a, b], tmp_path / "m4")
    (b / "final_eval.json").unlink()
    with pytest.raises(RunDirError, match="final_eval.json"):
        merge_runs([a, b], tmp_path / "m5")


def test_a_run_stops_before_a_chunk_that_would_end_past_max_minutes():
    from jsnn.run import time_is_up
    assert not time_is_up(1e9, None, 10.0)  # no limit
    assert time_is_up(60.0, 1.0, None) and not time_is_up(59.0, 1.0, None)  # no chunk of its layout yet: the clock
    assert time_is_up(50.0, 1.0, 10.0) and not time_is_up(49.0, 1.0, 10.0)  # the next chunk would end past 60 s
    assert time_is_up(0.0, 0.0, None)  # max_minutes=0: after the first chunk
