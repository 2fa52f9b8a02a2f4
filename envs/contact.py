"""Plane-capsule contact frames as CPU MuJoCo builds them (used by Ant, SPEC section 5).

The tangent axes of a contact frame matter for pyramidal friction cones (MuJoCo's default, Gymnasium's
Ant-v4): the pyramid edges are ``n +- mu * t1`` and ``n +- mu * t2``, so rotating (t1, t2) about the
normal rotates the pyramid and changes the contact forces.

CPU MuJoCo (``mjc_PlaneCapsule`` then ``mju_makeFrame``) takes the capsule axis as the first tangent
candidate; since that axis has unit length it is always used: projected onto the plane and normalised
(only an exactly vertical capsule falls back to a fixed axis). MJX's ``plane_capsule`` (mujoco-mjx
3.17.0, ``collision_primitive.py``) instead tests the norm of the PROJECTED axis against 0.5 and falls
back to the fixed (0, 1, 0) tangent whenever the capsule is within 30 degrees of the plane normal. Ant's
shins (ankle range 30-70 degrees below the hip plane, plus torso tilt) often stand that steep, and the
legs sit at 45 degrees in the plane, so the two pyramids differ by a 45-degree-ish rotation: at those
states MJX's qacc differs from MuJoCo's by up to ~20 (relative, float64, 100/50 solver iterations).
The planar robots (Hopper, HalfCheetah, Walker2d) are unaffected: their capsule axes project onto +-x,
and with equal tangential frictions the pyramid of frame (x, y) is the pyramid of (y, -x).

:func:`mujoco_plane_capsule_frames` swaps MJX's plane-capsule collider for one with MuJoCo's frame rule
while a function is being TRACED (MJX looks the collider up in a module-level table at trace time), so
the fix applies to exactly the programs traced inside the ``with`` block (Ant's ``reset_to``/``step``)
and nothing else; it is not thread-safe against concurrent tracing of other MJX programs.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import mujoco

from mujoco.mjx._src import collision_driver as _mjx_collision_driver
from mujoco.mjx._src import collision_primitive as _mjx_primitive
from mujoco.mjx._src import math as _mjx_math

_PLANE_CAPSULE = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_CAPSULE)


@_mjx_primitive.collider(ncon=2)
def plane_capsule_mujoco_frame(plane, cap):
    """MJX's ``plane_capsule`` (two sphere-plane contacts at the capsule ends) with CPU MuJoCo's
    tangent: the capsule axis projected onto the plane, falling back to MJX's fixed axis only when the
    projection vanishes (a vertical capsule)."""
    n, axis = plane.mat[:, 2], cap.mat[:, 2]
    b, b_norm = _mjx_math.normalize_with_norm(axis - n * jnp.dot(n, axis))
    y, z = jnp.array([0.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0])
    b = jnp.where(b_norm < 1e-6, jnp.where((-0.5 < n[1]) & (n[1] < 0.5), y, z), b)
    frame = jnp.array([[n, b, jnp.cross(n, b)]])
    segment = axis * cap.size[1]
    collisions = []
    for offset in (segment, -segment):
        dist, pos = _mjx_primitive._plane_sphere(n, plane.pos, cap.pos + offset, cap.size[0])
        collisions.append((jnp.expand_dims(dist, 0), jnp.expand_dims(pos, 0), frame))
    return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *collisions)


@contextlib.contextmanager
def mujoco_plane_capsule_frames():
    """Within the block, MJX traces plane-capsule contacts with CPU MuJoCo's frame (see module doc)."""
    table = _mjx_collision_driver._COLLISION_FUNC
    previous = table[_PLANE_CAPSULE]
    table[_PLANE_CAPSULE] = plane_capsule_mujoco_frame
    try:
        yield
    finally:
        table[_PLANE_CAPSULE] = previous
