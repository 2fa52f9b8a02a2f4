"""Min-max current encoder (SPEC E7-E10), Poisson encoder and entropy profile (E12) vs NumPy references."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jsnn import EncoderParameters, encode_min_max, encode_poisson, encoder_currents, entropy_profile

# ----------------------------------------------------------------------------------------------------------
# NumPy reference (float64, explicit loops)


def ref_currents(obs, s_min, s_max, p, rescale="per_channel"):
    obs, s_min, s_max = (np.asarray(t, np.float64) for t in (obs, s_min, s_max))
    s = np.minimum(np.maximum(obs, s_min), s_max)  # E7
    x = np.maximum(np.concatenate([s, -s], axis=-1), 0.0)  # E8
    if rescale == "per_channel":  # E9
        lo = np.maximum(np.concatenate([s_min, -s_max]), 0.0)
        hi = np.maximum(np.concatenate([s_max, -s_min]), 0.0)
        num, den = x - lo, hi - lo
    else:  # "shared": one denominator S_max - S_min for both halves, no offset
        num, den = x, np.concatenate([s_max - s_min, s_max - s_min])
    frac = np.zeros(np.broadcast_shapes(num.shape, den.shape))
    for idx in np.ndindex(frac.shape):
        j = idx[-1]
        frac[idx] = num[idx] / den[j] if den[j] > 0 else 0.0  # empty range: held at a
    return p.a + frac * (p.b - p.a)


def ref_encode(obs, s_min, s_max, p, rescale="per_channel"):
    """E10: LIF with the current as a constant direct input (E1 with i = I), from v = 0. Returns (z, v')."""
    current = ref_currents(obs, s_min, s_max, p, rescale)
    v = np.zeros_like(current)
    zs, vs = [], []
    for _ in range(p.t_sim):
        v_new = v + p.dt * p.tau_mem_inv * ((p.v_leak - v) + current)
        z = (v_new > p.v_th).astype(np.float64)
        v = (1 - z) * v_new + z * p.v_reset
        zs.append(z)
        vs.append(v_new)
    return np.stack(zs), np.stack(vs)


_encode = jax.jit(encode_min_max, static_argnames=("unroll",))
_poisson = jax.jit(encode_poisson, static_argnames=("t_sim", "rescale"))
# most tests share the observation shape (8, 16, D) so that the jitted encoder compiles once for them
SHAPE = (8, 16)

D = 5
S_MIN = np.array([-2.0, 0.5, -3.0, 1.0, -1.0], np.float32)  # mixed-sign, positive-only, negative-only dims
S_MAX = np.array([3.0, 4.0, -0.5, 1.0, 1.0], np.float32)  # dim 3 is constant


def _obs_within(seed, shape):
    rng = np.random.default_rng(seed)
    return rng.uniform(S_MIN, S_MAX, shape + (D,)).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# parameters


def test_encoder_defaults_are_spec_table():
    p = EncoderParameters()
    assert (p.a, p.b, p.tau_mem_inv, p.tau_syn_inv, p.v_th, p.v_leak, p.v_reset, p.dt, p.t_sim) == (
        0.5, 13.1, 100.0, 50.0, 1.0, 0.3, 0.3, 0.001, 30,
    )
    assert p.rescale == "per_channel"


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.001, 0.0, np.float32("nan")])
def test_encoder_bad_dt_raises_naming_field(bad):
    with pytest.raises(ValueError, match=r"EncoderParameters\.dt"):
        EncoderParameters(dt=bad)


@pytest.mark.parametrize("field", ["a", "b", "v_th", "v_leak", "v_reset", "tau_mem_inv"])
def test_encoder_non_finite_raises_naming_field(field):
    with pytest.raises(ValueError, match=rf"EncoderParameters\.{field}"):
        EncoderParameters(**{field: float("nan")})


def test_encoder_bad_options():
    with pytest.raises(ValueError, match="rescale"):
        EncoderParameters(rescale="global")
    with pytest.raises(ValueError, match="t_sim"):
        EncoderParameters(t_sim=0)
    with pytest.raises(ValueError, match="surrogate"):
        EncoderParameters(surrogate="nope").lif()


# ----------------------------------------------------------------------------------------------------------
# E7-E10


@pytest.mark.parametrize("rescale", ["per_channel", "shared"])
def test_currents_match_reference(rescale):
    p = EncoderParameters(rescale=rescale)
    obs = _obs_within(0, (64,))
    got = np.asarray(encoder_currents(obs, S_MIN, S_MAX, p))
    np.testing.assert_allclose(got, ref_currents(obs, S_MIN, S_MAX, p, rescale), rtol=1e-5, atol=1e-5)
    if rescale == "per_channel":  # every channel lies in [a, b]
        assert got.min() >= p.a - 1e-6 and got.max() <= p.b + 1e-5


def test_per_channel_uses_the_whole_range():
    """Each channel's smallest possible value maps to a and its largest to b (SPEC section 2)."""
    p = EncoderParameters()
    got = np.asarray(encoder_currents(np.stack([S_MIN, S_MAX]), S_MIN, S_MAX, p))
    lo_obs, hi_obs = got
    # positive channels: S_min -> a unless dim never positive; S_max -> b unless never positive
    np.testing.assert_allclose(lo_obs[[0, 1, 4]], p.a, atol=1e-6)
    np.testing.assert_allclose(hi_obs[[0, 1, 4]], p.b, atol=1e-5)
    np.testing.assert_allclose(lo_obs[D + np.array([0, 2, 4])], p.b, atol=1e-5)  # -S_min is the largest of -S
    np.testing.assert_allclose(hi_obs[D + np.array([0, 4])], p.a, atol=1e-6)
    # channels that never take a value (dim 2 never positive, dims 1, 3 never negative) held at a
    np.testing.assert_allclose(got[:, [2, D + 1, D + 3]], p.a, atol=1e-6)


@pytest.mark.parametrize(
    "params",
    [
        EncoderParameters(),
        EncoderParameters(rescale="shared"),
        EncoderParameters(a=0.2, b=20.0, tau_mem_inv=80.0, v_th=0.9, v_leak=0.1, v_reset=0.0, t_sim=17),
    ],
    ids=["spec", "shared", "other"],
)
def test_encode_matches_reference(params):
    obs = _obs_within(1, SHAPE)
    z = np.asarray(_encode(jnp.asarray(obs), S_MIN, S_MAX, params, unroll=1))
    z_ref, v_ref = ref_encode(obs, S_MIN, S_MAX, params, params.rescale)
    assert z.shape == (params.t_sim, 8, 16, 2 * D)
    safe = np.all(np.abs(v_ref - params.v_th) > 1e-4, axis=0)
    assert safe.mean() > 0.9
    assert z_ref.sum() > 100
    np.testing.assert_array_equal(z[:, safe], z_ref[:, safe])


def test_encode_constant_current_spike_counts():
    """Direct current I from v = 0 with E1 only (no synaptic filter): a hand-derived special case.

    a = dt tau = 0.1, v_leak = v_reset = 0.3 -> v'_1 = 0.1 (0.3 + I). With I = b = 13.1, v'_1 = 1.34 > 1, then
    from v_reset: v' = 0.3 + 0.1 * 13.1 = 1.61 > 1, so the b-channel fires every step; with I = a = 0.5 the
    fixed point is v_leak + I = 0.8 < v_th, so the a-channel never fires.
    """
    s_min, s_max = np.array([0.0], np.float32), np.array([1.0], np.float32)
    z = np.asarray(_encode(jnp.array([[1.0], [0.0]]), s_min, s_max, EncoderParameters(), unroll=1))
    np.testing.assert_array_equal(z[:, 0, 0], 1.0)  # S = S_max: positive channel at b
    np.testing.assert_array_equal(z[:, 0, 1], 0.0)  # negative channel never varies: held at a
    np.testing.assert_array_equal(z[:, 1], 0.0)


def test_clipping_beyond_bounds():
    p = EncoderParameters()
    obs = _obs_within(2, SHAPE)
    far = obs.copy()
    far[:4] = S_MAX + 100.0 * np.abs(S_MAX - S_MIN + 1)
    far[4:] = S_MIN - 1000.0
    clipped = np.clip(far, S_MIN, S_MAX)
    np.testing.assert_array_equal(
        np.asarray(_encode(jnp.asarray(far), S_MIN, S_MAX, p, unroll=1)),
        np.asarray(_encode(jnp.asarray(clipped), S_MIN, S_MAX, p, unroll=1)),
    )
    np.testing.assert_allclose(np.asarray(encoder_currents(far, S_MIN, S_MAX, p)), ref_currents(clipped, S_MIN, S_MAX, p),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("rescale", ["per_channel", "shared"])
def test_constant_dimension_is_finite_and_held_at_a(rescale):
    p = EncoderParameters(rescale=rescale)
    s_min = np.array([2.0, -1.0, 0.0], np.float32)
    s_max = np.array([2.0, 1.0, 0.0], np.float32)  # dims 0 and 2 constant (2 and 0)
    obs = np.array([[2.0, 0.3, 0.0], [5.0, -0.7, 7.0], [-9.0, 1.0, -3.0]], np.float32)
    cur = np.asarray(encoder_currents(obs, s_min, s_max, p))
    assert np.all(np.isfinite(cur))
    np.testing.assert_allclose(cur[:, [0, 2, 3, 5]], p.a, atol=1e-6)
    z = np.asarray(_encode(jnp.asarray(obs), s_min, s_max, p, unroll=1))
    assert np.all(np.isfinite(z))
    z_ref, _ = ref_encode(obs, s_min, s_max, p, rescale)
    np.testing.assert_array_equal(z, z_ref)
    # gradients w.r.t. the observation stay finite too (the where-guard must not leak NaN backward)
    g = jax.jit(jax.grad(lambda o: encoder_currents(o, s_min, s_max, p).sum()))(jnp.asarray(obs))
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("value", [1e30, -1e30, np.inf, -np.inf, 3e38])
def test_huge_inputs_are_finite_and_nan_free(value):
    p = EncoderParameters()
    obs = _obs_within(3, SHAPE)
    obs[:, :, 0] = value
    obs[1:, :, 2] = -value
    z = np.asarray(_encode(jnp.asarray(obs), S_MIN, S_MAX, p, unroll=1))
    cur = np.asarray(encoder_currents(obs, S_MIN, S_MAX, p))
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(cur))
    assert set(np.unique(z)) <= {0.0, 1.0}
    np.testing.assert_allclose(cur, ref_currents(np.clip(obs, S_MIN, S_MAX), S_MIN, S_MAX, p), rtol=1e-5, atol=1e-5)


def test_mismatched_last_axis_is_a_clear_error():
    obs = np.zeros((4, D + 1), np.float32)
    with pytest.raises(ValueError, match=r"last axis of obs .*must match the bounds' dimension 5"):
        encode_min_max(obs, S_MIN, S_MAX)
    with pytest.raises(ValueError, match="last axis"):
        encoder_currents(obs, S_MIN, S_MAX)
    with pytest.raises(ValueError, match="last axis"):
        encode_poisson(jax.random.PRNGKey(0), obs, S_MIN, S_MAX)
    with pytest.raises(ValueError, match="s_min and s_max"):
        encode_min_max(np.zeros((4, D)), S_MIN, S_MAX[:-1])


def test_output_shape_is_time_major():
    p = EncoderParameters()
    for shape in [(), (7,), (2, 3)]:
        out = jax.eval_shape(lambda o: encode_min_max(o, S_MIN, S_MAX, p), jnp.zeros(shape + (D,)))
        assert out.shape == (30,) + shape + (2 * D,) and out.dtype == jnp.float32
    out = jax.eval_shape(lambda o: encode_min_max(o, S_MIN, S_MAX, EncoderParameters(t_sim=11)), jnp.zeros((3, D)))
    assert out.shape == (11, 3, 2 * D)
    assert _encode(jnp.zeros(SHAPE + (D,)), S_MIN, S_MAX, p, unroll=1).shape == (30,) + SHAPE + (2 * D,)


def test_unrolled_encoder_equals_plain_scan():
    obs = jnp.asarray(_obs_within(5, (16,)))
    p = EncoderParameters(t_sim=12)  # shorter T: fully unrolled scans compile slowly on CPU
    np.testing.assert_array_equal(np.asarray(_encode(obs, S_MIN, S_MAX, p, unroll=True)),
                                  np.asarray(_encode(obs, S_MIN, S_MAX, p, unroll=1)))


def test_encoder_parameters_can_be_vmapped():
    """Float fields are traceable (the grid search of E12 vmaps over them)."""
    obs = jnp.asarray(_obs_within(6, (4,)))
    grid = jax.vmap(lambda b: EncoderParameters(b=b))(jnp.array([5.0, 13.1, 30.0]))
    z = jax.jit(jax.vmap(lambda q: encode_min_max(obs, S_MIN, S_MAX, q, unroll=1)))(grid)
    assert z.shape == (3, 30, 4, 2 * D)
    counts = np.asarray(z.sum(axis=(1, 2, 3)))
    assert counts[0] < counts[1] < counts[2]  # a larger b never gives fewer spikes
    np.testing.assert_array_equal(np.asarray(z[1]), np.asarray(_encode(obs, S_MIN, S_MAX, EncoderParameters(), unroll=1)))


# ----------------------------------------------------------------------------------------------------------
# Poisson


def test_poisson_rate_matches_probability():
    p = EncoderParameters()
    obs = _obs_within(7, (6,))
    prob = (ref_currents(obs, S_MIN, S_MAX, p) - p.a) / (p.b - p.a)  # normalised channel value in [0, 1]
    t = 2000
    for key, max_prob in ((1, 1.0), (2, 0.3)):
        z = np.asarray(_poisson(jax.random.PRNGKey(key), obs, S_MIN, S_MAX, t_sim=t, max_prob=max_prob))
        assert z.shape == (t, 6, 2 * D) and set(np.unique(z)) <= {0.0, 1.0}
        rate = z.mean(axis=0)
        q = max_prob * prob
        assert np.all(np.abs(rate - q) <= 5 * np.sqrt(q * (1 - q) / t) + 1e-9)
    a, b = (np.asarray(_poisson(jax.random.PRNGKey(k), obs, S_MIN, S_MAX, t_sim=t)) for k in (3, 4))
    assert not np.array_equal(a, b)  # the key matters
    out = jax.eval_shape(lambda o: encode_poisson(jax.random.PRNGKey(0), o, S_MIN, S_MAX), jnp.zeros((6, D)))
    assert out.shape == (30, 6, 2 * D)


# ----------------------------------------------------------------------------------------------------------
# E12 entropy profile


def ref_entropy_profile(m):
    """Independent E12: explicit k x k average pooling (stride 1, valid), np.unique on the pooled floats."""
    m = np.asarray(m, np.float64)
    n, t = m.shape
    out = []
    for k in range(1, min(n, t) + 1):
        pooled = np.empty((n - k + 1, t - k + 1))
        for r in range(n - k + 1):
            for c in range(t - k + 1):
                pooled[r, c] = m[r : r + k, c : c + k].mean()
        _, counts = np.unique(pooled, return_counts=True)
        prob = counts / counts.sum()
        out.append(float(-np.sum(prob * np.log2(prob))))
    return np.array(out)


@pytest.mark.parametrize("shape", [(12, 12), (9, 20), (25, 7), (1, 5), (6, 1)])
@pytest.mark.parametrize("density", [0.1, 0.5])
def test_entropy_profile_matches_reference(shape, density):
    m = (np.random.default_rng(shape[0] * 100 + shape[1]).random(shape) < density).astype(np.float32)
    got = entropy_profile(m)
    assert got.shape == (min(shape),)
    np.testing.assert_allclose(got, ref_entropy_profile(m), rtol=1e-12, atol=1e-12)


def test_entropy_profile_of_encoded_inputs():
    """N = 40 equidistant inputs of one dimension (one row each) x T_sim = 30."""
    s_min, s_max = np.array([0.0], np.float32), np.array([1.0], np.float32)
    obs = np.linspace(0.0, 1.0, 40, dtype=np.float32)[:, None]
    m = np.asarray(_encode(jnp.asarray(obs), s_min, s_max, EncoderParameters(), unroll=1))[:, :, 0].T  # N x T
    assert m.shape == (40, 30)
    got = entropy_profile(m)
    assert got.shape == (30,)
    np.testing.assert_allclose(got, ref_entropy_profile(m), rtol=1e-12, atol=1e-12)
    assert got[0] > 0.5  # mixture of 0 and 1 at k = 1


def test_entropy_profile_known_values():
    np.testing.assert_array_equal(entropy_profile(np.zeros((4, 6))), np.zeros(4))
    checker = (np.indices((4, 4)).sum(0) % 2).astype(float)
    prof = entropy_profile(checker)
    assert math.isclose(prof[0], 1.0)  # half ones
    assert math.isclose(prof[1], 0.0)  # every 2 x 2 window averages 0.5
    with pytest.raises(ValueError, match="N x T"):
        entropy_profile(np.zeros((2, 3, 4)))
