"""Encoder quality (SPEC E12): grid search of the min-max encoder's parameters by entropy profile.

N equidistant inputs from S_min to S_max are encoded (one row of a binary N x T_sim matrix each); for
k = 1 .. min(N, T_sim) the matrix is average-pooled with a k x k window (stride 1, valid) and the Shannon
entropy (bits) of the distinct pooled values is taken. The profile's sum over k scores a parameter set; the
grid runs over (a, b, tau_mem_inv, tau_syn_inv, v_leak, v_th), with v_reset = v_leak as in SPEC's table.

Choices made here (documented, not in SPEC):
  * one observation dimension with S_min = 0, S_max = 1: its positive channel then sweeps the whole coding
    range [a, b] (E9), so the N x T matrix is that channel's spike trains. (A mixed-sign dimension would
    split its range over two channels, each covering only part of the inputs.)
  * tau_syn_inv is a grid axis as SPEC asks, but the encoder is driven by direct current (E10), so it has no
    effect; the script checks that and says so.
  * The Poisson comparison encoder spikes with probability equal to the normalised input (E7-E9 in [0, 1]);
    its score is the mean over several keys.

Usage:
  python experiments/encoder_entropy.py [--quick] [--n 100] [--out results/encoder_entropy.png]

The grid is evaluated with jit(vmap(...)) over the traced float fields of EncoderParameters, in chunks.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jsnn import EncoderParameters, encode_min_max, encode_poisson, entropy_profile

FIELDS = ("a", "b", "tau_mem_inv", "tau_syn_inv", "v_leak", "v_th")
SPEC = EncoderParameters()

FULL_GRID = {
    "a": (0.0, 0.25, 0.5, 1.0, 2.0),
    "b": (5.0, 8.0, 10.0, 13.1, 16.0, 20.0, 30.0),
    "tau_mem_inv": (50.0, 100.0, 150.0, 200.0),
    "tau_syn_inv": (50.0, 200.0),
    "v_leak": (0.0, 0.15, 0.3, 0.5),
    "v_th": (0.5, 0.75, 1.0, 1.5),
}
QUICK_GRID = {
    "a": (0.0, 0.5),
    "b": (8.0, 13.1, 20.0),
    "tau_mem_inv": (100.0, 200.0),
    "tau_syn_inv": (50.0,),
    "v_leak": (0.0, 0.3),
    "v_th": (0.75, 1.0),
}


def entropy_profile_jax(m: jax.Array) -> jax.Array:
    """E12 for a binary N x T matrix, in JAX (vmappable); same algorithm as jsnn.entropy_profile."""
    n, t = m.shape
    m = (m > 0.5).astype(jnp.int32)
    integral = jnp.zeros((n + 1, t + 1), jnp.int32).at[1:, 1:].set(jnp.cumsum(jnp.cumsum(m, 0), 1))
    out = []
    for k in range(1, min(n, t) + 1):
        sums = integral[k:, k:] - integral[:-k, k:] - integral[k:, :-k] + integral[:-k, :-k]
        counts = jnp.bincount(sums.ravel(), length=k * k + 1)
        prob = counts / sums.size
        out.append(-jnp.sum(jnp.where(counts > 0, prob * jnp.log2(jnp.where(counts > 0, prob, 1.0)), 0.0)))
    return jnp.stack(out)


def spike_matrix(params: EncoderParameters, n: int) -> jax.Array:
    """N equidistant inputs in [S_min, S_max] = [0, 1] -> the positive channel's spikes, N x T."""
    obs = jnp.linspace(0.0, 1.0, n)[:, None]
    spikes = encode_min_max(obs, jnp.zeros(1), jnp.ones(1), params, unroll=1)  # [T, N, 2]
    return spikes[:, :, 0].T


def grid_params(grid: dict) -> tuple[np.ndarray, EncoderParameters]:
    """Cartesian grid -> (rows [G, 6] in FIELDS order, a batched EncoderParameters with v_reset = v_leak)."""
    rows = np.array(list(itertools.product(*(grid[f] for f in FIELDS))), np.float32)
    cols = {f: jnp.asarray(rows[:, j]) for j, f in enumerate(FIELDS)}
    batched = jax.vmap(lambda c: EncoderParameters(**c, v_reset=c["v_leak"]))(cols)
    return rows, batched


def score_grid(batched: EncoderParameters, n: int, chunk: int = 512) -> np.ndarray:
    """Entropy profiles [G, min(N, T)] of every parameter set."""
    fn = jax.jit(jax.vmap(lambda p: entropy_profile_jax(spike_matrix(p, n))))
    g = jax.tree_util.tree_leaves(batched)[0].shape[0]
    out = []
    for start in range(0, g, chunk):
        idx = np.arange(start, start + chunk) % g  # pad the last chunk: one compilation
        part = jax.tree_util.tree_map(lambda x: x[idx], batched)
        out.append(np.asarray(fn(part))[: min(chunk, g - start)])
    return np.concatenate(out)


def poisson_profiles(n: int, t_sim: int, keys: int = 5) -> np.ndarray:
    obs = jnp.linspace(0.0, 1.0, n)[:, None]
    profs = []
    for k in range(keys):
        z = encode_poisson(jax.random.PRNGKey(k), obs, jnp.zeros(1), jnp.ones(1), t_sim)[:, :, 0].T
        profs.append(entropy_profile(np.asarray(z)))
    return np.stack(profs)


def params_of(row: np.ndarray) -> EncoderParameters:
    kw = {f: float(v) for f, v in zip(FIELDS, row)}
    return EncoderParameters(**kw, v_reset=kw["v_leak"])


def describe(row) -> str:
    return ", ".join(f"{f}={float(v):g}" for f, v in zip(FIELDS, row))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small grid (checks the pipeline in seconds)")
    ap.add_argument("--n", type=int, default=100, help="number N of equidistant inputs (rows)")
    ap.add_argument("--out", default="results/encoder_entropy.png", help="figure path (PNG)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n must be >= 1 (inputs per profile), got {args.n}")

    grid = dict(QUICK_GRID if args.quick else FULL_GRID)
    spec_row = np.array([getattr(SPEC, f) for f in FIELDS], np.float32)
    for f, v in zip(FIELDS, spec_row):  # the SPEC defaults are always part of the grid
        if not np.any(np.isclose(grid[f], v)):
            grid[f] = tuple(sorted(grid[f] + (float(v),)))
    rows, batched = grid_params(grid)
    t0 = time.perf_counter()
    profiles = score_grid(batched, args.n)
    elapsed = time.perf_counter() - t0
    scores = profiles.sum(axis=1)
    t_sim = SPEC.t_sim
    kmax = min(args.n, t_sim)
    assert profiles.shape == (len(rows), kmax)

    spec_idx = int(np.flatnonzero(np.all(np.isclose(rows, spec_row), axis=1))[0])
    best_idx = int(np.argmax(scores))
    order = np.argsort(-scores, kind="stable")
    rank = int(np.flatnonzero(order == spec_idx)[0]) + 1

    # the vmapped JAX profile equals the library's NumPy entropy_profile (E12)
    for i in (spec_idx, best_idx):
        ref = entropy_profile(np.asarray(spike_matrix(params_of(rows[i]), args.n)))
        np.testing.assert_allclose(profiles[i], ref, rtol=1e-5, atol=1e-5)

    # tau_syn_inv has no effect on a direct-current encoder (E10)
    j = FIELDS.index("tau_syn_inv")
    others = [f for f in range(len(FIELDS)) if f != j]
    keys = {tuple(r[others]) for r in rows}
    syn_effect = 0.0
    for key in keys:
        sel = np.all(rows[:, others] == np.array(key), axis=1)
        syn_effect = max(syn_effect, float(np.ptp(scores[sel])))

    poisson = poisson_profiles(args.n, t_sim)
    poisson_mean = poisson.mean(axis=0)

    print(f"# Encoder entropy grid search (E12): N = {args.n} inputs in [0, 1], T_sim = {t_sim}, "
          f"k = 1..{kmax}; {len(rows)} parameter sets in {elapsed:.1f} s on {jax.default_backend()}")
    print("grid: " + "; ".join(f"{f} {list(grid[f])}" for f in FIELDS))
    print(f"tau_syn_inv: largest change of score across its values = {syn_effect:.3g} (unused by direct current)")
    print("\n| rank | score (sum over k) | parameters |\n|---|---|---|")
    for r, i in enumerate(order[:8], 1):
        print(f"| {r} | {scores[i]:.3f} | {describe(rows[i])} |")
    print(f"\nbest:          score {scores[best_idx]:.3f}  ({describe(rows[best_idx])})")
    print(f"SPEC defaults: score {scores[spec_idx]:.3f}  rank {rank}/{len(rows)}  ({describe(spec_row)})")
    print(f"Poisson:       score {poisson_mean.sum():.3f}  (mean over {len(poisson)} keys, "
          f"std {poisson.sum(axis=1).std():.3f})")

    # figure: entropy over k for SPEC defaults, the best, the median and a poor set, and Poisson; rasters
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = np.arange(1, kmax + 1)
    median_idx = int(order[len(order) // 2])
    poor_idx = int(order[int(0.9 * (len(order) - 1))])
    fig = plt.figure(figsize=(13, 8))
    ax = fig.add_subplot(2, 1, 1)
    curves = [
        (f"best ({describe(rows[best_idx])}), sum {scores[best_idx]:.1f}", profiles[best_idx], "C0", "-"),
        (f"SPEC defaults, sum {scores[spec_idx]:.1f}", profiles[spec_idx], "C3", "-"),
        (f"median of grid ({describe(rows[median_idx])}), sum {scores[median_idx]:.1f}", profiles[median_idx], "C2", "--"),
        (f"90th percentile down ({describe(rows[poor_idx])}), sum {scores[poor_idx]:.1f}", profiles[poor_idx], "C7", ":"),
        (f"Poisson, sum {poisson_mean.sum():.1f}", poisson_mean, "k", "-"),
    ]
    for label, prof, color, ls in curves:
        ax.plot(ks, prof, ls, color=color, label=label, lw=2 if color in ("C0", "C3", "k") else 1.3)
    ax.fill_between(ks, poisson.min(0), poisson.max(0), color="k", alpha=0.15, lw=0)
    ax.set_xlabel("pooling window k")
    ax.set_ylabel("entropy (bits)")
    ax.set_title(f"Entropy profiles (E12), N = {args.n} equidistant inputs, T_sim = {t_sim}, {len(rows)} parameter sets")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    rasters = [
        ("SPEC defaults", np.asarray(spike_matrix(params_of(rows[spec_idx]), args.n))),
        ("best", np.asarray(spike_matrix(params_of(rows[best_idx]), args.n))),
        ("Poisson (key 0)", np.asarray(encode_poisson(jax.random.PRNGKey(0), jnp.linspace(0.0, 1.0, args.n)[:, None],
                                                      jnp.zeros(1), jnp.ones(1), t_sim)[:, :, 0].T)),
    ]
    for c, (title, m) in enumerate(rasters):
        ax = fig.add_subplot(2, 3, 4 + c)
        ax.imshow(m, aspect="auto", cmap="Greys", interpolation="nearest", origin="lower",
                  extent=(0.5, t_sim + 0.5, 0.0, 1.0))
        ax.set_title(f"{title}: spikes", fontsize=9)
        ax.set_xlabel("time step")
        ax.set_ylabel("input S (S_min=0 .. S_max=1)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")
    return dict(rows=rows, scores=scores, profiles=profiles, best=rows[best_idx], spec_score=scores[spec_idx])


if __name__ == "__main__":
    main()
