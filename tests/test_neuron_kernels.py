"""The fused Pallas recurrences (jsnn.neuron_kernels, kernel="pallas") against the lax.scan of the step functions:
values equal, gradients (autodiff of the scan vs the written-out adjoint) equal to float32 rounding. On CPU the
kernels run in Pallas' interpreter, which executes the same kernel bodies that the GPU compiles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprs import all_eqns
from jsnn.neuron_kernels import VARIANTS, constants, fused_recurrence
from jsnn.neurons import KERNELS, LIFParameters, LIParameters, li_scan, lif_scan


def _inputs(shape, scale=40.0, seed=0):
    return jax.random.normal(jax.random.PRNGKey(seed), shape) * scale


def _layer(x, bias, kernel, spiking):
    """A LIF (spiking) or LI layer's recurrence of input x (an array or a tuple of parts) and bias."""
    if spiking:
        return lif_scan(x, LIFParameters(), unroll=1, kernel=kernel, bias=bias)
    return li_scan(x, LIParameters(), unroll=1, kernel=kernel, bias=bias)


@pytest.mark.parametrize("surrogate, detach_reset, kernel", [
    ("superspike", False, "pallas"), ("superspike", True, "pallas"), ("arctan", False, "pallas"),
    ("triangle", False, "pallas"), ("superspike", False, "pallas_prefetch"), ("superspike", True, "pallas_lean")])
def test_lif_kernel_equals_scan_values_and_gradients(surrogate, detach_reset, kernel):
    params = LIFParameters(surrogate=surrogate, detach_reset=detach_reset)
    x = _inputs((12, 3, 37))  # 111 neurons: not a multiple of the block (padded inside, or masked: prefetch)
    w_z, w_v = _inputs(x.shape, 1.0, 1), _inputs(x.shape, 1.0, 2)

    def run(x, kernel):
        return lif_scan(x, params, return_voltages=True, unroll=1, kernel=kernel)

    def loss(x, kernel):  # both outputs carry a cotangent, as the spikes and the diagnostics' voltages can
        z, v = run(x, kernel)
        return jnp.sum(z * w_z) + 0.1 * jnp.sum(v * w_v)

    (z_s, v_s), (z_p, v_p) = run(x, "scan"), run(x, kernel)
    assert 0.05 < float(z_s.mean()) < 0.6  # the inputs make neurons spike, reset and stay silent
    np.testing.assert_array_equal(np.asarray(z_p), np.asarray(z_s))
    np.testing.assert_allclose(np.asarray(v_p), np.asarray(v_s), rtol=0, atol=1e-5)
    g_s, g_p = jax.grad(loss)(x, "scan"), jax.grad(loss)(x, kernel)
    assert float(jnp.abs(g_s).max()) > 1e-2
    np.testing.assert_allclose(np.asarray(g_p), np.asarray(g_s), rtol=1e-4, atol=1e-6)


def test_lif_kernel_gradient_when_only_the_spikes_carry_a_cotangent():
    """The voltages feed nothing differentiated (symbolic zero): the backward kernel that skips their cotangent."""
    params = LIFParameters()
    x = _inputs((12, 3, 37))
    w_z = _inputs(x.shape, 1.0, 1)

    def loss(x, kernel):
        z, v = lif_scan(x, params, return_voltages=True, unroll=1, kernel=kernel)
        return jnp.sum(z * w_z), jnp.mean(v)  # v only in the aux output

    g_s, _ = jax.grad(loss, has_aux=True)(x, "scan")
    g_p, _ = jax.grad(loss, has_aux=True)(x, "pallas")
    assert float(jnp.abs(g_s).max()) > 1e-3  # a gradient that is not all zero
    np.testing.assert_allclose(np.asarray(g_p), np.asarray(g_s), rtol=1e-4, atol=1e-6)


def test_li_kernel_equals_scan_values_and_gradients():
    params = LIParameters(tau_syn_inv=150.0, tau_mem_inv=80.0, v_leak=0.1)
    x = _inputs((9, 5, 3))
    w = _inputs(x.shape, 1.0, 3)
    loss = lambda x, kernel: jnp.sum(li_scan(x, params, unroll=1, kernel=kernel) * w)
    np.testing.assert_allclose(np.asarray(li_scan(x, params, kernel="pallas")), np.asarray(li_scan(x, params)),
                               rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(li_scan(x, params, kernel="pallas_prefetch")),
                                  np.asarray(li_scan(x, params, kernel="pallas")))
    np.testing.assert_allclose(np.asarray(jax.grad(loss)(x, "pallas")), np.asarray(jax.grad(loss)(x, "scan")),
                               rtol=1e-5, atol=1e-7)
    for variant in ("pallas_prefetch", "pallas_lean"):  # LI: the variants change the schedule, not the numbers
        np.testing.assert_array_equal(np.asarray(jax.grad(loss)(x, variant)), np.asarray(jax.grad(loss)(x, "pallas")))


@pytest.mark.parametrize("spiking", [True, False])
def test_kernel_adds_the_bias_as_the_scan_of_x_plus_bias(spiking):
    """A layer's bias given to the kernel (it adds it itself): the values of the scan of x + bias exactly, and the
    gradients of x and of the bias (x_bar summed over T and batch) to float rounding, vmapped over seeds."""
    x = jnp.stack([_inputs((10, 4, 37), seed=s) for s in range(2)])  # 2 seeds
    bias = jnp.stack([_inputs((37,), 8.0, seed=10 + s) for s in range(2)])
    w = _inputs((10, 4, 37), 1.0, 5)

    def run(x, bias, kernel):
        return _layer(x, bias, kernel, spiking)

    def loss(x, bias, kernel):
        return jnp.sum(run(x, bias, kernel) * w)

    fused = jax.jit(jax.vmap(lambda x, b: run(x, b, "pallas")))(x, bias)
    for s in range(2):
        reference = run(x[s] + bias[s], None, "scan")  # the bias added first, as before the kernel took it
        np.testing.assert_array_equal(np.asarray(fused[s]), np.asarray(reference))
        np.testing.assert_array_equal(np.asarray(run(x[s], bias[s], "scan")), np.asarray(reference))
    grads = {k: jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1)), in_axes=(0, 0, None)), static_argnums=2)(x, bias, k)
             for k in ("scan", "pallas")}
    for g_s, g_p in zip(grads["scan"], grads["pallas"]):
        assert float(jnp.abs(g_s).max()) > 1e-3
        np.testing.assert_allclose(np.asarray(g_p), np.asarray(g_s), rtol=1e-4, atol=1e-5)
    for kernel in ("scan", "pallas"):
        with pytest.raises(ValueError, match="bias must have shape"):
            lif_scan(x[0], kernel=kernel, bias=bias[0, :5])
        with pytest.raises(ValueError, match="bias must have shape"):
            li_scan(x[0], kernel=kernel, bias=bias[:, None, None, :][0])  # [1, 1, 37]: broadcastable, not [n]
    x16 = x[0].astype(jnp.bfloat16)  # the dtype of x + bias, as the scan gives
    assert lif_scan(x16, kernel="pallas", bias=bias[0]).dtype == (x16 + bias[0]).dtype == jnp.float32
    assert lif_scan(x16, kernel="pallas").dtype == jnp.bfloat16
    one_neuron = _inputs((12,))  # an input [T] (no neuron axis) still runs as before the bias
    np.testing.assert_array_equal(np.asarray(lif_scan(one_neuron, kernel="pallas")), np.asarray(lif_scan(one_neuron)))


@pytest.mark.parametrize("spiking", [True, False])
def test_a_bias_whose_neurons_tile_the_blocks_is_one_shared_block(spiking):
    """A layer of 64 neurons over a batch of 16 (1,024 lanes, two 512-lane blocks): the kernels read one [1, 512]
    block of the bias repeated (no [1, 1024] row), with the values of the scan of x + bias exactly and its
    gradients (the bias's summed over T and the blocks) to float rounding, every variant alike, vmapped."""
    from jsnn import neuron_kernels

    x = jnp.stack([_inputs((6, 16, 64), seed=s) for s in range(2)])
    bias = jnp.stack([_inputs((64,), 8.0, seed=10 + s) for s in range(2)])
    w = _inputs((6, 16, 64), 1.0, 5)
    loss = lambda x, b, kernel: jnp.sum(_layer(x, b, kernel, spiking) * w)
    grad = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1)), in_axes=(0, 0, None)), static_argnums=2)
    g_scan = grad(x, bias, "scan")
    g = {}
    for variant in VARIANTS:
        out = jax.jit(jax.vmap(lambda a, b, v=variant: _layer(a, b, v, spiking)))(x, bias)
        for s in range(2):
            np.testing.assert_array_equal(np.asarray(out[s]), np.asarray(_layer(x[s] + bias[s], None, "scan", spiking)))
        g[variant] = grad(x, bias, variant)
        for g_v, g_s in zip(g[variant], g_scan):
            assert float(jnp.abs(g_s).max()) > 1e-3
            np.testing.assert_allclose(np.asarray(g_v), np.asarray(g_s), rtol=1e-4, atol=1e-5)
        jaxpr = jax.make_jaxpr(jax.grad(loss, argnums=(0, 1)), static_argnums=2)(x[0], bias[0], variant)
        shapes = [[v.aval.shape for v in e.invars] for e in all_eqns(jaxpr.jaxpr) if e.primitive.name == "pallas_call"]
        assert (1, neuron_kernels.BLOCK) in shapes[0], shapes  # the forward kernel's bias: one block
        assert not any((1, 1024) in call for call in shapes), shapes  # no bias row of every lane, in any kernel
    for variant in VARIANTS[1:]:  # the variants change the schedule, not the numbers
        for g_v, g_p in zip(g[variant], g["pallas"]):
            np.testing.assert_array_equal(np.asarray(g_v), np.asarray(g_p))


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("spiking", [True, False])
def test_kernel_sums_the_input_parts_as_the_scan_of_their_sum(variant, spiking):
    """A layer's input given as parts (the spiking critic's two branch products, jsnn.networks._Dense) that the
    kernel adds as it loads them: the values of the kernel of x1 + x2 exactly (the same additions in the same
    order), each part's gradient the gradient of the summed input, all to float rounding of the scan's, vmapped
    over seeds as in training."""
    x1 = jnp.stack([_inputs((10, 4, 37), seed=s) for s in range(2)])
    x2 = jnp.stack([_inputs((10, 4, 37), 20.0, seed=20 + s) for s in range(2)])
    bias = jnp.stack([_inputs((37,), 8.0, seed=10 + s) for s in range(2)])
    w = _inputs((10, 4, 37), 1.0, 5)

    def run(x, bias, kernel):
        return _layer(x, bias, kernel, spiking)

    def loss(x1, x2, bias, kernel, parts):
        return jnp.sum(run((x1, x2) if parts else x1 + x2, bias, kernel) * w)

    out = {(k, parts): jax.jit(jax.vmap(lambda a, b, c, k=k, parts=parts: run((a, b) if parts else a + b, c, k)))(
        x1, x2, bias) for k in ("scan", variant) for parts in (True, False)}
    if spiking:
        assert 0.05 < float(out[(variant, True)].mean()) < 0.6
    np.testing.assert_array_equal(np.asarray(out[(variant, True)]), np.asarray(out[(variant, False)]))
    np.testing.assert_array_equal(np.asarray(out[("scan", True)]), np.asarray(out[("scan", False)]))
    grad = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1, 2)), in_axes=(0, 0, 0, None, None)), static_argnums=(3, 4))
    g_parts, g_sum, g_scan = grad(x1, x2, bias, variant, True), grad(x1, x2, bias, variant, False), grad(
        x1, x2, bias, "scan", False)
    assert float(jnp.abs(g_sum[0]).max()) > 1e-3
    np.testing.assert_array_equal(np.asarray(g_parts[0]), np.asarray(g_parts[1]))  # d/dx1 = d/dx2 of x1 + x2
    for g_p, g_s, g_ref in zip(g_parts, g_sum, g_scan):
        np.testing.assert_allclose(np.asarray(g_p), np.asarray(g_s), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(np.asarray(g_p), np.asarray(g_ref), rtol=1e-4, atol=1e-5)
    if spiking:  # a spikes-only differentiated pass keeps its residuals as before: the lean one both parts
        _, vjp = jax.vjp(lambda a, b: run((a, b), bias[0], variant), x1[0], x2[0])
        kept = sorted(leaf.shape for leaf in jax.tree.leaves(vjp))
        assert kept == (sorted([(10, 148)] * 2 + [(1, 148)]) if variant == "pallas_lean" else [(10, 148)])
    for kernel in ("scan", variant):
        with pytest.raises(ValueError, match="input parts .* must have one shape"):
            lif_scan((x1[0], x2[0, :, :2]), kernel=kernel)
        with pytest.raises(ValueError, match="empty tuple"):
            li_scan((), kernel=kernel)


def test_kernel_under_vmap_and_jit_matches_each_seed():
    x = jnp.stack([_inputs((10, 4, 20), seed=s) for s in range(3)])
    fused = jax.jit(jax.vmap(lambda x: lif_scan(x, LIFParameters(), kernel="pallas")))(x)
    for s in range(3):
        np.testing.assert_array_equal(np.asarray(fused[s]), np.asarray(lif_scan(x[s], LIFParameters(), unroll=1)))


def test_kernel_gradient_under_vmap_matches_the_scans():
    """Seeds vmapped over the gradient (as in training), the voltages' cotangent a symbolic zero."""
    x = jnp.stack([_inputs((8, 3, 37), seed=s) for s in range(2)])
    w = _inputs((8, 3, 37), 1.0, 5)

    def loss(x, kernel):
        z, v = lif_scan(x, LIFParameters(), return_voltages=True, unroll=1, kernel=kernel)
        return jnp.sum(z * w), jnp.mean(v)

    grads = {k: jax.jit(jax.vmap(jax.grad(loss, has_aux=True), in_axes=(0, None)), static_argnums=1)(x, k)[0]
             for k in ("scan", "pallas")}
    assert float(jnp.abs(grads["scan"]).max()) > 1e-3
    np.testing.assert_allclose(np.asarray(grads["pallas"]), np.asarray(grads["scan"]), rtol=1e-4, atol=1e-6)


def test_spiking_networks_with_the_kernel_give_the_scans_gradients():
    from jsnn import config as config_lib
    from jsnn.agents import make_agent

    cfg = config_lib.load("fsddpg", "hopper", overrides=["actor_hidden=[24,24]", "critic_state_hidden=24",
                                                          "critic_hidden=[24,24]", "t_sim=8", "scan_unroll=1",
                                                          "init_gain=3.0"])
    bounds = (np.full(11, -2.0, np.float32), np.full(11, 2.0, np.float32))
    agents = {k: make_agent(cfg.replace(neuron_kernel=k), 3, bounds) for k in KERNELS}
    actor, critic = agents["scan"].init(jax.random.PRNGKey(0), 11)
    obs = jax.random.uniform(jax.random.PRNGKey(1), (6, 11), minval=-2.0, maxval=2.0)

    def q_of_actor(actor_params, agent):  # E17's path: the critic's value of the actor's action content
        spikes = agent._state_input(obs)
        _, content = agent.actor.apply({"params": actor_params}, spikes)
        return jnp.sum(agent.critic.apply({"params": critic}, spikes, content))

    values, grads = {}, {}
    for k, agent in agents.items():
        values[k], grads[k] = jax.value_and_grad(q_of_actor)(actor, agent)
    np.testing.assert_allclose(float(values["pallas"]), float(values["scan"]), rtol=1e-5)
    flat = {k: jnp.concatenate([g.ravel() for g in jax.tree.leaves(grads[k])]) for k in KERNELS}
    for variant in VARIANTS[1:]:  # the same operations as "pallas", in another schedule
        assert float(values[variant]) == float(values["pallas"])
        np.testing.assert_array_equal(np.asarray(flat[variant]), np.asarray(flat["pallas"]))
    flat_s, flat_p = flat["scan"], flat["pallas"]
    assert float(jnp.abs(flat_s).max()) > 0
    np.testing.assert_allclose(np.asarray(flat_p), np.asarray(flat_s), rtol=1e-4,
                               atol=1e-6 * float(jnp.abs(flat_s).max()))


def test_the_spiking_critic_sums_its_branches_in_the_kernel():
    """The spiking critic's hidden layer takes the state and action branches' products as two parts that the
    Pallas kernel adds (TrainConfig.kernel_sums_parts, the default): the same Q values and gradients (E16's, of
    the critic's parameters; E17's, of the actor's) as XLA adding them first, with no XLA add over the hidden
    layer's [T, B, n] input left in the program."""
    import re

    from jsnn import config as config_lib
    from jsnn.agents import make_agent

    cfg = config_lib.load("fsddpg", "hopper", overrides=["actor_hidden=[16,16]", "critic_state_hidden=16",
                                                          "critic_hidden=[16,16]", "t_sim=4", "scan_unroll=1",
                                                          "init_gain=3.0", "neuron_kernel=pallas_prefetch"])
    assert cfg.kernel_sums_parts
    bounds = (np.full(11, -2.0, np.float32), np.full(11, 2.0, np.float32))
    agents = {joined: make_agent(cfg.replace(kernel_sums_parts=joined), 3, bounds) for joined in (True, False)}
    actor, critic = agents[True].init(jax.random.PRNGKey(0), 11)
    obs = jax.random.uniform(jax.random.PRNGKey(1), (6, 11), minval=-2.0, maxval=2.0)

    def q(actor_params, critic_params, agent):
        spikes = agent._state_input(obs)
        _, content = agent.actor.apply({"params": actor_params}, spikes)
        return jnp.sum(agent.critic.apply({"params": critic_params}, spikes, content))

    out = {j: jax.jit(jax.value_and_grad(lambda p, c, a=a: q(p, c, a), argnums=(0, 1)))(actor, critic)
           for j, a in agents.items()}
    assert float(out[True][0]) == float(out[False][0])
    leaves = {j: jax.tree.leaves(out[j][1]) for j in out}
    assert max(float(jnp.abs(g).max()) for g in leaves[True]) > 0
    for g_joined, g_added in zip(leaves[True], leaves[False]):
        np.testing.assert_allclose(np.asarray(g_joined), np.asarray(g_added), rtol=1e-6, atol=1e-9)
    hidden_adds = {j: len(re.findall(r"stablehlo.add .*tensor<4x6x16xf32>", jax.jit(
        lambda p, c, a=a: q(p, c, a)).trace(actor, critic).lower().as_text())) for j, a in agents.items()}
    assert hidden_adds[True] == 0 < hidden_adds[False]


@pytest.mark.parametrize("variant, detach_reset, features", [("pallas_prefetch", False, 37), ("pallas_lean", False, 37),
                                                             ("pallas_lean", True, 37), ("pallas_prefetch", False, 300),
                                                             ("pallas_lean", False, 300)])
def test_kernel_variants_give_the_pallas_kernels_spikes_and_gradients(variant, detach_reset, features):
    """"pallas_prefetch" (inputs loaded before the recurrence) and "pallas_lean" (also bfloat16 spikes, voltages
    recomputed by the backward kernel): the same spikes and the same gradients of x and bias as "pallas" (the same
    operations: exactly for one seed in the interpreter; to rounding vmapped and jitted as in training), and the
    scan's gradients to float rounding. The lean forward keeps no voltages: the residuals of the differentiated
    pass are its inputs alone. 111 neurons per seed: one block, padded inside; 900: two, the second padded."""
    params = LIFParameters(detach_reset=detach_reset)
    x = jnp.stack([_inputs((12, 3, features), seed=s) for s in range(2)])
    bias = jnp.stack([_inputs((features,), 8.0, seed=10 + s) for s in range(2)])
    w = _inputs((12, 3, features), 1.0, 5)
    n = 3 * features

    def loss(x, bias, kernel):
        return jnp.sum(lif_scan(x, params, unroll=1, kernel=kernel, bias=bias) * w)

    run = {k: jax.jit(jax.vmap(lambda x, b, k=k: lif_scan(x, params, kernel=k, bias=b))) for k in ("pallas", variant)}
    z_lean = run[variant](x, bias)
    assert z_lean.dtype == jnp.float32 and 0.05 < float(z_lean.mean()) < 0.6
    np.testing.assert_array_equal(np.asarray(z_lean), np.asarray(run["pallas"](x, bias)))
    grads = {k: jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1)), in_axes=(0, 0, None)), static_argnums=2)(x, bias, k)
             for k in ("scan", "pallas", variant)}
    for g_s, g_p, g_l in zip(grads["scan"], grads["pallas"], grads[variant]):
        assert float(jnp.abs(g_s).max()) > 1e-3
        # vmapped and jitted, XLA compiles the interpreted kernels into different fusions: rounding apart
        np.testing.assert_allclose(np.asarray(g_l), np.asarray(g_p), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(np.asarray(g_l), np.asarray(g_s), rtol=1e-4, atol=1e-5)
    one_seed = {k: jax.grad(loss, argnums=(0, 1))(x[0], bias[0], k) for k in ("pallas", variant)}
    for g_p, g_l in zip(one_seed["pallas"], one_seed[variant]):  # one seed, one block: the same operations, exactly
        if features == 37:  # (over two blocks the interpreter's loop is compiled differently: rounding apart again)
            np.testing.assert_array_equal(np.asarray(g_l), np.asarray(g_p))
        np.testing.assert_allclose(np.asarray(g_l), np.asarray(g_p), rtol=1e-6, atol=1e-9)
    _, vjp = jax.vjp(lambda x: lif_scan(x, params, kernel=variant, bias=bias[0]), x[0])
    kept = sorted(leaf.shape for leaf in jax.tree.leaves(vjp))
    if variant == "pallas_lean":  # x and the bias row: no voltages
        assert kept == sorted([(12, n), (1, n)])
    else:  # "pallas" and "pallas_prefetch" keep the voltages instead
        assert kept == [(12, n)]
    z, v = lif_scan(x[0], params, return_voltages=True, kernel=variant, bias=bias[0])  # diagnostics: as pallas
    z_p, v_p = lif_scan(x[0], params, return_voltages=True, kernel="pallas", bias=bias[0])
    np.testing.assert_array_equal(np.asarray(z), np.asarray(z_p))
    np.testing.assert_array_equal(np.asarray(v), np.asarray(v_p))


@pytest.mark.parametrize("rescale", ["per_channel", "shared"])
def test_encoder_kernel_equals_the_scan(rescale):
    """encode_min_max (E7-E10) as one kernel: the scan's spikes exactly, observations inside and beyond the bounds,
    a batch that is not a multiple of the block, and vmapped and jitted over seeds as in training."""
    from jsnn.encoders import EncoderParameters, encode_min_max

    params = EncoderParameters(t_sim=30, rescale=rescale)
    s_min, s_max = jnp.linspace(-3.0, -0.5, 11), jnp.linspace(0.5, 4.0, 11)
    obs = jax.random.uniform(jax.random.PRNGKey(3), (3, 7, 11), minval=-5.0, maxval=5.0)  # 3 seeds x 7 envs

    def encode(o, kernel):
        return encode_min_max(o, s_min, s_max, params, unroll=1, kernel=kernel)

    scan, fused = encode(obs[0], "scan"), encode(obs[0], "pallas")
    assert fused.shape == (30, 7, 22) and fused.dtype == scan.dtype
    assert 0.05 < float(scan.mean()) < 0.9  # neurons spike at several rates
    np.testing.assert_array_equal(np.asarray(fused), np.asarray(scan))
    for kernel in VARIANTS:  # the prefetching variants mask the last block (154 encoder neurons) instead of padding
        seeds = jax.jit(jax.vmap(lambda o, kernel=kernel: encode(o, kernel)))(obs)
        for s in range(3):
            np.testing.assert_array_equal(np.asarray(seeds[s]), np.asarray(encode(obs[s], "scan")))


def test_the_pallas_agent_encodes_with_the_kernel():
    """With neuron_kernel=pallas the agent's observation encoding is the one kernel, not the unrolled scan that XLA
    fused into a 364-ms kernel on an H200 (BENCHMARKS.md, session 36); with scan it is the scan."""
    from jsnn import config as config_lib
    from jsnn.agents import make_agent

    cfg = config_lib.load("fsddpg", "hopper", overrides=["t_sim=6"])
    bounds = (np.full(11, -2.0, np.float32), np.full(11, 2.0, np.float32))
    obs = jnp.zeros((4, 11))
    for kernel, calls in (("pallas", 1), ("scan", 0)):
        jaxpr = str(jax.make_jaxpr(make_agent(cfg.replace(neuron_kernel=kernel), 3, bounds)._state_input)(obs))
        assert jaxpr.count("pallas_call") == calls, kernel


@pytest.mark.parametrize("variant", VARIANTS)
def test_kernels_lower_for_a_gpu_with_triton(variant):
    """Lowered for CUDA here (no GPU needed): every variant's forward and backward kernels are Triton calls, with
    one neuron per thread (16 warps for a 512-neuron block) where the inputs are prefetched, and masked instead of
    padded where the neurons do not fill the last block. Catches a kernel or a Pallas API change that would first
    fail on the card."""
    import re

    for features in (256, 3):  # 25,600 neurons: 50 whole blocks; 300: one block, padded (pallas) or masked
        x, bias = jnp.ones((30, 100, features)), jnp.ones((features,))
        for spiking, params in ((True, LIFParameters()), (False, LIParameters())):
            k = constants(params, spiking, variant)._replace(interpret=False)

            def loss(x, bias, k=k, spiking=spiking):
                return jnp.sum(fused_recurrence(x, k, bias, with_v=not spiking)[0])

            lowered = jax.jit(jax.grad(loss, argnums=(0, 1))).trace(x, bias).lower(lowering_platforms=("cuda",))
            text = lowered.as_text()
            assert text.count("__gpu$xla.gpu.triton") == 2  # one forward, one backward kernel
            assert set(re.findall(r"num_warps = (\d+)", text)) == {"4" if variant == "pallas" else "16"}
            padded = "stablehlo.pad" in text  # pallas: each input padded to the block, each output sliced back
            assert padded == (features == 3 and variant == "pallas")
            if features == 256 and spiking:  # seeds vmapped, as in training: the shared bias block lowers too
                seeds = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))
                traced = seeds.trace(jnp.stack([x] * 2), jnp.stack([bias] * 2))
                assert traced.lower(lowering_platforms=("cuda",)).as_text().count("__gpu$xla.gpu.triton") == 2
            # an input in two parts: the kernel adds them, so no XLA add over [T, N] is left, forward or backward
            two = jax.jit(jax.grad(lambda a, b, bias, k=k, spiking=spiking: jnp.sum(
                fused_recurrence((a, b), k, bias, with_v=not spiking)[0]), argnums=(0, 1)))
            text = two.trace(x, x, bias).lower(lowering_platforms=("cuda",)).as_text()
            assert text.count("__gpu$xla.gpu.triton") == 2
            assert not re.search(rf"stablehlo.add .*tensor<30x(100x{features}|{100 * features})xf32>", text)


def test_the_scripts_offer_every_kernel():
    """The command-line scripts list jsnn.neurons.KERNELS in their --neuron-kernel(s) choices (as literals: they
    parse their arguments before importing JAX), so a new kernel variant is not refused by one of them."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parent.parent
    for script in ("experiments/bench.py", "experiments/bench_train.py", "experiments/diagnose/profile_chunk.py",
                   "experiments/diagnose/vector_step_probe.py"):
        text = (root / script).read_text()
        found = re.search(r'"--neuron-kernels?",[^)]*?choices=\(([^)]*)\)', text, re.S)
        assert found, script
        assert tuple(re.findall(r'"(\w+)"', found.group(1))) == KERNELS, script


def test_kernel_errors_are_clear():
    x = _inputs((4, 8))
    with pytest.raises(ValueError, match="unknown neuron kernel 'cuda'"):
        lif_scan(x, kernel="cuda")
    with pytest.raises(ValueError, match="concrete neuron parameters"):
        jax.jit(lambda tau: lif_scan(x, LIFParameters(tau_mem_inv=tau), kernel="pallas"))(100.0)
    from jsnn import config as config_lib

    with pytest.raises(config_lib.ConfigError, match="neuron_kernel"):
        config_lib.load("fsddpg", "hopper", overrides=["neuron_kernel=triton"])
