"""The one MJX environment class, configured by a :class:`envs.robots.RobotSpec` (SPEC section 5).

Physics runs on MJX's JAX implementation (``impl="jax"``, the same on CPU and GPU) in float32, from the
model file that the installed gymnasium package ships, so integrator, timestep and contacts are exactly
Gymnasium's. One ``step`` applies the action for ``frame_skip`` MuJoCo steps, as Gymnasium's
``do_simulation``.

Solver caps (``solver_iterations``, ``ls_iterations``): MuJoCo's defaults are 100 / 50; they are caps,
the Newton solver stops earlier once converged. Under ``vmap`` a ``while_loop`` runs until every lane has
converged, so low caps keep batches fast. The defaults here are ``DEFAULT_SOLVER_ITERATIONS = 4`` and
``DEFAULT_LS_ITERATIONS = 8``: with them the Gymnasium parity tests (tests/test_envs_parity.py) pass with
the same errors as with MuJoCo's defaults (see the measured numbers there). A robot may set its own
default cap (``RobotSpec.default_solver_iterations``): Ant uses 16, since with 4 its multi-contact steps
stop unconverged (one-step qvel errors up to 6e-2 relative against Gymnasium; 6 and more give the same
result as 100 on a 30-step rollout, 16 on a 300-step one). Pass ``None`` to keep the model file's values.

Actions: clipped to the actuator ``ctrlrange`` before they reach the simulator (what MuJoCo's
``ctrllimited`` does inside Gymnasium). The control cost uses the RAW action, as Gymnasium's
``control_cost(action)``; ``make(..., ctrl_cost_on_clipped=True)`` charges the clipped one instead.
Non-finite actions (NaN or +-inf anywhere): those entries are replaced by 0 for both the simulator and
the control cost, the step counts as a termination (``done = 1``) and ``info["nonfinite_action"] = 1``,
so the episode ends visibly instead of silently poisoning the simulator state. Likewise a simulator state
that became non-finite terminates with ``info["nonfinite_state"] = 1``.
"""

from __future__ import annotations

import contextlib
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs.integrate import mj_step
from envs.robots import RobotSpec, get_spec, gymnasium_asset_path

DEFAULT_SOLVER_ITERATIONS: Optional[int] = 4
DEFAULT_LS_ITERATIONS: Optional[int] = 8

_UNSET = object()


def load_mj_model(spec: RobotSpec, solver_iterations: Optional[int] = None,
                  ls_iterations: Optional[int] = None) -> mujoco.MjModel:
    """Compile the robot's gymnasium model file on CPU, applying the solver caps."""
    mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset_path(spec.xml_file))
    if solver_iterations is not None:
        if int(solver_iterations) < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {solver_iterations}")
        mj_model.opt.iterations = int(solver_iterations)
    if ls_iterations is not None:
        if int(ls_iterations) < 1:
            raise ValueError(f"ls_iterations must be >= 1, got {ls_iterations}")
        mj_model.opt.ls_iterations = int(ls_iterations)
    return mj_model


def put_model(mj_model: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model`` with the JAX implementation pinned (identical physics on CPU and GPU)."""
    return mjx.put_model(mj_model, impl="jax")


class MjxEnv(Env):
    """A Gymnasium-v4 robot on MJX with brax's ``Env`` interface.

    ``State.pipeline_state`` is the ``mjx.Data``; ``obs`` float32 [observation_size]; ``reward`` float32;
    ``done`` float32, termination ONLY (time limits are the wrapper's truncation); ``metrics`` holds the
    reward terms (``reward_forward``, ``reward_ctrl``, ``reward_healthy``; they sum to ``reward``) and
    ``x_position``, ``x_velocity``; ``info`` holds ``nonfinite_action`` and ``nonfinite_state`` flags.

    Every entry point takes an optional ``model``: an unbatched ``mjx.Model`` (one slice of a batched
    model from :func:`envs.perturb.make_batched_model`) used instead of the base model, so that
    ``jax.vmap(env.step, in_axes=(0, 0, 0))(states, actions, batched_model)`` steps many physics variants.
    """

    def __init__(self, spec: RobotSpec, solver_iterations: Optional[int] = _UNSET,
                 ls_iterations: Optional[int] = DEFAULT_LS_ITERATIONS,
                 ctrl_cost_on_clipped: bool = False):
        if solver_iterations is _UNSET:  # the robot's default cap, else the global one
            solver_iterations = spec.default_solver_iterations or DEFAULT_SOLVER_ITERATIONS
        self.spec = spec
        self.solver_iterations = solver_iterations
        self.ls_iterations = ls_iterations
        self.ctrl_cost_on_clipped = bool(ctrl_cost_on_clipped)
        self._mj_model = load_mj_model(spec, solver_iterations, ls_iterations)
        self._mjx_model = put_model(self._mj_model)
        m = self._mj_model
        self._nq, self._nv, self._nu = int(m.nq), int(m.nv), int(m.nu)
        self._frame_skip = int(spec.frame_skip)
        self._dt = float(m.opt.timestep) * self._frame_skip
        self._torso_id = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, spec.torso_body))
        if self._torso_id < 0:
            raise ValueError(f"{spec.name}: no body named {spec.torso_body!r} in {spec.xml_file}")
        lo = np.where(m.actuator_ctrllimited.astype(bool), m.actuator_ctrlrange[:, 0], -np.inf)
        hi = np.where(m.actuator_ctrllimited.astype(bool), m.actuator_ctrlrange[:, 1], np.inf)
        self._ctrl_lo = np.asarray(lo, np.float32)
        self._ctrl_hi = np.asarray(hi, np.float32)
        self._init_qpos = np.asarray(m.qpos0, np.float32)  # Gymnasium's init_qpos (= qpos0)
        self._init_qvel = np.zeros(self._nv, np.float32)
        # Observation size from the spec's function on a zero state (no MJX compile needed).
        # A Data template: its layout depends only on the model's structure, shared by all variants.
        self._data_template = mjx.make_data(self._mjx_model)
        # entered while this robot's MJX physics is traced (None: nothing, the program is unchanged)
        self._trace_context = spec.trace_context or contextlib.nullcontext
        self._obs_size = int(jax.eval_shape(spec.obs_fn, self._data_template).shape[-1])

    # ---------------------------------------------------------------- properties
    @property
    def mj_model(self) -> mujoco.MjModel:
        """The base CPU ``MjModel`` (with the solver caps applied). Do not mutate; copy it."""
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        """The base ``mjx.Model``."""
        return self._mjx_model

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        return self._nu

    @property
    def action_range(self):
        """(low, high) float32 arrays of the actuator ctrlrange (the action space)."""
        return self._ctrl_lo.copy(), self._ctrl_hi.copy()

    @property
    def dt(self) -> float:
        """Control period: frame_skip * timestep (SPEC section 5)."""
        return self._dt

    @property
    def frame_skip(self) -> int:
        return self._frame_skip

    @property
    def torso_id(self) -> int:
        return self._torso_id

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def init_qpos(self) -> np.ndarray:
        return self._init_qpos.copy()

    @property
    def init_qvel(self) -> np.ndarray:
        return self._init_qvel.copy()

    def __repr__(self) -> str:
        return (f"MjxEnv({self.spec.gym_id}, obs={self._obs_size}, act={self._nu}, dt={self._dt}, "
                f"iterations={self._mj_model.opt.iterations}, "
                f"ls_iterations={self._mj_model.opt.ls_iterations})")

    # ---------------------------------------------------------------- reset
    def _model(self, model):
        return self._mjx_model if model is None else model

    def reset_to(self, qpos, qvel, model: Optional[mjx.Model] = None) -> State:
        """Deterministic start from ``qpos`` [nq], ``qvel`` [nv] (Gymnasium's ``set_state``, which runs
        ``mj_forward``)."""
        m = self._model(model)
        qpos = jnp.asarray(qpos, jnp.float32)
        qvel = jnp.asarray(qvel, jnp.float32)
        if qpos.shape != (self._nq,) or qvel.shape != (self._nv,):
            raise ValueError(f"{self.spec.name}: reset_to expects qpos shape ({self._nq},) and qvel "
                             f"shape ({self._nv},), got {qpos.shape} and {qvel.shape}")
        data = self._data_template.replace(qpos=qpos, qvel=qvel)
        with self._trace_context():
            data = mjx.forward(m, data)
        return self._start(data)

    def _start(self, data) -> State:
        """The State of an episode's first observation at ``data``: no reward, no termination."""
        obs = self.spec.obs_fn(data).astype(jnp.float32)  # (this order of operations: reset's programs as before)
        zero = jnp.zeros((), jnp.float32)
        x = self._x(data)
        metrics = {"reward_forward": zero, "reward_ctrl": zero, "reward_healthy": zero,
                   "x_position": x, "x_velocity": zero}
        info = {"nonfinite_action": zero, "nonfinite_state": zero}
        return State(pipeline_state=data, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def sample_initial_state(self, key: jax.Array):
        """(qpos, qvel) of a random start: Gymnasium's ``reset_model`` noise (SPEC section 5)."""
        s = self.spec
        kq, kv = jax.random.split(key)
        qpos = self._init_qpos + jax.random.uniform(
            kq, (self._nq,), jnp.float32, -s.qpos_noise_scale, s.qpos_noise_scale)
        if s.qvel_noise == "normal":
            dq = s.qvel_noise_scale * jax.random.normal(kv, (self._nv,), jnp.float32)
        elif s.qvel_noise == "uniform":
            dq = jax.random.uniform(kv, (self._nv,), jnp.float32, -s.qvel_noise_scale, s.qvel_noise_scale)
        else:
            raise ValueError(f"unknown qvel_noise {s.qvel_noise!r}")
        return qpos, self._init_qvel + dq

    def reset(self, rng: jax.Array, model: Optional[mjx.Model] = None) -> State:
        """A random start with Gymnasium v4's reset noise (SPEC section 5)."""
        qpos, qvel = self.sample_initial_state(rng)
        return self.reset_to(qpos, qvel, model)

    def reset_for_step(self, rng: jax.Array, model: Optional[mjx.Model] = None) -> State:
        """:meth:`reset`'s start as the next :meth:`step` sees it, for automatic resets.

        Where the robot's observation and x come from qpos and qvel alone (``spec.obs_from_state``) the
        start skips ``mj_forward``: the next step's first forward recomputes every derived quantity from
        qpos, qvel and the blank data's warm start (forward does not write ``qacc_warmstart``), so the
        trajectory is the same bit for bit, but ``pipeline_state``'s derived fields (xpos, contacts, ...)
        are the blank data's until that step. Saves one forward per control step in training (a fifth of
        HalfCheetah's physics: 5 Euler substeps). Other robots: :meth:`reset`.
        """
        if not self.spec.obs_from_state:
            return self.reset(rng, model)
        qpos, qvel = self.sample_initial_state(rng)
        return self._start(self._data_template.replace(qpos=qpos, qvel=qvel))

    # ---------------------------------------------------------------- step
    def _x(self, data) -> jax.Array:
        if self.spec.x_fn is None:
            return jnp.zeros((), jnp.float32)
        return self.spec.x_fn(data, self._torso_id).astype(jnp.float32)

    def check_action(self, action) -> jax.Array:
        """Cast to float32 and check the shape (at trace time): [action_size] expected."""
        action = jnp.asarray(action)
        if action.shape != (self._nu,):
            raise ValueError(f"{self.spec.name}: action must have shape ({self._nu},), got "
                             f"{tuple(action.shape)} (batch with jax.vmap or envs.BatchedEnv)")
        return action.astype(jnp.float32)

    def step(self, state: State, action: jax.Array, model: Optional[mjx.Model] = None) -> State:
        """One control step: clip, ``frame_skip`` MuJoCo steps, Gymnasium-v4 reward and termination."""
        m = self._model(model)
        s = self.spec
        action = self.check_action(action)
        finite = jnp.isfinite(action)
        nonfinite_action = ~jnp.all(finite)
        action = jnp.where(finite, action, 0.0)
        ctrl = jnp.clip(action, self._ctrl_lo, self._ctrl_hi)

        data0 = state.pipeline_state
        x_before = self._x(data0)

        def substep(data, _):
            return mj_step(m, data), None

        with self._trace_context():
            data, _ = jax.lax.scan(substep, data0.replace(ctrl=ctrl), None, length=self._frame_skip)
        x_after = self._x(data)
        x_velocity = (x_after - x_before) / self._dt

        # a blown-up simulation (NaN/inf state) ends its episode with reward terms 0 and a zero observation, so
        # nothing poisons returns, replay or the best-model rule (CPU MuJoCo resets such a state with a warning);
        # info["nonfinite_state"] flags the step
        nonfinite_state = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        live = lambda x: jnp.where(nonfinite_state, 0.0, jnp.asarray(x, jnp.float32))
        cost_action = ctrl if self.ctrl_cost_on_clipped else action
        reward_forward = live(s.forward_reward_weight * x_velocity)
        reward_ctrl = live(-s.ctrl_cost_weight * jnp.sum(jnp.square(cost_action)))
        reward_healthy = live(s.healthy_reward)
        reward = reward_forward + reward_healthy + reward_ctrl

        obs = live(s.obs_fn(data))
        if s.healthy_fn is None:
            terminated = jnp.zeros((), bool)
        else:
            terminated = ~s.healthy_fn(data)
        terminated = terminated | nonfinite_action | nonfinite_state

        metrics = dict(state.metrics)
        metrics.update(reward_forward=reward_forward, reward_ctrl=reward_ctrl,
                       reward_healthy=reward_healthy, x_position=x_after,
                       x_velocity=jnp.asarray(x_velocity, jnp.float32))
        info = dict(state.info)
        info.update(nonfinite_action=nonfinite_action.astype(jnp.float32),
                    nonfinite_state=nonfinite_state.astype(jnp.float32))
        return state.replace(pipeline_state=data, obs=obs, reward=reward,
                             done=terminated.astype(jnp.float32), metrics=metrics, info=info)


def make(name: str, *, solver_iterations: Optional[int] = _UNSET,
         ls_iterations: Optional[int] = DEFAULT_LS_ITERATIONS, ctrl_cost_on_clipped: bool = False,
         **options: Any) -> MjxEnv:
    """Build a robot by name: "hopper", "halfcheetah", "walker2d", "ant", "inverted_pendulum"
    (case-insensitive; Gymnasium ids such as "Hopper-v4" accepted). Unknown names raise ValueError.

    Options: ``solver_iterations`` / ``ls_iterations`` (caps on MuJoCo's solver iterations set on the
    MjModel before ``mjx.put_model``; None keeps the model file's value; defaults in
    :data:`DEFAULT_SOLVER_ITERATIONS` (or the robot's ``RobotSpec.default_solver_iterations``: 16 for
    Ant), :data:`DEFAULT_LS_ITERATIONS`) and ``ctrl_cost_on_clipped``.
    """
    spec = get_spec(name)
    if options:
        raise TypeError(f"make({name!r}): unknown options {sorted(options)}; known: solver_iterations, "
                        "ls_iterations, ctrl_cost_on_clipped")
    return MjxEnv(spec, solver_iterations=solver_iterations, ls_iterations=ls_iterations,
                  ctrl_cost_on_clipped=ctrl_cost_on_clipped)
