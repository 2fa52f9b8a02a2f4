"""The robot table: one :class:`RobotSpec` per Gymnasium v4 MuJoCo robot (SPEC section 5).

Adding a robot is a table entry: the model file (loaded from the installed gymnasium package, never
copied), the frame skip, the observation function, the reward terms, the termination rule and the reset
noise. :class:`envs.core.MjxEnv` is the only environment class and reads everything from here.

All functions below take an ``mjx.Data`` (and, for rewards, the data before the step) and are pure JAX, so
they run under ``jit``/``vmap`` on any backend. Each mirrors the corresponding ``gymnasium/envs/mujoco/
*_v4.py`` file line by line; comments name the Gymnasium attribute being reproduced.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable, ContextManager, Dict, Optional, Tuple

import jax
import jax.numpy as jnp

from envs.contact import mujoco_plane_capsule_frames


def gymnasium_asset_path(xml_file: str) -> str:
    """Absolute path of a model file shipped with the installed gymnasium package."""
    import gymnasium.envs.mujoco as gym_mujoco  # local import: gymnasium is heavy to import

    path = os.path.join(os.path.dirname(gym_mujoco.__file__), "assets", xml_file)
    if not os.path.exists(path):
        raise FileNotFoundError(f"gymnasium does not ship {xml_file!r} (looked at {path})")
    return path


# --------------------------------------------------------------------------------------------------
# Observations (SPEC section 5, 0-based indices in exactly this order)
# --------------------------------------------------------------------------------------------------

def obs_qpos1_clipped_qvel(data) -> jax.Array:
    """Hopper/Walker2d ``_get_obs``: qpos[1:] ++ clip(qvel, -10, 10)."""
    return jnp.concatenate([data.qpos[1:], jnp.clip(data.qvel, -10.0, 10.0)])


def obs_qpos1_qvel(data) -> jax.Array:
    """HalfCheetah ``_get_obs``: qpos[1:] ++ qvel."""
    return jnp.concatenate([data.qpos[1:], data.qvel])


def obs_qpos2_qvel(data) -> jax.Array:
    """Ant-v4 ``_get_obs`` (use_contact_forces=False): qpos[2:] ++ qvel."""
    return jnp.concatenate([data.qpos[2:], data.qvel])


def obs_qpos_qvel(data) -> jax.Array:
    """InvertedPendulum ``_get_obs``: qpos ++ qvel."""
    return jnp.concatenate([data.qpos, data.qvel])


# --------------------------------------------------------------------------------------------------
# Forward position (x_before / x_after of the x-velocity term)
# --------------------------------------------------------------------------------------------------

def x_from_qpos0(data, torso_id: int) -> jax.Array:
    """Planar robots: ``data.qpos[0]`` (the rootx slider)."""
    del torso_id
    return data.qpos[0]


def x_from_torso_xpos(data, torso_id: int) -> jax.Array:
    """Ant: ``get_body_com("torso")[0]`` which is ``data.xpos[torso, 0]`` in Gymnasium."""
    return data.xpos[torso_id, 0]


# --------------------------------------------------------------------------------------------------
# Health / termination
# --------------------------------------------------------------------------------------------------

def healthy_hopper(data) -> jax.Array:
    """Hopper-v4 ``is_healthy``: all of state_vector()[2:] in (-100, 100), z in (0.7, inf),
    angle in (-0.2, 0.2) (all strict, as Gymnasium). state_vector() = qpos ++ qvel (raw, unclipped)."""
    z, angle = data.qpos[1], data.qpos[2]
    state = jnp.concatenate([data.qpos, data.qvel])[2:]
    healthy_state = jnp.all((state > -100.0) & (state < 100.0))
    healthy_z = z > 0.7
    healthy_angle = (angle > -0.2) & (angle < 0.2)
    return healthy_state & healthy_z & healthy_angle


def healthy_walker2d(data) -> jax.Array:
    """Walker2d-v4 ``is_healthy``: z in (0.8, 2.0), angle in (-1, 1) (strict)."""
    z, angle = data.qpos[1], data.qpos[2]
    return (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)


def healthy_ant(data) -> jax.Array:
    """Ant-v4 ``is_healthy``: state_vector() finite and 0.2 <= z <= 1.0 (inclusive)."""
    state = jnp.concatenate([data.qpos, data.qvel])
    z = data.qpos[2]
    return jnp.all(jnp.isfinite(state)) & (z >= 0.2) & (z <= 1.0)


def healthy_inverted_pendulum(data) -> jax.Array:
    """InvertedPendulum-v4: terminated = not isfinite(obs).all() or |obs[1]| > 0.2."""
    obs = obs_qpos_qvel(data)
    return jnp.all(jnp.isfinite(obs)) & (jnp.abs(obs[1]) <= 0.2)


# --------------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """Everything that distinguishes one Gymnasium v4 robot from another (SPEC section 5).

    Reward (Gymnasium v4, all robots):
        reward = forward_reward_weight * x_velocity + healthy_reward - ctrl_cost_weight * sum(a^2)
    with x_velocity = (x_after - x_before) / dt, dt = frame_skip * timestep, ``healthy_reward`` paid on
    every step (Gymnasium's ``float(is_healthy or terminate_when_unhealthy)`` is 1 with termination on),
    and ``a`` the raw (unclipped) action as Gymnasium's ``control_cost(action)``.
    InvertedPendulum has no forward term and no control cost (weights 0, healthy_reward 1).

    Reset noise: qpos = qpos0 + U(-s_q, s_q); qvel = U(-s_v, s_v) (``qvel_noise="uniform"``) or
    s_v * N(0, 1) (``qvel_noise="normal"``).

    ``default_solver_iterations``: the robot's cap on MuJoCo's solver iterations when ``make`` is not
    given one (None: :data:`envs.core.DEFAULT_SOLVER_ITERATIONS`).

    ``trace_context``: None, or a zero-argument context manager factory entered while the robot's MJX
    physics (``reset_to``'s forward, ``step``'s substeps) is traced; Ant uses it for CPU MuJoCo's
    plane-capsule contact frames (:mod:`envs.contact`).

    ``obs_from_state``: ``obs_fn`` and ``x_fn`` read only ``qpos`` and ``qvel``, so a start needs no
    ``mj_forward`` before the next step (whose first forward recomputes every derived quantity from
    qpos, qvel and the blank data's warm start): :meth:`envs.core.MjxEnv.reset_for_step` then skips it.
    False for Ant, whose x is the torso's ``xpos``.
    """

    name: str
    gym_id: str
    xml_file: str
    frame_skip: int
    obs_fn: Callable
    healthy_fn: Optional[Callable]  # None: never terminates
    x_fn: Optional[Callable] = x_from_qpos0  # None: no forward-velocity term
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 0.0
    healthy_reward: float = 0.0
    qpos_noise_scale: float = 0.0
    qvel_noise_scale: float = 0.0
    qvel_noise: str = "uniform"  # "uniform" or "normal"
    torso_body: str = "torso"
    description: str = ""
    default_solver_iterations: Optional[int] = None
    trace_context: Optional[Callable[[], ContextManager]] = None
    obs_from_state: bool = False


ROBOTS: Dict[str, RobotSpec] = {
    "hopper": RobotSpec(
        name="hopper", gym_id="Hopper-v4", xml_file="hopper.xml", frame_skip=4,
        obs_fn=obs_qpos1_clipped_qvel, healthy_fn=healthy_hopper,
        forward_reward_weight=1.0, ctrl_cost_weight=1e-3, healthy_reward=1.0,
        qpos_noise_scale=5e-3, qvel_noise_scale=5e-3, qvel_noise="uniform",
        description="4 x 0.002 s (RK4); obs qpos[1:] (5) + clip(qvel,-10,10) (6) = 11",
        obs_from_state=True,
    ),
    "halfcheetah": RobotSpec(
        name="halfcheetah", gym_id="HalfCheetah-v4", xml_file="half_cheetah.xml", frame_skip=5,
        obs_fn=obs_qpos1_qvel, healthy_fn=None,
        forward_reward_weight=1.0, ctrl_cost_weight=0.1, healthy_reward=0.0,
        qpos_noise_scale=0.1, qvel_noise_scale=0.1, qvel_noise="normal",
        description="5 x 0.01 s (Euler); obs qpos[1:] (8) + qvel (9) = 17; never terminates",
        obs_from_state=True,
    ),
    "walker2d": RobotSpec(
        name="walker2d", gym_id="Walker2d-v4", xml_file="walker2d.xml", frame_skip=4,
        obs_fn=obs_qpos1_clipped_qvel, healthy_fn=healthy_walker2d,
        forward_reward_weight=1.0, ctrl_cost_weight=1e-3, healthy_reward=1.0,
        qpos_noise_scale=5e-3, qvel_noise_scale=5e-3, qvel_noise="uniform",
        description="4 x 0.002 s (RK4); obs qpos[1:] (8) + clip(qvel,-10,10) (9) = 17",
        obs_from_state=True,
    ),
    "ant": RobotSpec(
        name="ant", gym_id="Ant-v4", xml_file="ant.xml", frame_skip=5,
        obs_fn=obs_qpos2_qvel, healthy_fn=healthy_ant, x_fn=x_from_torso_xpos,
        forward_reward_weight=1.0, ctrl_cost_weight=0.5, healthy_reward=1.0,
        qpos_noise_scale=0.1, qvel_noise_scale=0.1, qvel_noise="normal",
        description="5 x 0.01 s (RK4); obs qpos[2:] (13) + qvel (14) = 27 (no contact forces); "
                    "plane-capsule contact frames as CPU MuJoCo (envs.contact); solver cap 16 "
                    "(4 leaves multi-contact steps unconverged: 6e-2 one-step qvel error)",
        default_solver_iterations=16, trace_context=mujoco_plane_capsule_frames,
    ),
    "inverted_pendulum": RobotSpec(
        name="inverted_pendulum", gym_id="InvertedPendulum-v4", xml_file="inverted_pendulum.xml",
        frame_skip=2, obs_fn=obs_qpos_qvel, healthy_fn=healthy_inverted_pendulum, x_fn=None,
        forward_reward_weight=0.0, ctrl_cost_weight=0.0, healthy_reward=1.0,
        qpos_noise_scale=0.01, qvel_noise_scale=0.01, qvel_noise="uniform", torso_body="pole",
        description="2 x 0.02 s (RK4); obs qpos (2) + qvel (2) = 4; reward 1 per step; ctrl in [-3, 3]",
        obs_from_state=True,
    ),
}


def _normalise(name: str) -> str:
    key = name.strip().lower()
    if "-v" in key:  # "Hopper-v4" -> "hopper"
        key = key.split("-v")[0]
    return key.replace("-", "_").replace(" ", "_")


_ALIASES = {"half_cheetah": "halfcheetah", "invertedpendulum": "inverted_pendulum", "walker": "walker2d"}


def get_spec(name: str) -> RobotSpec:
    """Look a robot up by name, case-insensitively; accepts Gymnasium ids such as ``"Hopper-v4"``."""
    if not isinstance(name, str):
        raise TypeError(f"environment name must be a str, got {type(name).__name__}")
    key = _normalise(name)
    key = _ALIASES.get(key, key)
    if key not in ROBOTS:
        known = ", ".join(sorted(ROBOTS))
        raise ValueError(f"unknown environment {name!r}; known environments: {known} "
                         f"(Gymnasium ids like 'Hopper-v4' are accepted too)")
    return ROBOTS[key]
