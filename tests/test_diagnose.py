"""The diagnosis scripts that read run directories (experiments/diagnose/): counts from a written metrics.csv."""

from __future__ import annotations

import csv
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments" / "diagnose"))

import collapse_rate  # noqa: E402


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
