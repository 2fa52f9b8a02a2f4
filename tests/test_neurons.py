"""LIF / LI neurons (SPEC section 1, E1-E5) against a plain NumPy transcription of the equations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jsnn import LIFParameters, LIParameters, li_scan, li_step, lif_scan, lif_step
from jsnn.neurons import NeuronState

# ----------------------------------------------------------------------------------------------------------
# NumPy reference: SPEC E1-E5, float64, explicit loop over t. `order` selects deliberately wrong variants so
# the tests can prove that the order of the equations is observable and that lif_scan uses SPEC's.


def ref_lif(x, p, *, order="spec", spiking=True):
    """x: [T, ..., n]. Returns (spikes, pre-reset voltages v') as float64 arrays of x's shape."""
    x = np.asarray(x, np.float64)
    v = np.zeros(x.shape[1:])
    i = np.zeros(x.shape[1:])
    zs, vs = [], []
    for t in range(x.shape[0]):
        if order == "input_first":  # wrong: new input enters before integration (E5 before E1)
            i = i + x[t]
        v_new = v + p.dt * p.tau_mem_inv * ((p.v_leak - v) + i)  # E1, old current
        if order == "input_before_decay":  # wrong: E5 before E2, so the new input decays at once
            i_new = (i + x[t]) - p.dt * p.tau_syn_inv * (i + x[t])
        else:
            i_new = i - p.dt * p.tau_syn_inv * i  # E2
        if spiking:
            z = (v_new - p.v_th > 0).astype(np.float64)  # E3, H(0) = 0
            v_out = (1 - z) * v_new + z * p.v_reset  # E4
        else:
            z = np.zeros_like(v_new)
            v_out = v_new
        if order == "spec":
            i_new = i_new + x[t]  # E5
        zs.append(z)
        vs.append(v_new)
        v, i = v_out, i_new
    return np.stack(zs), np.stack(vs)


def ref_li(x, p):
    return ref_lif(x, p, spiking=False)[1]


def _safe_neurons(v_ref, v_th, margin=1e-3):
    """Mask over the trailing neuron index (all leading non-time dims kept): neurons whose reference
    voltage never comes within `margin` of threshold, where float32 vs float64 cannot flip a spike."""
    return np.all(np.abs(v_ref - v_th) > margin, axis=0)


_lif = jax.jit(lif_scan, static_argnames=("return_voltages", "unroll"))
_li = jax.jit(li_scan, static_argnames=("unroll",))


def _random_input(seed, shape, scale=6.0, offset=1.0):
    rng = np.random.default_rng(seed)
    return (offset + scale * rng.standard_normal(shape)).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# parameters


def test_lif_defaults_are_spec_table():
    p = LIFParameters()
    assert (p.tau_syn_inv, p.tau_mem_inv, p.v_leak, p.v_reset, p.v_th, p.dt) == (200.0, 100.0, 0.0, 0.0, 1.0, 0.001)
    assert p.surrogate == "superspike" and p.beta == 100.0 and p.detach_reset is False


def test_li_defaults_are_spec_table():
    p = LIParameters()
    assert (p.tau_syn_inv, p.tau_mem_inv, p.v_leak, p.dt) == (200.0, 100.0, 0.0, 0.001)


@pytest.mark.parametrize("cls", [LIFParameters, LIParameters])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), -0.001, 0.0])
def test_bad_dt_raises_naming_field(cls, bad):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.dt"):
        cls(dt=bad)


@pytest.mark.parametrize("field", ["tau_syn_inv", "tau_mem_inv", "v_leak", "v_th", "v_reset"])
def test_non_finite_lif_fields_raise_naming_field(field):
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match=rf"LIFParameters\.{field}"):
            LIFParameters(**{field: bad})


@pytest.mark.parametrize("field", ["tau_syn_inv", "tau_mem_inv"])
def test_negative_rates_raise(field):
    with pytest.raises(ValueError, match=rf"LIFParameters\.{field}"):
        LIFParameters(**{field: -1.0})


def test_numpy_scalar_nan_is_rejected():
    with pytest.raises(ValueError, match=r"LIFParameters\.dt"):
        LIFParameters(dt=np.float32("nan"))
    with pytest.raises(ValueError, match=r"LIParameters\.v_leak"):
        LIParameters(v_leak=np.float64("inf"))


def test_parameters_are_pytrees_and_traceable():
    """Float fields are pytree leaves: they can be traced (vmap over a parameter grid)."""
    p = LIFParameters()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 6
    x = jnp.full((5, 1), 15.0)
    v_th = jnp.array([0.5, 1.0, 2.0])
    out = jax.vmap(lambda th: lif_scan(x, p.replace(v_th=th), unroll=1))(v_th)
    assert out.shape == (3, 5, 1)
    # a lower threshold never gives fewer spikes here
    assert np.all(np.diff(np.asarray(out.sum(axis=(1, 2)))) <= 0)


# ----------------------------------------------------------------------------------------------------------
# LIF vs reference


@pytest.mark.parametrize(
    "params",
    [
        LIFParameters(),
        LIFParameters(v_leak=0.2, v_reset=-0.1, v_th=0.8, tau_mem_inv=150.0, tau_syn_inv=120.0),
        LIFParameters(dt=0.0005, v_reset=0.3, v_leak=0.3),
    ],
    ids=["spec", "leak-reset", "small-dt"],
)
def test_lif_matches_numpy_reference(params):
    x = _random_input(0, (30, 4, 64))
    z_ref, v_ref = ref_lif(x, params)
    z, v = _lif(jnp.asarray(x), params, return_voltages=True, unroll=1)
    z, v = np.asarray(z), np.asarray(v)
    assert z.dtype == np.float32 and v.dtype == np.float32
    safe = _safe_neurons(v_ref, params.v_th)
    assert safe.mean() > 0.8, "test input too close to threshold"
    assert z_ref[:, safe].sum() > 100, "test input should make neurons spike"
    np.testing.assert_array_equal(z[:, safe], z_ref[:, safe])  # exact spike trains
    np.testing.assert_allclose(v[:, safe], v_ref[:, safe], rtol=1e-5, atol=1e-5)


def test_lif_spikes_equal_threshold_of_returned_voltages():
    x = _random_input(1, (30, 3, 50))
    z, v = _lif(jnp.asarray(x), LIFParameters(), return_voltages=True, unroll=1)
    np.testing.assert_array_equal(np.asarray(z), (np.asarray(v) > 1.0).astype(np.float32))
    assert np.asarray(z).sum() > 0


def test_return_voltages_flag():
    x = jnp.asarray(_random_input(2, (10, 7)))
    only = _lif(x, LIFParameters(), unroll=1)
    both = _lif(x, LIFParameters(), return_voltages=True, unroll=1)
    assert isinstance(only, jax.Array) and only.shape == x.shape
    assert isinstance(both, tuple) and len(both) == 2
    assert both[0].shape == both[1].shape == x.shape
    np.testing.assert_array_equal(np.asarray(both[0]), np.asarray(only))


def test_e1_integrates_with_the_old_current():
    """A single pulse at t=0 is invisible to v' at t=0 (E1 uses the current from before E5)."""
    p = LIFParameters()
    c = 5.0
    x = np.zeros((4, 1), np.float32)
    x[0] = c
    _, v = _lif(jnp.asarray(x), p, return_voltages=True, unroll=1)
    v = np.asarray(v)[:, 0]
    a, decay = p.dt * p.tau_mem_inv, 1 - p.dt * p.tau_syn_inv
    assert v[0] == 0.0
    np.testing.assert_allclose(v[1], a * c, rtol=1e-6)
    np.testing.assert_allclose(v[2], (1 - a) * a * c + a * decay * c, rtol=1e-6)
    # the wrong order (input first) would already move v at t=0
    assert ref_lif(x, p, order="input_first")[1][0, 0] != 0.0


def test_e5_new_input_enters_after_decay():
    """x_t is added after E2's decay: an input at t=1 is not decayed before it reaches v at t=2."""
    p = LIFParameters()
    x = np.zeros((5, 1), np.float32)
    x[0], x[1] = 4.0, 3.0
    _, v = _lif(jnp.asarray(x), p, return_voltages=True, unroll=1)
    v = np.asarray(v)
    _, v_spec = ref_lif(x, p)
    _, v_wrong = ref_lif(x, p, order="input_before_decay")
    _, v_first = ref_lif(x, p, order="input_first")
    assert np.abs(v_spec - v_wrong).max() > 1e-2 and np.abs(v_spec - v_first).max() > 1e-2
    np.testing.assert_allclose(v, v_spec, rtol=1e-6, atol=1e-7)
    a, decay = p.dt * p.tau_mem_inv, 1 - p.dt * p.tau_syn_inv
    v1 = a * 4.0
    np.testing.assert_allclose(v[2, 0], v1 + a * (-v1 + decay * 4.0 + 3.0), rtol=1e-6)


def test_threshold_is_strict_and_reset_goes_to_v_reset():
    """E3 H(0) = 0 and E4: after a spike the next step starts from v_reset (not from 0 or v')."""
    p = LIFParameters(v_reset=0.25, v_leak=0.0)
    a = p.dt * p.tau_mem_inv
    # constant current I (reached from t=1 on); choose I so that v'_1 = a * I = 1.5 crosses threshold
    big = 1.5 / a
    decay = 1 - p.dt * p.tau_syn_inv
    x = np.zeros((3, 1), np.float32)
    x[0] = big
    x[1] = -decay * big  # cancels the current, so v'_2 only shows where the reset left v
    z, v = _lif(jnp.asarray(x), p, return_voltages=True, unroll=1)
    z, v = np.asarray(z)[:, 0], np.asarray(v)[:, 0]
    assert z.tolist() == [0.0, 1.0, 0.0]
    np.testing.assert_allclose(v[1], 1.5, rtol=1e-6)
    expected_v2 = p.v_reset + a * (p.v_leak - p.v_reset)  # from v_reset (0.225), not 0 (0.0), not v' (1.35)
    np.testing.assert_allclose(v[2], expected_v2, rtol=1e-5, atol=1e-6)
    # exactly at threshold: no spike (dyadic values so float32 hits v' == v_th exactly)
    q = LIFParameters(dt=0.125, tau_mem_inv=1.0, tau_syn_inv=0.0, v_th=1.0)
    x = np.zeros((2, 1), np.float32)
    x[0] = 8.0  # v'_1 = 0.125 * 8 = 1.0 exactly
    z, v = _lif(jnp.asarray(x), q, return_voltages=True, unroll=1)
    assert float(v[1, 0]) == 1.0 and float(z[1, 0]) == 0.0


def test_zero_initial_state():
    """Every call starts from v = 0, i = 0: the first v' is dt * tau_mem_inv * v_leak, whatever x_0 is."""
    for v_leak in (0.0, 0.5):
        p = LIFParameters(v_leak=v_leak, v_reset=v_leak)
        x = jnp.asarray(_random_input(3, (6, 2, 9), scale=50.0))
        _, v = _lif(x, p, return_voltages=True, unroll=1)
        np.testing.assert_allclose(np.asarray(v[0]), p.dt * p.tau_mem_inv * v_leak, rtol=1e-6, atol=0)
        # no state carries over: a run on the second half equals a fresh run, not the continuation
        z_full = np.asarray(_lif(x, p, unroll=1))
        z_tail = np.asarray(_lif(x[3:], p, unroll=1))
        np.testing.assert_array_equal(z_tail, ref_lif(np.asarray(x[3:]), p)[0].astype(np.float32))
        assert z_full.shape[0] == 6


def test_lif_step_single_step():
    p = LIFParameters()
    state = NeuronState(jnp.array([0.5, 0.95]), jnp.array([2.0, 8.0]))
    new, z, v_pre = lif_step(state, jnp.array([1.0, -1.0]), p)
    v_exp = np.array([0.5, 0.95]) + 0.1 * (-np.array([0.5, 0.95]) + np.array([2.0, 8.0]))
    np.testing.assert_allclose(np.asarray(v_pre), v_exp, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(z), [0.0, 1.0])
    np.testing.assert_allclose(np.asarray(new.v), [v_exp[0], 0.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(new.i), [2.0 * 0.8 + 1.0, 8.0 * 0.8 - 1.0], rtol=1e-6)


def test_arbitrary_leading_batch_dims():
    x = _random_input(4, (30, 2, 3, 16))
    p = LIFParameters()
    z4, v4 = _lif(jnp.asarray(x), p, return_voltages=True, unroll=1)
    assert z4.shape == v4.shape == x.shape
    z2, v2 = _lif(jnp.asarray(x.reshape(30, -1)), p, return_voltages=True, unroll=1)
    np.testing.assert_array_equal(np.asarray(z4).reshape(30, -1), np.asarray(z2))
    np.testing.assert_allclose(np.asarray(v4).reshape(30, -1), np.asarray(v2), rtol=1e-6, atol=1e-6)
    z_ref, v_ref = ref_lif(x, p)
    safe = _safe_neurons(v_ref, p.v_th)
    np.testing.assert_array_equal(np.asarray(z4)[:, safe], z_ref[:, safe])
    # a plain [T, n] input and a single step T = 1 work too
    assert _lif(jnp.ones((1, 5)), p, unroll=1).shape == (1, 5)
    assert _li(jnp.ones((1, 2, 5)), LIParameters(), unroll=1).shape == (1, 2, 5)


def test_time_axis_required():
    with pytest.raises(ValueError, match="time-major"):
        lif_scan(jnp.float32(1.0))
    with pytest.raises(ValueError, match="time-major"):
        li_scan(jnp.zeros((0, 3)))


@pytest.mark.parametrize("unroll", [True])
def test_unrolled_equals_plain_scan(unroll):
    # T = 16 rather than 30: a fully unrolled scan compiles slowly on CPU (seconds), the equality is the same
    x = jnp.asarray(_random_input(5, (16, 2, 40)))
    p = LIFParameters()
    z1, v1 = _lif(x, p, return_voltages=True, unroll=1)
    zu, vu = _lif(x, p, return_voltages=True, unroll=unroll)
    np.testing.assert_array_equal(np.asarray(zu), np.asarray(z1))
    np.testing.assert_allclose(np.asarray(vu), np.asarray(v1), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(_li(x, LIParameters(), unroll=unroll)), np.asarray(_li(x, LIParameters(), unroll=1)),
        rtol=1e-6, atol=1e-6,
    )


def test_unrolled_gradient_equals_plain_scan():
    x = jnp.asarray(_random_input(6, (10, 24)))
    p = LIFParameters()

    def loss(x, unroll):
        z, v = lif_scan(x, p, return_voltages=True, unroll=unroll)
        return jnp.sum(z * jnp.arange(10.0)[:, None]) + jnp.sum(v**2)

    g1 = jax.jit(jax.grad(lambda x: loss(x, 1)))(x)
    gu = jax.jit(jax.grad(lambda x: loss(x, True)))(x)
    np.testing.assert_allclose(np.asarray(gu), np.asarray(g1), rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------
# LI


@pytest.mark.parametrize("params", [LIParameters(), LIParameters(v_leak=0.3, tau_mem_inv=70.0, tau_syn_inv=300.0)])
def test_li_matches_numpy_reference(params):
    x = _random_input(7, (30, 3, 20), scale=20.0)
    v = np.asarray(_li(jnp.asarray(x), params, unroll=1))
    np.testing.assert_allclose(v, ref_li(x, params), rtol=1e-5, atol=1e-5)


def test_li_has_no_threshold_or_reset():
    """A large constant drive pushes v far above 1 and it stays there (no reset)."""
    x = jnp.full((30, 1), 100.0)
    v = np.asarray(_li(x, LIParameters(), unroll=1))[:, 0]
    assert v[0] == 0.0
    assert v.max() > 50.0
    assert np.all(np.diff(v) > 0)


def test_li_step_single_step():
    p = LIParameters(v_leak=0.1)
    s = li_step(NeuronState(jnp.array([2.0]), jnp.array([3.0])), jnp.array([0.5]), p)
    np.testing.assert_allclose(np.asarray(s.v), [2.0 + 0.1 * (0.1 - 2.0 + 3.0)], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s.i), [3.0 * 0.8 + 0.5], rtol=1e-6)
    assert math.isclose(float(s.v[0]), 2.11, rel_tol=1e-6)
