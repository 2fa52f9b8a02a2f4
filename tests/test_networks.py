"""Flax networks (SPEC section 3): shapes, E13/E14, PyTorch-default init, diagnostics, gradient flow.

The spiking modules are built with unroll=1: a fully unrolled 30-step scan compiles slowly on CPU and gives
the same numbers (tests/test_neurons.py checks that equality).
"""

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jsnn import (
    LIFLayer,
    LIFParameters,
    LILayer,
    LIParameters,
    MLPActor,
    MLPCritic,
    MLPNetworkConfig,
    SpikingActor,
    SpikingCritic,
    SpikingNetworkConfig,
    action_from_content,
    diagnostics_summary,
    encode_min_max,
    li_scan,
    lif_scan,
)

D, N_ACT, B, T = 11, 3, 100, 30  # Hopper sizes
S_MIN = -np.linspace(0.5, 4.0, D).astype(np.float32)
S_MAX = np.linspace(1.0, 6.0, D).astype(np.float32)
ACTOR_LIF = ("LIFLayer_0", "LIFLayer_1")
CRITIC_LIF = ("state_branch", "action_branch", "LIFLayer_0")
KERNEL_SCALE = 3.0  # the scale (of all kernels) at which every LIF layer spikes, see test_default_init_*


def _scale_kernels(params, c):
    return jax.tree_util.tree_map_with_path(lambda k, v: v * c if "kernel" in jax.tree_util.keystr(k) else v, params)


def _layers(params):
    """{(layer, ..., leaf): array} for every parameter leaf."""
    return {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(params)}


@pytest.fixture(scope="module")
def nets():
    obs = jnp.asarray(np.random.default_rng(0).uniform(S_MIN, S_MAX, (B, D)).astype(np.float32))  # within bounds
    spikes = jax.jit(lambda o: encode_min_max(o, S_MIN, S_MAX, unroll=1))(obs)  # realistic encoded input
    actor, critic = SpikingActor(N_ACT, unroll=1), SpikingCritic(unroll=1)
    # parameters do not depend on T or B: initialise on a [1, 1, .] input (much cheaper to compile)
    pa, pc, ma, mc = jax.jit(
        lambda x: (
            actor.init(jax.random.PRNGKey(1), x)["params"],
            critic.init(jax.random.PRNGKey(2), x, jnp.zeros((1, 1, N_ACT)))["params"],
            MLPActor(N_ACT).init(jax.random.PRNGKey(3), obs[:1]),
            MLPCritic().init(jax.random.PRNGKey(4), obs[:1], jnp.zeros((1, N_ACT))),
        )
    )(spikes[:1, :1])

    @jax.jit
    def forward(pa, pc):
        (action, content), da = actor.apply({"params": pa}, spikes, mutable=["diagnostics"])
        q, dc = critic.apply({"params": pc}, spikes, content, mutable=["diagnostics"])
        return action, content, q, diagnostics_summary(da["diagnostics"]), diagnostics_summary(dc["diagnostics"])

    @jax.jit
    def grads(pa, pc):
        """E16-like critic gradient and E17 actor gradient (through the critic)."""
        _, content = actor.apply({"params": pa}, spikes)
        g_critic = jax.grad(lambda p: jnp.mean(critic.apply({"params": p}, spikes, content) ** 2))(pc)
        g_actor = jax.grad(lambda p: -jnp.mean(critic.apply({"params": pc}, spikes, actor.apply({"params": p}, spikes)[1])))(pa)
        return g_actor, g_critic

    return dict(obs=obs, spikes=spikes, actor=actor, critic=critic, pa=pa, pc=pc, forward=forward, grads=grads,
                mlp_actor=ma, mlp_critic=mc)


# ----------------------------------------------------------------------------------------------------------
# structure and shapes


def test_configs_default_to_spec_sizes():
    c = SpikingNetworkConfig()
    assert c.actor_hidden == (256, 256) and c.critic_state_hidden == 512 and c.critic_hidden == (512,)
    assert c.lif == LIFParameters() and c.li == LIParameters()
    m = MLPNetworkConfig()
    assert m.actor_hidden == (256, 256) and m.critic_hidden == (512, 512)


def test_spiking_layer_shapes(nets):
    shapes = {k: v.shape for k, v in _layers(nets["pa"]).items()}
    kernels = [s for k, s in shapes.items() if k.endswith("['kernel']")]
    assert kernels == [(2 * D, 256), (256, 256), (256, N_ACT)]
    shapes = {k.split("'")[1]: v.shape for k, v in _layers(nets["pc"]).items() if k.endswith("['kernel']")}
    assert shapes == {
        "state_branch": (2 * D, 512), "action_branch": (N_ACT, N_ACT), "LIFLayer_0": (512 + N_ACT, 512),
        "LILayer_0": (512, 1),
    }


def test_actor_and_critic_outputs(nets):
    action, content, q, _, _ = nets["forward"](nets["pa"], nets["pc"])
    assert action.shape == (B, N_ACT) and content.shape == (T, B, N_ACT) and q.shape == (B,)
    np.testing.assert_allclose(np.asarray(action), np.tanh(np.asarray(content, np.float64).mean(0)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(action_from_content(content)), np.asarray(action), rtol=1e-6)
    assert np.all(np.abs(np.asarray(action)) < 1)
    assert np.all(np.isfinite(np.asarray(q)))


def test_arbitrary_batch_shapes_and_sizes():
    """eval_shape only: no compilation."""
    actor = SpikingActor(6, hidden=(32, 16), unroll=1)
    x = jnp.zeros((7, 2, 5, 8))
    params = jax.eval_shape(actor.init, jax.random.PRNGKey(0), x)
    a, content = jax.eval_shape(actor.apply, params, x)
    assert a.shape == (2, 5, 6) and content.shape == (7, 2, 5, 6)
    critic = SpikingCritic(state_hidden=24, hidden=(16, 8), unroll=1)
    params = jax.eval_shape(critic.init, jax.random.PRNGKey(0), x, content)
    assert jax.eval_shape(critic.apply, params, x, content).shape == (2, 5)
    assert {k.split("'")[1] for k in _layers(params["params"])} == {
        "state_branch", "action_branch", "LIFLayer_0", "LIFLayer_1", "LILayer_0",
    }


def test_mlp_twins_shapes():
    obs = jnp.zeros((B, D))
    actor, critic = MLPActor(N_ACT), MLPCritic()
    pa = jax.eval_shape(actor.init, jax.random.PRNGKey(0), obs)
    pc = jax.eval_shape(critic.init, jax.random.PRNGKey(0), obs, jnp.zeros((B, N_ACT)))
    assert jax.eval_shape(actor.apply, pa, obs).shape == (B, N_ACT)
    assert jax.eval_shape(critic.apply, pc, obs, jnp.zeros((B, N_ACT))).shape == (B,)
    assert [v.shape for k, v in _layers(pa).items() if "kernel" in k] == [(D, 256), (256, 256), (256, N_ACT)]
    assert [v.shape for k, v in _layers(pc).items() if "kernel" in k] == [(D + N_ACT, 512), (512, 512), (512, 1)]


def test_mlp_twins_values_and_gradients(nets):
    obs = nets["obs"]
    actor, critic = MLPActor(N_ACT), MLPCritic()

    @jax.jit
    def run(pa, pc):
        a = actor.apply(pa, obs)
        g_actor = jax.grad(lambda p: -critic.apply(pc, obs, actor.apply(p, obs)).mean())(pa)
        g_critic = jax.grad(lambda p: jnp.mean(critic.apply(p, obs, a) ** 2))(pc)
        return a, g_actor, g_critic

    a, g_actor, g_critic = run(nets["mlp_actor"], nets["mlp_critic"])
    assert np.all(np.abs(np.asarray(a)) < 1)
    for g in (g_actor, g_critic):
        for name, leaf in _layers(g).items():
            assert np.all(np.isfinite(leaf)) and np.any(leaf != 0), name


# ----------------------------------------------------------------------------------------------------------
# initialisation


def _check_torch_init(params):
    for path, kernel in _layers(params).items():
        if not path.endswith("['kernel']"):
            continue
        bias = _layers(params)[path.replace("['kernel']", "['bias']")]
        bound = 1.0 / math.sqrt(kernel.shape[0])  # fan_in
        for leaf in (np.asarray(kernel), np.asarray(bias)):
            assert np.all(np.abs(leaf) <= bound), path
            if leaf.size >= 64:  # the whole range is used: uniform, not a narrower or normal init
                assert np.abs(leaf).max() > 0.9 * bound, path
                assert abs(np.mean(np.abs(leaf)) - bound / 2) < 0.2 * bound, path


def test_torch_default_init_bounds(nets):
    _check_torch_init(nets["pa"])
    _check_torch_init(nets["pc"])
    _check_torch_init(nets["mlp_actor"])
    _check_torch_init(nets["mlp_critic"])


# ----------------------------------------------------------------------------------------------------------
# layers


def test_lif_and_li_layers_are_dense_then_neurons():
    """Layer = one matmul over all T steps, then the neuron scan (compared with NumPy's matmul)."""
    rng = np.random.default_rng(5)
    x = jnp.asarray((rng.random((12, 4, 10)) < 0.4).astype(np.float32))
    lif_layer, li_layer = LIFLayer(16, unroll=1), LILayer(3, unroll=1)

    def dense(n_out):  # explicit parameters (no PRNG: cheaper to compile)
        w = rng.uniform(-1.2, 1.2, (10, n_out)).astype(np.float32)
        return {"params": {"TorchDense_0": {"Dense_0": {"kernel": w, "bias": rng.uniform(-0.3, 0.3, n_out).astype(np.float32)}}}}

    p_lif, p_li = dense(16), dense(3)
    z, v = jax.jit(lambda a, b: (lif_layer.apply(a, x), li_layer.apply(b, x)))(p_lif, p_li)
    xn = np.asarray(x, np.float64)
    dense = p_lif["params"]["TorchDense_0"]["Dense_0"]
    current = xn @ np.asarray(dense["kernel"], np.float64) + np.asarray(dense["bias"], np.float64)
    z_ref = np.asarray(lif_scan(jnp.asarray(current, jnp.float32), unroll=1))
    assert z_ref.sum() > 10
    np.testing.assert_array_equal(np.asarray(z), z_ref)
    dense = p_li["params"]["TorchDense_0"]["Dense_0"]
    current = xn @ np.asarray(dense["kernel"], np.float64) + np.asarray(dense["bias"], np.float64)
    np.testing.assert_allclose(np.asarray(v), np.asarray(li_scan(jnp.asarray(current, jnp.float32), unroll=1)),
                               rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------
# diagnostics


@pytest.mark.parametrize("kernel_scale", [1.0, KERNEL_SCALE])
def test_diagnostics_rate_and_window_per_lif_layer(nets, kernel_scale):
    pa, pc = _scale_kernels(nets["pa"], kernel_scale), _scale_kernels(nets["pc"], kernel_scale)
    *_, da, dc = nets["forward"](pa, pc)
    for diag, layers in ((da, ACTOR_LIF), (dc, CRITIC_LIF)):
        assert sorted(diag) == sorted(f"{layer}/{kind}" for layer in layers for kind in ("rate", "window"))
        for key, value in diag.items():
            assert value.shape == () and 0.0 <= float(value) <= 1.0, key


def test_diagnostics_are_correct_values():
    x = jnp.full((5, 1, 1), 1.0)
    layer = LIFLayer(2)
    params = {"params": {"TorchDense_0": {"Dense_0": {"kernel": jnp.array([[12.0, 0.0]]), "bias": jnp.zeros(2)}}}}
    spikes, diag = jax.jit(lambda p: layer.apply(p, x, mutable=["diagnostics"]))(params)
    rate = diagnostics_summary(diag["diagnostics"])["rate"]
    np.testing.assert_allclose(float(rate), float(np.mean(np.asarray(spikes))))
    _, v = lif_scan(x @ params["params"]["TorchDense_0"]["Dense_0"]["kernel"], return_voltages=True, unroll=1)
    g = 1.0 / (100.0 * np.abs(np.asarray(v) - 1.0) + 1.0) ** 2
    window = diagnostics_summary(diag["diagnostics"])["window"]
    np.testing.assert_allclose(float(window), float(np.mean(g > 0.1)))


# ----------------------------------------------------------------------------------------------------------
# gradient flow


def _assert_every_layer_gets_gradient(grads, who):
    leaves = _layers(grads)
    assert len(leaves) >= 6
    for name, leaf in leaves.items():
        leaf = np.asarray(leaf)
        assert np.all(np.isfinite(leaf)), f"{who}{name}: non-finite gradient"
        assert np.any(leaf != 0), f"{who}{name}: gradient exactly zero"


def test_gradients_reach_every_layer(nets):
    """Kernel and bias of every layer of both spiking networks get a finite nonzero gradient, with the kernels
    scaled by KERNEL_SCALE so that every LIF layer spikes (see the default-init tests below)."""
    pa, pc = _scale_kernels(nets["pa"], KERNEL_SCALE), _scale_kernels(nets["pc"], KERNEL_SCALE)
    *_, da, dc = nets["forward"](pa, pc)
    for key, value in {**da, **dc}.items():
        if key.endswith("/rate"):
            assert float(value) > 1e-3, f"{key} = {float(value)}: layer silent at the test scale"
    g_actor, g_critic = nets["grads"](pa, pc)
    _assert_every_layer_gets_gradient(g_actor, "actor")
    _assert_every_layer_gets_gradient(g_critic, "critic")


def test_default_init_gradients_are_finite_and_reach_hidden_layers(nets):
    """At PyTorch-default init, gradients are finite and every hidden (LIF) layer's kernel and bias gets a
    nonzero gradient (through the surrogate), even where its spikes are too sparse to pass signal forward."""
    g_actor, g_critic = nets["grads"](nets["pa"], nets["pc"])
    for grads in (g_actor, g_critic):
        for name, leaf in _layers(grads).items():
            assert np.all(np.isfinite(np.asarray(leaf))), name
            if "LILayer" not in name:
                assert np.any(np.asarray(leaf) != 0), name


@pytest.mark.xfail(
    strict=True,
    reason="known: at PyTorch-default init the last hidden LIF layer of both the actor and the critic is "
    "(nearly) silent for min-max encoded inputs, so the LI output layer's kernel gets an exactly zero gradient; "
    "if an init change fixes this, remove this marker",
)
def test_default_init_every_layer_spikes_and_gets_gradient(nets):
    *_, da, dc = nets["forward"](nets["pa"], nets["pc"])
    rates = {k: float(v) for k, v in {**da, **dc}.items() if k.endswith("/rate")}
    g_actor, g_critic = nets["grads"](nets["pa"], nets["pc"])
    assert all(r > 1e-3 for r in rates.values()), rates
    _assert_every_layer_gets_gradient(g_actor, "actor")
    _assert_every_layer_gets_gradient(g_critic, "critic")


def test_gradient_of_encoded_observation_is_finite(nets):
    """The encoder is differentiable too (surrogate at its threshold), and NaN-free."""
    actor, pa = nets["actor"], nets["pa"]
    g = jax.jit(jax.grad(lambda o: actor.apply({"params": pa}, encode_min_max(o, S_MIN, S_MAX, unroll=1))[0].sum()))(
        nets["obs"][:8]
    )
    assert np.all(np.isfinite(np.asarray(g)))


def test_dense_over_parts_equals_dense_over_their_concatenation():
    """The spiking critic joins its state and action branches without a concatenated copy (networks._Dense): same
    parameters (one [n_s + n_a, out] kernel, fan_in n_s + n_a), same output and same gradients as nn.Dense on the
    concatenation."""
    from jsnn.networks import TorchDense

    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.uniform(size=(4, 5, 7)) > 0.5, jnp.float32)
    a = jnp.asarray(rng.normal(size=(4, 5, 3)), jnp.float32)
    layer = TorchDense(6)
    params = layer.init(jax.random.PRNGKey(0), (s, a))
    kernel = params["params"]["Dense_0"]["kernel"]
    assert kernel.shape == (10, 6)
    assert float(jnp.max(jnp.abs(kernel))) <= 1 / math.sqrt(10)
    ref = nn.Dense(6)
    ref_params = {"params": params["params"]["Dense_0"]}
    joined = jnp.concatenate([s, a], axis=-1)
    np.testing.assert_allclose(layer.apply(params, (s, a)), ref.apply(ref_params, joined), rtol=1e-6, atol=1e-6)
    g = jax.grad(lambda p, x: jnp.sum(jnp.sin(layer.apply(p, x))), argnums=(0, 1))(params, (s, a))
    g_ref = jax.grad(lambda p, x: jnp.sum(jnp.sin(ref.apply(p, x))), argnums=(0, 1))(ref_params, joined)
    np.testing.assert_allclose(g[0]["params"]["Dense_0"]["kernel"], g_ref[0]["params"]["kernel"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(jnp.concatenate(g[1], axis=-1), g_ref[1], rtol=1e-5, atol=1e-6)
