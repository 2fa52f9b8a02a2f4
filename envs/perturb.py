"""Physics perturbations for the robustness evaluation (SPEC section 6, E22) and beyond.

E22: torso mass m_test = c * m_train; joint stiffness K_test = c * K_train (all joints). Also friction
(all geoms, all coefficients), joint damping (all dofs), gravity and actuator strength (gain and bias
parameters of each actuator scaled: a factor per actuator, e.g. 0 for a failed motor, or one for all).

Each variant copies the base ``mujoco.MjModel`` on CPU, scales the fields, calls ``mujoco.mj_setConst``
so that the derived constants MuJoCo computes from masses (body_subtreemass, body_invweight0,
dof_invweight0, actuator_acc0, dof_M0, ...) are recomputed rather than left stale (not ``stat.meaninertia`` /
``stat.meanmass``, which mj_setConst leaves as compiled: MJX never reads ``m.stat``; CPU MuJoCo scales its solver
tolerance by it, as a Gym user's ``body_mass *= c`` would leave it too), and is put on the device with
``mjx.put_model``; the variants are then stacked leaf by leaf into one ``mjx.Model`` with
a leading axis, so ``jax.vmap(env.step, in_axes=(0, 0, 0))(states, actions, batched_model)`` (or
:class:`envs.wrappers.BatchedEnv` with ``model=``) steps the whole grid as one batch.

Torso mass: E22 as written, ``body_mass`` of the torso times c with its inertia unchanged (the default; as a
``model.body_mass[torso] *= c`` in Gym would do); ``scale_torso_inertia=True`` scales the torso's inertia with
it (a uniformly denser torso, as MuJoCo's own ``settotalmass`` would; the default until session 32).

No-ops: Hopper's shipped joints have ZERO stiffness, so ``stiffness`` does nothing there (SPEC section 6
says to report it, not hide it); :func:`variant_noop_fields` / :func:`warn_if_noop` say so for any factor
that cannot change a model (the robustness tools call ``warn_if_noop`` on their grids).
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from typing import List, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.core import put_model

Factor = Union[float, Tuple[float, ...]]


@dataclasses.dataclass(frozen=True)
class PhysicsVariant:
    """Multiplicative factors on the base model (1 everywhere = the unperturbed model).

    Attributes:
      torso_mass: E22 factor c on the torso body's mass (and inertia, see ``scale_torso_inertia``).
      stiffness: E22 factor on ``jnt_stiffness`` of all joints (a no-op where it is 0, e.g. Hopper).
      friction: factor on ``geom_friction`` (all geoms; also ``pair_friction``).
      damping: factor on ``dof_damping`` (all dofs).
      gravity: factor on ``opt.gravity``.
      actuator_gain: factor on each actuator's strength (``actuator_gainprm`` and ``actuator_biasprm``),
        a float for all actuators or a tuple with one factor per actuator (0 = failed motor).
      scale_torso_inertia: scale ``body_inertia`` of the torso together with its mass (default: mass only).
    """

    torso_mass: float = 1.0
    stiffness: float = 1.0
    friction: float = 1.0
    damping: float = 1.0
    gravity: float = 1.0
    actuator_gain: Factor = 1.0
    scale_torso_inertia: bool = False

    def is_identity(self) -> bool:
        gains = np.asarray(self.actuator_gain, np.float64)
        return (self.torso_mass == 1.0 and self.stiffness == 1.0 and self.friction == 1.0
                and self.damping == 1.0 and self.gravity == 1.0 and bool(np.all(gains == 1.0)))


def _gain_vector(variant: PhysicsVariant, nu: int) -> np.ndarray:
    g = np.asarray(variant.actuator_gain, np.float64).reshape(-1)
    if g.size == 1:
        return np.full(nu, float(g[0]))
    if g.size != nu:
        raise ValueError(f"actuator_gain has {g.size} factors but the model has {nu} actuators")
    return g


def perturbed_mj_model(env, variant: PhysicsVariant, set_const: bool = True) -> mujoco.MjModel:
    """A CPU copy of ``env.mj_model`` with ``variant`` applied and (``set_const``) mj_setConst called.

    ``set_const=False`` leaves the derived constants stale; it exists for tests and diagnostics only.
    """
    for name in ("torso_mass", "stiffness", "friction", "damping", "gravity"):
        value = getattr(variant, name)
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"PhysicsVariant.{name} must be a finite factor >= 0, got {value}")
    if variant.torso_mass <= 0:
        raise ValueError(f"torso_mass factor must be > 0 (MuJoCo needs positive masses), "
                         f"got {variant.torso_mass}")
    m = copy.deepcopy(env.mj_model)
    torso = env.torso_id
    m.body_mass[torso] *= variant.torso_mass
    if variant.scale_torso_inertia:
        m.body_inertia[torso] *= variant.torso_mass
    m.jnt_stiffness[:] *= variant.stiffness
    m.geom_friction[:] *= variant.friction
    if m.npair:
        m.pair_friction[:] *= variant.friction
    m.dof_damping[:] *= variant.damping
    m.opt.gravity[:] *= variant.gravity
    gains = _gain_vector(variant, m.nu)
    m.actuator_gainprm[:] *= gains[:, None]
    m.actuator_biasprm[:] *= gains[:, None]
    if set_const:
        mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def stack_models(models: Sequence[mjx.Model]) -> mjx.Model:
    """Stack mjx.Models leaf by leaf along a new leading axis (all must share structure)."""
    if not models:
        raise ValueError("need at least one model to stack")
    try:
        return jax.tree.map(lambda *x: jnp.stack(x), *models)
    except ValueError as err:  # differing static metadata
        raise ValueError("the variants' mjx.Models differ in static (non-array) fields and cannot be "
                         f"stacked: {err}") from err


def make_batched_model(env, variants: Sequence[PhysicsVariant]) -> mjx.Model:
    """One ``mjx.Model`` with a leading axis [len(variants)] (E22 and the other factors).

    Slice ``i`` is ``variants[i]`` applied to ``env.mj_model`` with derived constants recomputed
    (mj_setConst). Pass it to ``jax.vmap(env.step, in_axes=(0, 0, 0))`` or to
    :class:`envs.wrappers.BatchedEnv`. Factors that cannot change this robot (e.g. Hopper stiffness)
    are allowed and documented no-ops; see :func:`warn_if_noop`.
    """
    variants = list(variants)
    if not variants:
        raise ValueError("make_batched_model needs at least one PhysicsVariant")
    return stack_models([put_model(perturbed_mj_model(env, v)) for v in variants])


def model_slice(batched_model: mjx.Model, i: int) -> mjx.Model:
    """Variant ``i`` of a batched model (an unbatched mjx.Model)."""
    return jax.tree.map(lambda x: x[i], batched_model)


def variant_noop_fields(env, variant: PhysicsVariant) -> List[str]:
    """Names of the factors of ``variant`` that differ from 1 but cannot change ``env``'s model
    because the field they scale is zero everywhere (e.g. ``stiffness`` on Hopper)."""
    m = env.mj_model
    fields = {
        "stiffness": m.jnt_stiffness,
        "friction": np.concatenate([m.geom_friction.ravel(), m.pair_friction.ravel()]),
        "damping": m.dof_damping,
        "gravity": m.opt.gravity,
        "torso_mass": m.body_mass[env.torso_id:env.torso_id + 1],
    }
    noops = [name for name, values in fields.items()
             if getattr(variant, name) != 1.0 and not np.any(values != 0)]
    gains = _gain_vector(variant, m.nu)
    strength = np.abs(m.actuator_gainprm).sum(1) + np.abs(m.actuator_biasprm).sum(1)
    if np.any((gains != 1.0) & (strength == 0)):
        noops.append("actuator_gain")
    return noops


def variant_is_noop(env, variant: PhysicsVariant) -> bool:
    """True when ``variant`` leaves ``env``'s physics unchanged (identity, or only no-op factors)."""
    if variant.is_identity():
        return True
    changed = [n for n in ("torso_mass", "stiffness", "friction", "damping", "gravity")
               if getattr(variant, n) != 1.0]
    if np.any(_gain_vector(variant, env.mj_model.nu) != 1.0):
        changed.append("actuator_gain")
    return set(changed) <= set(variant_noop_fields(env, variant))


def warn_if_noop(env, variants: Sequence[PhysicsVariant]) -> List[str]:
    """Warn (UserWarning) about factors in a grid that cannot change ``env``; returns their names.

    E.g. a Hopper stiffness grid: "stiffness scaling is a no-op for hopper: its jnt_stiffness is 0".
    """
    found: List[str] = []
    for v in variants:
        for name in variant_noop_fields(env, v):
            if name not in found:
                found.append(name)
    for name in found:
        warnings.warn(f"{name} scaling is a no-op for {env.spec.name}: the model field it scales is "
                      f"zero everywhere (SPEC section 6), so these variants equal the base model",
                      UserWarning, stacklevel=2)
    if variants and all(variant_is_noop(env, v) for v in variants) and not found:
        warnings.warn(f"every variant of this grid is the unperturbed {env.spec.name} model",
                      UserWarning, stacklevel=2)
    return found
