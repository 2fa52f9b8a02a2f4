"""Helpers for the notebooks in experiments/notebooks/ (quickstart, robustness): everything a notebook cell
needs that is more than a one-liner of jsnn's API.

    import jsnn.notebook_utils as nb
    tiny = nb.tiny_mode()                                    # JSNN_NOTEBOOK_TINY=1: CPU-sized everything
    cfg = nb.quickstart_config(tiny)                         # a short FS-DDPG run (Hopper; pendulum when tiny)
    bounds, source = nb.find_bounds(cfg.env)                 # shipped DDPG bounds, else a random-policy stand-in
    result = nb.train_with_live_curve(cfg, "runs/quickstart", bounds)   # train_run + a redrawn learning curve
    fig, how = nb.rollout_strip(models)                      # offscreen MuJoCo frames, or a trajectory plot

Tiny mode exists so that CI can execute the notebooks top to bottom on two CPU cores in about two minutes:
MJX programs take 10-60 s each to compile on a CPU, so tiny mode uses InvertedPendulum, tiny networks and few
steps, and the robustness notebook trains exactly the quickstart's tiny run (identical programs, so the
persistent compilation cache the tests set serves them).

Rendering never fails for want of a display: frames are rendered in a child process with MUJOCO_GL=egl, then
osmesa (MuJoCo picks its OpenGL backend when it is first imported, so a backend cannot be retried in this
process, and a broken GL driver cannot take the notebook's kernel down); where neither works the rollout is
drawn as a matplotlib plot of its joint trajectories instead.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from typing import Any, Optional, Sequence

import numpy as np

from jsnn.models import (BEST_DIR, BOUNDS_FILE, CONFIG_FILE, FINAL_EVAL_FILE, METRICS_FILE, MODELS_DIR,
                         OBSERVED_BOUNDS_FILE)

TINY_ENV_VAR = "JSNN_NOTEBOOK_TINY"
GL_BACKENDS = ("egl", "osmesa")

# The tiny run: InvertedPendulum, hidden 16, T_sim 6, a few thousand steps (CPU, compile-dominated).
# (CI's merge test in tests/test_training_runs.py trains it too, to reuse these compiled programs.)
TINY_OVERRIDES = dict(
    env="inverted_pendulum", seeds=1, total_steps=2000, eval_every=500, eval_episodes=2, final_eval_episodes=2,
    learning_starts=500, eval_group=1, episode_length=100, batch_size=32, buffer_size=10000,
    actor_hidden=[16, 16], critic_hidden=[16, 16], critic_state_hidden=16, t_sim=6, envs_per_seed=4,
    scan_unroll=1, noise="gaussian", noise_sigma=0.1, learning_rate=1e-3, gamma=0.99, tau=0.01)
# The short (non-tiny) run: the study's Hopper FS-DDPG preset, cut to a few minutes on a Colab GPU.
SHORT_OVERRIDES = dict(seeds=2, total_steps=50_000, eval_every=5000, eval_episodes=3, final_eval_episodes=5,
                       learning_starts=5000, eval_group=2)


def tiny_mode() -> bool:
    """True when the environment variable JSNN_NOTEBOOK_TINY is set to 1/true/yes (default off)."""
    return os.environ.get(TINY_ENV_VAR, "").strip().lower() in ("1", "true", "yes", "on")


# ---------------------------------------------------------------------------------------------- configs
def quickstart_config(tiny: bool, algo: str = "fsddpg", **changes):
    """The notebooks' training config: the Hopper preset shortened (SHORT_OVERRIDES), or TINY_OVERRIDES."""
    from jsnn import config as config_lib

    if tiny:
        values = {**TINY_OVERRIDES, "algo": algo, **changes}
        return config_lib.from_dict(values)
    env = changes.pop("env", "hopper")
    base = config_lib.load(algo, env)
    return base.replace(**{**SHORT_OVERRIDES, **changes})


# ---------------------------------------------------------------------------------------------- models and bounds
def shipped_model_dir(env_name: str, algo: str) -> Optional[pathlib.Path]:
    """models/<env>-<algo> of the repository when it holds a loadable-looking model, else None."""
    d = MODELS_DIR / f"{env_name}-{algo}"
    return d if (d / CONFIG_FILE).is_file() and (d / BEST_DIR).is_dir() else None


def random_policy_bounds(env_name: str, steps: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension min / max of the observations of a uniform-random policy in Gymnasium's CPU MuJoCo
    (resetting when an episode ends). A STAND-IN for the E11 bounds, which come from a trained DDPG agent's
    evaluation rollouts: random actions explore a narrower (Hopper: falling) part of the state space, so an
    FS-DDPG agent encoded with these bounds learns worse than the study's. Costs no MJX compilation."""
    from jsnn.gym_adapter import make_gym_env

    genv = make_gym_env(env_name)
    rng = np.random.default_rng(seed)
    obs, _ = genv.reset(seed=seed)
    lo, hi = obs.copy(), obs.copy()
    space = genv.action_space
    for _ in range(int(steps)):
        obs, _, term, trunc, _ = genv.step(rng.uniform(space.low, space.high).astype(space.dtype))
        lo, hi = np.minimum(lo, obs), np.maximum(hi, obs)
        if term or trunc:
            obs, _ = genv.reset(seed=int(rng.integers(2**31)))
    genv.close()
    # a dimension that never moved (degenerate range) gets a small symmetric margin
    pad = np.where(hi - lo < 1e-6, 1e-3, 0.0)
    return (lo - pad).astype(np.float32), (hi + pad).astype(np.float32)


def find_bounds(env_name: str, steps: int = 2000, seed: int = 0) -> tuple[tuple[np.ndarray, np.ndarray], str]:
    """((s_min, s_max), where from): the shipped DDPG model's bounds.npz (SPEC E11) if models/<env>-ddpg exists,
    else :func:`random_policy_bounds` (a stand-in, see there)."""
    from jsnn.run import load_bounds

    d = shipped_model_dir(env_name, "ddpg")
    if d is not None and (d / BOUNDS_FILE).is_file():
        return load_bounds(d), f"E11 bounds of the shipped DDPG model {d}"
    return random_policy_bounds(env_name, steps, seed), (
        f"stand-in bounds: observation min/max of a {steps}-step random-policy rollout (no models/{env_name}-ddpg)")


# ---------------------------------------------------------------------------------------------- live training
def _read_rows(path: pathlib.Path) -> list[dict[str, float]]:
    import csv

    if not path.is_file():
        return []
    try:
        with path.open() as f:
            return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]
    except (OSError, ValueError):  # a file being replaced: read it next time
        return []


def train_with_live_curve(config, out_dir, bounds=None, *, refresh_s: float = 2.0, **train_run_kwargs):
    """`jsnn.run.train_run(config, out_dir, bounds=...)` in a worker thread while this thread redraws the
    learning curve (mean +- std over seeds of the evaluation return, from the run's metrics.csv) in place
    in the notebook after every evaluation. Returns train_run's RunResult; re-raises its errors."""
    import matplotlib.pyplot as plt
    from IPython.display import display

    from jsnn.plotting import learning_curve_figure
    from jsnn.run import train_run

    out = pathlib.Path(out_dir)
    train_run_kwargs.setdefault("progress", False)
    box: dict[str, Any] = {}

    def work():
        try:
            box["result"] = train_run(config, out, bounds=bounds, **train_run_kwargs)
        except BaseException as err:  # noqa: BLE001 (re-raised in the caller's thread)
            box["error"] = err

    handle = display("waiting for the first evaluation (the first chunk compiles) ...", display_id=True)
    worker = threading.Thread(target=work, name="jsnn-train", daemon=True)
    t0 = time.time()
    worker.start()
    shown = 0

    def redraw(rows):
        fig = learning_curve_figure({config.algo: rows}, title=f"{config.algo} on {config.env} "
                                    f"({len(config_rows_steps(rows))} evaluations, {time.time() - t0:.0f} s)")
        handle.update(fig)
        plt.close(fig)

    while worker.is_alive():
        worker.join(refresh_s)
        rows = _read_rows(out / METRICS_FILE)
        if len(rows) > shown:
            shown = len(rows)
            redraw(rows)
    if "error" in box:
        raise box["error"]
    rows = _read_rows(out / METRICS_FILE)
    if rows:
        redraw(rows)
    return box["result"]


def config_rows_steps(rows) -> list[int]:
    return sorted({int(r["step"]) for r in rows})


# ---------------------------------------------------------------------------------------------- pictures of the neurons
def lif_response_figure(currents: Sequence[float] = (0.1, 0.2, 0.5, 1.0), steps: int = 100, params=None):
    """Membrane voltage (pre-reset v' of E1) and spikes of ONE LIF neuron driven by a constant input x for
    `steps` steps of dt (SPEC section 1 defaults), one row per input value; uses jsnn.lif_scan."""
    import jax.numpy as jnp
    import matplotlib.pyplot as plt

    from jsnn.neurons import LIFParameters, lif_scan

    params = params or LIFParameters()
    x = jnp.broadcast_to(jnp.asarray(currents, jnp.float32), (steps, len(currents)))  # [T, n]: n neurons
    spikes, volts = (np.asarray(a) for a in lif_scan(x, params, return_voltages=True, unroll=1))
    # unroll=1: a rolled loop compiles in a fraction of a second (fully unrolled 100 steps take ~20 s on a CPU)
    t_ms = np.arange(1, steps + 1) * params.dt * 1e3
    fig, axes = plt.subplots(len(currents), 1, figsize=(8, 1.6 * len(currents)), sharex=True, squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(t_ms, volts[:, k], lw=1.2, label="membrane voltage v'")
        ax.axhline(params.v_th, color="gray", ls="--", lw=0.8, label="threshold")
        st = t_ms[spikes[:, k] > 0]
        ax.vlines(st, params.v_th, params.v_th * 1.3, color="C3", lw=1.5, label="spikes")
        ax.set_ylabel(f"x = {currents[k]:g}")
        ax.set_title(f"{int(spikes[:, k].sum())} spikes", fontsize=8, loc="right")
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=3)
    axes[-1, 0].set_xlabel("time (ms)")
    fig.suptitle("one LIF neuron, constant input (jsnn.lif_scan, return_voltages=True)")
    fig.tight_layout()
    return fig


def encoder_raster_figure(s_min, s_max, dim: int = 0, points: int = 41, params=None, labels: Sequence[str] = ()):
    """Spike raster of the min-max encoder (E7-E10) over a sweep of observation dimension `dim` from s_min to
    s_max (the other dimensions at the middle of their range): its two neurons (channel j, relu(s), and channel
    d + j, relu(-s), of E8) over T_sim steps, per sweep value; plus the spike counts."""
    import jax.numpy as jnp
    import matplotlib.pyplot as plt

    from jsnn.encoders import EncoderParameters, encode_min_max

    params = params or EncoderParameters()
    s_min, s_max = np.asarray(s_min, np.float32), np.asarray(s_max, np.float32)
    d = s_min.shape[0]
    sweep = np.linspace(s_min[dim], s_max[dim], points, dtype=np.float32)
    obs = np.tile((s_min + s_max) / 2, (points, 1))
    obs[:, dim] = sweep
    spikes = np.asarray(encode_min_max(jnp.asarray(obs), jnp.asarray(s_min), jnp.asarray(s_max), params, unroll=1))
    chans = (dim, d + dim)  # [T, points, 2d]
    name = labels[dim] if len(labels) > dim else f"observation {dim}"
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), gridspec_kw={"width_ratios": [1, 1, 1.1]})
    for ax, ch, title in ((axes[0], chans[0], "channel j = relu(s): positive values"),
                          (axes[1], chans[1], "channel d + j = relu(-s): negative values")):
        t_idx, p_idx = np.nonzero(spikes[:, :, ch])
        ax.scatter(sweep[p_idx], t_idx, marker="|", s=40, color="k")
        ax.set_xlabel(name)
        ax.set_ylabel("time step")
        ax.set_ylim(-0.5, params.t_sim - 0.5)
        ax.set_title(title, fontsize=9)
    counts = spikes.sum(axis=0)
    axes[2].plot(sweep, counts[:, chans[0]], label="channel j")
    axes[2].plot(sweep, counts[:, chans[1]], label="channel d + j")
    axes[2].set_xlabel(name)
    axes[2].set_ylabel(f"spikes in T_sim = {params.t_sim}")
    axes[2].legend(fontsize=8)
    fig.suptitle("min-max current coding (jsnn.encode_min_max)")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------- rollouts and rendering
def gym_rollout(models, seed_index: int = 0, steps: int = 300, seed: int = 0) -> dict[str, np.ndarray]:
    """One deterministic episode of a trained model (jsnn.models.TrainedModels) in Gymnasium's CPU MuJoCo:
    qpos [T+1, nq], qvel, obs [T+1, d], actions [T, n_act], rewards [T]; ends at termination or `steps`."""
    import jax
    import jax.numpy as jnp

    from jsnn.gym_adapter import make_act, make_gym_env

    genv = make_gym_env(models.env_name)
    act = make_act(models)
    params = jax.tree.map(jnp.asarray, models.actor_params_of(seed_index))
    obs, _ = genv.reset(seed=seed)
    u = genv.unwrapped
    rec = {"qpos": [u.data.qpos.copy()], "qvel": [u.data.qvel.copy()], "obs": [obs], "actions": [], "rewards": []}
    for _ in range(int(steps)):
        a = np.asarray(act(params, obs[None].astype(np.float32)), np.float64)[0]
        if not np.all(np.isfinite(a)):
            break
        obs, r, term, _, _ = u.step(a)
        for k, v in (("qpos", u.data.qpos.copy()), ("qvel", u.data.qvel.copy()), ("obs", obs), ("actions", a),
                     ("rewards", r)):
            rec[k].append(v)
        if term:
            break
    genv.close()
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["xml"] = np.asarray(str(_model_xml(models.env_name)))
    return out


def _model_xml(env_name: str) -> pathlib.Path:
    from envs.robots import get_spec, gymnasium_asset_path

    return pathlib.Path(gymnasium_asset_path(get_spec(env_name).xml_file))


_RENDER_CHILD = r"""
import json, sys
import numpy as np
import mujoco
args = json.loads(sys.argv[1])
data = np.load(args["input"])
model = mujoco.MjModel.from_xml_path(args["xml"])
d = mujoco.MjData(model)
cam = mujoco.MjvCamera()
if args["track"]:
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = 1
else:
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = args["lookat"]
cam.distance, cam.elevation, cam.azimuth = args["distance"], args["elevation"], 90.0
r = mujoco.Renderer(model, args["height"], args["width"])
frames = []
for q, v in zip(data["qpos"], data["qvel"]):
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(model, d)
    r.update_scene(d, camera=cam)
    frames.append(r.render().copy())
r.close()
np.save(args["output"], np.stack(frames))
"""


def render_frames(env_name: str, qpos: np.ndarray, qvel: np.ndarray, *, width: int = 240, height: int = 240,
                  backends: Sequence[str] = GL_BACKENDS, timeout_s: float = 120.0,
                  log=None) -> tuple[Optional[np.ndarray], str]:
    """Render the states (qpos [N, nq], qvel [N, nv]) of `env_name` offscreen with mujoco.Renderer.

    Returns (frames [N, height, width, 3] uint8, backend) or (None, why) when no OpenGL context could be made
    with any of `backends` (each is tried in a child process with MUJOCO_GL and PYOPENGL_PLATFORM set)."""
    track = env_name != "inverted_pendulum"
    args = {"xml": str(_model_xml(env_name)), "width": int(width), "height": int(height), "track": track,
            "distance": 3.0 if track else 2.2, "elevation": -15.0 if track else -5.0, "lookat": [0.0, 0.0, 0.1]}
    errors = []
    with tempfile.TemporaryDirectory(prefix="jsnn-render-") as tmp:
        args["input"], args["output"] = os.path.join(tmp, "states.npz"), os.path.join(tmp, "frames.npy")
        np.savez(args["input"], qpos=np.asarray(qpos, np.float64), qvel=np.asarray(qvel, np.float64))
        for backend in backends:
            env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
            try:
                proc = subprocess.run([sys.executable, "-c", _RENDER_CHILD, json.dumps(args)], env=env,
                                      capture_output=True, text=True, timeout=timeout_s)
            except (OSError, subprocess.TimeoutExpired) as err:
                errors.append(f"{backend}: {err}")
                continue
            if proc.returncode == 0 and os.path.isfile(args["output"]):
                return np.load(args["output"]), backend
            tail = (proc.stderr or "").strip().splitlines()
            errors.append(f"{backend}: {tail[-1] if tail else f'exit code {proc.returncode}'}")
    why = "no OpenGL context (" + "; ".join(errors) + ")"
    if log is not None:
        log(why)
    return None, why


def image_strip(frames: np.ndarray, count: int = 8) -> np.ndarray:
    """`count` evenly spaced frames side by side: [H, count * W, 3]."""
    idx = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    return np.concatenate([frames[i] for i in idx], axis=1)


def trajectory_figure(rollout: dict[str, np.ndarray], title: str = ""):
    """The fallback picture of a rollout: joint positions over time (one line per qpos entry) and the reward."""
    import matplotlib.pyplot as plt

    qpos = rollout["qpos"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for j in range(qpos.shape[1]):
        axes[0].plot(qpos[:, j], lw=1, label=f"qpos[{j}]")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("joint position")
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].plot(np.cumsum(rollout["rewards"]) if len(rollout["rewards"]) else [0.0])
    axes[1].set_xlabel("step")
    axes[1].set_ylabel("return so far")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def rollout_strip(models, seed_index: int = 0, steps: int = 300, frames: int = 8, seed: int = 0,
                  width: int = 200, height: int = 200):
    """Roll out a trained model in Gymnasium and picture it: an image strip of `frames` offscreen-rendered
    frames, or (no OpenGL) :func:`trajectory_figure`. Returns (figure, how it was drawn, rollout dict)."""
    import matplotlib.pyplot as plt

    ro = gym_rollout(models, seed_index, steps, seed)
    T = len(ro["rewards"])
    title = (f"{models.algo} on {models.env_name}, best model of seed {models.seed_ids[seed_index]}: "
             f"{T} steps, return {float(np.sum(ro['rewards'])):.1f}")
    idx = np.linspace(0, len(ro["qpos"]) - 1, min(frames, len(ro["qpos"]))).round().astype(int)
    imgs, how = render_frames(models.env_name, ro["qpos"][idx], ro["qvel"][idx], width=width, height=height)
    if imgs is None:
        return trajectory_figure(ro, title + f"\n(trajectory plot: {how})"), how, ro
    fig, ax = plt.subplots(figsize=(min(2.0 * len(idx), 16), 2.4))
    ax.imshow(image_strip(imgs, len(idx)))
    ax.set_xticks([(k + 0.5) * width for k in range(len(idx))], [f"t={i}" for i in idx], fontsize=8)
    ax.set_yticks([])
    ax.set_title(title + f" (MuJoCo offscreen, MUJOCO_GL={how})", fontsize=9)
    fig.tight_layout()
    return fig, f"rendered with MUJOCO_GL={how}", ro


# ---------------------------------------------------------------------------------------------- robustness
def notebook_models(env_name: str, tiny: bool, run_dir="runs/robustness-notebook", log=print) -> list:
    """The models the robustness notebook compares: the shipped models/<env>-ddpg and -fsddpg where present;
    else a finished run in `run_dir`, or the quickstart notebook's finished run (runs/quickstart-<algo>-<env> of
    the working directory); else train one there (the quickstart's config, `tiny` or short)."""
    from jsnn.models import load_models

    shipped = [d for d in (shipped_model_dir(env_name, a) for a in ("ddpg", "fsddpg")) if d is not None]
    if shipped:
        log(f"shipped models: {[str(d) for d in shipped]}")
        return [load_models(d) for d in shipped]
    run_dir = pathlib.Path(run_dir)
    cfg = quickstart_config(tiny) if tiny else quickstart_config(False, env=env_name)
    quick = pathlib.Path("runs") / f"quickstart-{cfg.algo}-{cfg.env}"  # the quickstart notebook's run
    if not (run_dir / FINAL_EVAL_FILE).is_file() and (quick / FINAL_EVAL_FILE).is_file():
        run_dir = quick
    if not (run_dir / FINAL_EVAL_FILE).is_file():
        from jsnn.run import train_run

        bounds, source = find_bounds(cfg.env)
        log(f"no shipped models for {env_name}: training {cfg.algo} on {cfg.env} for {cfg.total_steps} steps in "
            f"{run_dir} ({source})")
        train_run(cfg, run_dir, bounds=bounds, progress=False, force=True)
    log(f"models of the run {run_dir}")
    return [load_models(run_dir)]


def notebook_magnitudes(models: Sequence, out_dir, episodes: int = 15, log=print) -> np.ndarray:
    """E19 magnitudes M for the robustness grids: from the DDPG models' unperturbed rollouts when a DDPG model
    is loaded (jsnn.robustness.load_or_compute_magnitudes, cached in `out_dir`); else from the run's
    observed_bounds.npz (mean |S_i| of its final evaluation, same rounding: a stand-in without DDPG); else
    from unperturbed rollouts of the first model."""
    from envs.noise import round_down_first_digit
    from jsnn import robustness as rb

    m0 = models[0]
    env = m0.make_env()
    ddpg = [m for m in models if m.algo == "ddpg"]
    T = m0.config.episode_length
    if ddpg:
        return rb.load_or_compute_magnitudes(out_dir, m0.env_name, env, rb.EvalAgent.from_models(ddpg[0]),
                                             episodes=episodes, episode_length=T, source=str(ddpg[0].path),
                                             log=log)
    observed = m0.path / OBSERVED_BOUNDS_FILE
    if observed.is_file():
        with np.load(observed) as f:
            if "mean_abs" in f:
                log(f"magnitudes M from {observed} (no DDPG model loaded: a stand-in for E19)")
                return round_down_first_digit(np.asarray(f["mean_abs"], np.float64))
    log("magnitudes M from unperturbed rollouts of the first model (no DDPG model loaded)")
    return rb.compute_magnitudes(env, m0.agent, m0.actor_params, episodes=episodes, episode_length=T)["magnitudes"]


def show_figures(paths: Sequence, width: int = 900) -> None:
    """Display saved figures (PNG paths) in the notebook."""
    from IPython.display import Image, display

    for p in paths:
        display(Image(filename=str(p), width=width))


def summary_table(result, columns: Sequence[str] = ("agent", "c", "p", "return_mean", "return_std",
                                                      "relative_mean")) -> str:
    """A plain-text table of an ExperimentResult's summary CSV (mean over seeds per agent and condition)."""
    from jsnn import robustness as rb

    rows = rb.read_csv(result.summary_csv)
    widths = [max(len(c), 10) for c in columns]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    for r in rows:
        cells = []
        for c, w in zip(columns, widths):
            v = r.get(c, "")
            try:
                v = f"{float(v):.4g}"
            except ValueError:
                pass
            cells.append(str(v).rjust(w))
        lines.append("  ".join(cells))
    return "\n".join(lines)


def show(fig) -> None:
    """Display a matplotlib figure in the notebook and close it (explicit, so it works under any backend:
    importing jsnn.plotting selects Agg, which ends the inline backend's automatic display)."""
    import matplotlib.pyplot as plt
    from IPython.display import display

    display(fig)
    plt.close(fig)


def quiet_warnings() -> None:
    """Silence the deprecation chatter of Gymnasium's v4 robots in notebook output."""
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", message=".*v4.*")
