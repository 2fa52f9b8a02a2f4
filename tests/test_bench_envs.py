"""experiments/bench_envs.py: its rows are real measurements of the batched env (issue 3 "Speed")."""

import re

import jax
import numpy as np
import pytest

import envs
from scripts import load_script

bench_envs = load_script("experiments/bench_envs.py")


@pytest.mark.slow  # ~19 s cold on 2 cores; kept out of the default run for CI's 15-minute budget
def test_program_steps_the_batch_it_was_built_for():
    """lower_mjx + compile + time_mjx: the compiled rollout moves every env of the batch."""
    env = envs.make("inverted_pendulum")
    program = bench_envs.lower_mjx(env, batch=3, steps=4).compile()
    assert program.compile_s > 0 and program.state.obs.shape == (3, env.observation_size)
    state, _ = program.run(program.state, jax.random.PRNGKey(1))
    assert state.obs.shape == program.state.obs.shape
    assert (np.abs(np.asarray(state.obs) - np.asarray(program.state.obs)).max(axis=1) > 0).all()
    assert bench_envs.time_mjx(program) > 0


@pytest.mark.slow
def test_quick_table(capsys):
    """The --quick table: one row per batch with a number in every measured column, and the Gymnasium row."""
    bench_envs.main(["--quick", "--robots", "hopper", "--compile-threads", "2"])
    out = capsys.readouterr().out
    row = re.search(r"^\| hopper \| 16 \| ([\d,]+) \| ([\d,]+) \| ([\d.]+) \|$", out, re.M)
    assert row, out
    assert all(float(v.replace(",", "")) > 0 for v in row.groups())
    assert re.search(r"^\| hopper \(Gymnasium CPU, 1 env\) \| 1 \| [\d,]+ \|", out, re.M), out
    assert "2 programs traced" in out


def test_bad_solver_cap_is_refused_before_any_compile(capsys):
    with pytest.raises(SystemExit):
        bench_envs.main(["--quick", "--solver-iterations", "4", "0"])
    assert "--solver-iterations" in capsys.readouterr().err


def test_unknown_robot_is_refused_before_any_compile(capsys):
    with pytest.raises(SystemExit):
        bench_envs.main(["--quick", "--robots", "nosuchbot"])
    assert "unknown environment 'nosuchbot'" in capsys.readouterr().err
