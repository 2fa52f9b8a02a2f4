"""One MuJoCo step on MJX, with a rolled RK4 loop.

``mjx.step`` implements RK4 as one ``forward`` followed by a ``lax.scan(..., unroll=3)`` over the three
remaining stages, i.e. four inlined copies of ``forward`` per step: compiling Hopper's control step
(4 substeps x RK4) then takes about a minute on a 2-core CPU. :func:`mj_step` computes the same RK4
step (same tableau, same order of operations as ``mujoco.mjx._src.forward.rungekutta4``) as a rolled
four-stage ``lax.scan`` holding a single ``forward``, which roughly quarters the compiled program; the
Gymnasium parity tests check the result. Other integrators go through ``mjx.step`` unchanged.

Quaternion joints (free, ball; of the table robots only Ant's free root): CPU MuJoCo (4.0.1, the version
Gymnasium runs here) steps their orientation with the Runge-Kutta-Munthe-Kaas form of RK4, while MJX's
``rungekutta4`` (mujoco-mjx 3.17.0) integrates each stage's body angular velocity as if rotations
commuted. With theta_i the rotation vector of stage i (theta_0 = 0) and w_i its body angular velocity,
MuJoCo uses ``theta_i = h a_i dexpinv(theta_{i-1}, w_{i-1})`` for the stages and
``h sum_i b_i dexpinv(theta_i, w_i)`` for the final rotation, with
``dexpinv(t, w) = w + t x w / 2 + t x (t x w) / 12`` (measured against ``mj_step`` on Ant states: the
quaternions then agree to 1e-12 in float64, against 1e-5 without the correction, which near a contact
onset grows to 2.5e-4 relative in qvel after one step). :func:`mj_step` applies the same correction to
the angular dofs of free and ball joints; for models without them (Hopper, HalfCheetah, Walker2d,
InvertedPendulum) the arithmetic is unchanged (the extra carry is empty).

The rolled loop uses two private MJX helpers (``_integrate_pos`` with ``scan.flat`` and ``_advance``);
the project pins mujoco-mjx, and if they ever disappear :func:`mj_step` falls back to ``mjx.step``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

try:  # private MJX helpers; see the module docstring
    from mujoco.mjx._src import forward as _mjx_forward
    from mujoco.mjx._src import scan as _mjx_scan

    _HAVE_PRIVATE = all(hasattr(_mjx_forward, n) for n in ("_integrate_pos", "_advance")) and hasattr(
        _mjx_scan, "flat")
except ImportError:  # pragma: no cover - depends on the installed MJX
    _HAVE_PRIVATE = False

# Stage offsets a_i (stage i starts from x0 + a_i * dt * k_{i-1}) and weights b_i of classic RK4,
# i.e. MJX's _RK4_A diagonal (with a_0 = 0 for the first stage) and _RK4_B.
_RK4_A = np.array([0.0, 0.5, 0.5, 1.0])
_RK4_B = np.array([1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0])


def rolled_rk4_available() -> bool:
    return _HAVE_PRIVATE


def _rotation_dofs(jnt_type) -> np.ndarray:
    """[n, 3] dof indices of the body angular velocities of free and ball joints (static, from the
    joint types: dofs are laid out in joint order, 6 / 3 / 1 / 1 per free / ball / slide / hinge)."""
    rows, adr = [], 0
    for typ in np.asarray(jnt_type).tolist():
        if typ == int(mjx.JointType.FREE):
            rows.append([adr + 3, adr + 4, adr + 5])
            adr += 6
        elif typ == int(mjx.JointType.BALL):
            rows.append([adr, adr + 1, adr + 2])
            adr += 3
        else:
            adr += 1
    return np.asarray(rows, np.int32).reshape(-1, 3)


def _dexpinv(rot: np.ndarray, theta: jax.Array, qvel: jax.Array) -> jax.Array:
    """``qvel`` with the angular velocity w of each quaternion joint replaced by
    ``w + theta x w / 2 + theta x (theta x w) / 12`` (theta: that joint's rotation vector, stored in
    the same dofs of ``theta``), MuJoCo's RK4 on quaternions (module docstring)."""
    if rot.shape[0] == 0:
        return qvel
    t, w = theta[rot], qvel[rot]
    tw = jnp.cross(t, w)
    return qvel.at[rot].set(w + 0.5 * tw + jnp.cross(t, tw) / 12.0)


def _rk4_rolled(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    d0 = d
    dt = m.opt.timestep
    rot = _rotation_dofs(m.jnt_type)

    def integrate(qpos, qvel):
        fn = lambda *args: _mjx_forward._integrate_pos(*args, dt=dt)
        return _mjx_scan.flat(m, fn, "jqv", "q", m.jnt_type, qpos, qvel)

    def stage(carry, x):
        qvel_sum, qacc_sum, act_dot_sum, kqvel, kqacc, kact_dot, ktheta, d = carry
        a, b, t = x
        # stage position: x0 '+' a * dt * (previous stage's velocity, dexpinv-corrected on quaternions)
        kqvel_pos = a * _dexpinv(rot, ktheta, kqvel)
        if rot.shape[0]:  # this stage's rotation vectors (only the rotation dofs are read)
            ktheta = kqvel_pos * dt
        kqpos = integrate(d0.qpos, kqvel_pos)
        kqvel = d0.qvel + (a * kqacc) * dt
        kact = d0.act + (a * kact_dot) * dt
        d = mjx.forward(m, d.replace(qpos=kqpos, qvel=kqvel, act=kact, time=t))
        qvel_sum = qvel_sum + b * _dexpinv(rot, ktheta, kqvel)
        qacc_sum = qacc_sum + b * d.qacc
        act_dot_sum = act_dot_sum + b * d.act_dot
        return (qvel_sum, qacc_sum, act_dot_sum, kqvel, d.qacc, d.act_dot, ktheta, d), None

    zeros = lambda x: jnp.zeros_like(x)
    carry = (zeros(d0.qvel), zeros(d0.qacc), zeros(d0.act_dot), d0.qvel, zeros(d0.qacc),
             zeros(d0.act_dot), zeros(d0.qvel) if rot.shape[0] else jnp.zeros((0,), d0.qvel.dtype), d0)
    dtype = d0.qvel.dtype
    xs = (jnp.asarray(_RK4_A, dtype), jnp.asarray(_RK4_B, dtype),
          d0.time + jnp.asarray(_RK4_A, dtype) * dt)
    (qvel, qacc, act_dot, _, _, _, _, d1), _ = jax.lax.scan(stage, carry, xs)
    d = d1.replace(qpos=d0.qpos, qvel=d0.qvel, act=d0.act, time=d0.time)
    return _mjx_forward._advance(m, d, act_dot, qacc, qvel)


def mj_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step`` with RK4 as a rolled loop (one ``forward`` in the compiled program)."""
    if _HAVE_PRIVATE and m.opt.integrator == mjx.IntegratorType.RK4:
        return _rk4_rolled(m, d)
    return mjx.step(m, d)
