"""Trained models: load the best actors of a run (or of a shipped model directory) with one call.

    models = load_models("runs/fsddpg-hopper")          # a training run directory
    models = load_models("models/hopper-fsddpg")        # a shipped model (checked in, no training needed)
    models = load_models("hopper-fsddpg")               # the same, looked up under the repository's models/
    action = models.policy(0)(obs[None])                # seed 0's deterministic policy, obs [1, d] -> [1, n_act]
    action = models.act(models.actor_params_of(2), obs)  # pure: act(params, obs [B, d]) -> [B, n_act]

Layout read (what `jsnn.run.train_run` writes; a shipped model is the same minus checkpoints/ and logs):
    config.json        TrainConfig.to_dict()
    bounds.npz         s_min, s_max[, mean_abs]  (required for FS-DDPG: the encoder bounds of E11)
    best/seed_<k>/     orbax checkpoint of seed k's best actor parameters (jsnn.checkpoint.save_pytree)

`export_models(run_dir, dest)` copies exactly those (plus final_eval.json / evaluation.json / merged_from.json /
observed_bounds.npz where present, all small) into `models/<robot>-<agent>/`. Regenerate a shipped model with

    python -m jsnn.models export runs/fsddpg-hopper models/hopper-fsddpg [--overwrite]
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import re
import shutil
import sys
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jsnn import config as config_lib
from jsnn.agents import Agent, make_agent
from jsnn.checkpoint import CheckpointError, atomic_directory, restore_pytree
from jsnn.config import TrainConfig
from jsnn.neurons import KERNELS, host_kernel

Params = Any

REPO_ROOT = pathlib.Path(__file__).resolve().parent.parent
MODELS_DIR = REPO_ROOT / "models"
# a run directory's files (written by jsnn.run, read here and by the experiments)
CONFIG_FILE = "config.json"
BOUNDS_FILE = "bounds.npz"
BEST_DIR = "best"
METRICS_FILE = "metrics.csv"
FINAL_EVAL_FILE = "final_eval.json"
MERGE_FILE = "merged_from.json"  # which run (and seed) each seed of a merged run came from (jsnn.run.merge_runs)
OBSERVED_BOUNDS_FILE = "observed_bounds.npz"  # an FS-DDPG run's E11 statistics of its final evaluation
# small files copied along with the required ones when they exist
EXTRA_FILES = (FINAL_EVAL_FILE, "evaluation.json", OBSERVED_BOUNDS_FILE, MERGE_FILE)
_SEED_DIR = re.compile(r"^seed_(\d+)$")


class ModelLoadError(RuntimeError):
    """A model directory is missing, incomplete, or does not match its config."""


@dataclasses.dataclass(frozen=True)
class TrainedModels:
    """The best actor of every seed of one (robot, agent) run.

    `actor_params` is the actor parameter pytree stacked over seeds (leading axis [S]); `seed_ids[i]` is the
    training seed index whose best model is row i. `bounds` holds the arrays of bounds.npz (s_min, s_max and,
    when saved, mean_abs), or None where a DDPG directory has none.
    """

    config: TrainConfig
    agent: Agent
    actor_params: Params
    bounds: dict[str, np.ndarray] | None
    seed_ids: tuple[int, ...]
    obs_size: int
    action_size: int
    path: pathlib.Path
    _act_jit: Callable = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        agent = self.agent
        object.__setattr__(self, "_act_jit", jax.jit(lambda p, obs: agent.act(p, obs)[0]))

    # -- basic facts
    @property
    def num_seeds(self) -> int:
        return len(self.seed_ids)

    @property
    def env_name(self) -> str:
        return self.config.env

    @property
    def algo(self) -> str:
        return self.config.algo

    @property
    def name(self) -> str:
        """`<robot>-<agent>`, the shipped-model directory name."""
        return model_name(self.config)

    # -- policies
    def act(self, params: Params, obs: jax.Array) -> jax.Array:
        """Pure deterministic policy of ONE seed's parameters: obs [B, d] -> action [B, n_act] in [-1, 1]."""
        return self.agent.act(params, obs)[0]

    def actor_params_of(self, seed_index: int) -> Params:
        """Row `seed_index` (0 .. num_seeds-1) of the stacked parameters."""
        if not 0 <= seed_index < self.num_seeds:
            raise IndexError(f"seed_index {seed_index} out of range: {self.path} holds {self.num_seeds} best models")
        return jax.tree.map(lambda x: x[seed_index], self.actor_params)

    def policy(self, seed_index: int) -> Callable[[Any], jax.Array]:
        """A jitted `obs [B, d] -> action [B, n_act]` for one seed's best model (parameters closed over as
        arguments, so every seed's policy shares one compiled program)."""
        params = jax.tree.map(jnp.asarray, self.actor_params_of(seed_index))
        fn = self._act_jit
        return lambda obs: fn(params, jnp.asarray(obs, jnp.float32))

    def act_all(self, obs: jax.Array) -> jax.Array:
        """Every seed at once: obs [S, B, d] -> actions [S, B, n_act] (not jitted; wrap in jax.jit)."""
        return jax.vmap(self.act)(self.actor_params, obs)

    def make_env(self):
        """The MJX environment this model was trained on (same solver caps as the run)."""
        import envs

        return envs.make(self.config.env, **self.config.env_options())


def model_name(config: TrainConfig) -> str:
    return f"{config.env}-{config.algo}"


# ---------------------------------------------------------------------------------------------- loading
def resolve_model_path(path: str | pathlib.Path) -> pathlib.Path:
    """`path` itself when it exists, else `models/<path>` of the repository (so "hopper-fsddpg" works)."""
    p = pathlib.Path(path)
    if p.exists():
        return p
    shipped = MODELS_DIR / p
    if not p.is_absolute() and shipped.exists():
        return shipped
    known = sorted(d.name for d in MODELS_DIR.iterdir() if d.is_dir()) if MODELS_DIR.is_dir() else []
    hint = f"; shipped models: {known}" if known else ""
    raise ModelLoadError(f"model directory not found: {p} (pass a training run directory or a shipped model "
                         f"directory models/<robot>-<agent>{hint})")


def read_config(path: pathlib.Path) -> TrainConfig:
    file = path / CONFIG_FILE
    if not file.is_file():
        raise ModelLoadError(f"{path} has no {CONFIG_FILE}: not a training run or shipped model directory")
    try:
        data = json.loads(file.read_text())
        if not isinstance(data, dict):
            raise config_lib.ConfigError(f"expected a mapping of config fields, got a {type(data).__name__}")
        return config_lib.from_dict(data)
    except (json.JSONDecodeError, UnicodeDecodeError, config_lib.ConfigError) as e:
        raise ModelLoadError(f"{file} is not a valid training config: {e}") from None


def read_bounds_file(file: pathlib.Path) -> dict[str, np.ndarray]:
    """Every array of a bounds.npz (s_min, s_max of E11 and whatever else it holds), as float32; ValueError naming
    the file when it is unreadable or lacks s_min or s_max. Values are checked by jsnn.agents.check_bounds."""
    try:
        with np.load(file) as data:
            arrays = {k: np.asarray(data[k], np.float32) for k in data.files}
    except (OSError, EOFError, ValueError) as e:
        raise ValueError(f"{file} is not a readable bounds file (an .npz with 's_min' and 's_max'): {e}") from None
    if "s_min" not in arrays or "s_max" not in arrays:
        raise ValueError(f"{file} must hold arrays 's_min' and 's_max' (found {sorted(arrays)})")
    return arrays


def read_bounds(path: pathlib.Path, required: bool) -> dict[str, np.ndarray] | None:
    file = path / BOUNDS_FILE
    if not file.is_file():
        if required:
            raise ModelLoadError(
                f"{path} is an FS-DDPG model but has no {BOUNDS_FILE}: the spiking actor's encoder needs the "
                f"observation bounds (E11) it was trained with; copy the run's {BOUNDS_FILE} (export_models does)")
        return None
    try:
        return read_bounds_file(file)
    except ValueError as e:
        raise ModelLoadError(str(e)) from None


def seed_dirs(path: pathlib.Path) -> list[tuple[int, pathlib.Path]]:
    """[(seed index, best/seed_<k>)] sorted by seed index; raises ModelLoadError when there are none."""
    best = path / BEST_DIR
    found = sorted((int(m.group(1)), d) for d in best.iterdir() if d.is_dir() and (m := _SEED_DIR.match(d.name))) \
        if best.is_dir() else []
    if not found:
        raise ModelLoadError(f"{path} has no best models ({best}/seed_<k>/ missing): train first or pass a run "
                             f"directory that has reached its first checkpoint (python experiments/train.py "
                             f"writes best/ with every checkpoint)")
    return found


def _obs_action_sizes(config: TrainConfig) -> tuple[int, int]:
    import envs

    try:
        env = envs.make(config.env, **config.env_options())
    except ValueError as e:  # an unknown robot in config.json
        raise ModelLoadError(f"config.json's env: {e}") from None
    return env.observation_size, env.action_size


def _template(agent: Agent, obs_size: int) -> Params:
    """Zero actor parameters with the structure, shapes and dtypes `agent.init` gives (without computing them)."""
    shapes = jax.eval_shape(lambda k: agent.init(k, obs_size)[0], jax.random.PRNGKey(0))
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)


def load_models(path: str | pathlib.Path, neuron_kernel: str | None = None) -> TrainedModels:
    """Load every seed's best actor from a training run directory or a shipped model directory. ``neuron_kernel``
    (jsnn.neurons.KERNELS) runs the spiking layers; None: the fast one here (jsnn.neurons.host_kernel)."""
    if neuron_kernel is not None and neuron_kernel not in KERNELS:
        raise ModelLoadError(f"unknown neuron kernel {neuron_kernel!r}; known: {list(KERNELS)}")
    path = resolve_model_path(path)
    if not path.is_dir():
        raise ModelLoadError(f"{path} is not a directory (pass a run directory or models/<robot>-<agent>)")
    # the neuron kernel is a schedule, not part of the model (the same numbers to float rounding)
    config = read_config(path).replace(neuron_kernel=neuron_kernel or host_kernel())
    bounds = read_bounds(path, required=config.algo == "fsddpg")
    seeds = seed_dirs(path)
    if [k for k, _ in seeds] != list(range(config.seeds)):
        raise ModelLoadError(f"{path / BEST_DIR} holds seeds {[k for k, _ in seeds]}, but config.json has seeds="
                             f"{config.seeds}: best/ is not one run's (seed_0 ... seed_{config.seeds - 1} expected)")
    obs_size, action_size = _obs_action_sizes(config)
    if bounds is not None and bounds["s_min"].shape != (obs_size,):
        raise ModelLoadError(f"{path / BOUNDS_FILE}: bounds have shape {bounds['s_min'].shape}, but {config.env} "
                             f"observations have {obs_size} dimensions")
    try:
        agent = make_agent(config, action_size,
                           (bounds["s_min"], bounds["s_max"]) if config.algo == "fsddpg" else None)
    except ValueError as e:  # NaN or swapped bounds
        raise ModelLoadError(f"{path / BOUNDS_FILE}: {e}") from None
    like = _template(agent, obs_size)
    mismatch = (f"does not match config.json (algo={config.algo}, actor_hidden={list(config.actor_hidden)}, "
                f"env={config.env})")
    rows = []
    for k, d in seeds:
        try:
            tree = restore_pytree(d, like)
        except CheckpointError as e:
            raise ModelLoadError(f"best model {d} {mismatch}: {e}") from None
        except (OSError, ValueError) as e:  # an empty or partly written seed directory
            raise ModelLoadError(f"best model {d} is not a readable checkpoint: {e}") from None
        # restore_pytree hands back the saved shapes even where they differ from the template: check them
        for (where, want), got in zip(jax.tree_util.tree_flatten_with_path(like)[0], jax.tree_util.tree_leaves(tree)):
            if np.shape(got) != np.shape(want):
                raise ModelLoadError(f"best model {d} {mismatch}: parameter {jax.tree_util.keystr(where)} has "
                                     f"shape {np.shape(got)}, the config's actor needs {np.shape(want)}")
        rows.append(tree)
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *rows)
    return TrainedModels(config=config, agent=agent, actor_params=stacked, bounds=bounds,
                         seed_ids=tuple(k for k, _ in seeds), obs_size=obs_size, action_size=action_size,
                         path=path)


# ---------------------------------------------------------------------------------------------- shipping
def default_export_dir(run_dir: str | pathlib.Path) -> pathlib.Path:
    """models/<robot>-<agent> of the repository for the run in `run_dir`."""
    return MODELS_DIR / model_name(read_config(pathlib.Path(run_dir)))


def export_models(run_dir: str | pathlib.Path, dest: str | pathlib.Path | None = None, *,
                  overwrite: bool = False) -> pathlib.Path:
    """Copy a finished run's config.json, bounds.npz and best/ (plus small result files) into `dest`
    (default models/<robot>-<agent>). The run is loaded first, so only loadable models are shipped; the copy
    is assembled in a temporary sibling and renamed into place. Returns `dest`."""
    run_dir = pathlib.Path(run_dir)
    if not run_dir.is_dir():
        raise ModelLoadError(f"run directory not found: {run_dir}")
    models = load_models(run_dir)
    dest = pathlib.Path(dest) if dest is not None else MODELS_DIR / models.name
    if dest.resolve() == run_dir.resolve():
        raise ValueError(f"export destination {dest} is the run directory itself")
    if dest.exists() and not overwrite:
        raise FileExistsError(f"{dest} already exists; pass overwrite=True (--overwrite) to replace it")
    with atomic_directory(dest) as tmp:
        shutil.copy2(run_dir / CONFIG_FILE, tmp / CONFIG_FILE)
        for name in (BOUNDS_FILE,) + EXTRA_FILES:
            if (run_dir / name).is_file():
                shutil.copy2(run_dir / name, tmp / name)
        for _, d in seed_dirs(run_dir):
            shutil.copytree(d, tmp / BEST_DIR / d.name)
    return dest


def _main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="Ship a run's best models: python -m jsnn.models export RUN_DIR [DEST]; "
                                "join separately trained seeds: python -m jsnn.models merge RUN... --out DIR")
    sub = p.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="copy config.json, bounds.npz and best/ into models/<robot>-<agent>/")
    ex.add_argument("run_dir")
    ex.add_argument("dest", nargs="?", help="default: models/<robot>-<agent> of the repository")
    ex.add_argument("--overwrite", action="store_true")
    merge = sub.add_parser("merge", help="join finished runs of one protocol trained separately (e.g. one seed per "
                                         "GPU lease) into one run directory (jsnn.run.merge_runs)")
    merge.add_argument("run_dirs", nargs="+")
    merge.add_argument("--out", required=True, help="the merged run directory")
    merge.add_argument("--force", action="store_true", help="replace --out if it exists")
    show = sub.add_parser("show", help="print what a model directory holds")
    show.add_argument("path")
    args = p.parse_args(argv)
    try:
        if args.cmd == "export":
            dest = export_models(args.run_dir, args.dest, overwrite=args.overwrite)
            print(f"exported {args.run_dir} -> {dest}")
        elif args.cmd == "merge":
            from jsnn.run import RunDirError, merge_runs

            try:
                merge_runs(args.run_dirs, args.out, force=args.force)
            except RunDirError as e:
                raise ModelLoadError(str(e)) from None
        else:
            m = load_models(args.path)
            n = sum(int(np.prod(x.shape[1:])) for x in jax.tree_util.tree_leaves(m.actor_params))
            print(f"{m.path}: {m.algo} on {m.env_name}, {m.num_seeds} best models (seeds {list(m.seed_ids)}), "
                  f"{n} actor parameters each, obs {m.obs_size}, actions {m.action_size}")
    except (ModelLoadError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(_main())
