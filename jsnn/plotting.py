"""Figures shared by the training and robustness programs (matplotlib, no display needed)."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def mean_std_over_seeds(rows: Sequence[Mapping[str, Any]], key: str = "eval_return_mean"):
    """Group metrics rows by step: (steps, mean over seeds, std over seeds)."""
    by_step: dict[int, list[float]] = {}
    for r in rows:
        by_step.setdefault(int(r["step"]), []).append(float(r[key]))
    steps = np.array(sorted(by_step))
    vals = [np.asarray(by_step[s]) for s in steps]
    return steps, np.array([v.mean() for v in vals]), np.array([v.std() for v in vals])


def learning_curve_figure(runs: Mapping[str, Sequence[Mapping[str, Any]]], title: str = ""):
    """Evaluation return over environment steps, mean over seeds with a shaded std band, one line per run."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, rows in runs.items():
        if not rows:
            continue
        steps, mean, std = mean_std_over_seeds(rows)
        ax.plot(steps, mean, label=label)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("environment steps (per seed)")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig
