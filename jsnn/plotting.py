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


# ---------------------------------------------------------------------------------------------- robustness
def robustness_curves_figure(curves: Mapping[str, Mapping[str, Any]], xlabel: str = "c", title: str = "",
                             reference_line: bool = True, log_x: bool = True):
    """Return over c, absolute (left) and relative to the unperturbed return (right), one line per agent with
    a shaded band of +- std over seeds.

    ``curves[agent]`` holds arrays ``c``, ``mean``, ``std``, ``relative``, ``relative_std`` and
    ``reference`` = (mean, std) of the unperturbed condition, drawn as a dashed line (absolute panel) where
    ``reference_line`` (noise grids, whose c = 0 has no place on a log axis)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, (label, cv) in enumerate(curves.items()):
        color = f"C{i}"
        c = np.asarray(cv["c"], float)
        for ax, m, s in ((axes[0], cv["mean"], cv["std"]), (axes[1], cv["relative"], cv["relative_std"])):
            m, s = np.asarray(m, float), np.asarray(s, float)
            ax.plot(c, m, marker="o", ms=3, color=color, label=label)
            ax.fill_between(c, m - s, m + s, color=color, alpha=0.2)
        if reference_line and cv.get("reference") is not None:
            axes[0].axhline(cv["reference"][0], color=color, ls="--", lw=1, label=f"{label} unperturbed")
    axes[1].axhline(1.0, color="gray", ls=":", lw=1)
    for ax, ylabel in ((axes[0], "return"), (axes[1], "return / unperturbed return")):
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def robustness_overview_figure(panels: Sequence[tuple[str, str, Mapping[str, Mapping[str, Any]]]], ncols: int = 4):
    """Small multiples, one panel per experiment: return relative to the unperturbed return over c, one line per
    agent with a shaded band of +- std over seeds (the right panel of `robustness_curves_figure`, for many grids
    at a glance). ``panels`` holds (title, x label, curves) with ``curves`` as in `robustness_curves_figure`."""
    if not panels:
        raise ValueError("robustness_overview_figure: no panels")
    ncols = max(1, min(ncols, len(panels)))
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.9 * nrows), squeeze=False, layout="constrained")
    agents = list(dict.fromkeys(a for _, _, curves in panels for a in curves))
    for ax, (title, xlabel, curves) in zip(axes.flat, panels):
        for label, cv in curves.items():
            color = f"C{agents.index(label)}"
            c, m, s = (np.asarray(cv[k], float) for k in ("c", "relative", "relative_std"))
            ax.plot(c, m, marker="o", ms=2, lw=1.2, color=color, label=label)
            ax.fill_between(c, m - s, m + s, color=color, alpha=0.2)
        ax.axhline(1.0, color="gray", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for row in axes:
        row[0].set_ylabel("relative return", fontsize=8)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncols=len(labels), fontsize=9)
    return fig


def robustness_heatmaps_figure(grids: Mapping[str, Mapping[str, np.ndarray]], c_values: Sequence[float],
                               p_values: Sequence[float], title: str = ""):
    """p x c heatmaps, absolute return (top row) and relative to the unperturbed return (bottom row), one
    column per agent, side by side with one colour scale per row. ``grids[agent]`` holds ``mean`` and
    ``relative`` arrays [len(p_values), len(c_values)] (mean over seeds)."""
    agents = list(grids)
    fig, axes = plt.subplots(2, len(agents), figsize=(4.2 * len(agents) + 1, 7.5), squeeze=False,
                             layout="constrained")
    for row, key, label in ((0, "mean", "return"), (1, "relative", "relative return")):
        vals = np.concatenate([np.ravel(grids[a][key]) for a in agents])
        vals = vals[np.isfinite(vals)]
        vmin, vmax = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
        for col, a in enumerate(agents):
            ax = axes[row, col]
            data = np.asarray(grids[a][key], float)
            im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax)
            for i in range(data.shape[0]):
                for j in range(data.shape[1]):
                    if np.isfinite(data[i, j]):
                        ax.text(j, i, f"{data[i, j]:.2f}" if row else f"{data[i, j]:.0f}", ha="center",
                                va="center", fontsize=7, color="w" if data[i, j] < (vmin + vmax) / 2 else "k")
            ax.set_xticks(range(len(c_values)), [f"{c:g}" for c in c_values])
            ax.set_yticks(range(len(p_values)), [f"{p:g}" for p in p_values])
            ax.set_xlabel("c")
            ax.set_ylabel("p")
            ax.set_title(f"{a}: {label}")
        fig.colorbar(im, ax=list(axes[row]), shrink=0.9)
    fig.suptitle(title)
    return fig
