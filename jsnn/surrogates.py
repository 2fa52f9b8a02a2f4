"""Spike functions with surrogate gradients (SPEC section 1, E3 and E6).

Each spike function is the Heaviside step H(x) = 1 if x > 0 else 0 in the forward pass and a smooth
pseudo-derivative in the backward pass, implemented with `jax.custom_vjp`. They are selected by name
(`LIFParameters.surrogate`) from `SURROGATES`; `surrogate_grad(name)` gives the pseudo-derivative itself,
used by the diagnostics that report how many voltages sit inside the surrogate's window.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

Array = jax.Array


def superspike_grad(x: Array, beta: float) -> Array:
    """SuperSpike pseudo-derivative of E6: 1 / (beta * |x| + 1)^2. Peak 1 at x = 0."""
    return 1.0 / (beta * jnp.abs(x) + 1.0) ** 2


def arctan_grad(x: Array, beta: float) -> Array:
    """Arctan pseudo-derivative, d/dx [arctan(pi/2 * beta * x) / pi]: (beta/2) / (1 + (pi/2 beta x)^2)."""
    return (beta / 2.0) / (1.0 + (jnp.pi / 2.0 * beta * x) ** 2)


def triangle_grad(x: Array, beta: float) -> Array:
    """Triangle pseudo-derivative: max(0, 1 - beta * |x|). Peak 1 at x = 0, zero beyond |x| = 1/beta."""
    return jnp.maximum(0.0, 1.0 - beta * jnp.abs(x))


def _heaviside(x: Array) -> Array:
    """E3: H(x) = 1 if x > 0 else 0, in the dtype of x (a Python scalar x gives a float32 array)."""
    x = jnp.asarray(x)
    return (x > 0).astype(x.dtype)


def _make_spike_fn(grad_fn: Callable[[Array, float], Array]) -> Callable[[Array, float], Array]:
    @functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
    def spike(x, beta):
        return _heaviside(x)

    def fwd(x, beta):
        return _heaviside(x), x

    def bwd(beta, x, g):
        return (g * grad_fn(x, beta).astype(g.dtype),)

    spike.defvjp(fwd, bwd)
    return spike


superspike = _make_spike_fn(superspike_grad)
superspike.__doc__ = """Heaviside forward (E3), SuperSpike backward (E6): dH/dx ~ 1 / (beta |x| + 1)^2.

Args:
  x: the distance to threshold, v' - v_th.
  beta: surrogate sharpness (SPEC default 100), a Python float (static).
"""
arctan_spike = _make_spike_fn(arctan_grad)
triangle_spike = _make_spike_fn(triangle_grad)

SURROGATES: dict[str, Callable[[Array, float], Array]] = {
    "superspike": superspike,
    "arctan": arctan_spike,
    "triangle": triangle_spike,
}
_GRADS: dict[str, Callable[[Array, float], Array]] = {
    "superspike": superspike_grad,
    "arctan": arctan_grad,
    "triangle": triangle_grad,
}


def spike_fn(name: str) -> Callable[[Array, float], Array]:
    """The spike function registered under `name` (see SURROGATES)."""
    try:
        return SURROGATES[name]
    except KeyError:
        raise ValueError(f"unknown surrogate {name!r}; known: {sorted(SURROGATES)}") from None


def surrogate_grad(name: str) -> Callable[[Array, float], Array]:
    """The pseudo-derivative used by the backward pass of surrogate `name`."""
    try:
        return _GRADS[name]
    except KeyError:
        raise ValueError(f"unknown surrogate {name!r}; known: {sorted(_GRADS)}") from None


def surrogate_peak(name: str, beta: float) -> float:
    """Maximum of the pseudo-derivative (reached at x = 0) of surrogate `name`.

    Evaluated at compile time so that it is a Python float also while a caller is being traced by jit.
    """
    with jax.ensure_compile_time_eval():
        return float(surrogate_grad(name)(jnp.zeros(()), beta))
