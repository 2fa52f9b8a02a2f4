"""envs/cpu_batch.py: the CPU backend's batch limit (jaxlib 0.10's batched-LAPACK deadlock) and its guards.

The reference is a transcription of jaxlib's own rule (lapack_kernels.cc, GetLapackBatchChunkSize): a batched
potrf / trsm runs inline (no thread-pool tasks, so no deadlock) iff its chunk size covers the whole batch.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from scripts import load_script

import envs

REPO = pathlib.Path(__file__).resolve().parent.parent


def _jaxlib_chunk_size(batch: int, cost: int, threads: int) -> int:
    """GetLapackBatchChunkSize of jaxlib/cpu/lapack_kernels.cc, line by line."""
    min_work = 200000
    if threads <= 1 or batch * cost < min_work:
        return batch
    even = (batch + threads - 1) // threads
    least = (min_work + cost - 1) // cost
    return max(even, least)


def _runs_inline(batch: int, nv: int, threads: int = 2) -> bool:
    potrf, trsm = nv * nv * nv // 3, nv * 1 * nv  # x_rows^3 / 3; y_rows * y_cols * y_rows with one column
    return all(_jaxlib_chunk_size(batch, c, threads) >= batch for c in (potrf, trsm))


@pytest.fixture(scope="module")
def robots():
    return {name: envs.make(name) for name in ("hopper", "halfcheetah", "inverted_pendulum")}


def test_limit_is_the_largest_inline_batch(robots):
    for name, env in robots.items():
        limit, nv = envs.cpu_batch_limit(env), env.mj_model.nv
        assert _runs_inline(limit, nv) and not _runs_inline(limit + 1, nv), name
        assert all(not _runs_inline(limit + 1, nv, threads) for threads in (2, 4, 16)), name
    assert envs.cpu_batch_limit(robots["halfcheetah"]) == 824  # nv 9: chunks of >= ceil(200000 / 243) = 824
    assert envs.cpu_batch_limit(robots["hopper"]) == 2778  # nv 6: potrf (cost 72) binds before trsm (36)
    assert envs.cpu_batch_limit(envs.BatchedEnv(robots["hopper"], 4)) == 2778  # a BatchedEnv is unwrapped


def test_check_cpu_batch(robots, monkeypatch):
    env = robots["halfcheetah"]
    assert jax.default_backend() == "cpu"
    envs.check_cpu_batch(env, 824, "x")  # at the limit: fine
    with pytest.raises(ValueError, match=r"grid: 825 halfcheetah environments .* exceed 824.*; use less"):
        envs.check_cpu_batch(env, 825, "grid", "use less")
    envs.check_cpu_batch(object(), 10 ** 9, "not an MJX env")  # nothing of ours calls LAPACK there
    with pytest.raises(TypeError, match="needs an MJX env"):
        envs.cpu_batch_limit(object())
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    envs.check_cpu_batch(env, 10 ** 6, "on a GPU")  # other backends: no limit


def test_grid_chunks_stay_under_the_limit(robots, monkeypatch):
    from jsnn.robustness import backend_max_batch, chunking

    env = robots["halfcheetah"]
    assert backend_max_batch(env, 3, 15, 16384) == 824
    assert backend_max_batch(env, 3, 15, None) == 824
    assert backend_max_batch(env, 3, 15, 400) == 400
    chunk, n = chunking(24, 3, 15, backend_max_batch(env, 3, 15, 16384))  # hc-stiffness: 1080 envs at once
    assert 3 * 15 * chunk <= 824 and chunk * n >= 24
    with pytest.raises(ValueError, match="one grid condition"):
        backend_max_batch(env, 10, 100, None)  # 1000 environments per condition
    assert backend_max_batch(object(), 10, 100, None) is None  # not an MJX env: no limit
    assert envs.applicable_batch_limit(object()) is None and envs.applicable_batch_limit(env) == 824
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert backend_max_batch(env, 3, 15, 16384) == 16384 and envs.applicable_batch_limit(env) is None


def test_training_and_evaluation_refuse_too_many_envs(robots):
    from jsnn import config as config_lib
    from jsnn.agents import make_agent
    from jsnn.evaluate import make_evaluator
    from jsnn.train import make_train

    env = robots["halfcheetah"]
    cfg = config_lib.from_dict(dict(env="halfcheetah", algo="ddpg", seeds=21, envs_per_seed=40))
    agent = make_agent(cfg, env.action_size, None)
    trainer = make_train(cfg, envs.BatchedEnv(env, 40), agent)
    with pytest.raises(ValueError, match=r"training: 840 halfcheetah environments .* exceed 824"):
        trainer.chunk_seeds(jnp.zeros((21,)), 1)  # raised while tracing, before any compile
    evaluate = make_evaluator(env, agent, 10)
    with pytest.raises(ValueError, match=r"evaluation: 900 halfcheetah environments"):
        evaluate(None, jnp.zeros((60, 15, 2), jnp.uint32))


@pytest.mark.slow
def test_at_the_limit_a_cpu_rollout_finishes():
    """The limit is safe where the hang was seen (2-core machine): 824 HalfCheetah environments, 20 steps."""
    out = subprocess.run([sys.executable, str(REPO / "experiments/diagnose/cpu_batch_hang.py"), "--batches", "824",
                          "--timeout", "120"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "batch 824: ran" in out.stdout, out.stdout + out.stderr


def test_train_cli_stops_before_compiling(tmp_path, capsys):
    """21 HalfCheetah seeds x 40 envs (the shipped models' layout) on the CPU: a clear error at start, not a hang at
    20k steps (its early 8-env layout alone would pass)."""
    train_cli = load_script("experiments/train.py")

    rc = train_cli.main(["--env", "halfcheetah", "--algo", "ddpg", "--layout", "gpu", "--seeds", "21",
                         "--set", "envs_per_seed=40", "--set", "early_steps=20000",
                         "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "training: 840 halfcheetah environments" in err and "exceed 824" in err, err
    assert not (tmp_path / "run").exists()  # refused before the run directory is written
