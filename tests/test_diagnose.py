"""The diagnosis scripts (experiments/diagnose/): counts from a written metrics.csv; the compile-log reader."""

from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest

from scripts import load_script

collapse_rate = load_script("experiments/diagnose/collapse_rate.py")


def _metrics(run: pathlib.Path, rows):
    run.mkdir()
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["step", "seed", "eval_return_mean", "actor/saturation"])
        w.writeheader()
        w.writerows(rows)


def test_collapse_rate_counts_pinned_seeds_at_the_step(tmp_path, capsys):
    _metrics(tmp_path / "run", [
        dict(step=10000, seed=1, eval_return_mean=39.0, **{"actor/saturation": 1.0}),
        dict(step=10000, seed=0, eval_return_mean=150.0, **{"actor/saturation": 0.6}),
        dict(step=20000, seed=0, eval_return_mean=900.0, **{"actor/saturation": 0.995}),
        dict(step=20000, seed=1, eval_return_mean=39.0, **{"actor/saturation": 0.99}),
    ])
    assert collapse_rate.main([str(tmp_path / "run"), "--step", "10000"]) == 0
    out = capsys.readouterr().out
    assert "step 10000: 1 of 2 seeds pinned" in out and "[1]" in out and "eval return: 150 39" in out
    assert collapse_rate.main([str(tmp_path / "run")]) == 0  # the last step by default
    assert "step 20000: 2 of 2 seeds pinned (saturation >= 0.99): [0, 1]" in capsys.readouterr().out
    assert collapse_rate.main([str(tmp_path / "run"), "--step", "5000"]) == 2
    assert "no evaluation at step 5000" in capsys.readouterr().err
    assert collapse_rate.main([str(tmp_path / "missing")]) == 2


def test_compare_runs_tabulates_shared_steps_and_per_seed_summaries(tmp_path, capsys):
    compare_runs = load_script("experiments/diagnose/compare_runs.py")

    _metrics(tmp_path / "a", [dict(step=s, seed=k, eval_return_mean=r, **{"actor/saturation": 0.5})
                              for s, k, r in [(10, 0, 1.0), (10, 1, 3.0), (20, 1, 7.0), (20, 0, 5.0), (30, 0, 9.0)]])
    _metrics(tmp_path / "b", [dict(step=s, seed=0, eval_return_mean=r, **{"actor/saturation": 0.5})
                              for s, r in [(10, 2.0), (20, 4.0)]])
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b"), "--names", "A", "B"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "| step | A | B |"
    # step 30 is A's only: left out; at 20, A's seeds (by seed: 5, 7) -> 6 +- 1
    assert out[2:4] == ["| 10 | 2 +- 1 | 2 +- 0 |", "| 20 | 6 +- 1 | 4 +- 0 |"]
    # A per seed over steps 10, 20: seed 0 (1+5)/2 = 3, seed 1 (3+7)/2 = 5 -> 4 +- 1; best 5 and 7 -> 6 +- 1
    assert out[4].endswith("| 4 +- 1 | 3 +- 0 |") and out[5].endswith("| 6 +- 1 | 4 +- 0 |")
    assert out[6] == "| seeds | 2 | 1 |"
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "missing")]) == 2
    assert "no metrics.csv" in capsys.readouterr().err
    assert compare_runs.main([str(tmp_path / "a"), "--names", "A", "B"]) == 2


def test_compare_runs_pools_single_seed_runs_and_pairs_them_by_seed(tmp_path, capsys):
    compare_runs = load_script("experiments/diagnose/compare_runs.py")
    for name, curve in {"a0": [1.0, 3.0], "a1": [5.0, 9.0], "b0": [2.0, 2.0], "b1": [4.0, 6.0]}.items():
        _metrics(tmp_path / name, [dict(step=10 * (i + 1), seed=0, eval_return_mean=r, **{"actor/saturation": 0.5})
                                   for i, r in enumerate(curve)])
    arm = lambda *names: ",".join(str(tmp_path / n) for n in names)
    assert compare_runs.main([arm("a0", "a1"), arm("b0", "b1"), "--names", "A", "B"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2] == "| 10 | 3 +- 2 | 3 +- 1 |"  # pooled: A's seeds 1 and 5, B's 2 and 4
    # per-seed means A 2, 7 and B 2, 5: differences 0 and +2
    assert out[-1].startswith("paired by seed, A - B") and out[-1].endswith("+0, +2 (1 +- 1; 1 of 2 seeds above)")
    assert compare_runs.main([arm("a0", "missing"), arm("b0", "b1")]) == 2
    assert "no metrics.csv" in capsys.readouterr().err


def test_compile_times_reads_jax_compile_log():
    """compile_times.py's table comes from JAX's own `jax_log_compiles` messages: a fresh jitted function's
    tracing, lowering and compilation are each found, under the function's name, and nothing leaks past the block."""
    import jax
    import jax.numpy as jnp

    compile_times = load_script("experiments/diagnose/compile_times.py")

    def probe_fn(x):
        return jnp.sin(x) * 2.0

    with compile_times.compile_log() as log:
        jax.block_until_ready(jax.jit(probe_fn)(jnp.arange(7.0)))
    assert {phase for (name, phase) in log.seconds if name == "probe_fn"} == {"tracing", "lowering", "compiling"}
    assert all(s >= 0 for s in log.seconds.values())
    assert not jax.config.jax_log_compiles
    count = len(log.seconds)
    jax.block_until_ready(jax.jit(lambda x: x + 1)(jnp.arange(3.0)))
    assert len(log.seconds) == count


def test_solver_caps_reports_points_that_stop_short(capsys):
    solver_caps = load_script("experiments/diagnose/solver_caps.py")
    assert solver_caps.main(["--robots", "hopper", "--unperturbed", "--starts", "1", "--steps", "30", "--caps", "4"]) == 0
    assert "hopper unperturbed, cap 4/8: 0 of 1 points stop short (30 steps each)" in capsys.readouterr().out


def test_surrogate_width_rows_and_what_beta_can_change():
    """experiments/diagnose/surrogate_width.py (RESULTS.md, "Norse 1.1's surrogate"): one row per (gain, beta,
    layer); beta acts on the backward pass only (same spike rates), and the wider surrogate of beta 1 has at least
    the window of beta 100 in every spiking layer."""
    surrogate_width = load_script("experiments/diagnose/surrogate_width.py")
    rows = surrogate_width.measure("hopper", [3.0], [100.0, 1.0], batch=4, tiny=True)
    by = {(r["beta"], r["layer"]): r for r in rows}
    layers = sorted({r["layer"] for r in rows})
    assert len(rows) == 2 * len(layers) and len(layers) >= 7
    spiking = [name for name in layers if by[(1.0, name)]["rate"] is not None]
    assert len(spiking) >= 5
    for name in spiking:
        assert by[(1.0, name)]["rate"] == by[(100.0, name)]["rate"]
        assert by[(1.0, name)]["window"] >= by[(100.0, name)]["window"]
    assert all(np.isfinite(r["grad_norm"]) for r in rows)


def test_kernel_probe_traces_the_update_without_seed_axis(tmp_path, capsys):
    """experiments/diagnose/kernel_probe.py --no-vmap --trace-out (the 790-ms update of BENCHMARKS.md, session 35):
    the row is timed, one more call is profiled into DIR/<row>, and the trace's threads are summarised."""
    kernel_probe = load_script("experiments/diagnose/kernel_probe.py")
    assert kernel_probe.main(["--quick", "--kernels", "scan", "--seeds", "1", "--no-vmap", "--scan", "2",
                              "--repeats", "1", "--trace-out", str(tmp_path), "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert "| scan | sequential | default | 1 (no vmap) |" in out
    assert "trace of scan-sequential-default-1seeds-novmap, one call of 2 updates" in out
    assert list((tmp_path / "scan-sequential-default-1seeds-novmap").glob("plugins/profile/*/*.trace.json.gz"))
    assert "| name | total ms | count | mean us |" in out


def test_surrogate_width_initial_saturation_rows():
    """surrogate_width.py's second table: one row per gain with a saturation in [0, 1] and a mean |a| in (0, 1)
    per seed; a fresh actor's actions are not at the bounds (RESULTS.md: FS-DDPG's saturation is learned)."""
    surrogate_width = load_script("experiments/diagnose/surrogate_width.py")
    rows = surrogate_width.initial_saturation("hopper", [1.0, 3.0], seeds=2, batch=8, tiny=True)
    assert [r["gain"] for r in rows] == [1.0, 3.0]
    for r in rows:
        assert len(r["saturation"]) == len(r["mean_abs"]) == 2
        assert all(0.0 <= v < 0.5 for v in r["saturation"]) and all(0.0 < v < 1.0 for v in r["mean_abs"])


_HLO = """HloModule jit_chunk, is_scheduled=true

%fused_add.1 (p0: f32[4,100]) -> f32[4,100] {
  %p0 = f32[4,100]{1,0} parameter(0)
  ROOT %add.1 = f32[4,100]{1,0} add(%p0, %p0)
}

%region_body.7 (arg: (f32[4,100], f32[4,100])) -> (f32[4,100], f32[4,100]) {
  %arg = (f32[4,100]{1,0}, f32[4,100]{1,0}) parameter(0)
  %get-tuple-element.1 = f32[4,100]{1,0} get-tuple-element(%arg), index=0
  %gemm_fusion_dot.3 = f32[4,100]{1,0} fusion(%get-tuple-element.1), kind=kCustom, calls=%x
  %loop_add_fusion.2 = f32[4,100]{1,0} fusion(%gemm_fusion_dot.3), metadata={op_name="a/Dense_0/add"}
  %pallas_call.5 = (f32[4,100]{1,0}, f32[4,100]{1,0}) custom-call(%loop_add_fusion.2)
  %loop_pad_fusion.4 = f32[4,128]{1,0} fusion(%pallas_call.5), kind=kLoop, calls=%y
  %pallas_call.6 = f32[4,100]{1,0} custom-call(%loop_pad_fusion.4)
  ROOT %tuple.1 = (f32[4,100]{1,0}, f32[4,100]{1,0}) tuple(%pallas_call.6, %pallas_call.6)
}

ENTRY %main.9 (p: f32[4,100]) -> f32[4,100] {
  %p = f32[4,100]{1,0} parameter(0)
  ROOT %copy.1 = f32[4,100]{1,0} copy(%p)
}
"""


def test_hlo_traffic_groups_the_loop_bodys_outputs_by_kind(tmp_path, capsys):
    hlo_traffic = load_script("experiments/diagnose/hlo_traffic.py")
    assert hlo_traffic.shape_bytes("(f32[5,30]{1,0}, s8[64]{0}, bf16[2])") == 5 * 30 * 4 + 64 + 4
    computation, rows = hlo_traffic.traffic(_HLO)
    assert computation == "region_body.7"  # the one with the Pallas calls, not ENTRY or the fused add
    assert rows == [("gemm_fusion_dot.3", "matmul", 1600), ("loop_add_fusion.2", "bias addition", 1600),
                    ("pallas_call.5", "Pallas kernel", 3200), ("loop_pad_fusion.4", "pad", 2048),
                    ("pallas_call.6", "Pallas kernel", 1600)]
    assert hlo_traffic.traffic(_HLO, "main.9")[1] == [("copy.1", "copy or layout change", 1600)]
    path = tmp_path / "m.after_optimizations.txt"
    path.write_text(_HLO)
    assert hlo_traffic.main([str(path), "--min-mb", "0.002"]) == 0
    out = capsys.readouterr().out
    assert "| `loop_pad_fusion.4` | pad | 0.0 |" in out and "`gemm_fusion_dot.3`" not in out  # 2,048 B listed only
    assert "| Pallas kernel | 2 | 0.0 |" in out and "| pad | 1 | 0.0 |" in out  # launches per kind, then MB
    assert hlo_traffic.kind("wrapped_slice.8", "fusion", "") == "slice"
    assert hlo_traffic.kind("loop_dynamic_update_slice_fusion", "fusion", "") == "other"
    assert hlo_traffic.main([str(path), "--computation", "nope"]) == 2
    assert "no computation 'nope'" in capsys.readouterr().err


def test_scatter_adds_counts_only_scatters_that_add():
    """An indexed addition (`.at[].add`, repeated indices) compiles to a scatter that adds; an indexed store
    (`.at[].set`) to one that does not; a program without either has none."""
    import jax
    import jax.numpy as jnp

    scatter_adds = load_script("experiments/diagnose/scatter_adds.py")
    idx = jnp.array([0, 2, 0])

    def compiled(f):
        return jax.jit(f).lower(jnp.arange(5.0), jnp.ones(3)).compile().as_text()

    total, adds = scatter_adds.adding_scatters(compiled(lambda x, v: x.at[idx].add(v)))
    assert (total, len(adds)) == (1, 1)
    total, adds = scatter_adds.adding_scatters(compiled(lambda x, v: x.at[idx].set(v)))
    assert adds == [] and total <= 1  # a store may be rewritten, never into an addition
    assert scatter_adds.adding_scatters(compiled(lambda x, v: x * 2.0 + v.sum())) == (0, [])


@pytest.mark.slow  # ~30-60 s on a 2-core CPU: two robots' step programs compiled for one diagnosis
def test_solver_work_counts_contacts_of_a_falling_hopper():
    """A Hopper released from its start falls onto the floor within ~20 steps under zero actions: contacts
    appear; an InvertedPendulum never touches anything."""
    import jax
    import jax.numpy as jnp

    import envs

    solver_work = load_script("experiments/diagnose/solver_work.py")
    zero = lambda k, o: jnp.zeros((o.shape[0], 3))
    mean, any_env, any_batch = solver_work.contact_counts(envs.make("hopper"), zero, jax.random.PRNGKey(0), 2, 40)
    assert 0 < any_env <= any_batch <= 1 and mean > 0
    pendulum = envs.make("inverted_pendulum")
    one = lambda k, o: jnp.zeros((o.shape[0], 1))
    assert solver_work.contact_counts(pendulum, one, jax.random.PRNGKey(0), 2, 5) == (0.0, 0.0, 0.0)
