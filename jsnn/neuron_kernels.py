"""Fused LIF and LI recurrences: one Pallas kernel per layer and direction (issue 7); and the observation
encoder's recurrence (E10) as one forward kernel, `fused_encoder`.

`jsnn.neurons.lif_scan` / `li_scan` with `kernel="pallas"` land here. The equations are jsnn.neurons' (E1-E5,
surrogate gradient E6, reset gradient per `LIFParameters.detach_reset`); only the schedule differs. An unrolled
`lax.scan` of T steps becomes T (forward) and more (backward) small XLA kernels per layer; here each kernel
instance holds a block of neurons in registers and walks the T steps itself, so a layer costs one launch forward
and one backward. The backward is the reverse-time adjoint of the recurrence, written out (a custom_vjp), with
lambda_v, lambda_i the cotangents of (v, i) after step t, starting from 0 after the last step:

    x_bar_t   = lambda_i
    z_bar     = Z_bar_t + lambda_v (v_reset - v'_t)               (the reset's term; 0 with detach_reset)
    v'_bar    = V'_bar_t + lambda_v (1 - z_t) + z_bar g(v'_t - v_th)   (g: the surrogate of E6)
    lambda_v <- v'_bar (1 - dt tau_mem_inv)                        (E1)
    lambda_i <- v'_bar dt tau_mem_inv + lambda_i (1 - dt tau_syn_inv)   (E1, E2)

and for LI the same without spike and reset (v'_bar = V_bar_t + lambda_v). Only the pre-reset voltages v' are
kept from the forward pass (z = H(v' - v_th) is recomputed). `tests/test_neuron_kernels.py` checks values and
gradients against autodiff of the scan.

Variants (`VARIANTS`, the same numbers; which is fastest is measured on the GPU, BENCHMARKS.md):
- "pallas": each step loads its inputs inside the recurrence.
- "pallas_prefetch": each input's T rows are loaded before the recurrence, one neuron per thread. Loaded inside
  it, every load waits for the previous step's store, so a kernel pays T memory latencies: session 37's H200
  profile shows a spikes-only forward kernel at ~19 us for 38 MB, about 30 x DRAM latency, not bandwidth. And
  where the neurons do not fill the last block (the LI layers and the critic's action branch: 300 or 100 per
  seed), the kernel masks its loads and stores instead of XLA padding every input and slicing every output: 36
  of the update's 170 launches in session 37's HLO.
- "pallas_lean": "pallas_prefetch", and a LIF pass that returns spikes alone (no diagnostics) keeps only its
  input (already in memory): the kernel writes the spikes as bfloat16 (0 and 1 are exact; widened to float32 for
  the next layer, a copy XLA may or may not fuse into the matmuls) and the backward kernel reruns the forward
  recurrence in registers before the adjoint: per Hopper critic layer (5 seeds, batch 100, T 30, 512 neurons) the
  kernel writes 15 MB instead of 61. Without the prefetch it was slower on the H200 (1.863 against 1.696 ms per
  update: the recomputing backward waits 2T latencies, and the widening was not fused).

With the prefetch, a kernel runs 16 warps per 512-neuron block (one neuron per thread, at most 128 registers each
before spilling): the forward holds T rows per input part (2T for the spiking critic's hidden layer, whose two
branch products it adds as it loads them), the backwards 2T (3T with a voltage cotangent, diagnostics only, or
the lean recomputation of a two-part layer), so T = 30 fits and T above ~40 would spill.

The kernels run compiled on GPUs (Pallas' Triton backend) and through Pallas' interpreter elsewhere (CPU: for
tests; slower than the scan there). Neuron parameters must be concrete numbers (they are compile-time
constants of the kernel).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jsnn.surrogates import surrogate_grad

Array = jax.Array
BLOCK = 512  # neurons per kernel instance (a power of 2, as Triton requires)


class _Constants(NamedTuple):
    """The compile-time constants of a kernel: neuron parameters as Python floats, plus flags."""

    tau_syn_inv: float
    tau_mem_inv: float
    v_leak: float
    dt: float
    spiking: bool
    v_th: float = 1.0
    v_reset: float = 0.0
    beta: float = 100.0
    surrogate: str = "superspike"
    detach_reset: bool = False
    interpret: bool = False
    prefetch: bool = False  # load every step's inputs before the recurrence ("pallas_prefetch", "pallas_lean")
    lean: bool = False  # "pallas_lean": a spikes-only LIF pass writes bfloat16 spikes and keeps no voltages
    lanes: int = 0  # set by `_call`: the neurons of an unpadded, masked call (0: padded, every lane is a neuron)
    parts: int = 1  # set by `fused_recurrence`: the input parts the kernel sums as it loads them
    # set by `fused_recurrence`: the width of the one bias block every kernel instance reads (the layer's bias
    # repeated to BLOCK lanes, where its neurons tile the blocks); 0: a bias row of all N lanes, block by block
    bias_tile: int = 0


VARIANTS = ("pallas", "pallas_prefetch", "pallas_lean")  # the kernels' schedules (module doc)


def constants(params, spiking: bool, variant: str = "pallas") -> _Constants:
    """`_Constants` of LIFParameters (spiking) or LIParameters for one of `VARIANTS`; a clear error for traced
    parameters."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown Pallas kernel variant {variant!r}; known: {VARIANTS}")
    try:
        common = dict(tau_syn_inv=float(params.tau_syn_inv), tau_mem_inv=float(params.tau_mem_inv),
                      v_leak=float(params.v_leak), dt=float(params.dt))
        extra = dict(v_th=float(params.v_th), v_reset=float(params.v_reset), beta=float(params.beta),
                     surrogate=params.surrogate, detach_reset=bool(params.detach_reset)) if spiking else {}
    except (TypeError, jax.errors.ConcretizationTypeError):
        raise ValueError("kernel='pallas' needs concrete neuron parameters (they are compiled into the kernel);"
                         " use kernel='scan' to trace or differentiate them") from None
    return _Constants(spiking=spiking, interpret=jax.default_backend() != "gpu", prefetch=variant != "pallas",
                      lean=variant == "pallas_lean", **common, **extra)


# ---------------------------------------------------------------------------------------------- kernels
def _integrate(v, i, k: _Constants):
    """E1 with the old current i (jsnn.neurons.integrate), on the kernel's compile-time constants."""
    return v + k.dt * k.tau_mem_inv * ((k.v_leak - v) + i)


def _fire_and_reset(v_new, k: _Constants):
    """E3 and E4 (jsnn.neurons.fire_and_reset's values): (z, v after reset)."""
    z = (v_new - k.v_th > 0).astype(jnp.float32)
    return z, (1.0 - z) * v_new + z * k.v_reset


def _lane_mask(width: int, k: _Constants):
    """Which of this kernel instance's `width` lanes are neurons (the last block of a masked call overhangs N)."""
    from jax.experimental import pallas as pl

    return pl.program_id(0) * width + jnp.arange(width) < k.lanes


def _load(ref, t: int, k: _Constants):
    """Row t of a [rows, BLOCK] block: masked where the block overhangs the array (`k.lanes`), else plain."""
    if not k.lanes:
        return ref[t]
    from jax.experimental.pallas import triton as plgpu

    return plgpu.load(ref.at[jnp.int32(t)], mask=_lane_mask(ref.shape[1], k), other=0.0)


def _store(ref, t: int, value, k: _Constants) -> None:
    """ref[t] = value, masked as `_load`."""
    if not k.lanes:
        ref[t] = value
        return
    from jax.experimental.pallas import triton as plgpu

    plgpu.store(ref.at[jnp.int32(t)], value, mask=_lane_mask(ref.shape[1], k))


def _rows(ref, k: _Constants):
    """t -> ref[t] for a [T, BLOCK] input: loaded when asked for, or with `k.prefetch` all T rows up front. Loaded
    inside the recurrence, each step's load waits for the previous step's store (the compiler cannot tell the refs
    apart), so a kernel waits T memory latencies; loaded first, about one."""
    if ref is None:
        return None
    if not k.prefetch:
        return lambda t: _load(ref, t, k)
    return [_load(ref, t, k) for t in range(ref.shape[0])].__getitem__


def _forward_steps(x_refs, bias_ref, k: _Constants):
    """Yield (t, z_t, v'_t) for t = 0 ... T-1 from the input parts x [T, BLOCK] (one or more, summed: the products
    of a layer whose input comes in parts, `fused_recurrence`) and bias [1, BLOCK] (z None for LI): E1-E5 in
    jsnn.neurons' order, with sum(x)_t + bias the input of E5 (the parts and the layer's bias added here instead of
    in XLA passes of their own). The forward kernel and the recomputing backward kernel both walk this, so their v'
    are the same."""
    bias = _load(bias_ref, 0, k)
    part_at = [_rows(ref, k) for ref in x_refs]
    v = jnp.zeros(x_refs[0].shape[1:], jnp.float32)
    i = jnp.zeros_like(v)
    for t in range(x_refs[0].shape[0]):  # T is static: unrolled inside the one kernel
        v_new = _integrate(v, i, k)  # E1
        i_new = i - k.dt * k.tau_syn_inv * i  # E2
        z = None
        if k.spiking:
            z, v = _fire_and_reset(v_new, k)  # E3, E4
        else:
            v = v_new
        yield t, z, v_new
        x_t = part_at[0](t)
        for at in part_at[1:]:  # in the parts' order, as jsnn.neurons.sum_parts adds them
            x_t = x_t + at(t)
        i = i_new + (x_t + bias)  # E5


def _forward_kernel(*refs, k: _Constants, with_v: bool = True):
    """(x parts [T, BLOCK] x `k.parts`, bias [1, BLOCK]) -> (z, v') [T, BLOCK] for LIF, v' [T, BLOCK] for LI
    (`_forward_steps`). `with_v=False` (LIF only): z alone, for a pass whose voltages nothing reads."""
    x_refs, bias_ref, out_refs = refs[:k.parts], refs[k.parts], refs[k.parts + 1:]
    for t, z, v_new in _forward_steps(x_refs, bias_ref, k):
        if k.spiking:
            _store(out_refs[0], t, z.astype(out_refs[0].dtype), k)
            if with_v:
                _store(out_refs[1], t, v_new, k)
        else:
            _store(out_refs[0], t, v_new, k)


def _backward_kernel(v_ref, *refs, k: _Constants, with_v_bar: bool = True):
    """(v' [T, BLOCK], cotangents of the outputs) -> x_bar [T, BLOCK]: the adjoint recurrence (module doc).
    `with_v_bar=False`: the voltages' cotangent is zero (they fed nothing differentiated) and is not passed."""
    if k.spiking:
        z_bar_ref, *refs = refs
    else:
        z_bar_ref = None
    v_bar_ref, x_bar_ref = refs if with_v_bar else (None, refs[0])
    _adjoint_steps(_rows(v_ref, k) if k.spiking else None, z_bar_ref, v_bar_ref, x_bar_ref, k)  # LI: v unused


def _recompute_backward_kernel(*refs, k: _Constants):
    """(x parts [T, BLOCK] x `k.parts`, bias [1, BLOCK], z_bar [T, BLOCK]) -> x_bar [T, BLOCK] for LIF spikes whose
    voltages were not kept: the forward recurrence (`_forward_steps`) is run again into registers, then the adjoint
    recurrence."""
    x_refs, (bias_ref, z_bar_ref, x_bar_ref) = refs[:k.parts], refs[k.parts:]
    voltages = [v_new for _, _, v_new in _forward_steps(x_refs, bias_ref, k)]
    _adjoint_steps(voltages.__getitem__, z_bar_ref, None, x_bar_ref, k)


def _adjoint_steps(v_at, z_bar_ref, v_bar_ref, x_bar_ref, k: _Constants):
    """The reverse-time adjoint of the module doc, writing x_bar_ref[t] for t = T-1 ... 0; `v_at(t)` gives the
    pre-reset voltages v'_t (LIF; unused for LI), `z_bar_ref` the spikes' cotangents (LIF), `v_bar_ref` the
    voltages' (None: zero)."""
    steps = x_bar_ref.shape[0]
    z_bar_at, v_bar_at = _rows(z_bar_ref, k), _rows(v_bar_ref, k)
    lam_v = jnp.zeros(x_bar_ref.shape[1:], jnp.float32)
    lam_i = jnp.zeros_like(lam_v)
    keep_v, keep_i, feed_i = 1.0 - k.dt * k.tau_mem_inv, 1.0 - k.dt * k.tau_syn_inv, k.dt * k.tau_mem_inv
    for t in reversed(range(steps)):
        _store(x_bar_ref, t, lam_i, k)
        if k.spiking:
            v_new = v_at(t)
            z = (v_new - k.v_th > 0).astype(jnp.float32)
            z_bar = z_bar_at(t)
            if not k.detach_reset:
                z_bar = z_bar + lam_v * (k.v_reset - v_new)
            v_bar = lam_v * (1.0 - z) + z_bar * surrogate_grad(k.surrogate)(v_new - k.v_th, k.beta)
        else:
            v_bar = lam_v
        if v_bar_at is not None:
            v_bar = v_bar + v_bar_at(t)
        lam_v = v_bar * keep_v
        lam_i = v_bar * feed_i + lam_i * keep_i


def _encoder_kernel(current_ref, z_ref, *, k: _Constants):
    """Direct currents I [1, BLOCK] -> encoder spikes z [T, BLOCK]: E1 with i = I (E10), then E3, E4, from v = 0,
    in jsnn.encoders.encode_min_max's order."""
    current = _load(current_ref, 0, k)
    v = jnp.zeros_like(current)
    for t in range(z_ref.shape[0]):
        z, v = _fire_and_reset(_integrate(v, current, k), k)  # E1 with i = I (E10), E3, E4
        _store(z_ref, t, z, k)


def _block(n: int) -> int:
    """The neurons per kernel instance for a call over n neurons: BLOCK, or the power of 2 (>= 16) that holds n."""
    from jax.experimental import pallas as pl

    return min(BLOCK, max(16, pl.next_power_of_2(n)))


def _call(kernel, inputs: tuple[Array, ...], num_outputs: int, k: _Constants,
          out_steps: int | None = None, dtypes: tuple | None = None, shared: tuple[int, ...] = ()) -> tuple[Array, ...]:
    """Run `kernel` over [T_j, N] arrays in blocks of BLOCK neurons; the outputs are [out_steps, N] (default: the
    first input's T), float32 unless `dtypes` names one per output; the inputs at the indices `shared` are one
    [T_j, block] block that every instance reads (a tiled bias row, `fused_recurrence`). Where N is not a multiple
    of the block, the inputs are padded and the outputs sliced (two more XLA passes per array), or, with
    `k.prefetch`, the last block overhangs N and the kernel masks its loads and stores instead (`k.lanes`)."""
    from jax.experimental import pallas as pl

    n = inputs[0].shape[1]
    steps = inputs[0].shape[0] if out_steps is None else out_steps
    block = _block(n)
    blocks = pl.cdiv(n, block)
    width = n
    if blocks * block != n:
        if k.prefetch:
            k = k._replace(lanes=n)
        else:
            width = blocks * block
            inputs = tuple(a if i in shared else jnp.pad(a, ((0, 0), (0, width - n))) for i, a in enumerate(inputs))

    def spec(rows, one_block=False):
        return pl.BlockSpec((rows, block), (lambda j: (0, 0)) if one_block else (lambda j: (0, j)))

    params = None
    if not k.interpret:  # Triton's parameters also pick the Triton backend (JAX 0.10 defaults to Mosaic GPU, which
        from jax.experimental.pallas import triton as plgpu  # refuses these blocks)

        # with the prefetch, one neuron per thread, so that the prefetched rows fit in registers (module doc)
        params = plgpu.CompilerParams(num_warps=max(1, min(16, block // 32)) if k.prefetch else None)
    outs = pl.pallas_call(
        functools.partial(kernel, k=k),
        out_shape=[jax.ShapeDtypeStruct((steps, width), d) for d in (dtypes or (jnp.float32,) * num_outputs)],
        grid=(blocks,),
        in_specs=[spec(a.shape[0], i in shared) for i, a in enumerate(inputs)],
        out_specs=[spec(steps)] * num_outputs,
        interpret=k.interpret,
        compiler_params=params,
    )(*inputs)
    return tuple(o[:, :n] for o in outs) if width != n else tuple(outs)


# ---------------------------------------------------------------------------------------------- custom_vjp
# The input x is a tuple of parts [T, N] summed in the kernel (`fused_recurrence`); each part's cotangent is x_bar.
@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _fused(xs: tuple[Array, ...], bias: Array, k: _Constants) -> tuple[Array, ...]:
    return _call(_forward_kernel, (*xs, bias), 2 if k.spiking else 1, k, shared=_bias_at(k))


def _bias_at(k: _Constants) -> tuple[int, ...]:
    """`_call`'s `shared` for a kernel whose inputs are (x parts, bias, ...): the bias, where it is one tiled block."""
    return (k.parts,) if k.bias_tile else ()


def _fused_fwd(xs, bias, k):
    outs = _fused(_values(xs), bias.value, k)
    return outs, outs[-1]  # the pre-reset voltages v' (LIF) / voltages (LI)


def _fused_bwd(k, v, cotangents):
    """Symbolic zeros (jax.custom_vjp symbolic_zeros=True): a voltage cotangent that is zero (the usual case: the
    voltages feed only metrics) is neither materialised nor read; a zero spike cotangent is materialised. The
    bias's cotangent is x_bar summed over T."""
    *spike_bar, v_bar = cotangents
    spike_bar = [jnp.zeros_like(v) if _is_zero(c) else c for c in spike_bar]
    return _adjoint(k, v, spike_bar, None if _is_zero(v_bar) else v_bar)


def _adjoint(k: _Constants, v: Array, spike_bar: list[Array], v_bar: Array | None):
    """The cotangents of (x parts, bias row) from the residual voltages and the outputs' cotangents (v_bar None:
    zero)."""
    if v_bar is None:
        (x_bar,) = _call(functools.partial(_backward_kernel, with_v_bar=False), (v, *spike_bar), 1, k)
    else:
        (x_bar,) = _call(_backward_kernel, (v, *spike_bar, v_bar), 1, k)
    return _with_bias_bar(x_bar, k)


def _with_bias_bar(x_bar: Array, k: _Constants) -> tuple[tuple[Array, ...], Array]:
    """(x_bar for each input part, the bias row's cotangent): the parts are summed, so each one's cotangent is x_bar;
    the bias is added at every step, so its cotangent is x_bar summed over T (and, for a tiled bias block, over the
    blocks that read it)."""
    width = k.bias_tile or x_bar.shape[1]  # the bias row's lanes; a tiled block is read by every [T, width] slice
    return (x_bar,) * k.parts, jnp.sum(x_bar.reshape(x_bar.shape[0], -1, width), axis=(0, 1))[None]


def _values(xs) -> tuple[Array, ...]:
    """The primal arrays of a custom_vjp forward's (symbolic_zeros=True) wrapped tuple argument."""
    return tuple(x.value for x in xs)


def _is_zero(cotangent) -> bool:
    return isinstance(cotangent, jax.custom_derivatives.SymbolicZero)


_fused.defvjp(_fused_fwd, _fused_bwd, symbolic_zeros=True)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _fused_spikes(xs: tuple[Array, ...], bias: Array, k: _Constants) -> Array:
    """LIF spikes without the voltages: undifferentiated (a target network's pass) it writes z only; differentiated,
    the voltages are written as the backward's residual, as in `_fused`, except with `k.lean`, where the residual
    is (x parts, bias) and the backward kernel recomputes the voltages."""
    return _spikes_only(xs, bias, k)


def _spikes_only(xs, bias, k):
    """The forward kernel's spikes, float32 (written as bfloat16 with `k.lean`: 0 and 1 are exact in it)."""
    dtype = jnp.bfloat16 if k.lean else jnp.float32
    (z,) = _call(functools.partial(_forward_kernel, with_v=False), (*xs, bias), 1, k, dtypes=(dtype,),
                 shared=_bias_at(k))
    return z.astype(jnp.float32)


def _fused_spikes_fwd(xs, bias, k):
    xs = _values(xs)
    if k.lean:
        return _spikes_only(xs, bias.value, k), (xs, bias.value)
    z, v = _fused(xs, bias.value, k)
    return z, v


def _fused_spikes_bwd(k, residual, z_bar):
    if not k.lean:  # the residual is the voltages
        return _adjoint(k, residual, [jnp.zeros_like(residual) if _is_zero(z_bar) else z_bar], None)
    xs, bias = residual
    z_bar = jnp.zeros_like(xs[0]) if _is_zero(z_bar) else z_bar
    (x_bar,) = _call(_recompute_backward_kernel, (*xs, bias, z_bar), 1, k, shared=_bias_at(k))
    return _with_bias_bar(x_bar, k)


_fused_spikes.defvjp(_fused_spikes_fwd, _fused_spikes_bwd, symbolic_zeros=True)


def fused_recurrence(x: Array | tuple[Array, ...], k: _Constants, bias: Array | None = None,
                     with_v: bool = True) -> tuple[Array, ...]:
    """x [T, ..., n] (or a tuple of such parts, summed in the kernel as it loads them: the products of a layer whose
    input comes in parts, which saves XLA the pass that would add them; and a bias [n] added to every step's
    input) -> (spikes, pre-reset voltages) for LIF, (voltages,) for LI, each [T, ..., n] (float32).
    `with_v=False` (LIF): (spikes,) alone."""
    parts = tuple(x) if isinstance(x, (tuple, list)) else (x,)
    shape = parts[0].shape
    flat = tuple(jnp.asarray(p, jnp.float32).reshape(shape[0], -1) for p in parts)
    lanes, n = flat[0].shape[1], (shape[-1] if len(shape) > 1 else 1)
    # where the layer's n neurons tile every block (the hidden layers: 512 or 256 of a 512-lane block), one block
    # of the repeated bias serves all instances: no [1, N] row materialised per call (an XLA broadcast of its own)
    block = _block(lanes)
    tile = block if block % n == 0 and lanes % block == 0 else 0
    width = tile or lanes
    if bias is None:
        row = jnp.zeros((1, width), jnp.float32)
    elif tile:  # [n] (checked by jsnn.neurons), repeated to the block's lanes: lane p holds bias[p % n]
        row = jnp.tile(jnp.asarray(bias, jnp.float32), tile // n).reshape(1, tile)
    else:  # repeated over the batch axes of the flattened neurons
        row = jnp.broadcast_to(jnp.asarray(bias, jnp.float32), shape[1:]).reshape(1, -1)
    k = k._replace(parts=len(flat), bias_tile=tile)
    if not with_v:
        if not k.spiking:
            raise ValueError("with_v=False is for LIF layers (an LI layer's output is its voltages)")
        return (_fused_spikes(flat, row, k).reshape(shape),)
    return tuple(o.reshape(shape) for o in _fused(flat, row, k))


def fused_encoder(current: Array, t_sim: int, k: _Constants) -> Array:
    """Encoder currents [..., n] -> spikes [t_sim, ..., n] (E10, E3, E4) as one kernel launch, forward only: the
    encoder has no parameters and training never differentiates the observations, so the spikes carry a zero
    gradient (the scan encoder, kernel="scan", has the surrogate's). `k` from `constants` of the encoder's
    LIFParameters. Besides the launch it saves, it keeps XLA from fusing the unrolled T-step chain into one loop
    fusion that recomputes it per use: on an H200 that fusion took 364 ms per acting step (BENCHMARKS.md, session
    36)."""
    shape = current.shape
    flat = jax.lax.stop_gradient(jnp.asarray(current, jnp.float32)).reshape(1, -1)
    (spikes,) = _call(_encoder_kernel, (flat,), 1, k, out_steps=t_sim)
    return spikes.reshape((t_sim,) + shape)
