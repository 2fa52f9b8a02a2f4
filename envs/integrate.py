"""One MuJoCo step on MJX, with a rolled RK4 loop.

``mjx.step`` implements RK4 as one ``forward`` followed by a ``lax.scan(..., unroll=3)`` over the three
remaining stages, i.e. four inlined copies of ``forward`` per step: compiling Hopper's control step
(4 substeps x RK4) then takes about a minute on a 2-core CPU. :func:`mj_step` computes the same RK4
step (same tableau, same order of operations as ``mujoco.mjx._src.forward.rungekutta4``) as a rolled
four-stage ``lax.scan`` holding a single ``forward``, which roughly quarters the compiled program; the
Gymnasium parity tests check the result. Other integrators go through ``mjx.step`` unchanged.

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


def _rk4_rolled(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    d0 = d
    dt = m.opt.timestep

    def integrate(qpos, qvel):
        fn = lambda *args: _mjx_forward._integrate_pos(*args, dt=dt)
        return _mjx_scan.flat(m, fn, "jqv", "q", m.jnt_type, qpos, qvel)

    def stage(carry, x):
        qvel_sum, qacc_sum, act_dot_sum, kqvel, kqacc, kact_dot, d = carry
        a, b, t = x
        kqpos = integrate(d0.qpos, a * kqvel)
        kqvel = d0.qvel + (a * kqacc) * dt
        kact = d0.act + (a * kact_dot) * dt
        d = mjx.forward(m, d.replace(qpos=kqpos, qvel=kqvel, act=kact, time=t))
        qvel_sum = qvel_sum + b * kqvel
        qacc_sum = qacc_sum + b * d.qacc
        act_dot_sum = act_dot_sum + b * d.act_dot
        return (qvel_sum, qacc_sum, act_dot_sum, kqvel, d.qacc, d.act_dot, d), None

    zeros = lambda x: jnp.zeros_like(x)
    carry = (zeros(d0.qvel), zeros(d0.qacc), zeros(d0.act_dot), d0.qvel, zeros(d0.qacc),
             zeros(d0.act_dot), d0)
    dtype = d0.qvel.dtype
    xs = (jnp.asarray(_RK4_A, dtype), jnp.asarray(_RK4_B, dtype),
          d0.time + jnp.asarray(_RK4_A, dtype) * dt)
    (qvel, qacc, act_dot, _, _, _, d1), _ = jax.lax.scan(stage, carry, xs)
    d = d1.replace(qpos=d0.qpos, qvel=d0.qvel, act=d0.act, time=d0.time)
    return _mjx_forward._advance(m, d, act_dot, qacc, qvel)


def mj_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step`` with RK4 as a rolled loop (one ``forward`` in the compiled program)."""
    if _HAVE_PRIVATE and m.opt.integrator == mjx.IntegratorType.RK4:
        return _rk4_rolled(m, d)
    return mjx.step(m, d)
