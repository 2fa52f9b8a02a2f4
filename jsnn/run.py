"""The host loop around the jitted learner: chunks, batched evaluation, logging, checkpoints, resume.

`train_run(config, out_dir)` is what `experiments/train.py` calls. The host only acts between chunks: one
chunk is `eval_every` environment steps of every seed (one compiled program); after it the actor parameters
are snapshotted, and every `eval_group` snapshots are evaluated together in one batched rollout (evaluating
a snapshot later gives exactly the numbers evaluating it at once would: it is a copy of the parameters and
uses a key derived from its step). Then the best models are updated, a checkpoint is written, and metrics,
TensorBoard events and the learning curve are refreshed.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import functools
import json
import math
import os
import pathlib
import shutil
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jsnn import config as config_lib
from jsnn import provenance, sharding
from jsnn.agents import check_bounds, make_agent
from jsnn.checkpoint import CheckpointDir, atomic_directory, atomic_write_text, save_pytree
from jsnn.config import TrainConfig
from jsnn.evaluate import make_evaluator, summarise_bounds
from jsnn.models import (BEST_DIR, BOUNDS_FILE, CONFIG_FILE, FINAL_EVAL_FILE, MERGE_FILE, METRICS_FILE,
                         OBSERVED_BOUNDS_FILE, read_bounds_file)
from jsnn.train import make_train, with_matmul_precision

# config fields that change how a run executes, not what it computes (evaluation batching; the neuron kernel, same
# numbers to float rounding): seeds trained on different machines (GPU, CPU) that differ only in these still merge
EXECUTION_FIELDS = ("eval_group", "neuron_kernel", "kernel_sums_parts", "xla_options")
REPLAY_ROWS = "replay_rows"  # host.json: the replay rows a checkpoint holds (the filled ones; _save_checkpoint)
PROGRESS_FILE = "progress.json"  # steps, wall-clock and device so far: rewritten after every evaluation group
LOCK_FILE = ".train.lock"  # held (flock) by the one process training in a run directory; holds its pid
# everything a training run writes besides config.json and its lock (removed when --force restarts a directory)
RUN_OUTPUTS = ("checkpoints", BEST_DIR, "tensorboard", METRICS_FILE, FINAL_EVAL_FILE, BOUNDS_FILE,
               OBSERVED_BOUNDS_FILE, PROGRESS_FILE, "learning_curve.png", MERGE_FILE)


class TrainingDiverged(RuntimeError):
    """NaN or inf in losses or parameters."""


class RunDirError(RuntimeError):
    """The output directory holds a different run, or a resume has nothing to resume."""


# ---------------------------------------------------------------------------------------------- bounds
def load_bounds(path: str | pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """E11 bounds (s_min, s_max) from a bounds.npz file or a run directory that holds one."""
    path = pathlib.Path(path)
    file = path / BOUNDS_FILE if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(
            f"no observation bounds at {file}. FS-DDPG's encoder needs the bounds of E11 from a trained DDPG run:"
            f" run `python experiments/train.py --env <env> --algo ddpg --out runs/ddpg-<env>` first and pass"
            f" --bounds runs/ddpg-<env>")
    arrays = read_bounds_file(file)
    try:
        check_bounds(arrays["s_min"], arrays["s_max"])
    except ValueError as e:
        raise ValueError(f"{file}: {e}") from None
    return arrays["s_min"], arrays["s_max"]


def save_bounds(path: pathlib.Path, **arrays) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
    tmp.replace(path)


# ---------------------------------------------------------------------------------------------- setup
def make_env(config: TrainConfig, num_envs: int | None = None):
    import envs

    env = envs.make(config.env, **config.env_options())
    batched = envs.BatchedEnv(env, num_envs=num_envs or config.envs_per_seed, episode_length=config.episode_length)
    return env, batched


def prepare_run_dir(out: pathlib.Path, config: TrainConfig, resume: bool, force: bool) -> "RunLock":
    """Refuse to mix runs: an existing directory with another config needs --force; --resume needs a run. Returns
    the directory's RunLock, taken before anything is written there (so a second process cannot --force its config
    over a running one's)."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out} is a file, not a run directory")
    cfg_file = out / CONFIG_FILE
    if cfg_file.is_file():
        existing = json.loads(cfg_file.read_text())
        if existing != config.to_dict() and not force:
            changed = _changed_fields(existing, config.to_dict())
            raise RunDirError(f"{out} holds a different run (fields differ: {changed}); choose another --out or"
                              f" pass --force to overwrite it")
        if not resume and not force and (out / "checkpoints" / "LATEST").exists():
            raise RunDirError(f"{out} already holds this run; pass --resume to continue it or --force to restart")
    elif resume:
        raise RunDirError(f"nothing to resume in {out}: no config.json")
    out.mkdir(parents=True, exist_ok=True)
    lock = RunLock(out)
    try:
        if force and not resume and cfg_file.is_file():
            _clear_run_outputs(out)
        config_lib.save(config, cfg_file)
    except BaseException:
        lock.release()
        raise
    return lock


def _clear_run_outputs(out: pathlib.Path) -> None:
    """Remove what a training run writes (RUN_OUTPUTS), so a run restarted with --force cannot resume from, be
    finalized with, or be loaded together with the run it replaced."""
    for name in RUN_OUTPUTS:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


class RunLock:
    """One training process per run directory: an exclusive `flock` on `out/.train.lock` (the kernel releases it
    when the process ends, however it ends). `check()`, before a chunk's results are written, stops a run whose
    directory was removed or replaced while it trained (another run may be writing there now)."""

    def __init__(self, out: pathlib.Path):
        self.path = out / LOCK_FILE
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(self._fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(self._fd)
            raise RunDirError(f"{out} is in use by another training process (pid {holder}); wait for it to pause or"
                              " finish (SIGTERM pauses it after its current chunk), or choose another --out") from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, str(os.getpid()).encode())
        st = os.fstat(self._fd)
        self._id = (st.st_dev, st.st_ino)

    def check(self) -> None:
        try:
            st = os.stat(self.path)
            same = (st.st_dev, st.st_ino) == self._id
        except FileNotFoundError:
            same = False
        if not same:
            raise RunDirError(f"{self.path.parent} was removed or replaced while this run trained: stopping without"
                              " writing into it (what it trained since its last checkpoint there is lost)")

    def release(self) -> None:
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _changed_fields(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The sorted keys whose values differ between two config dicts (a key missing on one side differs)."""
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def _finite_per_seed(tree) -> np.ndarray:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
    ok = np.ones(leaves[0].shape[0], bool)
    for leaf in leaves:
        if np.issubdtype(leaf.dtype, np.floating):
            ok &= np.isfinite(leaf.reshape(leaf.shape[0], -1)).all(axis=1)
    return ok


def _stack(trees):
    return jax.tree.map(lambda *xs: np.stack(xs), *trees)


# ---------------------------------------------------------------------------------------------- the run
@dataclasses.dataclass
class RunResult:
    out_dir: pathlib.Path
    finished: bool
    steps: int
    final_eval: dict[str, Any] | None


def check_minutes(name: str, value: float | None) -> None:
    """A time limit in minutes (`max_minutes`, `checkpoint_minutes`): None or a finite number >= 0."""
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value}")


def time_is_up(elapsed_s: float, max_minutes: float | None, next_chunk_s: float | None) -> bool:
    """Whether a run with `max_minutes` should stop after `elapsed_s` seconds: once they have passed, or where the
    next chunk, expected to take `next_chunk_s` (the fastest chunk of its layout in this process after the first,
    which includes the compile; None before a second has run), would end past them. A stop then leaves its
    checkpoint inside the limit that a job's timeout sets, rather than one chunk past it."""
    if max_minutes is None:
        return False
    return elapsed_s + (next_chunk_s or 0.0) >= 60.0 * max_minutes


def _bounds_key(bounds) -> tuple | None:
    """Encoder bounds (s_min, s_max) as the hashable key of the memoised programs (None: DDPG, no encoder)."""
    return None if bounds is None else tuple(tuple(np.asarray(b, np.float32).tolist()) for b in bounds)


def _env_and_agent(config: TrainConfig, bounds_key: tuple | None):
    """`config`'s (env, batched env, agent) with encoder bounds from `bounds_key`: what the memoised programs
    are built from."""
    bounds = None if bounds_key is None else tuple(np.asarray(b, np.float32) for b in bounds_key)
    env, batched = make_env(config)
    return env, batched, make_agent(config, env.action_size, bounds)


@functools.lru_cache(maxsize=4)
def _programs(config: TrainConfig, bounds_key: tuple | None, mesh) -> dict[TrainConfig, Any]:
    """The learner of each layout (TrainConfig.layout_at: the main config, and the early one if any) of `config`
    with encoder `bounds_key` (`_bounds_key`).

    Memoised: a second train_run of the same config in one process (a resume, a notebook cell run again) reuses
    the jitted programs instead of tracing MJX again (seconds per program). They are pure functions of these
    arguments, so sharing them changes no number."""
    _, batched, agent = _env_and_agent(config, bounds_key)
    trainers = {config: make_train(config, batched, agent, mesh)}
    if (early := config.early_config()) is not None:
        trainers[early] = make_train(early, make_env(early)[1], agent, mesh)
    for trainer in trainers.values():  # fail before compiling, not when the main layout starts
        trainer.check_cpu_batch(sharding.padded_size(config.seeds, mesh) // sharding.mesh_size(mesh))
    return trainers


@functools.lru_cache(maxsize=4)
def _evaluator(config: TrainConfig, bounds_key: tuple | None, mesh):
    """The batched evaluator (jsnn.evaluate.make_evaluator) of `config`'s environment and agent with encoder
    `bounds_key`, under the run's matmul precision; memoised like `_programs`, so train_run, finalize_run and
    `models_evaluator` of one config in one process share one jitted program (each new one traces MJX again)."""
    env, _, agent = _env_and_agent(config, bounds_key)
    return sharding.data_parallel(
        with_matmul_precision(make_evaluator(env, agent, config.episode_length), config.matmul_precision), mesh)


def models_evaluator(models):
    """The one-device evaluator of trained `models` (jsnn.models.TrainedModels): their environment, agent and the
    run's matmul precision; the very program a train_run of the same config used in this process."""
    b = models.bounds if models.config.algo == "fsddpg" else None
    return _evaluator(models.config, None if b is None else _bounds_key((b["s_min"], b["s_max"])), None)


def train_run(config: TrainConfig, out_dir: str | pathlib.Path, *, bounds: tuple[Any, Any] | None = None,
              resume: bool = False, force: bool = False, max_minutes: float | None = None,
              checkpoint_minutes: float | None = 5.0, progress: bool = True, tensorboard: bool = True,
              shard: bool = True, stop_requested: Callable[[], bool] | None = None) -> RunResult:
    """Train `config.seeds` seeds of `config.algo` on `config.env`, writing everything into `out_dir`.

    Stops cleanly once `max_minutes` have passed, or before a chunk that would end past them (`time_is_up`; checked
    after every chunk and after an evaluation), with a checkpoint; inside an evaluation group the checkpoint keeps
    the group's snapshots for their evaluation after the resume, and only then are they evaluated for the metrics
    and best models a lost machine leaves (`_salvage_evaluation`; session 46: evaluated before the checkpoint, with
    an evaluator compiled for that size, they ran a GPU job past its limit). `resume=True` continues from the
    last checkpoint and gives the same numbers as an uninterrupted run on the same kind of machine (elsewhere it says
    so: `jsnn.provenance`; the run's `numerics` list every stretch of steps trained under other settings).

    Metrics, curves and each seed's best model are written after every evaluation group; the full training state
    (with the replay buffer, the expensive part) is checkpointed after the first group, then once
    `checkpoint_minutes` have passed since the last checkpoint, at a `max_minutes` stop and at the end (None or
    0: after every group). Where a group takes longer than `checkpoint_minutes` (the CPU's one-environment layout:
    100k steps in ~30 min), the checkpoint is also written between its chunks, with the snapshots still waiting
    for their evaluation. A killed run thus repeats at most `checkpoint_minutes` of work (plus one chunk), with the
    same numbers: its groups are evaluated as the uninterrupted run's are. `stop_requested` (polled after every
    chunk; train.py sets it on SIGINT/SIGTERM) pauses the run there with such a checkpoint, nothing lost.

    With several devices the seeds (and the evaluator's snapshots) are sharded over all of them
    (jsnn.sharding; padded with copies of the last seed where they do not divide, dropped wherever the host
    reads the state: checkpoints, snapshots, metrics); `shard=False` or JSNN_SHARDING=0 keeps everything on one
    device. Same numbers either way.

    One process at a time trains in `out_dir` (`RunLock`: another gets a RunDirError naming the holder's pid).
    """
    with contextlib.ExitStack() as held:  # the run directory's lock, released however the run ends
        return _train_run(config, pathlib.Path(out_dir), held, bounds=bounds, resume=resume, force=force,
                          max_minutes=max_minutes, checkpoint_minutes=checkpoint_minutes, progress=progress,
                          tensorboard=tensorboard, shard=shard, stop_requested=stop_requested)


def _train_run(config: TrainConfig, out: pathlib.Path, held: contextlib.ExitStack, *, bounds, resume, force,
               max_minutes, checkpoint_minutes, progress, tensorboard, shard, stop_requested) -> RunResult:
    """train_run's body; the directory's RunLock (from prepare_run_dir) goes on `held`."""
    check_minutes("max_minutes", max_minutes)
    check_minutes("checkpoint_minutes", checkpoint_minutes)
    if config.algo == "fsddpg" and resume and bounds is not None and (out / BOUNDS_FILE).is_file():
        trained = load_bounds(out)
        if not all(np.array_equal(np.asarray(a, np.float32), b) for a, b in zip(bounds, trained)):
            raise RunDirError(f"{out} was trained with other encoder bounds (its {BOUNDS_FILE}); resume it without"
                              f" --bounds, or train the new bounds in another --out")
    if config.algo == "fsddpg" and bounds is None:
        if (out / BOUNDS_FILE).is_file() and resume:
            bounds = load_bounds(out)
        else:
            raise ValueError("FS-DDPG needs observation bounds (E11): pass --bounds with a DDPG run directory or a"
                             " bounds.npz (train one with `python experiments/train.py --algo ddpg --env "
                             f"{config.env}`)")
    mesh = sharding.data_mesh(shard)
    seeds_padded = sharding.padded_size(config.seeds, mesh)
    if mesh is not None:
        print(f"sharding {config.seeds} seeds over {sharding.describe(mesh)}"
              + (f" (padded to {seeds_padded} with copies of the last seed, dropped on the host)"
                 if seeds_padded != config.seeds else ""))
    bounds_key = _bounds_key(bounds)
    trainers = _programs(config, bounds_key, mesh)  # builds (no compile); may refuse the CPU batch
    evaluate = _evaluator(config, bounds_key, mesh)
    lock = held.enter_context(prepare_run_dir(out, config, resume, force))
    if config.algo == "fsddpg":
        save_bounds(out / BOUNDS_FILE, s_min=bounds[0], s_max=bounds[1])
    trainer_at = lambda steps: trainers[config.layout_at(steps)]
    host_view = lambda tree: sharding.unpad_leading(tree, config.seeds)  # the real seeds (a no-op unpadded)
    ckpt = CheckpointDir(out)
    root_key = jax.random.PRNGKey(config.seed)
    seed_keys = jax.random.split(jax.random.fold_in(root_key, 0), config.seeds)
    eval_root = _eval_root(config)

    latest = ckpt.latest_host() if resume else None
    if resume and latest is None:
        raise RunDirError(f"nothing to resume in {out}: no checkpoint yet")
    # the state is built in the layout of the step it starts (or resumes) from: the checkpoint's shapes
    state = trainer_at(latest["steps"] if latest else 0).init_seeds(sharding.pad_leading(seed_keys, seeds_padded))
    best_actor = jax.tree.map(sharding.to_host, host_view(state.actor))
    host: dict[str, Any] = {"steps": 0, "best_return": [-math.inf] * config.seeds, "best_step": [0] * config.seeds,
                            "rows": [], "wall_seconds": 0.0}
    pending: list[tuple[int, Any, dict[str, np.ndarray], float]] = []  # (step, actor params, chunk metrics, sps)
    if latest is not None:
        like = {"train": host_view(state), "best_actor": best_actor}
        if latest.get("pending"):  # a checkpoint written inside a group: its snapshots await their evaluation
            like["pending_actor"] = jax.tree.map(lambda x: np.stack([x] * len(latest["pending"])), best_actor)
        restored, host = restore_checkpoint(ckpt, like)
        state = sharding.put_sharded(sharding.pad_leading(restored["train"], seeds_padded), mesh)
        best_actor = restored["best_actor"]
        pending = _pending_from_host(host.pop("pending", []), restored.get("pending_actor"))
    now = provenance.numerics(sharding.mesh_size(mesh))
    host["numerics"], change = provenance.extend(host.get("numerics", []), now, host["steps"])
    if change:
        print(f"resuming step {host['steps']} under other numerics than its checkpoint's ({'; '.join(change)}): the"
              " run goes on correctly, but no longer bit for bit as it would have (jsnn/provenance.py)")

    writer = _tensorboard(out) if tensorboard else None
    bar = _progress(config.total_steps, host["steps"]) if progress else None
    start = time.time()
    wall_at_start = host["wall_seconds"]
    steps = host["steps"]
    finished = steps >= config.total_steps
    split = {"chunks": 0.0, "evaluation": 0.0, "checkpoints+logs": 0.0}  # seconds of this process, for the log
    last_checkpoint = None  # the first group always checkpoints: a killed run never repeats its compile
    # layout (config.layout_at) -> its fastest chunk's seconds in this process, not counting its first (the compile)
    fastest_chunk: dict = {}
    layouts_run: set = set()

    def time_up_now() -> bool:  # at the loop's current `steps` and `finished`
        return not finished and time_is_up(time.time() - start, max_minutes,
                                           fastest_chunk.get(config.layout_at(steps)))

    while not finished:
        end = steps + config.eval_every
        t0 = time.time()
        phase = trainer_at(steps)
        state, metrics = phase.chunk_seeds(state, config.eval_every // phase.config.envs_per_seed)
        metrics = jax.tree.map(sharding.to_host, host_view(metrics))
        chunk_seconds = time.time() - t0
        layout = config.layout_at(steps)
        if layout in layouts_run:
            fastest_chunk[layout] = min(chunk_seconds, fastest_chunk.get(layout, math.inf))
        layouts_run.add(layout)
        sps = (end - steps) * config.seeds / max(chunk_seconds, 1e-9)
        split["chunks"] += chunk_seconds
        _check_finite(state, metrics, end)  # padded rows copy the last seed: the first bad row is a real one
        lock.check()
        if bar is not None:
            bar.update(end - steps)
        steps = end
        if trainer_at(steps) is not phase:  # the early phase is over: continue in the main layout
            state = trainer_at(steps).adopt_seeds(state)
        pending.append((steps, jax.tree.map(sharding.to_host, host_view(state.actor)), metrics, sps))
        finished = steps >= config.total_steps
        time_up = time_up_now()
        stopping = not finished and stop_requested is not None and stop_requested()
        evaluating = len(pending) >= config.eval_group or finished
        if bar is None and not evaluating:
            group_step = min(steps + (config.eval_group - len(pending)) * config.eval_every, config.total_steps)
            _chunk_line(steps, config.total_steps, sps, time.time() - start, group_step)
        if evaluating:
            t0 = time.time()
            rows, best_actor = _evaluate_group(config, evaluate, eval_root, pending, host, best_actor)
            split["evaluation"] += time.time() - t0
            t0 = time.time()
            host["rows"].extend(rows)
            pending = []
            host["steps"] = steps
            host["wall_seconds"] = wall_at_start + time.time() - start
            time_up = time_up or time_up_now()  # the evaluation took its time too: stop now, not a chunk later
            _write_evaluated(out, config, host, best_actor)
            if writer is not None:
                _tensorboard_rows(writer, rows)
            due = (not checkpoint_minutes or last_checkpoint is None
                   or (time.time() - last_checkpoint) / 60.0 >= checkpoint_minutes)
            if finished or time_up or due or stopping:  # last: a run killed before it redoes the group, same numbers
                _save_checkpoint(ckpt, steps, host_view(state), best_actor, host, pending)
                last_checkpoint = time.time()
            split["checkpoints+logs"] += time.time() - t0
            if bar is not None:
                last = [r["eval_return_mean"] for r in rows if r["step"] == steps]
                bar.set_postfix(eval_return=f"{np.mean(last):.0f}", sps=f"{sps:.0f}")
            else:
                _log_line(rows, steps, config.total_steps, sps, time.time() - start, split)
            if (time_up or stopping) and not finished:
                break
        elif stopping or time_up or (checkpoint_minutes and (time.time() - (last_checkpoint or start)) / 60.0
                                     >= checkpoint_minutes):
            t0 = time.time()  # inside a group (paused, or one that outlasts checkpoint_minutes): its snapshots too
            mid = {**host, "steps": steps, "wall_seconds": wall_at_start + time.time() - start}
            _save_checkpoint(ckpt, steps, host_view(state), best_actor, mid, pending)
            last_checkpoint = time.time()
            split["checkpoints+logs"] += time.time() - t0
            if time_up and not stopping:  # checkpointed: what follows may run past the limit, a kill loses nothing
                _salvage_evaluation(out, config, evaluate, eval_root, pending, mid, best_actor, sps, start, split)
            if stopping or time_up:
                break
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    if not finished:
        print(f"paused at step {steps} of {config.total_steps}; continue with --resume")
        return RunResult(out, False, steps, None)

    final = _final_evaluation(config, evaluate, best_actor, host, out)
    return RunResult(out, True, steps, final)


def _check_finite(state, metrics, step: int) -> None:
    learned = metrics["learn_steps"] > 0  # losses are NaN by construction in chunks without updates
    for name in ("critic_loss", "actor_loss"):
        values = metrics[name]
        bad = np.flatnonzero(learned & ~np.isfinite(values))
        if bad.size:
            raise TrainingDiverged(f"non-finite {name} ({values[bad[0]]}) at step {step} in seed {bad[0]}; the last"
                                   f" good checkpoint is kept")
    for name, tree in (("actor", state.actor), ("critic", state.critic)):
        ok = _finite_per_seed(tree)
        if not ok.all():
            raise TrainingDiverged(f"non-finite {name} parameters at step {step} in seed {np.flatnonzero(~ok)[0]};"
                                   f" the last good checkpoint is kept")


def _eval_root(config: TrainConfig) -> jax.Array:
    """The key every evaluation of a run derives from (with its step): the same for train_run and finalize_run."""
    return jax.random.fold_in(jax.random.PRNGKey(config.seed), 1)


def _eval_keys(eval_root, step: int, seeds: int, episodes: int):
    return jax.random.split(jax.random.fold_in(eval_root, step), seeds * episodes).reshape(seeds, episodes, -1)


def _evaluate_slots(config, evaluate, params_slots: list, key_slots: list):
    """Evaluate parameter sets in calls of exactly `eval_group` slots (padding the last call), so one compiled
    evaluator serves every evaluation of the run. Slot g holds [S] parameter sets and keys [S, E, 2]; returns
    the EpisodeResult [len(params_slots), S, E]."""
    g = config.eval_group
    results = []
    for start in range(0, len(params_slots), g):
        ps = params_slots[start:start + g]
        ks = key_slots[start:start + g]
        n = len(ps)
        ps = ps + [ps[-1]] * (g - n)
        ks = ks + [ks[-1]] * (g - n)
        res = jax.tree.map(sharding.to_host, evaluate(_stack(ps), jnp.stack(ks)))
        results.append(jax.tree.map(lambda x: x[:n], res))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *results)


def _save_checkpoint(ckpt: CheckpointDir, steps: int, train_state, best_actor, host: dict[str, Any], pending) -> None:
    """The full training state at `steps`; with the snapshots awaiting evaluation where a group is unfinished
    (their actors stacked into the arrays, the rest as host.json's "pending"; `_pending_from_host` reads them).
    Of the replay only the rows filled so far are written (host.json's "replay_rows"; `restore_checkpoint`)."""
    rows = int(np.max(np.asarray(train_state.replay.size)))  # every seed fills alike; the rest were never written
    cut = jax.tree.map(lambda d: d[:, :rows], train_state.replay.data)
    tree = {"train": train_state.replace(replay=train_state.replay.replace(data=cut)), "best_actor": best_actor}
    host = {**host, REPLAY_ROWS: rows}
    if pending:
        tree["pending_actor"] = jax.tree.map(lambda *xs: np.stack(xs), *[p for _, p, _, _ in pending])
        host = {**host, "pending": [{"step": step, "sps": sps,
                                     "metrics": {k: np.asarray(v).tolist() for k, v in metrics.items()}}
                                    for step, _, metrics, sps in pending]}
    ckpt.save(steps, tree, host)


def restore_checkpoint(ckpt: CheckpointDir, like: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The latest checkpoint of `ckpt` restored into `like` ({"train": a TrainState with a leading seed axis, ...};
    its leaves arrays or jax.ShapeDtypeStruct), as NumPy arrays, and its host.json. The replay rows that
    `_save_checkpoint` left out (those past every seed's size: never written) come back as the zeros they were;
    a checkpoint written before session 56 holds every row."""
    host = ckpt.latest_host()
    rows = None if host is None else host.get(REPLAY_ROWS)
    full = like["train"].replay.data
    if rows is not None:
        cut = jax.tree.map(lambda d: jax.ShapeDtypeStruct((d.shape[0], rows) + tuple(d.shape[2:]), d.dtype), full)
        like = {**like, "train": like["train"].replace(replay=like["train"].replay.replace(data=cut))}
    restored, host = ckpt.restore(like)
    rows = host.pop(REPLAY_ROWS, None)
    if rows is not None:
        def refill(got, d):
            out = np.zeros(d.shape, got.dtype)
            out[:, :rows] = got
            return out

        train = restored["train"]
        data = jax.tree.map(refill, train.replay.data, full)
        restored = {**restored, "train": train.replace(replay=train.replay.replace(data=data))}
    return restored, host


def _pending_from_host(entries: list[dict[str, Any]], actors) -> list[tuple[int, Any, dict[str, np.ndarray], float]]:
    """The pending snapshots `_save_checkpoint` wrote, with their stacked actors restored from the checkpoint."""
    return [(e["step"], jax.tree.map(lambda x, g=g: x[g], actors),
             {k: np.asarray(v, np.float32) for k, v in e["metrics"].items()}, e["sps"])
            for g, e in enumerate(entries)]


def _salvage_evaluation(out, config, evaluate, eval_root, pending, host, best_actor, sps, start, split) -> None:
    """At a `max_minutes` stop inside a group, after its checkpoint: the group's snapshots so far evaluated into
    metrics.csv, best/ and progress.json, for a machine that may not come back (finalize_run reads them), but not
    into the checkpoint: a resumed run evaluates the whole group as the uninterrupted run does and rewrites them."""
    t0 = time.time()
    host = json.loads(json.dumps(host))  # the checkpoint's copy stays as it was saved
    try:
        rows, best_actor = _evaluate_group(config, evaluate, eval_root, pending, host, best_actor)
    except Exception as e:  # (out of memory, say) the pause stands: its checkpoint is written
        print(f"the evaluation of the snapshots so far failed ({type(e).__name__}: {e}); they are evaluated after the"
              " resume", flush=True)
        return
    host["rows"].extend(rows)
    host["wall_seconds"] += time.time() - t0
    _write_evaluated(out, config, host, best_actor)
    split["evaluation"] += time.time() - t0
    _log_line(rows, host["steps"], config.total_steps, sps, time.time() - start, split)


def _write_evaluated(out: pathlib.Path, config: TrainConfig, host: dict[str, Any], best_actor) -> None:
    """What an evaluation leaves beside the checkpoints: best/, progress.json, metrics.csv, learning_curve.png."""
    _write_best_models(out, best_actor, config.seeds)
    _write_progress(out, config, host)
    _write_metrics(out, host["rows"])
    _plot_learning_curve(out, host["rows"], config)


def _evaluate_group(config, evaluate, eval_root, pending, host, best_actor):
    """Evaluate the pending snapshots in one batched rollout; update best models; build metrics rows."""
    res = _evaluate_slots(config, evaluate, [p for _, p, _, _ in pending],
                          [_eval_keys(eval_root, step, config.seeds, config.eval_episodes) for step, *_ in pending])
    rows = []
    for g, (step, snap, metrics, sps) in enumerate(pending):
        for s in range(config.seeds):
            ret = res.episode_return[g, s]
            row = {"step": step, "seed": s, "eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
                   "eval_length": float(res.length[g, s].mean()), "env_steps_per_s": float(sps)}
            row.update({k: float(v[s]) for k, v in metrics.items()})
            rows.append(row)
            if _record_if_best(host, s, step, row["eval_return_mean"]):
                best_actor = jax.tree.map(lambda b, p: _set_row(b, s, p[s]), best_actor, snap)
    return rows, best_actor


def _record_if_best(host: dict[str, Any], seed: int, step: int, eval_return: float) -> bool:
    """The best-model rule: an evaluation that beats every earlier one of its seed (ties keep the earlier)
    becomes the seed's best (a NaN or infinite return never does); recorded in host["best_return"] /
    host["best_step"]. True when it did."""
    if not math.isfinite(eval_return) or eval_return <= host["best_return"][seed]:
        return False
    host["best_return"][seed], host["best_step"][seed] = eval_return, step
    return True


def _set_row(stacked: np.ndarray, row: int, value: np.ndarray) -> np.ndarray:
    out = np.array(stacked, copy=True)
    out[row] = value
    return out


def _write_best_models(out: pathlib.Path, best_actor, seeds: int) -> None:
    """best/seed_<k>/: each seed's best actor so far (small files; rewritten after every evaluation group, so a
    run stopped early, or a machine lost with its checkpoints, still leaves its best models beside the metrics)."""
    for s in range(seeds):
        save_pytree(out / BEST_DIR / f"seed_{s}", jax.tree.map(lambda x: x[s], best_actor))


def _write_progress(out: pathlib.Path, config: TrainConfig, host: dict[str, Any]) -> None:
    info = {"steps": host["steps"], "total_steps": config.total_steps, "wall_seconds": host["wall_seconds"],
            "device": jax.devices()[0].device_kind, "best_step": host["best_step"],
            "best_eval_return": host["best_return"], "numerics": host["numerics"]}
    atomic_write_text(out / PROGRESS_FILE, json.dumps(info, indent=2) + "\n")


def finalize_run(out_dir: str | pathlib.Path) -> dict[str, Any]:
    """The final evaluation of `train_run` for a run that stopped for good before `total_steps` and lost its
    training state (a machine taken back with its checkpoints): each seed's best model from best/, the same
    evaluation keys, episodes and outputs (final_eval.json; bounds.npz for DDPG, observed_bounds.npz for
    FS-DDPG), with "steps_trained" saying where training stopped. Best steps and returns come from metrics.csv;
    wall-clock and training device from progress.json where the run wrote one (else null). A run that can still
    be resumed is refused: resume it instead.
    """
    from jsnn.models import ModelLoadError, load_models

    out = pathlib.Path(out_dir)
    if not (out / CONFIG_FILE).is_file():
        raise RunDirError(f"{out} is not a training run directory (no config.json)")
    latest = CheckpointDir(out).latest()
    if latest is not None:
        raise RunDirError(f"{out} has a checkpoint at step {latest}: continue it with --resume instead")
    try:
        models = load_models(out)
    except ModelLoadError as e:
        raise RunDirError(f"cannot finalize {out}: {e}") from None
    config = models.config
    if models.seed_ids != tuple(range(config.seeds)):
        raise RunDirError(f"{out}/best holds seeds {list(models.seed_ids)}, the config has {config.seeds}")
    if not (out / METRICS_FILE).is_file():
        raise RunDirError(f"{out} has no metrics.csv, so the best models' steps are unknown")
    rows = list(csv.DictReader((out / METRICS_FILE).open()))
    host: dict[str, Any] = {"best_return": [-math.inf] * config.seeds, "best_step": [0] * config.seeds,
                            "wall_seconds": None}
    for r in rows:
        _record_if_best(host, int(r["seed"]), int(r["step"]), float(r["eval_return_mean"]))
    steps = max(int(r["step"]) for r in rows)
    device = None
    if (out / PROGRESS_FILE).is_file():
        progress = json.loads((out / PROGRESS_FILE).read_text())
        host["wall_seconds"], device = progress["wall_seconds"], progress["device"]
        host["numerics"] = progress.get("numerics")  # how it trained (absent from runs before session 40)
    final = _final_evaluation(config, models_evaluator(models), models.actor_params, host, out,
                              extra={"steps_trained": steps, "training_device": device})
    return final


def final_eval_key_slots(config: TrainConfig) -> list[jax.Array]:
    """The final evaluation's keys: ceil(final_eval_episodes / eval_episodes) slots of [S, eval_episodes, 2],
    from the run's evaluation root (`_eval_root`) folded with 2**31 - 1 (a step no training reaches)."""
    final_root = jax.random.fold_in(_eval_root(config), 2**31 - 1)
    slots = -(-config.final_eval_episodes // config.eval_episodes)
    return [_eval_keys(final_root, j, config.seeds, config.eval_episodes) for j in range(slots)]


def final_episodes(config: TrainConfig, evaluate, best_actor):
    """Each seed's best model on the final evaluation's keys, run in the evaluation layout of the whole run
    (`_evaluate_slots`: calls of eval_group slots): EpisodeResult [S, final_eval_episodes]."""
    key_slots = final_eval_key_slots(config)
    res = _evaluate_slots(config, evaluate, [best_actor] * len(key_slots), key_slots)  # [slots, S, E]
    return jax.tree.map(lambda x: np.moveaxis(x, 0, 1).reshape((config.seeds, -1) + x.shape[3:])
                        [:, :config.final_eval_episodes], res)


def _final_evaluation(config, evaluate, best_actor, host, out: pathlib.Path,
                      extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Each seed's best model for final_eval_episodes episodes; final_eval.json, bounds.npz (the best models
    themselves are already in best/, written with the run's last evaluation group)."""
    res = final_episodes(config, evaluate, best_actor)
    returns = res.episode_return  # [S, final_eval_episodes]
    final = {
        "env": config.env, "algo": config.algo, "episodes_per_seed": config.final_eval_episodes,
        "mean": float(returns.mean()), "std": float(returns.std()),
        "per_seed_mean": returns.mean(axis=1).tolist(), "per_seed_std": returns.std(axis=1).tolist(),
        "returns": returns.tolist(), "lengths": res.length.tolist(),
        "best_step": host["best_step"], "best_eval_return": host["best_return"],
        "wall_seconds": host["wall_seconds"], "device": jax.devices()[0].device_kind,
        "numerics": host.get("numerics"), **(extra or {}),
    }
    stats = {k: np.asarray(v) for k, v in summarise_bounds(res).items()}
    if config.algo == "ddpg":
        save_bounds(out / BOUNDS_FILE, **stats)
    else:
        save_bounds(out / OBSERVED_BOUNDS_FILE, **stats)
    atomic_write_text(out / FINAL_EVAL_FILE, json.dumps(final, indent=2) + "\n")  # last: it marks a run finished
    print(f"final evaluation ({config.algo}, {config.env}): {final['mean']:.1f} +- {final['std']:.1f} over "
          f"{returns.size} episodes of {config.seeds} best models")
    return final


# ---------------------------------------------------------------------------------------------- logging
def _write_metrics(out: pathlib.Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / METRICS_FILE, buf.getvalue())


def _plot_learning_curve(out: pathlib.Path, rows: list[dict[str, Any]], config: TrainConfig) -> None:
    from jsnn.plotting import learning_curve_figure

    fig = learning_curve_figure({config.algo: rows}, title=f"{config.algo} on {config.env}")
    tmp = out / ".learning_curve.tmp.png"
    fig.savefig(tmp, dpi=120)
    tmp.replace(out / "learning_curve.png")
    import matplotlib.pyplot as plt

    plt.close(fig)


def _tensorboard(out: pathlib.Path):
    from tensorboardX import SummaryWriter

    return SummaryWriter(str(out / "tensorboard"))


def _tensorboard_rows(writer, rows) -> None:
    by_step: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_step.setdefault(r["step"], []).append(r)
    for step, rs in sorted(by_step.items()):
        for key in rs[0]:
            if key in ("step", "seed"):
                continue
            vals = [r[key] for r in rs if isinstance(r.get(key), float) and math.isfinite(r[key])]
            if vals:
                writer.add_scalar(key, float(np.mean(vals)), step)
    writer.flush()


def _log_line(rows, steps: int, total: int, sps: float, elapsed: float, split: dict[str, float]) -> None:
    """One line per evaluation group when there is no progress bar (logs of GPU commands), with where this
    process's time went (chunks include the first chunk's compilation)."""
    last = [r["eval_return_mean"] for r in rows if r["step"] == steps]
    where = ", ".join(f"{k} {v:.0f} s" for k, v in split.items())
    print(f"step {steps}/{total}: eval return {np.mean(last):.1f} +- {np.std(last):.1f} over seeds, "
          f"{sps:.0f} env-steps/s (all seeds), {elapsed / 60:.1f} min ({where})", flush=True)


def _chunk_line(steps: int, total: int, sps: float, elapsed: float, group_step: int) -> None:
    """One line per chunk inside an evaluation group when there is no progress bar, so that a log shows a run
    training between its evaluation lines (the GPU layout evaluates every 25 chunks)."""
    print(f"step {steps}/{total}: chunk at {sps:.0f} env-steps/s (all seeds), {elapsed / 60:.1f} min; next "
          f"evaluation at step {group_step}", flush=True)


def _progress(total: int, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, desc="train (per seed)")


# ---------------------------------------------------------------------------------------------- merging


def merge_runs(run_dirs: list[str | pathlib.Path], out_dir: str | pathlib.Path, *, force: bool = False) -> pathlib.Path:
    """Join finished runs of one protocol trained as separate programs (e.g. one seed per GPU lease, when a run
    of all seeds does not fit one: BENCHMARKS.md) into one run directory, as if they had trained together:
    config.json (seeds = their total), best/seed_<k> renumbered 0.. in the order given, bounds.npz,
    metrics.csv (seed column renumbered), final_eval.json (per-seed lists joined; mean and std over all
    episodes) and merged_from.json (source run and seed of each k). The runs must have identical configs
    except `seed`, `seeds` and EXECUTION_FIELDS (kept per source in merged_from.json), distinct `seed`s and a
    final evaluation; FS-DDPG runs must share their encoder bounds, while DDPG runs' bounds (E11, over each
    run's best-model rollouts) are joined into those of all the rollouts (`union_bounds`), as are FS-DDPG runs'
    observed_bounds.npz where every run has one. The merged
    directory is what evaluate.py, jsnn.models export and the robustness tools take."""
    import shutil

    from jsnn.models import ModelLoadError, read_bounds, read_config, seed_dirs

    runs = [pathlib.Path(d) for d in run_dirs]
    out = pathlib.Path(out_dir)
    if len(runs) < 2:
        raise RunDirError("merge_runs needs at least two run directories")
    configs, bounds, finals = [], [], []
    for d in runs:
        for name in (CONFIG_FILE, FINAL_EVAL_FILE, METRICS_FILE):
            if not (d / name).is_file():
                raise RunDirError(f"{d} has no {name}: only finished runs can be merged (finish or finalize it)")
        try:
            configs.append(read_config(d))
            bounds.append(read_bounds(d, required=configs[-1].algo == "fsddpg"))
        except ModelLoadError as e:
            raise RunDirError(str(e)) from None
        finals.append(json.loads((d / FINAL_EVAL_FILE).read_text()))

    def protocol(c: TrainConfig) -> dict[str, Any]:
        return {k: v for k, v in c.to_dict().items() if k not in ("seed", "seeds") + EXECUTION_FIELDS}

    for d, c in zip(runs[1:], configs[1:]):
        if changed := _changed_fields(protocol(configs[0]), protocol(c)):
            raise RunDirError(f"{d} is not the same protocol as {runs[0]} (fields differ: {changed})")
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != len(seeds):
        raise RunDirError(f"the runs share a config seed ({seeds}): their seeds would repeat one another")
    if configs[0].algo == "fsddpg":
        for d, b in zip(runs[1:], bounds[1:]):
            if b.keys() != bounds[0].keys() or any(not np.array_equal(bounds[0][k], b[k]) for k in b):
                raise RunDirError(f"{d / BOUNDS_FILE} differs from {runs[0] / BOUNDS_FILE}: FS-DDPG runs must share "
                                  f"the encoder bounds (E11)")
    if out.exists() and not force:
        raise RunDirError(f"{out} already exists; pass force=True (--force) to replace it")

    sources, rows, k = [], [], 0
    merged_final: dict[str, Any] = {key: finals[0][key] for key in ("env", "algo", "episodes_per_seed")}
    per_seed = ("per_seed_mean", "per_seed_std", "returns", "lengths", "best_step", "best_eval_return")
    for key in per_seed:
        merged_final[key] = []
    with atomic_directory(out) as tmp:
        for d, c, final in zip(runs, configs, finals):
            offset = k
            for s, best in seed_dirs(d):
                shutil.copytree(best, tmp / BEST_DIR / f"seed_{offset + s}")
                sources.append({"seed": offset + s, "run": str(d), "run_seed": s, "config_seed": c.seed,
                                **{f: getattr(c, f) for f in EXECUTION_FIELDS}})
            k = offset + c.seeds
            for r in csv.DictReader((d / METRICS_FILE).open()):
                rows.append({**r, "seed": str(offset + int(r["seed"]))})
            for key in per_seed:
                merged_final[key] += final[key]
        returns = np.asarray(merged_final["returns"], dtype=np.float64)
        merged_final.update(mean=float(returns.mean()), std=float(returns.std()),
                            wall_seconds=_sum_or_none(f.get("wall_seconds") for f in finals),
                            device=finals[0].get("device"), merged_runs=len(runs))
        for key in ("steps_trained", "training_device", "numerics"):  # per run
            if any(key in f for f in finals):
                merged_final[key] = [f.get(key) for f in finals]
        merged_config = configs[0].replace(seeds=k, seed=min(seeds))
        config_lib.save(merged_config, tmp / CONFIG_FILE)
        steps = [int(np.sum(f["lengths"])) for f in finals]
        if configs[0].algo == "fsddpg" or any(b is None for b in bounds):
            if (runs[0] / BOUNDS_FILE).is_file():
                shutil.copy2(runs[0] / BOUNDS_FILE, tmp / BOUNDS_FILE)
            if all((d / OBSERVED_BOUNDS_FILE).is_file() for d in runs):  # FS-DDPG's own rollouts: joined as DDPG's
                observed = [read_bounds_file(d / OBSERVED_BOUNDS_FILE) for d in runs]
                save_bounds(tmp / OBSERVED_BOUNDS_FILE, **union_bounds(observed, steps))
        else:
            save_bounds(tmp / BOUNDS_FILE, **union_bounds(bounds, steps))
        rows.sort(key=lambda r: (int(r["step"]), int(r["seed"])))
        _write_metrics(tmp, rows)
        atomic_write_text(tmp / FINAL_EVAL_FILE, json.dumps(merged_final, indent=2) + "\n")
        atomic_write_text(tmp / MERGE_FILE, json.dumps(sources, indent=2) + "\n")
    print(f"merged {len(runs)} runs ({k} seeds) into {out}: {merged_final['mean']:.1f} +- {merged_final['std']:.1f}")
    return out


def union_bounds(bounds: list[dict[str, np.ndarray]], steps: list[int]) -> dict[str, np.ndarray]:
    """The E11 bounds (and E19's mean |S|) of several sets of rollouts from theirs: per dimension the smallest
    s_min, the largest s_max, and mean_abs averaged with each set's number of observed steps as its weight
    (`steps`, the sum of its episode lengths: jsnn.evaluate counts one observation per live step)."""
    out = {"s_min": np.min([b["s_min"] for b in bounds], axis=0), "s_max": np.max([b["s_max"] for b in bounds], axis=0)}
    if all("mean_abs" in b for b in bounds):
        w = np.asarray(steps, np.float64)
        weighted = np.sum([wi * b["mean_abs"] for wi, b in zip(w, bounds)], axis=0)
        out["mean_abs"] = (weighted / w.sum()).astype(np.float32)
    return out


def _sum_or_none(values) -> float | None:
    """The sum, or None when any value is unknown (None): a wall-clock with a run missing is not a total."""
    values = list(values)
    return None if any(v is None for v in values) else float(sum(values))
