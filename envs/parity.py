"""Reference rollouts in Gymnasium's CPU MuJoCo and a matching batched MJX rollout program, for the
parity tests (issue 3) and for anyone checking a change against Gymnasium v4 (SPEC section 5)."""

from __future__ import annotations

import warnings
from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np


def gymnasium_rollout(env, qpos0, qvel0, actions, mj_model=None) -> Dict[str, np.ndarray]:
    """Run Gymnasium's ``env.spec.gym_id`` (float64 CPU MuJoCo) from (qpos0, qvel0) with ``actions``
    [T, act]. Steps continue past a termination (the unwrapped env allows it) so long comparisons stay
    aligned. Returns per-step arrays: qpos/qvel BEFORE each step, obs/reward/terminated after it, and
    x_velocity from Gymnasium's info. ``mj_model`` (e.g. :func:`reference_mj_model`) replaces the model
    Gymnasium loaded, so perturbed physics can be checked in Gymnasium's own step and reward code."""
    import gymnasium as gym
    import mujoco

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        genv = gym.make(env.spec.gym_id)
        genv.reset(seed=0)
        u = genv.unwrapped
        if mj_model is not None:
            u.model, u.data = mj_model, mujoco.MjData(mj_model)
        u.set_state(np.asarray(qpos0, np.float64), np.asarray(qvel0, np.float64))
        out = {k: [] for k in ("qpos", "qvel", "obs", "reward", "terminated", "x_velocity")}
        for a in np.asarray(actions, np.float64):
            out["qpos"].append(u.data.qpos.copy())
            out["qvel"].append(u.data.qvel.copy())
            obs, reward, terminated, _, info = u.step(a)
            out["obs"].append(obs)
            out["reward"].append(reward)
            out["terminated"].append(terminated)
            out["x_velocity"].append(info.get("x_velocity", np.nan))
        genv.close()
    return {k: np.asarray(v) for k, v in out.items()}


def reference_mj_model(env, variant, solver_iterations=None, ls_iterations=None):
    """``variant`` applied to the robot's model (mj_setConst'ed) with the given solver caps; None: MuJoCo's own
    (the model file's, 100 / 50, as Gymnasium runs it), not the caps of ``env``."""
    from envs.core import load_mj_model
    from envs.perturb import perturbed_mj_model

    m = perturbed_mj_model(env, variant)
    full = load_mj_model(env.spec)
    m.opt.iterations = solver_iterations or full.opt.iterations
    m.opt.ls_iterations = ls_iterations or full.opt.ls_iterations
    return m


def one_step_errors(env, reference, capped, qpos0, qvel0, actions) -> np.ndarray:
    """CPU MuJoCo, float64: roll ``reference`` (an MjModel) out from (qpos0, qvel0) with ``actions`` [T, act], and
    from each of its states take one control step in ``capped`` (the same model with other solver caps). Returns
    the max relative error of (qpos[1:], qvel) per step [T]: 0 where the capped solver converged as well."""
    import mujoco

    ref, cap = mujoco.MjData(reference), mujoco.MjData(capped)
    ref.qpos[:], ref.qvel[:] = qpos0, qvel0
    errors = []
    for a in np.clip(np.asarray(actions, np.float64), -1.0, 1.0):
        cap.qpos[:], cap.qvel[:], cap.ctrl[:] = ref.qpos, ref.qvel, a
        ref.ctrl[:] = a
        mujoco.mj_step(reference, ref, nstep=env.frame_skip)
        mujoco.mj_step(capped, cap, nstep=env.frame_skip)
        want = np.concatenate([ref.qpos[1:], ref.qvel])
        errors.append(np.max(np.abs(np.concatenate([cap.qpos[1:], cap.qvel]) - want) / (1.0 + np.abs(want))))
    return np.asarray(errors)


def make_rollout_fn(env):
    """A jitted ``f(qpos[B,T,nq], qvel[B,T,nv], actions[B,T,nu], resync[B], model) -> dict`` of [B,T]
    arrays (obs, reward, done, qpos, qvel, x_velocity).

    Entry b starts from ``reset_to(qpos[b,0], qvel[b,0])``; where ``resync[b]`` it restarts from the
    given (qpos[b,t], qvel[b,t]) before every step t (one-step parity, immune to chaotic divergence),
    else it runs free with ``env.step``. ``model`` is batched [B] (``envs.make_batched_model`` or
    ``envs.stack_models``). One compiled program serves parity and perturbation tests alike."""

    def one(qpos, qvel, actions, resync, model):
        # a placeholder initial state; step 0 always syncs (one reset_to in the compiled program)
        state0 = jax.eval_shape(lambda: env.reset_to(qpos[0], qvel[0], model))
        state0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), state0)
        steps = jnp.arange(qpos.shape[0])

        def body(state, x):
            q, v, a, t = x
            synced = env.reset_to(q, v, model)
            sync = resync | (t == 0)
            state = jax.tree.map(lambda s, n: jnp.where(sync, n, s), state, synced)
            nxt = env.step(state, a, model)
            rec = dict(obs=nxt.obs, reward=nxt.reward, done=nxt.done, qpos=nxt.pipeline_state.qpos,
                       qvel=nxt.pipeline_state.qvel, x_velocity=nxt.metrics["x_velocity"],
                       reward_ctrl=nxt.metrics["reward_ctrl"])
            return nxt, rec

        _, rec = jax.lax.scan(body, state0, (qpos, qvel, actions, steps))
        return rec

    return jax.jit(jax.vmap(one))
