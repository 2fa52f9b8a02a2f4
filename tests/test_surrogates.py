"""Surrogate spike functions (SPEC E3, E6): Heaviside forward, closed-form pseudo-derivatives backward."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jsnn import SURROGATES, LIFParameters, arctan_spike, lif_scan, superspike, triangle_spike
from jsnn.surrogates import spike_fn, surrogate_grad, surrogate_peak

# closed forms written out independently of jsnn.surrogates
CLOSED_FORMS = {
    # E6: 1 / (beta |x| + 1)^2
    "superspike": lambda x, beta: 1.0 / (beta * np.abs(x) + 1.0) ** 2,
    # derivative of arctan(pi/2 * beta * x) / pi + 1/2
    "arctan": lambda x, beta: (beta / 2.0) / (1.0 + (np.pi * beta * x / 2.0) ** 2),
    # triangle of half-width 1/beta and height 1
    "triangle": lambda x, beta: np.maximum(0.0, 1.0 - beta * np.abs(x)),
}
FUNCS = {"superspike": superspike, "arctan": arctan_spike, "triangle": triangle_spike}

X = np.concatenate([np.linspace(-0.2, 0.2, 401), [-3.0, -1.0, -1e-7, 0.0, 1e-7, 1.0, 3.0]]).astype(np.float32)


def test_registry():
    assert set(SURROGATES) >= {"superspike", "arctan", "triangle"}
    for name, fn in FUNCS.items():
        assert SURROGATES[name] is fn
        assert spike_fn(name) is fn


@pytest.mark.parametrize("name", sorted(FUNCS))
def test_forward_is_heaviside(name):
    z = np.asarray(jax.jit(lambda x: FUNCS[name](x, 100.0))(jnp.asarray(X)))
    np.testing.assert_array_equal(z, (X > 0).astype(np.float32))
    assert float(FUNCS[name](jnp.float32(0.0), 100.0)) == 0.0  # H(0) = 0
    assert z.dtype == np.float32


@pytest.mark.parametrize("name", sorted(FUNCS))
@pytest.mark.parametrize("beta", [100.0, 10.0, 3.0])
def test_backward_matches_closed_form(name, beta):
    grad = jax.jit(jax.vmap(jax.grad(lambda x: FUNCS[name](x, beta))))(jnp.asarray(X))
    np.testing.assert_allclose(np.asarray(grad), CLOSED_FORMS[name](X.astype(np.float64), beta), rtol=1e-5, atol=1e-7)
    # and the exported pseudo-derivative is the same function
    np.testing.assert_allclose(np.asarray(surrogate_grad(name)(jnp.asarray(X), beta)), np.asarray(grad), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", sorted(FUNCS))
def test_backward_scales_cotangent(name):
    x = jnp.asarray(X[:50])
    g = jnp.linspace(-2.0, 3.0, 50)
    _, vjp = jax.vjp(lambda x: FUNCS[name](x, 100.0), x)
    (dx,) = vjp(g)
    np.testing.assert_allclose(np.asarray(dx), np.asarray(g) * CLOSED_FORMS[name](X[:50].astype(np.float64), 100.0),
                               rtol=1e-5, atol=1e-7)


def test_superspike_e6_values():
    """Also callable on Python scalars (the public jsnn.superspike(x, beta))."""
    assert float(superspike(0.5, 100.0)) == 1.0 and float(superspike(0.0, 100.0)) == 0.0
    assert float(jax.grad(superspike)(0.0, 100.0)) == 1.0
    np.testing.assert_allclose(float(jax.grad(superspike)(0.01, 100.0)), 0.25, rtol=1e-6)  # 1/(1+1)^2
    np.testing.assert_allclose(float(jax.grad(superspike)(-0.02, 100.0)), 1.0 / 9.0, rtol=1e-6)


@pytest.mark.parametrize("name", sorted(FUNCS))
def test_surrogate_peak(name):
    np.testing.assert_allclose(surrogate_peak(name, 100.0), CLOSED_FORMS[name](0.0, 100.0), rtol=1e-6)
    # usable inside jit (the diagnostics of the networks call it while being traced)
    out = jax.jit(lambda x: x * surrogate_peak(name, 100.0))(jnp.float32(2.0))
    np.testing.assert_allclose(float(out), 2.0 * CLOSED_FORMS[name](0.0, 100.0), rtol=1e-6)


def test_unknown_surrogate_is_a_clear_error():
    with pytest.raises(ValueError, match=r"surrogate.*'nope'.*superspike"):
        LIFParameters(surrogate="nope")
    with pytest.raises(ValueError, match="unknown surrogate 'nope'"):
        spike_fn("nope")
    with pytest.raises(ValueError, match="unknown surrogate 'nope'"):
        surrogate_grad("nope")


@pytest.mark.parametrize("name", sorted(FUNCS))
@pytest.mark.parametrize("beta", [100.0, 20.0])
def test_surrogate_selected_by_name_in_lif(name, beta):
    """Through lif_scan: with x = [x0, 0], v'_1 = a x0 and dz_1/dx0 = a * surrogate(a x0 - v_th)."""
    p = LIFParameters(surrogate=name, beta=beta)
    a = p.dt * p.tau_mem_inv
    x0 = np.array([9.5, 9.9, 10.0, 10.05, 10.3, 11.0, 14.0], np.float32)
    x = jnp.zeros((2, x0.size)).at[0].set(x0)
    g = jax.jit(jax.grad(lambda x: lif_scan(x, p, unroll=1)[1].sum()))(x)
    expected = a * CLOSED_FORMS[name](a * x0.astype(np.float64) - p.v_th, beta)
    np.testing.assert_allclose(np.asarray(g[0]), expected, rtol=1e-4, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(g[1]), 0.0)  # x_1 has not reached v at t = 1 (E1 uses the old current)


def test_surrogates_differ_inside_lif():
    x = jnp.zeros((2, 3)).at[0].set(jnp.array([9.0, 10.2, 12.0]))
    grads = {
        n: np.asarray(jax.grad(lambda x: lif_scan(x, LIFParameters(surrogate=n), unroll=1).sum())(x)[0])
        for n in FUNCS
    }
    assert not np.allclose(grads["superspike"], grads["arctan"])
    assert not np.allclose(grads["superspike"], grads["triangle"])


def _reset_case(detach):
    """Scalar neuron, x = [x0, 0, 0], loss = v'_2 (pre-reset voltage at t = 2, which sees the reset at t = 1)."""
    p = LIFParameters(detach_reset=detach)

    def loss(x0):
        x = jnp.zeros((3, 1)).at[0, 0].set(x0)
        _, v = lif_scan(x, p, return_voltages=True, unroll=1)
        return v[2, 0]

    return jax.grad(loss)(jnp.float32(12.0)), p


def test_detach_reset_changes_the_gradient():
    """x0 = 12: v'_1 = a x0 = 1.2 spikes, v_1 = (1 - z) v'_1 + z v_reset; v'_2 = (1 - a) v_1 + a * decay * x0.

    Through the reset: dv_1/dx0 = (1 - z) a + (v_reset - v'_1) dz/dx0, dz/dx0 = a * sg(v'_1 - v_th).
    Detached: dv_1/dx0 = (1 - z) a = 0 (z = 1).
    """
    g_through, p = _reset_case(False)
    g_detached, q = _reset_case(True)
    a, decay, x0 = p.dt * p.tau_mem_inv, 1 - p.dt * p.tau_syn_inv, 12.0
    v1_pre = a * x0
    dz = a * CLOSED_FORMS["superspike"](v1_pre - p.v_th, p.beta)
    expected_through = (1 - a) * ((p.v_reset - v1_pre) * dz) + a * decay
    expected_detached = a * decay
    np.testing.assert_allclose(float(g_through), expected_through, rtol=1e-4)
    np.testing.assert_allclose(float(g_detached), expected_detached, rtol=1e-5)
    assert abs(float(g_through) - float(g_detached)) > 1e-4
    assert q.detach_reset and not p.detach_reset  # default: differentiate through the reset ([choice])


def test_detach_reset_leaves_forward_unchanged():
    x = jnp.asarray(np.random.default_rng(0).normal(1.0, 6.0, (30, 2, 8)).astype(np.float32))
    z0, v0 = lif_scan(x, LIFParameters(), return_voltages=True, unroll=1)
    z1, v1 = lif_scan(x, LIFParameters(detach_reset=True), return_voltages=True, unroll=1)
    np.testing.assert_array_equal(np.asarray(z0), np.asarray(z1))
    np.testing.assert_array_equal(np.asarray(v0), np.asarray(v1))
