"""jsnn's neurons against Norse 1.1 (the study's own library, PyTorch), SPEC sections 1-2: the LIF step with its
SuperSpike gradient (E1-E6), the LI step, and the encoder's direct-current LIF (E10), from the same inputs.

Norse's feed-forward LIF and LI steps add the step's input to the synaptic current before integrating, where
SPEC's E5 adds it last; both orders give the same trajectory one step apart (Norse's step t is jsnn's t + 1, whose
first step integrates the zero state). experiments/peers/README.md states this; the tests here check it to float
rounding, spikes exactly, and the surrogate gradients through the whole recurrence (the reset differentiated
through, SPEC's default, as Norse does), where Norse 1.1's SuperSpike turns out to ignore its alpha. Skipped
where the peers are not installed: `pip install -e ".[dev,peers]"`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jsnn.encoders import EncoderParameters, encode_min_max, encoder_currents
from jsnn.neurons import LIFParameters, LIParameters, li_scan, lif_scan

torch = pytest.importorskip("torch")
pytest.importorskip("norse")
from norse.torch import LIFBoxParameters  # noqa: E402
from norse.torch import LIFParameters as NorseLIF  # noqa: E402
from norse.torch import LIParameters as NorseLI  # noqa: E402
from norse.torch.functional.leaky_integrator import LIState, li_feed_forward_step  # noqa: E402
from norse.torch.functional.lif import LIFFeedForwardState, lif_feed_forward_step  # noqa: E402
from norse.torch.functional.lif_box import LIFBoxFeedForwardState, lif_box_feed_forward_step  # noqa: E402

T, B, N = 30, 6, 16
DT = 0.001


def _t(x):
    return torch.tensor(np.array(x, np.float32))


def _inputs(seed: int) -> np.ndarray:
    # steady current ~ 5 x: some neurons stay silent, some fire often, so threshold and reset are both exercised
    return np.random.default_rng(seed).uniform(-0.2, 1.6, (T, B, N)).astype(np.float32)


def _shifted(x: np.ndarray) -> jax.Array:
    """x followed by one more (ignored) step, for jsnn's order: its step t + 1 is Norse's step t."""
    return jnp.concatenate([jnp.asarray(x), jnp.zeros((1,) + x.shape[1:], x.dtype)])


def _norse_lif(x: torch.Tensor, alpha: float = 100.0):
    p = NorseLIF(tau_syn_inv=_t(200.0), tau_mem_inv=_t(100.0), v_leak=_t(0.0), v_th=_t(1.0), v_reset=_t(0.0),
                 method="super", alpha=_t(alpha))
    state = LIFFeedForwardState(v=torch.zeros_like(x[0]), i=torch.zeros_like(x[0]))
    spikes, voltages = [], []
    for x_t in x:
        z, state = lif_feed_forward_step(x_t, state, p, DT)
        spikes.append(z)
        voltages.append(state.v)
    return torch.stack(spikes), torch.stack(voltages)


def _norse_grad(x: np.ndarray, weights: np.ndarray, alpha: float) -> np.ndarray:
    x_torch = _t(x).requires_grad_(True)
    (_t(weights) * _norse_lif(x_torch, alpha)[0]).sum().backward()
    return x_torch.grad.numpy()


def test_lif_matches_norse_one_step_apart():
    x = _inputs(0)
    spikes, v_pre = lif_scan(_shifted(x), LIFParameters(), return_voltages=True)
    v_after_reset = np.where(np.asarray(spikes) > 0, 0.0, np.asarray(v_pre))[1:]
    z_norse, v_norse = (a.numpy() for a in _norse_lif(_t(x)))
    assert 0.05 < z_norse.mean() < 0.5  # spikes and silences both occur
    np.testing.assert_array_equal(np.asarray(spikes)[1:], z_norse)
    np.testing.assert_allclose(v_after_reset, v_norse, rtol=1e-5, atol=1e-6)


def test_norse_superspike_ignores_alpha_and_matches_beta_1():
    """Norse 1.1's SuperSpike backward is grad / (|x| + 1)^2: its `alpha` (the study's 100) is stored but unused
    (older Norse releases divided by (alpha |x| + 1)^2). jsnn's E6 with beta = 1 (`--set surrogate_beta=1`) is
    what Norse 1.1 computes, through the whole recurrence and the differentiated reset; SPEC's beta = 100 is the
    default. RESULTS.md, "Norse 1.1's surrogate"."""
    x = _inputs(0)
    weights = np.random.default_rng(1).normal(size=(T, B, N)).astype(np.float32)

    def jsnn_grad(beta):
        return np.asarray(jax.grad(lambda x: jnp.sum(jnp.asarray(weights) * lif_scan(
            _shifted(x), LIFParameters(beta=beta))[1:]))(jnp.asarray(x)))

    norse_100, norse_1 = _norse_grad(x, weights, 100.0), _norse_grad(x, weights, 1.0)
    np.testing.assert_array_equal(norse_100, norse_1)
    assert np.abs(norse_1).max() > 1e-2  # the surrogate carries gradient back through time
    np.testing.assert_allclose(jsnn_grad(1.0), norse_1, rtol=1e-4, atol=1e-6)
    beta_100 = jsnn_grad(100.0)
    assert np.abs(beta_100 - norse_1).max() > 0.1 * np.abs(norse_1).max()  # SPEC's beta is another gradient


def test_li_matches_norse_one_step_apart():
    x = _inputs(2)
    p = NorseLI(tau_syn_inv=_t(200.0), tau_mem_inv=_t(100.0), v_leak=_t(0.0))
    state = LIState(v=torch.zeros(B, N), i=torch.zeros(B, N))
    norse_v = []
    for x_t in _t(x):
        v, state = li_feed_forward_step(x_t, state, p, DT)
        norse_v.append(v)
    np.testing.assert_allclose(np.asarray(li_scan(_shifted(x), LIParameters()))[1:], torch.stack(norse_v).numpy(),
                               rtol=1e-5, atol=1e-6)


def test_encoder_matches_norse_lif_box_on_the_same_currents():
    """E10: the encoder's LIF on a constant direct current is Norse's LIFBox (no synaptic current, so no shift);
    SPEC section 2's encoder parameters (v_leak = v_reset = 0.3, tau_mem_inv 100), from v = 0."""
    d = 5
    s_min, s_max = np.full(d, -2.0, np.float32), np.full(d, 3.0, np.float32)
    obs = np.random.default_rng(3).uniform(-3.0, 4.0, (B, d)).astype(np.float32)  # some beyond the bounds (E7)
    params = EncoderParameters()
    spikes = np.asarray(encode_min_max(obs, s_min, s_max, params))
    current = _t(encoder_currents(obs, s_min, s_max, params))
    p = LIFBoxParameters(tau_mem_inv=_t(100.0), v_leak=_t(0.3), v_th=_t(1.0), v_reset=_t(0.3), method="super",
                         alpha=_t(100.0))
    state, norse_z = LIFBoxFeedForwardState(v=torch.zeros_like(current)), []
    for _ in range(params.t_sim):
        z, state = lif_box_feed_forward_step(current, state, p, DT)
        norse_z.append(z)
    norse_z = torch.stack(norse_z).numpy()
    assert spikes.shape == norse_z.shape == (params.t_sim, B, 2 * d)
    assert len(np.unique(spikes.sum(0))) > 3  # the currents of [a, b] give many different rates
    np.testing.assert_array_equal(spikes, norse_z)
