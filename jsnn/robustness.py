"""Robustness grids (SPEC section 6): every experiment of the study as ONE batched evaluation.

An experiment is data (:class:`Experiment`: robot, kind, indices, c values, p values, episodes); the
registry :data:`EXPERIMENTS` holds every entry of SPEC section 6's table, and users add their own from a
YAML file (:func:`load_experiments_file`) or a ``key=value`` string (:func:`parse_custom`), including
combined noise + physics (a noise sweep under fixed physics factors, or a physics sweep under fixed noise).

    conds = build_conditions(exp, env.observation_size)            # [unperturbed reference] + the grid
    grid = evaluate_grid(env, agents, conds, M, episodes=15, episode_length=1000, seed=0)
    grid.returns["fsddpg"]                                           # [S, G, E] episode returns

How it runs: (both agents' seeds) x (grid points) x (episodes) environments step together in one jitted
``while_loop`` (it stops once every episode has ended). The lanes of the batch are the (agent, seed) pairs:
environments of every agent step in the same vmapped MJX call, each agent's policy is vmapped over its
seeds' stacked parameters; conditions are a vmapped axis of stacked :class:`envs.SensorNoise` settings and,
for physics grids, of a batched ``mjx.Model`` (:func:`envs.make_batched_model`, one variant per condition,
outer vmap over variants and inner vmap over episodes as in :class:`envs.BatchedEnv`). When the batch
exceeds ``max_batch`` environments the conditions are cut into equal chunks (padded) that ``lax.map`` runs
inside the same program. No Python loop over grid points, seeds or episodes.

Common random numbers: the key of episode ``e`` is derived from (``seed``, ``e``) only (and the condition
index ``g`` with ``independent_conditions=True``), never from the agent or model seed. Every lane (every
agent, every seed) therefore starts episode ``e`` of condition ``g`` from the SAME initial state and sees
the SAME noise draws (standard-normal / uniform numbers) at every step; by default the conditions share
them too, so a zero-noise condition reproduces the unperturbed return exactly and the comparisons between
agents and between conditions are paired. The per-episode key follows :func:`jsnn.evaluate.rollout`
(``k_reset, k_obs = split(key)``; step ``t`` draws from ``fold_in(k_obs, t)``), so one lane of the grid
is exactly ``rollout(..., observe=noise, model=variant)``.

Devices: with several devices the condition axis is sharded over all of them (jsnn.sharding; each device
runs its block of conditions, chunked by ``max_batch`` per device); the episode keys depend on (seed, episode)
only, so the numbers are the one-device numbers up to the chunking's float rounding (identical on CPU).

Reproducibility: the same ``seed``, grid, ``max_batch`` and device give identical numbers. A different chunking
(``max_batch``, and on the CPU the cap ``envs.cpu_batch_limit``) changes float rounding (XLA picks kernels by
batch shape; measured on an H100: at most 1.4e-3 on HalfCheetah returns of 1000 steps; on the CPU, where
chaos amplified it, a flip-prone seed's 15-episode mean moved by up to 10 %, RESULTS.md); every condition of a
grid runs in the same chunk shape and both agents in the same program, so comparisons within a grid stay paired.

Magnitudes M (E19): mean |S_i| of the true observations over unperturbed rollouts of the trained DDPG
models (all seeds), rounded down to the first significant digit, one set per robot used for both agents
(:func:`compute_magnitudes`, cached by :func:`load_or_compute_magnitudes`).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import pathlib
import warnings
from typing import Any, Mapping, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

Params = Any

NOISE_KINDS = ("awgn", "impulse")
PHYSICS_KINDS = ("torso_mass", "stiffness", "friction", "damping", "gravity", "actuator_gain")
KINDS = NOISE_KINDS + PHYSICS_KINDS

# SPEC section 6 grids
AWGN_C = (1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)  # {1e-3..10} + denser
IMPULSE_C = (1.0, 10.0, 100.0, 1000.0)
IMPULSE_P = (0.1, 0.2, 0.3, 0.4, 0.5)
PHYSICS_C = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 1.05, 1.1, 1.25,
             1.5, 2.0, 3.0, 5.0, 7.0, 10.0)  # log grid over [1e-4, 10] plus points around 1

# MuJoCo solver caps of the grids' environments (experiments/robustness.py). Training's 4 iterations reproduce CPU
# MuJoCo's own 100 / 50 exactly on the unperturbed robots, but under E22's factors its solver often stopped short:
# one-step errors up to 1e0 at HalfCheetah stiffness 0.95 or torso mass 10 and 1e-3 on Hopper, none at 8 (BENCHMARKS.md,
# session 32; tests/test_envs_noise_perturb.py).
EVAL_SOLVER_ITERATIONS = 8
EVAL_LS_ITERATIONS = 8

KEY_TAG_EPISODES = 0x5E5  # stream of the grid episodes' keys


class ExperimentError(ValueError):
    """An experiment entry is unknown or impossible."""


# ---------------------------------------------------------------------------------------------- experiments
@dataclasses.dataclass(frozen=True)
class Experiment:
    """One robustness experiment (a grid of conditions for one robot).

    Attributes:
      id: name; results go to ``<out>/<id>.csv``.
      robot: an envs robot ("hopper", "halfcheetah", ...).
      kind: the swept quantity: "awgn" (E20, c scales the variance), "impulse" (E21, grid c x p) or a physics
        factor of :class:`envs.PhysicsVariant` (E22 "torso_mass", "stiffness"; also "friction", "damping",
        "gravity", "actuator_gain").
      indices: observation indices the noise acts on (SPEC section 5 order); noise kinds only.
      c: the grid of c values (noise coefficient, or physics factor).
      p: impulse probabilities (impulse only; the grid is c x p).
      episodes, episode_length: per condition and model.
      physics: fixed physics factors ((name, value), ...) applied to every grid condition (combined runs).
      noise_kind, noise_indices, noise_c, noise_p: fixed sensor noise applied to every grid condition of a
        physics sweep (combined runs); noise_kind "" = none.
      actuators: for kind "actuator_gain": the actuators the factor applies to (empty = all).
      torso_inertia: a torso-mass factor also scales the torso's inertia (a uniformly denser torso,
        envs.PhysicsVariant.scale_torso_inertia); the default, False, changes the mass alone (E22 as written).
      description: free text for tables and figures.
    The unperturbed reference condition (no noise, every factor 1) is always evaluated too.
    """

    id: str
    robot: str
    kind: str
    indices: tuple[int, ...] = ()
    c: tuple[float, ...] = ()
    p: tuple[float, ...] = ()
    episodes: int = 15
    episode_length: int = 1000
    physics: tuple[tuple[str, float], ...] = ()
    noise_kind: str = ""
    noise_indices: tuple[int, ...] = ()
    noise_c: float = 0.0
    noise_p: float = 0.0
    actuators: tuple[int, ...] = ()
    torso_inertia: bool = False
    description: str = ""

    def __post_init__(self):
        validate_experiment(self)

    @property
    def is_noise(self) -> bool:
        return self.kind in NOISE_KINDS

    @property
    def is_2d(self) -> bool:
        return self.kind == "impulse"

    def grid(self) -> list[tuple[float, float]]:
        """The (c, p) grid points in order (p = nan outside impulse); impulse is p-major (rows p, columns c)."""
        if self.kind == "impulse":
            return [(c, p) for p in self.p for c in self.c]
        return [(c, math.nan) for c in self.c]

    def num_conditions(self) -> int:
        return 1 + len(self.grid())

    def fixed_description(self) -> str:
        parts = [f"{k}={v:g}" for k, v in self.physics]
        if self.noise_kind:
            parts.append(f"{self.noise_kind}{list(self.noise_indices)} c={self.noise_c:g}"
                         + (f" p={self.noise_p:g}" if self.noise_kind == "impulse" else ""))
        if self.torso_inertia:
            parts.append("torso inertia scaled with its mass")
        return ", ".join(parts)

    def with_overrides(self, **changes) -> "Experiment":
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["physics"] = {k: v for k, v in self.physics}
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def validate_experiment(e: Experiment) -> None:
    def need(cond, msg):
        if not cond:
            raise ExperimentError(f"experiment {e.id!r}: {msg}")

    import envs

    need(bool(e.id) and all(ch.isalnum() or ch in "-_." for ch in e.id),
         "id must be non-empty and use only letters, digits, '-', '_' and '.'")
    need(e.robot in envs.KNOWN_ENVS, f"unknown robot {e.robot!r}; known: {list(envs.KNOWN_ENVS)}")
    need(e.kind in KINDS, f"unknown kind {e.kind!r}; known: {list(KINDS)}")
    need(len(e.c) >= 1, "needs at least one c value")
    need(all(math.isfinite(c) for c in e.c), "c values must be finite")
    need(e.episodes >= 1 and e.episode_length >= 1, "episodes and episode_length must be >= 1")
    if e.is_noise:
        need(len(e.indices) >= 1, f"{e.kind} needs observation indices")
        need(all(c >= 0 for c in e.c), "noise c values must be >= 0")
        need(not e.noise_kind, "a noise sweep cannot take a fixed noise too (use physics= for combined runs)")
    else:
        need(all(c >= 0 for c in e.c), "physics factors must be >= 0")
        need(e.kind != "torso_mass" or all(c > 0 for c in e.c), "torso_mass factors must be > 0")
        need(not e.indices, "physics sweeps take no observation indices (noise_indices= for fixed noise)")
    if e.kind == "impulse":
        need(len(e.p) >= 1, "impulse needs p values")
        need(all(0.0 <= p <= 1.0 for p in e.p), "impulse p values must be in [0, 1]")
    else:
        need(not e.p, "p values are for impulse grids only")
    need(not e.actuators or e.kind == "actuator_gain", "actuators= is for kind actuator_gain only")
    names = [k for k, _ in e.physics]
    need(len(set(names)) == len(names), "physics factors repeat")
    need(all(k in PHYSICS_KINDS for k in names), f"physics factors must be among {list(PHYSICS_KINDS)}")
    need(e.kind not in names, f"{e.kind} is both swept and fixed")
    need(all(math.isfinite(v) and v >= 0 for _, v in e.physics), "fixed physics factors must be finite, >= 0")
    if e.noise_kind:
        need(e.noise_kind in NOISE_KINDS, f"noise_kind must be one of {list(NOISE_KINDS)}")
        need(len(e.noise_indices) >= 1, "fixed noise needs noise_indices")
        need(e.noise_c >= 0 and 0 <= e.noise_p <= 1, "fixed noise needs noise_c >= 0 and noise_p in [0, 1]")


def _exp(id, robot, kind, indices=(), **kw):
    if kind == "impulse":
        kw.setdefault("c", IMPULSE_C)
        kw.setdefault("p", IMPULSE_P)
    elif kind == "awgn":
        kw.setdefault("c", AWGN_C)
    else:
        kw.setdefault("c", PHYSICS_C)
    return Experiment(id=id, robot=robot, kind=kind, indices=tuple(indices), **kw)


# SPEC section 6's table (indices in section 5's observation order)
EXPERIMENTS: dict[str, Experiment] = {e.id: e for e in [
    _exp("hc-awgn-fronttip", "halfcheetah", "awgn", [1], description="front tip angle"),
    _exp("hc-awgn-back-vel", "halfcheetah", "awgn", [11, 12, 13], description="back leg angular velocities"),
    _exp("hc-awgn-back-angle", "halfcheetah", "awgn", [2, 3], description="back thigh and shin angles"),
    _exp("hc-impulse-back-angle", "halfcheetah", "impulse", [2, 3], description="back thigh and shin angles"),
    _exp("hc-impulse-front-vel", "halfcheetah", "impulse", [14, 15, 16],
         description="front leg angular velocities"),
    _exp("hc-mass", "halfcheetah", "torso_mass", description="torso mass"),
    _exp("hc-stiffness", "halfcheetah", "stiffness", description="joint stiffness (all joints)"),
    _exp("hop-awgn-top-vel", "hopper", "awgn", [7], description="top (torso) angular velocity"),
    _exp("hop-awgn-height-angle", "hopper", "awgn", [0, 1], description="torso height and angle"),
    _exp("hop-awgn-joint-angles", "hopper", "awgn", [2, 3, 4], description="thigh, leg and foot angles"),
    _exp("hop-impulse-height", "hopper", "impulse", [0], description="torso height"),
    _exp("hop-impulse-top-vel", "hopper", "impulse", [7], description="top (torso) angular velocity"),
    _exp("hop-impulse-height-angle", "hopper", "impulse", [0, 1], description="torso height and angle"),
    _exp("hop-mass", "hopper", "torso_mass", description="torso mass"),
]}


def _floats(v) -> tuple[float, ...]:
    if isinstance(v, str):
        v = [x for x in v.replace(";", ",").strip("[]() ").split(",") if x.strip()]
    if isinstance(v, (int, float)):
        v = [v]
    try:
        return tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ExperimentError(f"expected numbers, got {v!r}") from None


def _ints(v) -> tuple[int, ...]:
    if isinstance(v, str):
        v = [x for x in v.replace(";", ",").strip("[]() ").split(",") if x.strip()]
    if isinstance(v, int):
        v = [v]
    out = []
    for x in v:
        try:
            f = float(x)
        except (TypeError, ValueError):
            raise ExperimentError(f"expected integers, got {v!r}") from None
        if not math.isfinite(f) or f != int(f):
            raise ExperimentError(f"expected integers, got {v!r}")
        out.append(int(f))
    return tuple(out)


def _physics(v) -> tuple[tuple[str, float], ...]:
    if not v:
        return ()
    if isinstance(v, str):  # "torso_mass:2,friction:0.5"
        items = []
        for part in v.split(","):
            if not part.strip():
                continue
            if ":" not in part:
                raise ExperimentError(f"physics expects name:factor[,name:factor], got {v!r}")
            k, x = part.split(":", 1)
            items.append((k.strip(), float(x)))
        return tuple(items)
    if isinstance(v, Mapping):
        return tuple((str(k), float(x)) for k, x in v.items())
    return tuple((str(k), float(x)) for k, x in v)


def experiment_from_dict(d: Mapping[str, Any], default_id: Optional[str] = None) -> Experiment:
    """An Experiment from a mapping (YAML entry or parsed --custom string). Missing c / p take the SPEC grid
    of the kind; ``noise: {kind, indices, c, p}`` is accepted for the fixed noise of a physics sweep."""
    d = dict(d)
    fields = {f.name for f in dataclasses.fields(Experiment)}
    noise = d.pop("noise", None)
    if noise:
        if not isinstance(noise, Mapping):
            raise ExperimentError(f"noise must be a mapping {{kind, indices, c, p}}, got {noise!r}")
        for k, v in noise.items():
            d[f"noise_{k}"] = v
    unknown = sorted(set(d) - fields)
    if unknown:
        raise ExperimentError(f"unknown experiment key(s) {unknown}; known: {sorted(fields | {'noise'})}")
    for key in ("robot", "kind"):
        if key not in d:
            raise ExperimentError(f"experiment entry needs {key}= (got {dict(d)})")
    kind = str(d["kind"]).lower()
    out: dict[str, Any] = {"robot": str(d["robot"]).lower(), "kind": kind}
    out["id"] = str(d.get("id") or default_id or f"{out['robot']}-{kind}")
    for k in ("indices", "noise_indices", "actuators"):
        if k in d:
            out[k] = _ints(d[k])
    for k in ("c", "p"):
        if k in d:
            out[k] = _floats(d[k])
    for k in ("episodes", "episode_length"):
        if k in d:
            out[k] = int(d[k])
    for k in ("noise_c", "noise_p"):
        if k in d:
            out[k] = float(d[k])
    if "noise_kind" in d:
        out["noise_kind"] = str(d["noise_kind"] or "").lower()
    if "physics" in d:
        out["physics"] = _physics(d["physics"])
    if "description" in d:
        out["description"] = str(d["description"])
    if "torso_inertia" in d:
        out["torso_inertia"] = _bool("torso_inertia", d["torso_inertia"])
    try:
        return _exp(out.pop("id"), out.pop("robot"), out.pop("kind"), out.pop("indices", ()), **out)
    except TypeError as err:
        raise ExperimentError(str(err)) from None


def _bool(name: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "1", "yes"):
        return True
    if text in ("false", "0", "no"):
        return False
    raise ExperimentError(f"{name} must be true or false, got {value!r}")


def parse_custom(text: str, number: int = 0) -> Experiment:
    """``"robot=hopper kind=awgn indices=0,1 c=0.1,1 [p=..] [id=..] [episodes=..] [episode_length=..]
    [physics=torso_mass:2,friction:0.5] [noise_kind=awgn noise_indices=7 noise_c=0.1 noise_p=0]
    [torso_inertia=true]"``."""
    d: dict[str, Any] = {}
    for token in text.split():
        if "=" not in token:
            raise ExperimentError(f"--custom expects key=value tokens, got {token!r} in {text!r}")
        k, v = token.split("=", 1)
        d[k.strip()] = v.strip()
    idx = "-".join(str(i) for i in _ints(d.get("indices", ""))) if d.get("indices") else ""
    default = f"custom-{d.get('robot', 'x')}-{d.get('kind', 'x')}" + (f"-{idx}" if idx else "") + \
        (f"-{number}" if number else "")
    return experiment_from_dict(d, default_id=default)


def load_experiments_file(path: str | pathlib.Path) -> list[Experiment]:
    """Experiments from a YAML file: a list of entries, or ``{experiments: [...]}``."""
    import yaml

    path = pathlib.Path(path)
    if not path.is_file():
        raise ExperimentError(f"experiments file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or []
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ExperimentError(f"{path} is not valid YAML: {e}") from None
    if isinstance(data, Mapping):
        data = data.get("experiments", [])
    if not isinstance(data, list) or not all(isinstance(d, Mapping) for d in data):
        raise ExperimentError(f"{path}: expected a list of experiment entries, each a mapping (or experiments: [...])")
    return [experiment_from_dict(d, default_id=f"{path.stem}-{i}") for i, d in enumerate(data)]


# ---------------------------------------------------------------------------------------------- conditions
@dataclasses.dataclass(frozen=True)
class Condition:
    """One grid point: what the agent sees (noise) and the physics it acts in (variant)."""

    c: float
    p: float
    noise: Any  # envs.SensorNoise
    variant: Any  # envs.PhysicsVariant
    unperturbed: bool


def _variant(env, factors: Mapping[str, float], actuators: Sequence[int] = (), torso_inertia: bool = False):
    import envs

    kw = dict(factors, scale_torso_inertia=torso_inertia)
    if "actuator_gain" in kw and actuators:
        gains = np.ones(env.action_size)
        gains[list(actuators)] = kw["actuator_gain"]
        kw["actuator_gain"] = tuple(float(g) for g in gains)
    return envs.PhysicsVariant(**kw)


def build_conditions(exp: Experiment, env) -> list[Condition]:
    """[unperturbed reference] + one Condition per grid point of ``exp`` (in :meth:`Experiment.grid` order).

    Warns (envs.warn_if_noop) where a physics factor cannot change the robot, e.g. Hopper stiffness."""
    import envs

    d = env.observation_size
    for idx in (exp.indices, exp.noise_indices):
        if idx and (min(idx) < 0 or max(idx) >= d):
            raise ExperimentError(f"experiment {exp.id!r}: indices {list(idx)} out of range for {exp.robot} "
                                  f"(observation size {d})")
    if exp.actuators and (min(exp.actuators) < 0 or max(exp.actuators) >= env.action_size):
        raise ExperimentError(f"experiment {exp.id!r}: actuators {list(exp.actuators)} out of range "
                              f"({env.action_size} actuators)")
    fixed = dict(exp.physics)
    if exp.noise_kind == "awgn":
        fixed_noise = envs.SensorNoise.awgn(exp.noise_indices, exp.noise_c, d)
    elif exp.noise_kind == "impulse":
        fixed_noise = envs.SensorNoise.impulse(exp.noise_indices, exp.noise_c, exp.noise_p, d)
    else:
        fixed_noise = envs.SensorNoise.none(d)
    ref_c = 0.0 if exp.is_noise else 1.0
    ref_p = 0.0 if exp.kind == "impulse" else math.nan
    conds = [Condition(ref_c, ref_p, envs.SensorNoise.none(d), envs.PhysicsVariant(), True)]
    for c, p in exp.grid():
        if exp.kind == "awgn":
            noise, variant = envs.SensorNoise.awgn(exp.indices, c, d), _variant(env, fixed, (), exp.torso_inertia)
        elif exp.kind == "impulse":
            noise = envs.SensorNoise.impulse(exp.indices, c, p, d)
            variant = _variant(env, fixed, (), exp.torso_inertia)
        else:
            noise, variant = fixed_noise, _variant(env, {**fixed, exp.kind: c}, exp.actuators, exp.torso_inertia)
        conds.append(Condition(float(c), float(p), noise, variant, False))
    variants = [cd.variant for cd in conds[1:]]
    if any(not v.is_identity() for v in variants):
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            with warnings.catch_warnings(record=True) as caught:
                envs.warn_if_noop(env, variants)
        for w in caught:
            warnings.warn(f"experiment {exp.id!r}: {w.message}", UserWarning, stacklevel=2)
    return conds


# ---------------------------------------------------------------------------------------------- agents
@dataclasses.dataclass(frozen=True)
class EvalAgent:
    """A named agent with its seeds' stacked actor parameters [S, ...] (``seed_ids`` label the rows)."""

    name: str
    agent: Any  # jsnn.agents.Agent
    params: Params
    seed_ids: tuple[int, ...]

    @property
    def num_seeds(self) -> int:
        return len(self.seed_ids)

    @classmethod
    def from_models(cls, models, name: Optional[str] = None) -> "EvalAgent":
        """From a jsnn.models.TrainedModels."""
        return cls(name or models.config.algo, models.agent, models.actor_params, tuple(models.seed_ids))


def _num_rows(params) -> int:
    return int(jax.tree_util.tree_leaves(params)[0].shape[0])


# ---------------------------------------------------------------------------------------------- the program
def episode_keys(seed: int, num_conditions: int, episodes: int, independent_conditions: bool = False):
    """Keys [G, E, 2] of the grid episodes: from (seed, episode) only, shared by every condition unless
    ``independent_conditions`` (then also from the condition index); never from agent or model seed."""
    base = jax.random.fold_in(jax.random.PRNGKey(int(seed)), KEY_TAG_EPISODES)
    ep = jax.vmap(lambda e: jax.random.fold_in(base, e))(jnp.arange(episodes))  # [E, 2]
    if not independent_conditions:
        return jnp.broadcast_to(ep, (num_conditions,) + ep.shape)
    return jax.vmap(lambda g: jax.vmap(lambda k: jax.random.fold_in(k, g))(ep))(jnp.arange(num_conditions))


def make_grid_program(env, agents: Sequence[Any], episode_length: int, trace: bool = False, mesh=None):
    """The jitted grid evaluation ``program(params, noise, model, keys, mags, chunk)`` (``chunk`` static).

    With a device ``mesh`` (jsnn.sharding) the condition axis G is sharded over its devices (G a multiple of
    devices x chunk): each device runs this program on its block of conditions (its own chunks and early stop).

    ``agents``: jsnn Agents (one per lane group); ``params``: a tuple of their stacked parameters [S_a, ...];
    ``noise``: stacked SensorNoise [G]; ``model``: batched mjx.Model [G] or None (the base model for all);
    ``keys`` [G, E, 2]; ``mags`` [d]; ``chunk`` (static): conditions per chunk, G a multiple of it.
    Returns dict with ``returns`` and ``lengths`` [L, G, E] over lanes L = sum_a S_a (agent-major),
    ``noise_sum`` [L, G, E, d] (sum over the loop's steps of what the agent saw minus the true observation: a
    cheap fingerprint of the noise draws, equal across lanes up to rounding for AWGN), ``steps_run`` [L, G, E]
    (steps the loop ran for that chunk: it stops once every episode of the chunk has ended); with
    ``trace`` also ``true_obs`` and ``seen_obs`` [T, L, G, E, d] (tests and diagnostics; fixed T steps).
    """
    from envs.noise import apply_sensor_noise

    T = int(episode_length)
    d, n_act = env.observation_size, env.action_size

    def policies(params, seen):  # seen [L, Gc, E, d] -> actions [L, Gc, E, n_act]
        out, l0 = [], 0
        for agent, p in zip(agents, params):
            s = _num_rows(p)
            o = seen[l0:l0 + s]
            flat = o.reshape(s, -1, d)
            a = jax.vmap(lambda q, x, ag=agent: ag.act(q, x)[0])(p, flat)
            out.append(a.reshape(o.shape[:-1] + (n_act,)))
            l0 += s
        return jnp.concatenate(out, axis=0)

    def reset(key, model):
        return env.reset(jax.random.split(key)[0], model)

    reset_ge = jax.vmap(jax.vmap(reset, in_axes=(0, None)), in_axes=(0, 0))
    step_lge = jax.vmap(jax.vmap(jax.vmap(env.step, in_axes=(0, 0, None)), in_axes=(0, 0, 0)),
                        in_axes=(0, 0, None))
    noise_lge = jax.vmap(jax.vmap(jax.vmap(apply_sensor_noise, in_axes=(0, 0, None, None)),
                                  in_axes=(0, 0, 0, None)), in_axes=(None, 0, None, None))

    def run_chunk(params, noise, model, keys, mags):  # noise [Gc], model [Gc] | None, keys [Gc, E]
        L = sum(_num_rows(p) for p in params)
        k_obs = jax.vmap(jax.vmap(lambda k: jax.random.split(k)[1]))(keys)
        state0 = reset_ge(keys, model)
        state = jax.tree.map(lambda x: jnp.broadcast_to(x, (L,) + x.shape), state0)
        shape = (L,) + keys.shape[:2]
        carry = dict(t=jnp.zeros((), jnp.int32), state=state, alive=jnp.ones(shape, jnp.float32),
                     ret=jnp.zeros(shape, jnp.float32), length=jnp.zeros(shape, jnp.int32),
                     noise_sum=jnp.zeros(shape + (d,), jnp.float32))
        if trace:
            carry["true_obs"] = jnp.zeros((T,) + shape + (d,), jnp.float32)
            carry["seen_obs"] = jnp.zeros((T,) + shape + (d,), jnp.float32)

        def cond(c):
            if trace:  # fixed length: the trace covers every step
                return c["t"] < T
            return (c["t"] < T) & jnp.any(c["alive"] > 0)

        def body(c):
            t, state, alive = c["t"], c["state"], c["alive"]
            kt = jax.vmap(jax.vmap(lambda k: jax.random.fold_in(k, t)))(k_obs)
            obs = state.obs
            seen = noise_lge(kt, obs, noise, mags)
            action = policies(params, seen)
            nxt = step_lge(state, action, model)
            live = alive > 0
            out = dict(c, t=t + 1, state=nxt,
                       ret=c["ret"] + alive * jnp.where(live, nxt.reward, 0.0),
                       length=c["length"] + live.astype(jnp.int32),
                       alive=alive * (1.0 - nxt.done),
                       noise_sum=c["noise_sum"] + (seen - obs))
            if trace:
                out["true_obs"] = c["true_obs"].at[t].set(obs)
                out["seen_obs"] = c["seen_obs"].at[t].set(seen)
            return out

        final = jax.lax.while_loop(cond, body, carry)
        res = {"returns": final["ret"], "lengths": final["length"], "noise_sum": final["noise_sum"],
               "steps_run": jnp.broadcast_to(final["t"], shape)}
        if trace:
            res["true_obs"], res["seen_obs"] = final["true_obs"], final["seen_obs"]
        return res

    def program(params, noise, model, keys, mags, chunk):
        G = keys.shape[0]
        n = G // chunk
        split = lambda x: x.reshape((n, chunk) + x.shape[1:])
        xs = (jax.tree.map(split, noise), jax.tree.map(split, model), split(keys))
        out = jax.lax.map(lambda x: run_chunk(params, x[0], x[1], x[2], mags), xs)  # leaves [n, ..., chunk, ...]

        def merge(x, axis):  # [n, (T,) L, chunk, E, ...] -> [(T,) L, n * chunk, E, ...]
            x = jnp.moveaxis(x, 0, axis)
            return x.reshape(x.shape[:axis] + (n * chunk,) + x.shape[axis + 2:])

        return {k: merge(v, 2 if k.endswith("_obs") else 1) for k, v in out.items()}

    if mesh is None:
        return jax.jit(program, static_argnums=(5,))
    from jax.sharding import PartitionSpec as P

    from jsnn.sharding import AXIS, shard_jit

    out_specs = {k: P(None, AXIS) for k in ("returns", "lengths", "noise_sum", "steps_run")}
    if trace:
        out_specs.update({k: P(None, None, AXIS) for k in ("true_obs", "seen_obs")})
    return shard_jit(program, mesh, in_specs=(P(), P(AXIS), P(AXIS), P(AXIS), P()), out_specs=out_specs,
                     static_argnums=(5,))


@dataclasses.dataclass
class GridResult:
    """Per-agent episode returns and lengths [S_a, G, E] (condition 0 is the unperturbed reference)."""

    returns: dict[str, np.ndarray]
    lengths: dict[str, np.ndarray]
    seed_ids: dict[str, tuple[int, ...]]
    chunk: int
    num_chunks: int
    batch: int
    seconds: float  # the compiled program's run (the last of ``timing_repeat`` runs), compilation excluded
    noise_sum: Optional[dict[str, np.ndarray]] = None  # [S_a, G, E, d]
    steps_run: Optional[dict[str, np.ndarray]] = None  # [S_a, G, E]
    trace: Optional[dict[str, dict[str, np.ndarray]]] = None
    batched_env_steps: int = 0  # environment steps the program executed (dead lanes and padding included)
    devices: int = 1  # the devices the conditions were sharded over
    compile_seconds: float = 0.0  # tracing, lowering and compiling the program for this batch (0: reused)

    @property
    def live_env_steps(self) -> int:
        return int(sum(int(v.sum()) for v in self.lengths.values()))

    def steps_per_s(self, steps: int) -> float:
        """``steps`` (live or batched env steps) over the grid's wall-clock ``seconds``."""
        return steps / max(self.seconds, 1e-9)

    @property
    def agents(self) -> list[str]:
        return list(self.returns)


def chunking(num_conditions: int, lanes: int, episodes: int, max_batch: Optional[int]) -> tuple[int, int]:
    """(conditions per chunk, number of chunks) so that lanes x chunk x episodes <= max_batch (at least one
    condition per chunk), chunks as equal as possible."""
    per = lanes * episodes
    cap = num_conditions if not max_batch else max(1, int(max_batch) // per)
    n = math.ceil(num_conditions / max(1, min(cap, num_conditions)))
    return math.ceil(num_conditions / n), n


def backend_max_batch(env, lanes: int, episodes: int, max_batch: Optional[int]) -> Optional[int]:
    """``max_batch``, capped where ``envs.applicable_batch_limit(env)`` applies (MJX on the CPU backend: jaxlib's
    batched-LAPACK deadlock, envs/cpu_batch.py); ValueError there if one condition alone (lanes x episodes) is
    above the cap."""
    import envs

    limit = envs.applicable_batch_limit(env)
    if limit is None:
        return max_batch
    envs.check_cpu_batch(env, lanes * episodes, "one grid condition (seeds x episodes)",
                         "use fewer episodes or model seeds per run")
    return min(int(max_batch), limit) if max_batch else limit


_PROGRAMS: dict[Any, Any] = {}
_EXECUTABLES: dict[Any, Any] = {}  # compiled grid programs by (program, argument shapes, chunk)


def _program_for(env, agents, episode_length, trace, mesh=None):
    key = (id(env), tuple(id(a.agent) for a in agents), int(episode_length), bool(trace), mesh)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = (make_grid_program(env, [a.agent for a in agents], episode_length, trace, mesh), env,
                          [a.agent for a in agents])  # keep the objects alive so ids stay unique
    return _PROGRAMS[key][0]


def _compiled(program, args, chunk: int):
    """(the executable of ``program`` for ``args`` and ``chunk``, seconds spent compiling it: 0 if an earlier grid
    of the same shapes compiled it). Compiling ahead of the call lets a grid's time exclude compilation without
    running the grid twice."""
    import time

    leaves, tree = jax.tree.flatten(args)
    key = (id(program), tree, tuple((x.shape, str(x.dtype), str(getattr(x, "sharding", None))) for x in leaves),
           chunk)
    if key in _EXECUTABLES:
        return _EXECUTABLES[key][0], 0.0
    t0 = time.perf_counter()
    executable = program.lower(*args, chunk).compile()
    _EXECUTABLES[key] = (executable, program)  # keep the program alive so its id stays unique
    return executable, time.perf_counter() - t0


def evaluate_grid(env, agents: Sequence[EvalAgent], conditions: Sequence[Condition], magnitudes,
                  *, episodes: int, episode_length: int, seed: int = 0, max_batch: Optional[int] = None,
                  independent_conditions: bool = False, trace: bool = False,
                  timing_repeat: int = 1, shard: bool = True) -> GridResult:
    """Evaluate every seed of every agent on every condition for ``episodes`` episodes in one program.

    The program is compiled before it runs (``compile_seconds``; 0 where an earlier grid of the same shapes did),
    so ``seconds`` is the run alone; ``timing_repeat`` > 1 runs it again and reports the last run's seconds.
    With several devices the conditions are sharded over all of them (``shard=False`` or JSNN_SHARDING=0: one
    device): each device takes ceil(G / devices) conditions (padded with copies of the last one, dropped),
    chunked by ``max_batch`` per device (on the CPU backend by at most ``envs.cpu_batch_limit(env)``, which
    keeps clear of jaxlib's batched-LAPACK deadlock, envs/cpu_batch.py); ``num_chunks`` counts the chunks of all
    devices, ``batch`` is one chunk's environments on one device."""
    import time

    import envs

    from jsnn import sharding

    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise ValueError(f"agent names must be unique, got {names}")
    G, E = len(conditions), int(episodes)
    lanes = sum(a.num_seeds for a in agents)
    mesh = sharding.data_mesh(shard)
    D = sharding.mesh_size(mesh)
    chunk, n = chunking(math.ceil(G / D), lanes, E, backend_max_batch(env, lanes, E, max_batch))  # per device
    pad = D * chunk * n - G
    padded = list(conditions) + [conditions[-1]] * pad
    noise = envs.stack_noise([cd.noise for cd in padded])
    if all(cd.variant.is_identity() for cd in padded):
        model = None
    else:
        model = envs.make_batched_model(env, [cd.variant for cd in padded])
    keys = episode_keys(seed, G, E, independent_conditions)
    keys = jnp.concatenate([keys, jnp.broadcast_to(keys[-1:], (pad,) + keys.shape[1:])]) if pad else keys
    mags = jnp.asarray(np.asarray(magnitudes, np.float32))
    if mags.shape != (env.observation_size,):
        raise ValueError(f"magnitudes must have shape ({env.observation_size},), got {mags.shape}")
    params = tuple(jax.tree.map(jnp.asarray, a.params) for a in agents)
    if mesh is not None:
        params = sharding.put_replicated(params, mesh)
        noise, model, keys = sharding.put_sharded((noise, model, keys), mesh)
    program = _program_for(env, agents, episode_length, trace, mesh)
    args = (params, noise, model, keys, mags)
    executable, compile_seconds = _compiled(program, args, chunk)
    for _ in range(max(1, int(timing_repeat))):
        t0 = time.perf_counter()
        out = jax.block_until_ready(executable(*args))
        seconds = time.perf_counter() - t0
    out = {k: sharding.to_host(v) for k, v in out.items()}
    batched_steps = int(out["steps_run"][0, ::chunk, 0].astype(np.int64).sum()) * lanes * chunk * E
    returns, lengths, nsum, steps, tr = {}, {}, {}, {}, ({} if trace else None)
    l0 = 0
    for a in agents:
        sl = slice(l0, l0 + a.num_seeds)
        returns[a.name] = out["returns"][sl, :G]
        lengths[a.name] = out["lengths"][sl, :G]
        nsum[a.name] = out["noise_sum"][sl, :G]
        steps[a.name] = out["steps_run"][sl, :G]
        if trace:
            tr[a.name] = {k: out[k][:, sl, :G] for k in ("true_obs", "seen_obs")}
        l0 += a.num_seeds
    return GridResult(returns, lengths, {a.name: a.seed_ids for a in agents}, chunk, D * n, lanes * chunk * E,
                      seconds, nsum, steps, tr, batched_steps, D, compile_seconds)


# ---------------------------------------------------------------------------------------------- magnitudes
def compute_magnitudes(env, agent, params, *, episodes: int, episode_length: int, seed: int = 0) -> dict:
    """E19 from unperturbed rollouts of ``agent`` (the trained DDPG) with its stacked parameters [S, ...]:
    m_i = mean |S_i| over every step of every episode of every seed, M_i = m_i rounded down to the first
    significant digit. The rollouts are jsnn.evaluate's (``make_evaluator``) with the grid's episode keys, so
    their returns equal the grid's unperturbed condition for the same models (a cross-check of the grid
    program). Returns {"magnitudes": M, "mean_abs": m (numpy [d]), "returns": [S, E], "return_mean"}."""
    from envs.noise import round_down_first_digit
    from jsnn.evaluate import make_evaluator, summarise_bounds

    S = _num_rows(params)
    keys = episode_keys(seed, 1, episodes)[0]  # the grid's episode keys: returns = the grid's reference
    keys = jnp.broadcast_to(keys, (S,) + keys.shape)
    res = make_evaluator(env, agent, episode_length)(jax.tree.map(jnp.asarray, params), keys)
    mean_abs = np.asarray(summarise_bounds(res)["mean_abs"], np.float64)
    returns = np.asarray(res.episode_return)
    return {"magnitudes": round_down_first_digit(mean_abs), "mean_abs": mean_abs, "returns": returns,
            "return_mean": float(np.mean(returns))}


def params_digest(params) -> str:
    """SHA-256 of a parameter pytree's leaves (shapes, dtypes and values): which models a cached file came from."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def magnitudes_path(out_dir, robot: str) -> pathlib.Path:
    return pathlib.Path(out_dir) / f"magnitudes_{robot}.json"


def load_or_compute_magnitudes(out_dir, robot: str, env, ddpg: Optional[EvalAgent], *, episodes: int = 15,
                               episode_length: int = 1000, seed: int = 0, source: str = "",
                               recompute: bool = False, log=print) -> np.ndarray:
    """M for ``robot`` from ``<out_dir>/magnitudes_<robot>.json``, computed (and cached) from the DDPG models'
    unperturbed rollouts when missing, when ``recompute``, or when the cached file came from other models (with
    ``ddpg`` given: other parameters, by their digest; without: another ``source``) or other rollouts (episodes,
    length, seed, ``env``'s solver caps; a file without one of these fields is taken as matching it)."""
    path = magnitudes_path(out_dir, robot)
    digest = None if ddpg is None else params_digest(ddpg.params)
    solver = [int(env.mj_model.opt.iterations), int(env.mj_model.opt.ls_iterations)]  # the rollouts' caps
    if path.is_file() and not recompute:
        cached = json.loads(path.read_text())
        if digest is not None:
            same_source = cached.get("params_sha256") == digest
        else:
            same_source = not source or not cached.get("source") or cached.get("source") == source
        same_protocol = (cached.get("episodes", episodes) == episodes
                         and cached.get("episode_length", episode_length) == episode_length
                         and cached.get("seed", seed) == seed and cached.get("solver", solver) == solver)
        if (cached.get("robot") == robot and same_source and same_protocol
                and len(cached["magnitudes"]) == env.observation_size):
            log(f"magnitudes M for {robot} from {path}")
            return np.asarray(cached["magnitudes"], np.float64)
        log(f"{path} was computed from other models or rollouts ({cached.get('source')}, "
            f"{cached.get('episodes')} x {cached.get('episode_length')} steps, seed {cached.get('seed')}, solver caps "
            f"{cached.get('solver')}); recomputing")
    if ddpg is None:
        raise ValueError(f"no magnitudes for {robot}: {path} does not exist and no DDPG models are loaded to "
                         f"compute them from (E19 uses the trained DDPG); pass DDPG models with --models or "
                         f"--magnitudes FILE")
    m = compute_magnitudes(env, ddpg.agent, ddpg.params, episodes=episodes, episode_length=episode_length,
                           seed=seed)
    if np.any(m["magnitudes"] == 0):
        warnings.warn(f"{robot}: magnitudes M_i = 0 at indices {np.flatnonzero(m['magnitudes'] == 0).tolist()} "
                      f"(mean |S_i| is 0 there): noise on them does nothing", UserWarning, stacklevel=2)
    doc = {"robot": robot, "magnitudes": m["magnitudes"].tolist(), "mean_abs": m["mean_abs"].tolist(),
           "source": source, "agent": ddpg.name, "seeds": list(ddpg.seed_ids), "params_sha256": digest,
           "episodes": int(episodes),
           "episode_length": int(episode_length), "seed": int(seed), "solver": solver,
           "unperturbed_return_mean": m["return_mean"], "unperturbed_returns": m["returns"].tolist(),
           "rule": "E19: M_i = mean |S_i| over unperturbed DDPG rollouts, rounded down to the first significant digit"}
    from jsnn.checkpoint import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
    log(f"magnitudes M for {robot} computed from {ddpg.name} ({len(ddpg.seed_ids)} seeds x {episodes} episodes)"
        f" -> {path}")
    return m["magnitudes"]


# ---------------------------------------------------------------------------------------------- tables
CSV_COLUMNS = ("experiment", "robot", "kind", "fixed", "agent", "seed", "condition", "c", "p", "unperturbed",
               "episodes", "return_mean", "return_std", "relative", "length_mean", "episode_returns")
SUMMARY_COLUMNS = ("experiment", "robot", "kind", "fixed", "agent", "condition", "c", "p", "unperturbed",
                   "seeds", "return_mean", "return_std", "relative_mean", "relative_std", "episode_std_mean",
                   "length_mean")


def _fmt(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return "" if math.isnan(x) else f"{float(x):.9g}"
    return str(x)


def relative_returns(returns: np.ndarray) -> np.ndarray:
    """[S, G] per-seed mean return of each condition divided by the same seed's unperturbed mean return
    (condition 0); nan where that is 0."""
    mean = returns.mean(axis=-1)
    ref = mean[:, :1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ref != 0, mean / np.where(ref != 0, ref, 1.0), np.nan)


def result_rows(exp: Experiment, conditions: Sequence[Condition], grid: GridResult) -> list[dict]:
    """One row per (agent, seed, condition) with the CSV_COLUMNS."""
    rows = []
    for name in grid.agents:
        R, Ln = grid.returns[name], grid.lengths[name]
        rel = relative_returns(R)
        for s, sid in enumerate(grid.seed_ids[name]):
            for g, cd in enumerate(conditions):
                rows.append({"experiment": exp.id, "robot": exp.robot, "kind": exp.kind,
                             "fixed": exp.fixed_description(), "agent": name, "seed": int(sid), "condition": g,
                             "c": cd.c, "p": cd.p, "unperturbed": cd.unperturbed, "episodes": R.shape[-1],
                             "return_mean": float(R[s, g].mean()), "return_std": float(R[s, g].std()),
                             "relative": float(rel[s, g]), "length_mean": float(Ln[s, g].mean()),
                             "episode_returns": ";".join(_fmt(float(x)) for x in R[s, g])})
    return rows


def summary_rows(exp: Experiment, conditions: Sequence[Condition], grid: GridResult) -> list[dict]:
    """One row per (agent, condition): mean +- std over seeds of the per-seed mean (and relative) return."""
    rows = []
    for name in grid.agents:
        R, Ln = grid.returns[name], grid.lengths[name]
        mean = R.mean(-1)
        rel = relative_returns(R)
        for g, cd in enumerate(conditions):
            rows.append({"experiment": exp.id, "robot": exp.robot, "kind": exp.kind,
                         "fixed": exp.fixed_description(), "agent": name, "condition": g, "c": cd.c, "p": cd.p,
                         "unperturbed": cd.unperturbed, "seeds": R.shape[0],
                         "return_mean": float(mean[:, g].mean()), "return_std": float(mean[:, g].std()),
                         "relative_mean": float(np.nanmean(rel[:, g])) if np.any(np.isfinite(rel[:, g]))
                         else math.nan,
                         "relative_std": float(np.nanstd(rel[:, g])) if np.any(np.isfinite(rel[:, g]))
                         else math.nan,
                         "episode_std_mean": float(R[:, g].std(-1).mean()), "length_mean": float(Ln[:, g].mean())})
    return rows


def write_csv(path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r[c]) for c in columns])
    tmp.replace(path)
    return path


def read_csv(path) -> list[dict[str, str]]:
    with pathlib.Path(path).open() as f:
        return list(csv.DictReader(f))


def read_summary(path) -> list[dict[str, Any]]:
    """A `<id>_summary.csv` back as typed rows (as `summary_rows` makes them): c and p floats (nan where empty),
    unperturbed a bool, counts ints, the statistics floats (nan where empty)."""
    rows = []
    for r in read_csv(path):
        try:
            t = dict(r, condition=int(r["condition"]), seeds=int(r["seeds"]), unperturbed=r["unperturbed"] == "1")
            for k in ("c", "p", "return_mean", "return_std", "relative_mean", "relative_std", "episode_std_mean",
                      "length_mean"):
                t[k] = float(r[k]) if r[k] != "" else math.nan
        except (KeyError, ValueError) as e:
            raise ExperimentError(f"{path}: not a robustness summary CSV ({e!r})") from None
        rows.append(t)
    return rows


# ---------------------------------------------------------------------------------------------- figures
def _xlabel(exp: Experiment, short: bool = False) -> str:
    """The x axis of an experiment's curves (`short`: for an overview panel)."""
    p = max(exp.p) if exp.p else ""
    if exp.kind == "awgn":
        return "AWGN c" if short else "c (noise variance = c * M_i)"
    if exp.kind == "impulse":
        return f"impulse c (p = {p})" if short else f"c (impulse amplitude c * M_i), p = {p}"
    return f"{exp.kind} factor c"


def overview_figure(experiments: Sequence[Experiment], out_dir) -> Optional[pathlib.Path]:
    """`overview.png` in `out_dir`: the relative-return curves of every experiment of `experiments` whose
    `<id>_summary.csv` is there, one panel each (impulse grids: the curve at the largest p, as in `figures`);
    None where fewer than two are."""
    from jsnn import plotting

    out_dir = pathlib.Path(out_dir)
    panels = []
    for exp in experiments:
        path = out_dir / f"{exp.id}_summary.csv"
        if path.is_file():
            panels.append((exp.id, _xlabel(exp, short=True), curve_points(exp, read_summary(path))))
    if len(panels) < 2:
        return None
    fig = plotting.robustness_overview_figure(panels)
    path = out_dir / "overview.png"
    fig.savefig(path, dpi=110)
    plotting.plt.close(fig)
    return path


def curve_points(exp: Experiment, summary: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per agent, the points of the curves over c (c, mean, std, relative, relative_std; sorted by c) and the
    unperturbed reference (mean, std). 2-D grids: the curve at the largest p. A physics sweep includes the
    reference as its point at factor 1, unless every condition also carries fixed noise or other fixed factors
    (combined runs: there the reference is not a point of the sweep)."""
    curves = {}
    for a in dict.fromkeys(r["agent"] for r in summary):
        rows = [r for r in summary if r["agent"] == a]
        ref = next(r for r in rows if r["unperturbed"])
        pts = [r for r in rows if not r["unperturbed"]]
        if exp.is_2d:
            pts = [r for r in pts if r["p"] == max(exp.p)]
        if not exp.is_noise and not exp.physics and not exp.noise_kind:
            pts = pts + [ref]
        pts = sorted(pts, key=lambda r: r["c"])
        curves[a] = {k: np.array([r[src] for r in pts]) for k, src in
                     (("c", "c"), ("mean", "return_mean"), ("std", "return_std"),
                      ("relative", "relative_mean"), ("relative_std", "relative_std"))}
        curves[a]["reference"] = (ref["return_mean"], ref["return_std"])
    return curves


def figures(exp: Experiment, summary: Sequence[Mapping[str, Any]], out_dir) -> list[pathlib.Path]:
    """Curves over c (absolute and relative, shaded std over seeds) and, for impulse, p x c heatmaps."""
    from jsnn import plotting

    out_dir = pathlib.Path(out_dir)
    agents = list(dict.fromkeys(r["agent"] for r in summary))
    title = f"{exp.id}: {exp.robot} {exp.kind}" + (f" {list(exp.indices)}" if exp.indices else "") + \
        (f" ({exp.fixed_description()})" if exp.fixed_description() else "")
    paths = []
    if exp.is_2d:
        grids = {}
        for a in agents:
            rows = [r for r in summary if r["agent"] == a and not r["unperturbed"]]
            mean = np.full((len(exp.p), len(exp.c)), np.nan)
            rel = np.full_like(mean, np.nan)
            for r in rows:
                i, j = exp.p.index(r["p"]), exp.c.index(r["c"])
                mean[i, j], rel[i, j] = r["return_mean"], r["relative_mean"]
            grids[a] = {"mean": mean, "relative": rel}
        fig = plotting.robustness_heatmaps_figure(grids, exp.c, exp.p, title=title)
        paths.append(out_dir / f"{exp.id}_heatmap.png")
        fig.savefig(paths[-1], dpi=120)
        plotting.plt.close(fig)
    curves = curve_points(exp, summary)
    fig = plotting.robustness_curves_figure(curves, xlabel=_xlabel(exp), title=title,
                                            reference_line=exp.is_noise)
    paths.append(out_dir / f"{exp.id}.png")
    fig.savefig(paths[-1], dpi=120)
    plotting.plt.close(fig)
    return paths


# ---------------------------------------------------------------------------------------------- one experiment
@dataclasses.dataclass
class ExperimentResult:
    experiment: Experiment
    conditions: list[Condition]
    grid: GridResult
    csv: pathlib.Path
    summary_csv: pathlib.Path
    figures: list[pathlib.Path]
    env_steps: int


def run_experiment(exp: Experiment, env, agents: Sequence[EvalAgent], magnitudes, out_dir, *, seed: int = 0,
                   max_batch: Optional[int] = None, independent_conditions: bool = False,
                   make_figures: bool = True, timing_repeat: int = 1, log=print) -> ExperimentResult:
    """Evaluate ``exp`` (one program), write ``<out_dir>/<id>.csv``, ``<id>_summary.csv`` and the figures."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    conds = build_conditions(exp, env)
    grid = evaluate_grid(env, agents, conds, magnitudes, episodes=exp.episodes,
                         episode_length=exp.episode_length, seed=seed, max_batch=max_batch,
                         independent_conditions=independent_conditions, timing_repeat=timing_repeat)
    steps = grid.live_env_steps
    rows = result_rows(exp, conds, grid)
    summ = summary_rows(exp, conds, grid)
    csv_path = write_csv(out_dir / f"{exp.id}.csv", rows, CSV_COLUMNS)
    sum_path = write_csv(out_dir / f"{exp.id}_summary.csv", summ, SUMMARY_COLUMNS)
    figs = figures(exp, summ, out_dir) if make_figures else []
    log(f"{exp.id}: {len(conds)} conditions x {sum(a.num_seeds for a in agents)} models x {exp.episodes} "
        f"episodes, {grid.num_chunks} chunk(s) of {grid.batch} envs, {grid.seconds:.1f} s "
        f"(+ {grid.compile_seconds:.1f} s compiling), "
        f"{steps} live env steps ({grid.steps_per_s(steps):,.0f}/s) -> {csv_path}")
    for name in grid.agents:
        ref = grid.returns[name][:, 0].mean()
        worst = min((r for r in summ if r["agent"] == name),
                    key=lambda r: r["relative_mean"] if np.isfinite(r["relative_mean"]) else np.inf)
        log(f"  {name}: unperturbed {ref:.1f}; lowest relative {worst['relative_mean']:.3f} at c={worst['c']:g}"
            + (f" p={worst['p']:g}" if exp.is_2d else ""))
    return ExperimentResult(exp, conds, grid, csv_path, sum_path, figs, steps)


# ---------------------------------------------------------------------------------------------- Gymnasium check
def _apply_variant_to_gym(genv, env, variant) -> None:
    """Copy the fields a PhysicsVariant scales (and the mj_setConst constants) into Gymnasium's model."""
    import mujoco

    from envs.perturb import perturbed_mj_model

    m = genv.unwrapped.model
    pm = perturbed_mj_model(env, variant)
    for name in ("body_mass", "body_inertia", "jnt_stiffness", "geom_friction", "pair_friction", "dof_damping",
                 "actuator_gainprm", "actuator_biasprm"):
        getattr(m, name)[:] = getattr(pm, name)
    m.opt.gravity[:] = pm.opt.gravity
    mujoco.mj_setConst(m, genv.unwrapped.data)


def gymnasium_spot_check(exp: Experiment, env, agents: Sequence[EvalAgent], conditions: Sequence[Condition],
                         grid: GridResult, magnitudes, *, seed: int = 0, points: Sequence[int] = (),
                         episodes: int = 2, independent_conditions: bool = False) -> list[dict]:
    """Re-run a few conditions (``points``: condition indices; default the reference, the middle and the
    strongest) in Gymnasium's CPU MuJoCo (float64) with the same noise model, the same noise draws and the
    same initial states as the MJX grid (first model of each agent, first ``episodes`` episodes); returns rows
    comparing the episode returns. Physics variants are copied into Gymnasium's model (mj_setConst)."""
    import gymnasium
    import mujoco  # noqa: F401

    from envs.noise import apply_sensor_noise

    G = len(conditions)
    points = list(points) or sorted({0, G // 2, G - 1})
    E = min(int(episodes), exp.episodes)
    keys = np.asarray(episode_keys(seed, G, exp.episodes, independent_conditions))
    mags = jnp.asarray(np.asarray(magnitudes, np.float32))
    noisy = jax.jit(apply_sensor_noise)
    rows = []
    for a in agents:
        act = jax.jit(lambda p, o, ag=a.agent: ag.act(p, o)[0])
        params = jax.tree.map(lambda x: jnp.asarray(x[0]), a.params)
        for g in points:
            cd = conditions[g]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                genv = gymnasium.make(env.spec.gym_id)
            genv.reset(seed=0)
            if not cd.variant.is_identity():
                _apply_variant_to_gym(genv, env, cd.variant)
            u = genv.unwrapped
            for e in range(E):
                key = jnp.asarray(keys[g, e])
                k_reset, k_obs = jax.random.split(key)
                qpos, qvel = env.sample_initial_state(k_reset)
                genv.reset(seed=int(e))
                u.set_state(np.asarray(qpos, np.float64), np.asarray(qvel, np.float64))
                obs = np.asarray(u._get_obs(), np.float32)
                total, length = 0.0, 0
                for t in range(exp.episode_length):
                    seen = noisy(jax.random.fold_in(k_obs, t), jnp.asarray(obs), cd.noise, mags)
                    action = np.asarray(act(params, seen[None])[0], np.float64)
                    finite = bool(np.all(np.isfinite(action)))  # as envs.core's step: a NaN action steps
                    obs, r, term, _, _ = u.step(np.where(np.isfinite(action), action, 0.0))  # as 0, then ends
                    obs = np.asarray(obs, np.float32)
                    total += float(r)
                    length += 1
                    if term or not finite:
                        break
                rows.append({"experiment": exp.id, "agent": a.name, "seed": a.seed_ids[0], "condition": g,
                             "c": cd.c, "p": cd.p, "episode": e, "mjx_return": float(grid.returns[a.name][0, g, e]),
                             "gymnasium_return": total, "mjx_length": int(grid.lengths[a.name][0, g, e]),
                             "gymnasium_length": length})
            genv.close()
    return rows


GYM_COLUMNS = ("experiment", "agent", "seed", "condition", "c", "p", "episode", "mjx_return", "gymnasium_return",
               "mjx_length", "gymnasium_length")
