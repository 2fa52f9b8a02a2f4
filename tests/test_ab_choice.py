"""experiments/diagnose/ab_choice.py: the lease plan's choice of XLA flags and training layout from
bench_train.py --json rows (graphs_then_train.sh)."""

from __future__ import annotations

import json

from scripts import load_script


def _row(seeds, ms, sps, flags):
    return {"seeds": seeds, "ms_per_update": ms, "sps": sps, "compile_s": 60.0, "xla_flags": flags}


def _write(tmp_path, rows):
    path = tmp_path / "ab.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(path)


def test_flags_pick_the_fastest_many_seed_row_or_say_unusable(tmp_path, capsys):
    ab = load_script("experiments/diagnose/ab_choice.py")
    rows = [_row(5, 3.0, 400.0, ""), _row(5, 2.0, 600.0, "--graphs"), _row(1, 0.5, 900.0, "--one-seed")]
    path = _write(tmp_path, rows)
    ab.main(["flags", path])
    assert capsys.readouterr().out.strip() == "--graphs"  # the 1-seed row's fewer ms do not count
    ab.main(["flags", path, "--max-ms", "1.5"])
    assert capsys.readouterr().out.strip() == "unusable"
    ab.main(["flags", str(tmp_path / "missing.jsonl")])  # every bench timed out: nothing to train with
    assert capsys.readouterr().out.strip() == "unusable"
    ab.main(["seeds", path])
    assert capsys.readouterr().out.strip() == "5"
    ab.main(["seeds", str(tmp_path / "missing.jsonl")])  # the layout step then times 5 seeds itself
    assert capsys.readouterr().out.strip() == "0"


def test_layout_takes_all_seeds_if_they_finish_else_one_seed_runs_else_partial():
    ab = load_script("experiments/diagnose/ab_choice.py")
    # 1M steps at 1,000 env-steps/s per seed: 16.7 min, 18.3 with the 10 % evaluation overhead
    five_fast, one_fast = _row(5, 1.0, 1000.0, ""), _row(1, 0.5, 2000.0, "")
    assert ab.projected_minutes(five_fast) == 1e6 / 1000.0 / 60.0 * 1.1
    assert ab.choose_layout([five_fast, one_fast], minutes=20) == "5"
    five_slow = _row(5, 3.0, 300.0, "")  # 61 min
    assert ab.choose_layout([five_slow, one_fast], minutes=20) == "1"  # one seed: 9.2 min
    assert ab.choose_layout([five_slow, _row(1, 2.0, 500.0, "")], minutes=20) == "partial"  # one seed: 36.7 min
    assert ab.choose_layout([five_slow], minutes=20) == "partial"
    assert ab.choose_layout([one_fast], minutes=20) == "1"  # no 5-seed row (A/B skipped): never "5"
