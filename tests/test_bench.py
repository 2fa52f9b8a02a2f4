"""experiments/bench.py (issue 7): the --quick run prints its tables, the peers run where their packages are
installed, and the FLOP count of one FS-DDPG update agrees with XLA's own count."""

from __future__ import annotations

import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import pytest

from scripts import load_script

ROOT = pathlib.Path(__file__).resolve().parent.parent
BENCH = ROOT / "experiments" / "bench.py"


def _run_quick(tmp_path, *extra) -> tuple[str, str]:
    out = tmp_path / "bench.md"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(out), *extra], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "## 4. Goals" in out.read_text()  # --out holds the tables too
    assert "table unfinished" not in out.read_text()  # each part's draft table was replaced by the finished one
    return proc.stdout, proc.stderr


def _row(text: str, prefix: str) -> list[str]:
    for line in text.splitlines():
        if line.startswith("| " + prefix):
            return [c.strip() for c in line.strip("|").split("|")]
    raise AssertionError(f"no row starting {prefix!r} in:\n{text}")


def _is_number(cell: str) -> bool:
    return re.fullmatch(r"[\d,]+(\.\d+)?x?", cell) is not None


@pytest.fixture(scope="module")
def quick_output(tmp_path_factory):
    """One `bench.py --quick` run without its MJX parts (their CPU compiles take minutes; `-m slow` runs them)."""
    stdout, _ = _run_quick(tmp_path_factory.mktemp("bench"), "--skip", "train", "mjx", "--set", "t_sim=6")
    return stdout


def test_quick_prints_tables(quick_output):
    text = quick_output
    assert text.startswith("# jsnn vs the study's stack: ")
    assert re.search(r"\d{4}-\d{2}-\d{2}", text.splitlines()[0])  # the date
    for heading in ("## 1. One FS-DDPG update", "## 2. Training env-steps/s", "## 3. Ceilings", "## 4. Goals"):
        assert heading in text
    label = "| jsnn `Trainer.update`, jit, scan of 2, vmap, neuron kernel scan |"
    updates = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
               if line.startswith(label)]
    one, five = (next(r for r in updates if r[2] == n) for n in ("1", "5"))  # 1 seed vmapped too, as training
    assert _is_number(one[3]) and _is_number(five[3])
    assert "skipped (--skip)" in _row(text, "jsnn DDPG / FS-DDPG training")
    assert _is_number(_row(text, "FS-DDPG update, 5 seeds | float32")[2])  # a matmul rate
    goals = [_row(text, g) for g in ("jsnn FS-DDPG update, 5 seeds", "jsnn DDPG training", "FS-DDPG update (5 seeds)")]
    assert all(g[-1] in ("PASS", "FAIL", "n/a") for g in goals)
    assert "Wall-clock of this run" in text


def test_quick_set_overrides_the_update_config(quick_output):
    """`--set t_sim=6` reaches jsnn's update (and the Norse peer's, which copies its sizes) and is reported."""
    assert "jsnn config overrides: t_sim=6." in quick_output
    assert re.search(r"## 1\. One FS-DDPG update \(batch \d+, T 6,", quick_output)


def test_bad_set_fails_before_any_work():
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--set", "t_sim=abc"],
                          cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"}, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "--set" in proc.stderr and "t_sim" in proc.stderr, proc.stderr[-2000:]
    assert "# jsnn vs the study's stack" not in proc.stdout


def test_quick_peers_run_or_say_skipped(quick_output):
    text = quick_output
    norse_rows = [line for line in text.splitlines() if line.startswith("| Norse")]
    sb3 = _row(text, "SB3 DDPG")
    if importlib.util.find_spec("torch") is None or importlib.util.find_spec("norse") is None:
        assert any("skipped" in r and "not installed" in r for r in norse_rows)
    if importlib.util.find_spec("torch") is None or importlib.util.find_spec("stable_baselines3") is None:
        assert "skipped" in sb3[2] and "not installed" in sb3[2]


def test_quick_norse_peer(quick_output):
    pytest.importorskip("torch")
    pytest.importorskip("norse")
    row = _row(quick_output, "Norse eager, layer-major")
    assert _is_number(row[3]), row


def test_quick_sb3_peer(quick_output):
    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("gymnasium.envs.mujoco")
    row = _row(quick_output, "SB3 DDPG")
    assert _is_number(row[2]), row


def test_report_keeps_an_unfinished_table(tmp_path):
    """A run stopped mid-part (the GPU command's time limit) keeps the rows measured so far in --out: a draft
    table sits below the finished lines, marked unfinished, and the finished table replaces it."""
    bench = load_script("experiments/bench.py")
    out = tmp_path / "bench.md"
    rep = bench.Report(str(out))
    rep("# title")
    rep.draft(["a", "b"], [[1, 2]], heading=["## part", ""])
    assert out.read_text().splitlines() == ["# title", "## part", "", "| a | b |", "|---|---|", "| 1 | 2 |", "",
                                            "(table unfinished: the part was still running)"]
    rep.table(["a", "b"], [[1, 2], [3, 4]])
    assert out.read_text().splitlines() == ["# title", "| a | b |", "|---|---|", "| 1 | 2 |", "| 3 | 4 |", ""]
    assert rep.lines == out.read_text().splitlines()  # the draft was never printed nor kept


def test_flop_formula_by_hand():
    bench = load_script("experiments/bench.py")
    # Hopper, SPEC sizes, by hand: M = 100 * 30 rows; actor layers 22x256, 256x256, 256x3 (sum 71,936); critic
    # 22x512, 3x3, 515x512, 512x1 (sum 275,465). forward 2*71,936 + 3*275,465; critic backward 275,465 +
    # 263,680 + 512; actor backward 3*512 (the join layer's action rows) + 512 + 9 + 71,936 + 65,536 + 768.
    per_row = (2 * 71_936 + 3 * 275_465) + (275_465 + 263_680 + 512) + (3 * 512 + 512 + 9 + 71_936 + 65_536 + 768)
    flops = bench.fsddpg_update_flops(11, 3, 100, 30)
    assert flops["total"] == 2 * 3000 * per_row
    assert flops["concatenated"] == flops["total"] + 2 * 3000 * (515 - 3) * 512
    assert flops["total"] == pytest.approx(flops["forward"] + flops["critic_backward"] + flops["actor_backward"])


def test_flop_formula_matches_xla_cost_analysis():
    """On a tiny network: the count equals the matmuls JAX emits for `Trainer.update`, and XLA's cost analysis
    of the whole update (matmuls plus the elementwise work the count leaves out) is within 25% above it."""
    bench = load_script("experiments/bench.py")
    from jsnn import config as config_lib

    cfg = config_lib.load("fsddpg", "hopper", overrides=[
        "actor_hidden=[48,40]", "critic_hidden=[64,56]", "critic_state_hidden=64", "t_sim=4", "batch_size=16",
        "scan_unroll=1", "total_steps=10000", "eval_every=10000"])
    flops = bench.flops_of_config(cfg)
    xla = bench.xla_update_flops(cfg, replay_rows=64)
    assert xla["dots"] == pytest.approx(flops["total"], rel=1e-9)
    if xla["xla"] is None:
        pytest.skip("this JAX reports no cost analysis for lowered programs")
    assert flops["total"] <= xla["xla"] <= 1.25 * flops["total"], (xla, flops)


@pytest.mark.slow
def test_quick_full(tmp_path):
    """The whole --quick run, MJX training and raw env parts included (several minutes on 2 CPU cores)."""
    stdout, _ = _run_quick(tmp_path)
    for algo in ("jsnn DDPG (MJX inverted_pendulum", "jsnn FS-DDPG (MJX inverted_pendulum"):
        assert _is_number(_row(stdout, algo)[2])
    assert _is_number(_row(stdout, "ddpg training env-steps/s")[3])
