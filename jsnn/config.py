"""Training configuration: one frozen dataclass, loaded from experiments/configs/<algo>_<env>.yaml, then an
optional YAML/JSON file, then `key=value` overrides. Every field is validated before anything compiles, and
errors name the field.

Hyperparameters are SPEC section 4's table; the defaults below are Hopper FS-DDPG's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import typing
from typing import Any, Mapping

import yaml

ALGOS = ("fsddpg", "ddpg")
NOISE_KINDS = ("ou", "gaussian")
# jax.default_matmul_precision values: "default" is XLA's (TF32 tensor cores for float32 on Ampere/Hopper GPUs);
# "float32" is full float32, what PyTorch (the study's stack) uses for matmuls by default.
MATMUL_PRECISIONS = ("default", "tensorfloat32", "float32", "bfloat16")
CONFIG_DIR = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "configs"


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type, or impossible."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs. `steps` are environment steps per seed.

    Learner (SPEC section 4): batch_size, gamma, learning_starts, learning_rate (actor and critic), buffer_size,
    tau (E18), exploration `noise` ("ou": x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0,1) with noise_dt;
    "gaussian": N(0, noise_sigma)), t_sim (FS-DDPG only).

    Throughput: `envs_per_seed` environments step together per seed; `updates_per_vector_step` updates follow
    each vector step (default None = envs_per_seed, which keeps the study's one update per environment step).
    An early phase (`early_steps` > 0) runs the first `early_steps` steps per seed with `early_envs_per_seed`
    environments and one update per environment step, then switches to envs_per_seed (`early_config`):
    many environments per seed from the start pin some DDPG actors (RESULTS.md, "Seed collapse"). A layout must
    divide `learning_starts` only if it reaches it: with learning_starts <= early_steps, only the early one.
    """

    env: str = "hopper"
    algo: str = "fsddpg"
    seeds: int = 5
    seed: int = 0
    total_steps: int = 1_000_000
    # learner
    batch_size: int = 100
    gamma: float = 0.995
    learning_starts: int = 1000
    learning_rate: float = 4.6e-4
    buffer_size: int = 2_000_000
    tau: float = 0.008
    noise: str = "ou"
    noise_sigma: float = 0.2
    noise_theta: float = 0.15
    noise_mu: float = 0.0
    noise_dt: float = 0.01
    rmsprop_decay: float = 0.99
    rmsprop_eps: float = 1e-8
    # evaluation
    eval_every: int = 10_000
    eval_episodes: int = 5
    final_eval_episodes: int = 15
    eval_group: int = 10  # snapshots evaluated together in one batched rollout
    episode_length: int = 1000
    # throughput
    envs_per_seed: int = 1
    updates_per_vector_step: int | None = None
    early_steps: int = 0  # 0 = no early phase
    early_envs_per_seed: int = 8
    # networks
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (512, 512)  # MLP critic; spiking critic uses critic_state_hidden + hidden[1:]
    critic_state_hidden: int = 512
    t_sim: int = 30
    surrogate: str = "superspike"
    surrogate_beta: float = 100.0
    detach_reset: bool = False
    encoder_rescale: str = "per_channel"
    init_gain: float = 1.0  # multiplies the PyTorch-default initial weights of the spiking networks
    scan_unroll: int = 0  # lax.scan unroll of the T-step neuron recurrence; 0 = fully unrolled (fastest on GPU)
    # how the LIF / LI recurrences run (jsnn.neurons.KERNELS): "scan" (lax.scan of the step functions) or "pallas"
    # (one fused kernel per layer and direction, jsnn.neuron_kernels; same numbers to float rounding), or one of
    # its variants "pallas_prefetch" and "pallas_lean" (jsnn.neuron_kernels.VARIANTS: the same numbers)
    neuron_kernel: str = "scan"
    # whether the Pallas kernels add the spiking critic's two branch products (state, action) as they load the hidden
    # layer's input (True) or XLA adds them first in a pass of its own (False); the same numbers (BENCHMARKS.md,
    # session 55: for measuring the two side by side)
    kernel_sums_parts: bool = True
    # XLA compile options of the training chunk's program, "name=value" pairs separated by commas (jax.jit's
    # compiler_options; `compiler_options()`), e.g. "xla_gpu_experimental_force_split_k=1"; "" = XLA's defaults.
    # GPU options are ignored on CPUs; an option this XLA does not know fails before training (train.make_train)
    xla_options: str = ""
    # how an update's network passes run: "sequential" (td_target, critic_loss, actor_loss one after another) or
    # "paired" (independent passes batched in pairs, losses.paired_gradients; same numbers to float rounding);
    # the keys of losses.GRADIENTS
    update_schedule: str = "sequential"
    # float32 matmul precision of the learner and evaluator (MATMUL_PRECISIONS; no effect on CPUs): "default" lets
    # a GPU use TF32; "float32" matches PyTorch's default numerics
    matmul_precision: str = "default"
    # environment: MuJoCo solver caps; None = the environment's default caps (envs.core: 4 / 8, Gymnasium parity)
    solver_iterations: int | None = None
    ls_iterations: int | None = None

    def __post_init__(self):
        validate(self)

    @property
    def updates_per_step(self) -> int:
        return self.envs_per_seed if self.updates_per_vector_step is None else self.updates_per_vector_step

    @property
    def replay_capacity(self) -> int:
        """Rows actually allocated: a buffer larger than the run's total steps never fills, so it is capped."""
        return min(self.buffer_size, self.total_steps)

    def early_config(self) -> "TrainConfig | None":
        """The layout of the early phase (steps < early_steps): early_envs_per_seed environments, one update per
        environment step, everything else as this config; None without an early phase."""
        if self.early_steps == 0:
            return None
        return self.replace(envs_per_seed=self.early_envs_per_seed, updates_per_vector_step=None, early_steps=0)

    def layout_at(self, steps: int) -> "TrainConfig":
        """The config whose layout (envs_per_seed, updates per vector step) trains from `steps` on."""
        return self.early_config() if steps < self.early_steps else self

    def env_options(self) -> dict[str, int]:
        """Keyword arguments of `envs.make` for this config: only the solver caps it sets (the rest keep the
        environment's defaults)."""
        caps = {"solver_iterations": self.solver_iterations, "ls_iterations": self.ls_iterations}
        return {k: v for k, v in caps.items() if v is not None}

    def compiler_options(self) -> dict[str, int | float | bool | str]:
        """`xla_options` as jax.jit's compiler_options: each value an int, float, bool (true/false) or string."""
        return parse_xla_options(self.xla_options)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    def replace(self, **changes) -> "TrainConfig":
        return from_dict({**self.to_dict(), **changes})


_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}
_HINTS = typing.get_type_hints(TrainConfig)


def _coerce(name: str, value: Any) -> Any:
    hint = _HINTS[name]
    optional = type(None) in typing.get_args(hint)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"config field {name!r} may not be null")
    base = next((a for a in typing.get_args(hint) if a is not type(None)), hint) if optional else hint
    if typing.get_origin(base) is tuple:
        if isinstance(value, str):
            value = [v for v in value.strip("()[] ").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config field {name!r} must be a list of ints, got {value!r}")
        return tuple(_coerce_scalar(name, int, v) for v in value)
    return _coerce_scalar(name, base, value)


def _coerce_scalar(name: str, typ: type, value: Any) -> Any:
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"config field {name!r} must be a bool, got {value!r}")
    if typ is int:
        if isinstance(value, bool):
            raise ConfigError(f"config field {name!r} must be an int, got {value!r}")
        if isinstance(value, int):
            return value
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config field {name!r} must be an int, got {value!r}") from None
        if not math.isfinite(f) or f != int(f):
            raise ConfigError(f"config field {name!r} must be an int, got {value!r}")
        return int(f)
    if typ is float:
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config field {name!r} must be a number, got {value!r}") from None
        if isinstance(value, bool):
            raise ConfigError(f"config field {name!r} must be a number, got {value!r}")
        return f
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"config field {name!r} must be a string, got {value!r}")
        return value
    raise AssertionError(f"unhandled config type {typ} for {name}")


def parse_xla_options(text: str) -> dict[str, int | float | bool | str]:
    """"name=value,name=value" -> {name: value}; ConfigError (field xla_options) for a malformed pair."""
    options: dict[str, int | float | bool | str] = {}
    for pair in (p.strip() for p in text.split(",")):
        if not pair:
            continue
        name, sep, raw = (part.strip() for part in pair.partition("="))
        if not sep or not re.fullmatch(r"xla_[a-z0-9_]+", name) or not raw:
            raise ConfigError(f"config field 'xla_options': {pair!r} is not name=value with an XLA option name "
                              "(xla_...)")
        value: int | float | bool | str = raw
        if raw.lower() in ("true", "false"):
            value = raw.lower() == "true"
        else:
            for typ in (int, float):
                try:
                    value = typ(raw)
                    break
                except ValueError:
                    pass
        options[name] = value
    return options


def validate(cfg: TrainConfig) -> None:
    """Raise ConfigError naming the first impossible field."""
    for name in _FIELDS:
        value = getattr(cfg, name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"config field {name!r} must be finite, got {value!r}")

    def need(cond: bool, name: str, msg: str):
        if not cond:
            raise ConfigError(f"config field {name!r}: {msg} (got {getattr(cfg, name)!r})")

    need(cfg.algo in ALGOS, "algo", f"must be one of {ALGOS}")
    need(cfg.noise in NOISE_KINDS, "noise", f"must be one of {NOISE_KINDS}")
    need(cfg.matmul_precision in MATMUL_PRECISIONS, "matmul_precision", f"must be one of {MATMUL_PRECISIONS}")
    for name in ("seeds", "total_steps", "batch_size", "buffer_size", "eval_every", "eval_episodes",
                 "final_eval_episodes", "eval_group", "episode_length", "envs_per_seed", "t_sim"):
        need(getattr(cfg, name) >= 1, name, "must be >= 1")
    need(cfg.learning_starts >= 0, "learning_starts", "must be >= 0")
    need(0.0 <= cfg.gamma <= 1.0, "gamma", "must be in [0, 1]")
    need(0.0 < cfg.tau <= 1.0, "tau", "must be in (0, 1]")
    need(cfg.learning_rate > 0, "learning_rate", "must be > 0")
    need(cfg.noise_sigma >= 0, "noise_sigma", "must be >= 0")
    need(cfg.noise_dt > 0, "noise_dt", "must be > 0")
    need(0.0 <= cfg.rmsprop_decay < 1.0, "rmsprop_decay", "must be in [0, 1)")
    need(cfg.rmsprop_eps >= 0, "rmsprop_eps", "must be >= 0")
    need(cfg.surrogate_beta > 0, "surrogate_beta", "must be > 0")
    need(cfg.init_gain > 0, "init_gain", "must be > 0")
    need(cfg.scan_unroll >= 0, "scan_unroll", "must be >= 0 (0 = fully unrolled)")
    need(cfg.batch_size <= cfg.replay_capacity, "batch_size",
         f"must not exceed the replay capacity min(buffer_size, total_steps) = {cfg.replay_capacity}")
    need(cfg.updates_per_vector_step is None or cfg.updates_per_vector_step >= 1, "updates_per_vector_step",
         "must be >= 1 or null")
    need(cfg.eval_every % cfg.envs_per_seed == 0, "eval_every", f"must be a multiple of envs_per_seed={cfg.envs_per_seed}")
    need(cfg.total_steps % cfg.eval_every == 0, "total_steps", f"must be a multiple of eval_every={cfg.eval_every}")
    if not (cfg.early_steps and cfg.learning_starts <= cfg.early_steps):  # else only the early layout meets it
        need(cfg.learning_starts % cfg.envs_per_seed == 0, "learning_starts",
             f"must be a multiple of envs_per_seed={cfg.envs_per_seed} (or within an early phase, early_steps)")
    need(cfg.early_steps >= 0, "early_steps", "must be >= 0 (0 = no early phase)")
    need(cfg.early_envs_per_seed >= 1, "early_envs_per_seed", "must be >= 1")
    if cfg.early_steps:
        need(cfg.early_steps % cfg.eval_every == 0, "early_steps", f"must be a multiple of eval_every={cfg.eval_every}")
        need(cfg.early_steps < cfg.total_steps, "early_steps", f"must be below total_steps={cfg.total_steps}")
        need(cfg.eval_every % cfg.early_envs_per_seed == 0, "early_envs_per_seed",
             f"must divide eval_every={cfg.eval_every}")
        need(cfg.learning_starts % cfg.early_envs_per_seed == 0, "early_envs_per_seed",
             f"must divide learning_starts={cfg.learning_starts}")
    need(cfg.learning_starts <= cfg.total_steps, "learning_starts", "must not exceed total_steps")
    need(all(h >= 1 for h in cfg.actor_hidden) and cfg.actor_hidden, "actor_hidden", "must be a non-empty list of positive ints")
    need(all(h >= 1 for h in cfg.critic_hidden) and cfg.critic_hidden, "critic_hidden", "must be a non-empty list of positive ints")
    need(cfg.encoder_rescale in ("per_channel", "shared"), "encoder_rescale", "must be 'per_channel' or 'shared'")
    from jsnn.losses import GRADIENTS
    from jsnn.neurons import KERNELS
    from jsnn.surrogates import SURROGATES

    need(cfg.surrogate in SURROGATES, "surrogate", f"must be one of {sorted(SURROGATES)}")
    need(cfg.neuron_kernel in KERNELS, "neuron_kernel", f"must be one of {list(KERNELS)}")
    parse_xla_options(cfg.xla_options)
    need(cfg.update_schedule in GRADIENTS, "update_schedule", f"must be one of {list(GRADIENTS)}")


def from_dict(values: Mapping[str, Any]) -> TrainConfig:
    """Build a TrainConfig from a mapping; unknown keys and wrong types raise ConfigError naming the key."""
    unknown = sorted(set(values) - set(_FIELDS))
    if unknown:
        raise ConfigError(f"unknown config key(s) {unknown}; known keys: {sorted(_FIELDS)}")
    return TrainConfig(**{k: _coerce(k, v) for k, v in values.items()})


def read_file(path: str | pathlib.Path) -> dict[str, Any]:
    """Read a YAML or JSON config file into a dict (JSON is YAML, so one parser reads both)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ConfigError(f"config file {path} is not valid YAML/JSON: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of keys to values")
    return data


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """`["batch_size=64", "actor_hidden=[64,64]"]` -> dict; values parsed as YAML scalars/lists."""
    out = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        key, raw = pair.split("=", 1)
        try:
            out[key.strip()] = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            problem = getattr(e, "problem", None) or e
            raise ConfigError(f"--set {key.strip()}: {raw!r} is not a YAML value ({problem})") from None
    return out


def preset_path(algo: str, env: str) -> pathlib.Path:
    return CONFIG_DIR / f"{algo}_{env}.yaml"


def load(algo: str, env: str, config_file: str | None = None, overrides: list[str] | None = None,
         preset: bool = True) -> TrainConfig:
    """The study preset for (algo, env) from experiments/configs/, then `config_file`, then `overrides`."""
    values: dict[str, Any] = {"algo": algo, "env": env}
    if preset:
        path = preset_path(algo, env)
        if not path.is_file():
            known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
            raise ConfigError(f"no preset config for algo={algo!r} env={env!r} ({path}); presets: {known}")
        values.update(read_file(path))
    if config_file:
        values.update(read_file(config_file))
    values.update(parse_overrides(overrides or []))
    return from_dict(values)


def save(cfg: TrainConfig, path: str | pathlib.Path) -> None:
    from jsnn.checkpoint import atomic_write_text  # (orbax and jax: not needed to build or check a config)

    atomic_write_text(pathlib.Path(path), json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + "\n")
