"""jsnn against the study's own stack (PyTorch + Norse + Stable-Baselines3), on one card, in one process (issue 7).

Prints markdown tables (to stdout, and to --out) headed with the card's name and the date:
  1. update: one FS-DDPG update (SPEC section 3 networks, T = 30, batch 100, Hopper sizes) written with Norse's
     LIF cells in PyTorch (experiments/peers/norse_fsddpg.py), eager and torch.compile'd, next to jsnn's
     `Trainer.update`, 1 seed and 5 seeds vmapped, over a replay buffer of random transitions. jsnn's figure is
     the time per update inside a jitted `lax.scan` of `--update-scan` updates (how training runs them) at
     matmul precision float32 (what PyTorch runs by default), tensorfloat32 and JAX's default.
  2. training: Stable-Baselines3 DDPG on Gymnasium's Hopper-v4 (experiments/peers/sb3_ddpg.py) next to jsnn's
     DDPG and FS-DDPG training (experiments/bench_train.py, 5 seeds vmapped), env-steps/s, and the projected
     wall-clock of the study's protocol (5 seeds x 1M steps x 2 robots x 2 agents; HalfCheetah assumed as fast
     as Hopper).
  3. ceilings: FLOPs of one FS-DDPG update counted from the layer sizes (`fsddpg_update_flops`, checked
     against XLA's cost analysis of the compiled update), over the card's measured matmul rate (a large
     square matmul at float32 / tensorfloat32 / bfloat16); the raw MJX env-steps/s at the batch training uses
     (seeds x envs_per_seed, random actions, experiments/bench_envs.py); how far each jsnn figure is from its
     ceiling.
  4. goals, PASS/FAIL: jsnn's 5-seed update >= 20x faster than Norse's eager 1-seed update; jsnn DDPG training
     >= 10x SB3's env-steps/s; FS-DDPG update (5 seeds) within 3x of its FLOP ceiling (float32; tf32 beside it,
     whose returns matched float32's in session 46's precision check, RESULTS.md).

    python experiments/bench.py --out bench.md       # GPU: the full run (peers need `pip install -e ".[peers]"`)
    python experiments/bench.py --quick              # CPU smoke run: tiny sizes; missing peers are skipped
    python experiments/bench.py --skip train mjx     # parts: norse, sb3, update, train, matmul, mjx
    python experiments/bench.py --set scan_unroll=1  # jsnn config overrides (the CPU's faster recurrence)

Peers whose packages are not importable are skipped and the table says so.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # PyTorch shares the card in this process

import argparse
import contextlib
import dataclasses
import datetime
import importlib
import pathlib
import statistics
import sys
import time
import traceback
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "experiments")]

OBS, ACT = 11, 3  # Hopper: 11 observations (22 encoder channels), 3 actions
PROTOCOL_STEPS = 1_000_000  # per seed
PROTOCOL_SEEDS, PROTOCOL_ROBOTS = 5, 2
GOAL_NORSE, GOAL_SB3, GOAL_CEILING = 20.0, 10.0, 3.0
PRECISIONS = ("float32", "tensorfloat32", "default")
PARTS = ("norse", "sb3", "update", "train", "matmul", "mjx")


# ---------------------------------------------------------------------------------------------- FLOP count
def _layers_sum(layers) -> int:
    return sum(i * o for i, o in layers)


def fsddpg_update_flops(obs_size: int, n_act: int, batch: int, t_sim: int, actor_hidden=(256, 256),
                        critic_state_hidden: int = 512, critic_hidden=(512,)) -> dict[str, float]:
    """Matmul FLOPs of one FS-DDPG update (one seed), counted from the layer sizes, 2 FLOPs per multiply-add.

    Every Linear(n_in, n_out) runs on M = batch * t_sim rows (one matmul for all T steps): forward 2 M n_in n_out,
    and in backward the same again for the weight gradient and again for the input gradient, where needed.
    Actor layers A = [(2d, h1), (h1, h2), ..., (h_k, n_act)]; critic: state branch S = (2d, cs), action branch
    Ac = (n_act, n_act), then R = [(cs + n_act, c1), ..., (c_m, 1)]; sum(L) = sum of n_in n_out over L.
      forward : 2 actor passes (target on s', actor loss on s) + 3 critic passes (target, critic loss, actor
                loss): 2 sum(A) + 3 (sum(S) + sum(Ac) + sum(R))
      critic  : weight grads of all critic layers + input grads of R (down to the concat; the inputs of S and
                Ac are data): sum(S) + sum(Ac) + 2 sum(R)
      actor   : critic input grads down to the action content (R, then Ac; S carries none) + actor weight
                grads + actor input grads above its first layer (its input is spikes): sum(R) + sum(Ac) +
                sum(A) + sum(A[1:]), where the join layer R[0] counts only its n_act action rows (jsnn's critic
                joins the branches without a concatenation, jsnn.networks._Dense)
      total   = 2 M (forward + critic + actor)
    `concatenated` is the count with the join layer's input gradient in full ((cs + n_act) x c1), as autodiff
    emits it for a concatenated input (the Norse peer, and jsnn before session 3). The elementwise work
    (encoder, LIF recurrences, surrogate, RMSProp) is not counted: it is memory-bound, not matmul work.
    """
    m = batch * t_sim
    actor = [(2 * obs_size, actor_hidden[0]), *zip(actor_hidden[:-1], actor_hidden[1:]), (actor_hidden[-1], n_act)]
    cin = critic_state_hidden + n_act
    rest = [(cin, critic_hidden[0]), *zip(critic_hidden[:-1], critic_hidden[1:]), (critic_hidden[-1], 1)] \
        if critic_hidden else [(cin, 1)]
    s, ac = [(2 * obs_size, critic_state_hidden)], [(n_act, n_act)]
    critic = _layers_sum(s) + _layers_sum(ac) + _layers_sum(rest)
    forward = 2 * _layers_sum(actor) + 3 * critic
    critic_bwd = critic + _layers_sum(rest)
    actor_bwd = _layers_sum(rest) + _layers_sum(ac) + _layers_sum(actor) + _layers_sum(actor[1:])
    concat_extra = rest[0][0] * rest[0][1] - n_act * rest[0][1]
    actor_bwd -= concat_extra
    total = 2 * m * (forward + critic_bwd + actor_bwd)
    return {"total": float(total), "concatenated": float(total + 2 * m * concat_extra), "forward": float(2 * m * forward),
            "critic_backward": float(2 * m * critic_bwd), "actor_backward": float(2 * m * actor_bwd)}


def flops_of_config(cfg, obs_size: int = OBS, n_act: int = ACT) -> dict[str, float]:
    return fsddpg_update_flops(obs_size, n_act, cfg.batch_size, cfg.t_sim, tuple(cfg.actor_hidden),
                               cfg.critic_state_hidden, tuple(cfg.critic_hidden[1:]))


def stablehlo_dot_flops(lowered) -> float:
    """2 x MACs of every dot_general in a lowered (not yet optimised) program: JAX's matmuls exactly."""
    import re

    import numpy as np

    pat = re.compile(r"contracting_dims = \[([\d, ]*)\] x \[[\d, ]*\].*: \(tensor<([\dx]*)x\w+>, "
                     r"tensor<[\dx]*x\w+>\) -> tensor<([\dx]*)x\w+>")
    total = 0.0
    for line in lowered.as_text().splitlines():
        if "stablehlo.dot_general" not in line:
            continue
        match = pat.search(line)
        if match is None:
            raise ValueError(f"unparsed dot_general: {line.strip()[:200]}")
        contract = [int(c) for c in match.group(1).replace(" ", "").split(",") if c]
        lhs = [int(x) for x in match.group(2).split("x") if x]
        out = [int(x) for x in match.group(3).split("x") if x]
        total += 2.0 * float(np.prod(out)) * float(np.prod([lhs[c] for c in contract]))
    return total


# ---------------------------------------------------------------------------------------------- jsnn update
def update_config(quick: bool, seeds: int = 1, overrides: list[str] | None = None):
    """Hopper FS-DDPG's config (study sizes; tiny with `quick`) for the update bench, with `--set` overrides."""
    from jsnn import config as config_lib

    extra = (["actor_hidden=[32,32]", "critic_hidden=[32,32]", "critic_state_hidden=32", "t_sim=8", "scan_unroll=1"]
             if quick else [])
    return config_lib.load("fsddpg", "hopper",
                           overrides=[f"seeds={seeds}", "total_steps=1000000"] + extra + list(overrides or []))


def make_update_bench(cfg, replay_rows: int, obs_size: int = OBS, n_act: int = ACT):
    """(trainer, init(key) -> TrainState) for timing `Trainer.update` alone: no environment, and a replay buffer
    of `replay_rows` random transitions."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jsnn.agents import make_agent
    from jsnn.replay import ReplayBuffer, Transition
    from jsnn.train import TrainState, make_train

    bounds = (np.full(obs_size, -1.0, np.float32), np.full(obs_size, 1.0, np.float32))
    agent = make_agent(cfg, n_act, bounds)
    trainer = make_train(cfg, None, agent)

    def init(key):
        k_net, k1, k2, k3, k4, k5, key = jax.random.split(key, 7)
        actor, critic = agent.init(k_net, obs_size)
        n = replay_rows
        data = Transition(
            obs=jax.random.normal(k1, (n, obs_size)),
            action=0.5 * jax.random.normal(k2, (n,) + agent.representation_shape()),
            reward=jax.random.normal(k3, (n,)),
            next_obs=jax.random.normal(k4, (n, obs_size)),
            terminated=(jax.random.uniform(k5, (n,)) < 0.01).astype(jnp.float32),
        )
        replay = ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.asarray(n, jnp.int32))
        opt = trainer.optimizer
        return TrainState(actor=actor, critic=critic, target_actor=actor, target_critic=critic,
                          actor_opt=opt.init(actor), critic_opt=opt.init(critic), replay=replay, env_state=None,
                          noise=jnp.zeros((cfg.envs_per_seed, n_act)), key=key, steps=jnp.zeros((), jnp.int32),
                          updates=jnp.zeros((), jnp.int32))

    return trainer, init


def _precision_ctx(precision: str | None):
    from jsnn.train import matmul_precision

    return matmul_precision(precision)


_INIT_CACHE: dict[Any, Any] = {}


def _base_state(cfg, replay_rows: int):
    """One seed's initial TrainState for the update bench, built once per network config (the seed count does
    not change the networks) and returned as a fresh copy (the timed program donates its input)."""
    import jax
    import jax.numpy as jnp

    key = (dataclasses.replace(cfg, seeds=1), replay_rows)
    if key not in _INIT_CACHE:
        trainer, init = make_update_bench(cfg, replay_rows)
        _INIT_CACHE[key] = (trainer, jax.jit(init)(jax.random.PRNGKey(0)))
    trainer, state = _INIT_CACHE[key]
    return trainer, jax.tree.map(jnp.copy, state)


def seeds_state(cfg, seeds: int, replay_rows: int, vmapped: bool = True):
    """(trainer, state) for the update benches: `_base_state`, stacked on a leading seed axis (every seed starts
    from the same parameters and replay). `vmapped=False` (one seed only): no seed axis, the update called
    without vmap, which training never does (jsnn.train vmaps over seeds, 1 included)."""
    import jax
    import jax.numpy as jnp

    if not vmapped and seeds != 1:
        raise ValueError(f"an update without the seed axis runs one seed, not {seeds}")
    trainer, state = _base_state(cfg, replay_rows)
    if vmapped:
        state = jax.tree.map(lambda x: jnp.repeat(x[None], seeds, axis=0), state)
    return trainer, state


def time_jsnn_update(cfg, seeds: int, scan: int, repeats: int, replay_rows: int, precision: str | None = None,
                     with_hlo: bool = False, vmapped: bool = True, trace_dir: str | None = None):
    """ms per update (all seeds together) inside one jitted lax.scan of `scan` updates, vmapped over seeds (1
    included, as training runs it; `vmapped=False`: one seed without the seed axis, see `seeds_state`).
    Every seed starts from the same parameters (the work per update does not depend on their values) and
    samples its own batches. Returns a dict with ms, compile_s and whether the last loss is finite (and the
    optimised HLO text under "hlo" if `with_hlo`). With `trace_dir`, one more call runs under
    `jax.profiler.trace(trace_dir)` after the timed ones ("trace_error": None, or why the trace failed)."""
    import jax
    import numpy as np

    trainer, state = seeds_state(cfg, seeds, replay_rows, vmapped)

    def many(state, key):
        state, metrics = jax.lax.scan(trainer.update, state, jax.random.split(key, scan))
        return state, metrics["critic_loss"][-1]

    fn = jax.vmap(many) if vmapped else many
    call_keys = jax.random.split(jax.random.PRNGKey(1), (repeats + 2) * seeds).reshape(repeats + 2, seeds, 2)
    call_keys = call_keys if vmapped else call_keys[:, 0]
    with _precision_ctx(precision):
        t0 = time.perf_counter()
        lowered = jax.jit(fn, donate_argnums=0).lower(state, call_keys[0])
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
    for i in range(2):
        state, loss = compiled(state, call_keys[i])
    jax.block_until_ready(loss)
    samples = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, loss = compiled(state, call_keys[2 + i])
        jax.block_until_ready(loss)
        samples.append(time.perf_counter() - t0)
    trace_error = None
    if trace_dir is not None:
        try:
            with jax.profiler.trace(trace_dir):
                state, loss = compiled(state, call_keys[-1])
                jax.block_until_ready(loss)
        except Exception as e:  # noqa: BLE001 - the timing above stands without its trace
            trace_error = f"{type(e).__name__}: {str(e)[:300]}"
    return {"ms": 1e3 * statistics.median(samples) / scan, "compile_s": compile_s,
            "finite": bool(np.all(np.isfinite(np.asarray(loss)))), "seeds": seeds, "precision": precision or "default",
            **({"hlo": compiled.as_text()} if with_hlo else {}),
            **({"trace_error": trace_error} if trace_dir is not None else {})}


def xla_update_flops(cfg, replay_rows: int = 1000) -> dict[str, float | None]:
    """XLA's cost analysis of one `Trainer.update` (one seed), lowered but not compiled (cheap; a compiled
    program's analysis would count a lax.scan's body once, not per iteration): `xla` = all ops of the HLO,
    `dots` = the matmuls of the lowered program (`stablehlo_dot_flops`)."""
    import jax

    trainer, init = make_update_bench(cfg, replay_rows)
    state = jax.eval_shape(init, jax.random.PRNGKey(0))
    lowered = jax.jit(trainer.update).lower(state, jax.random.PRNGKey(1))
    try:
        cost = lowered.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        xla = float(cost["flops"]) if cost and "flops" in cost else None
    except Exception:  # noqa: BLE001 - not every JAX version analyses lowered programs
        xla = None
    return {"xla": xla, "dots": stablehlo_dot_flops(lowered)}


# ---------------------------------------------------------------------------------------------- ceilings
def matmul_rate(n: int, precision: str | None, repeats: int = 10) -> float:
    """FLOP/s of an n x n x n float32 matmul at `precision` (median of `repeats` timed calls)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    if precision == "bfloat16-inputs":
        a, b = a.astype(jnp.bfloat16), b.astype(jnp.bfloat16)
        ctx = contextlib.nullcontext()
    else:
        ctx = _precision_ctx(precision)
    with ctx:
        f = jax.jit(lambda x, y: x @ y).lower(a, b).compile()
    jax.block_until_ready(f(a, b))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(a, b))
        samples.append(time.perf_counter() - t0)
    return 2.0 * n ** 3 / statistics.median(samples)


# ---------------------------------------------------------------------------------------------- peers
def import_peer(name: str):
    """experiments/peers/<name>.py, or (None, reason) when its packages are missing."""
    try:
        return importlib.import_module(f"peers.{name}"), None
    except ImportError as e:
        return None, f"skipped: {e.name or e} not installed"
    except Exception as e:  # noqa: BLE001 - a broken install is reported, not fatal
        return None, f"skipped: import failed ({type(e).__name__}: {str(e)[:80]})"


def _fmt(x, spec=",.3f", none="-"):
    return none if x is None else format(x, spec)


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


class Report:
    """Collects markdown lines, prints them as they come and rewrites --out with each (drafts included)."""

    def __init__(self, out: str | None):
        self.lines: list[str] = []
        self.out = out

    def __call__(self, line: str = ""):
        self.lines.append(line)
        print(line, flush=True)
        self.save()  # as it goes: a run stopped at its time limit keeps what it measured

    @staticmethod
    def _table_lines(header: list[str], rows: list[list[Any]]) -> list[str]:
        return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows] + [""])

    def table(self, header: list[str], rows: list[list[Any]]):
        for line in self._table_lines(header, rows):
            self(line)

    def draft(self, header: list[str], rows: list[list[Any]], heading: list[str] = ()):
        """Saves the table so far below the finished lines (a run stopped mid-part keeps its rows); not printed."""
        self.save(list(heading) + self._table_lines(header, rows) + ["(table unfinished: the part was still running)"])

    def save(self, pending: list[str] | None = None):
        if self.out:
            pathlib.Path(self.out).parent.mkdir(parents=True, exist_ok=True)
            pathlib.Path(self.out).write_text("\n".join(self.lines + (pending or [])) + "\n")


class Clock:
    """Wall-clock seconds per part of the run (compiles included), for planning GPU sessions."""

    def __init__(self):
        self.t0 = self.last = time.perf_counter()
        self.laps: list[tuple[str, float]] = []

    def lap(self, name: str):
        now = time.perf_counter()
        self.laps.append((name, now - self.last))
        print(f"[bench] {name}: {now - self.last:.1f} s", file=sys.stderr, flush=True)
        self.last = now

    def summary(self) -> str:
        parts = ", ".join(f"{n} {t:.0f}" for n, t in self.laps)
        return f"Wall-clock of this run: {time.perf_counter() - self.t0:.0f} s ({parts})."


def _try(fn, *args, **kw):
    try:
        return fn(*args, **kw), None
    except Exception as e:  # noqa: BLE001 - one failed part must not lose the others
        traceback.print_exc(file=sys.stderr)
        return None, f"failed: {type(e).__name__}: {str(e).splitlines()[0][:120] if str(e) else ''}"


def _hours(total_env_steps: float, sps: float | None) -> float | None:
    return None if not sps else total_env_steps / sps / 3600


# ---------------------------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: tiny sizes and steps")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--skip", nargs="*", default=[], choices=PARTS, help="parts to leave out")
    ap.add_argument("--env", default=None, help="jsnn training robot (default hopper; quick: inverted_pendulum)")
    ap.add_argument("--envs-per-seed", type=int, default=8, help="training layout (default 8: train.py's on a GPU)")
    ap.add_argument("--train-chunk-steps", type=int, default=4000, help="env steps per seed in one timed chunk")
    ap.add_argument("--train-chunks", type=int, default=2)
    ap.add_argument("--train-algos", nargs="+", default=["ddpg", "fsddpg"], choices=["ddpg", "fsddpg"],
                    help="jsnn agents timed in the training part (a short lease: ddpg, goal 2's figure)")
    ap.add_argument("--update-scan", type=int, default=50, help="updates per jitted call in the jsnn update timing")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--replay-rows", type=int, default=100_000, help="random transitions in the update benches")
    ap.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS,
                    help="matmul precisions for jsnn's 5-seed update (1 seed: the first)")
    ap.add_argument("--neuron-kernels", nargs="+", default=["scan", "pallas_prefetch"],
                    choices=("scan", "pallas", "pallas_prefetch", "pallas_lean"),
                    help="jsnn.neurons.KERNELS to time the jsnn update with (pallas: fused kernels, GPU)")
    ap.add_argument("--norse-layouts", nargs="+", default=["layer", "step"], choices=["layer", "step"])
    ap.add_argument("--compile-modes", nargs="*", default=["default"],
                    help="torch.compile modes for the Norse update (layer layout); none to skip")
    ap.add_argument("--sb3-steps", type=int, default=3000, help="SB3 env steps timed after learning_starts")
    ap.add_argument("--sb3-learning-starts", type=int, default=1000)
    ap.add_argument("--matmul-n", type=int, default=8192)
    ap.add_argument("--mjx-steps", type=int, default=1000, help="control steps per timed call of the raw env")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for jsnn's update and training benches (repeatable), e.g. scan_unroll=1 "
                         "(the CPU's faster setting)")
    ap.add_argument("--out", default=None, help="also write the markdown here (rewritten as the run goes)")
    ap.add_argument("--compilation-cache", default=None,
                    help="persistent XLA compilation cache directory (a rerun on the same machine skips compiles)")
    args = ap.parse_args(argv)
    sb3_buffer = 2_000_000
    train_extra: list[str] = []
    if args.quick:
        args.env = args.env or "inverted_pendulum"
        args.envs_per_seed, args.train_chunk_steps, args.train_chunks = 4, 40, 1
        args.update_scan, args.repeats, args.replay_rows = 2, 3, 1000
        args.precisions, args.compile_modes, args.norse_layouts = ["default"], [], ["layer"]
        args.neuron_kernels = args.neuron_kernels[:1]
        args.sb3_steps, args.sb3_learning_starts, sb3_buffer = 100, 50, 10_000
        args.matmul_n, args.mjx_steps = 256, 10
        train_extra = ["actor_hidden=[16,16]", "critic_hidden=[16,16]", "critic_state_hidden=16", "t_sim=4",
                       "scan_unroll=1", "batch_size=16"]
    args.env = args.env or "hopper"
    train_extra += args.overrides
    skip = set(args.skip)
    if args.quick and "jax" not in sys.modules:  # compile fast, run slow: quick programs are tiny
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
                                   " --xla_llvm_disable_expensive_passes=true").strip()
    from jsnn.config import ConfigError  # imports jax: after the quick flags above

    try:  # a bad --set fails here, before any peer or compilation runs
        ucfg = update_config(args.quick, args.seeds, args.overrides)
    except ConfigError as e:
        ap.error(f"--set: {e}")

    import jax

    if args.compilation_cache:
        jax.config.update("jax_compilation_cache_dir", args.compilation_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if args.quick:
        with contextlib.suppress(ImportError):
            import torch

            torch.set_num_threads(1)  # a shared 2-core machine: more threads only contend
    dev = jax.devices()[0]
    card = dev.device_kind
    with contextlib.suppress(Exception):
        import torch

        if torch.cuda.is_available():
            card = f"{card} (torch: {torch.cuda.get_device_name(0)})" if torch.cuda.get_device_name(0) != card else card
    rep = Report(args.out)
    clock = Clock()
    today = datetime.date.today().isoformat()
    rep(f"# jsnn vs the study's stack: {card}, {today}{' (--quick: tiny sizes, not a benchmark)' if args.quick else ''}")
    rep()
    versions = [f"JAX {jax.__version__} ({jax.default_backend()})"]
    norse_mod, norse_skip = (None, "skipped (--skip)") if "norse" in skip else import_peer("norse_fsddpg")
    sb3_mod, sb3_skip = (None, "skipped (--skip)") if "sb3" in skip else import_peer("sb3_ddpg")
    if norse_mod:
        versions.append(norse_mod.versions())
    if sb3_mod:
        versions.append(sb3_mod.versions().split(",")[0])
    rep("Versions: " + "; ".join(versions) + f". Seeds vmapped: {args.seeds}."
        + (f" jsnn config overrides: {', '.join(args.overrides)}." if args.overrides else ""))
    rep()
    results: dict[str, Any] = {}

    # ---- 1. update
    rep(f"## 1. One FS-DDPG update (batch {ucfg.batch_size}, T {ucfg.t_sim}, actor {list(ucfg.actor_hidden)}, "
        f"critic {ucfg.critic_state_hidden}+{ACT} -> {list(ucfg.critic_hidden[1:])}, Hopper sizes)")
    rep()
    rows = []
    update_header = ["implementation", "matmul precision", "seeds", "ms per update (all seeds)", "device / note",
                     "compile or first call s"]
    norse = {}
    if norse_mod is None:
        rows.append(["Norse (PyTorch)", "-", "1", "-", norse_skip, "-"])
    else:
        pcfg = norse_mod.PeerConfig(batch=ucfg.batch_size, t_sim=ucfg.t_sim, actor_hidden=tuple(ucfg.actor_hidden),
                                    critic_state_hidden=ucfg.critic_state_hidden,
                                    critic_hidden=ucfg.critic_hidden[-1], replay_size=args.replay_rows)
        modes = [(layout, None) for layout in args.norse_layouts] + [("layer", m) for m in args.compile_modes]
        for layout, mode in modes:
            label = f"Norse {'eager' if mode is None else 'torch.compile(' + mode + ')'}, {layout}-major"
            r, err = _try(norse_mod.time_update, dataclasses.replace(pcfg, layout=layout), None, mode,
                          repeats=args.repeats)
            norse[(layout, mode)] = r
            if r is None:
                rows.append([label, "fp32", "1", "-", err, "-"])
            else:
                rows.append([label, "fp32 (torch default)", "1", _fmt(r["ms"]), r["device"],
                             _fmt(r["compile_s"], ".1f")])
            rep.draft(update_header, rows)
    clock.lap("norse")
    eager = [r for (lay, m), r in norse.items() if m is None and r is not None]
    results["norse_eager_ms"] = min(r["ms"] for r in eager) if eager else None
    compiled = [r for (lay, m), r in norse.items() if m is not None and r is not None]
    results["norse_compiled_ms"] = min(r["ms"] for r in compiled) if compiled else None
    jsnn_upd = {}
    if "update" in skip:
        rows.append(["jsnn `Trainer.update`", "-", "-", "-", "skipped (--skip)", "-"])
    else:
        cases = [(1, args.precisions[0], k) for k in args.neuron_kernels]
        cases += [(args.seeds, p, k) for p in args.precisions for k in args.neuron_kernels]
        for seeds, prec, kernel in cases:
            cfg = update_config(args.quick, seeds, args.overrides).replace(neuron_kernel=kernel)
            r, err = _try(time_jsnn_update, cfg, seeds, args.update_scan, args.repeats, args.replay_rows, prec)
            jsnn_upd[(seeds, prec, kernel)] = r
            label = f"jsnn `Trainer.update`, jit, scan of {args.update_scan}, vmap, neuron kernel {kernel}"
            if r is None:
                rows.append([label, prec, seeds, "-", err, "-"])
            else:
                rows.append([label, prec, seeds, _fmt(r["ms"]), f"{jax.default_backend()}" +
                             ("" if r["finite"] else " (NaN loss)"), _fmt(r["compile_s"], ".1f")])
            rep.draft(update_header, rows)
    clock.lap("update")
    rep.table(update_header, rows)
    fp = args.precisions[0]
    fastest = lambda seeds, p: min((r["ms"] for (s, q, _), r in jsnn_upd.items() if (s, q) == (seeds, p) and r),
                                   default=None)  # over the neuron kernels
    results["jsnn_1"] = fastest(1, fp)
    results["jsnn_S"] = {p: fastest(args.seeds, p) for p in args.precisions}
    for name in ("eager", "compiled"):
        peer_ms, ours = results[f"norse_{name}_ms"], results["jsnn_S"].get(fp)
        if peer_ms and ours:
            rep(f"Norse {name} (1 seed, fastest variant) / jsnn ({args.seeds} seeds, {fp}): {peer_ms / ours:,.1f}x; "
                f"per seed: {args.seeds * peer_ms / ours:,.1f}x.")
            rep()

    # ---- 2. training
    rows = []
    train_heading = [f"## 2. Training env-steps/s (jsnn: {args.seeds} seeds vmapped, one update per env step after "
                     f"learning starts; protocol = {PROTOCOL_SEEDS} seeds x {PROTOCOL_STEPS:,} steps x "
                     f"{PROTOCOL_ROBOTS} robots, per agent)", ""]
    train_header = ["system", "seeds", "env-steps/s (all seeds)", "env-steps/s per seed", "ms per update (all seeds)",
                    "projected protocol, this agent (h)"]
    train = {}
    sb3 = None
    protocol_steps = PROTOCOL_SEEDS * PROTOCOL_STEPS * PROTOCOL_ROBOTS  # env steps of one agent
    if sb3_mod is None:
        rows.append(["SB3 DDPG (Gymnasium Hopper-v4, CPU MuJoCo)", "1", sb3_skip, "-", "-", "-"])
    else:
        sb3, err = _try(sb3_mod.measure, "Hopper-v4", args.sb3_steps, args.sb3_learning_starts, sb3_buffer)
        if sb3 is None:
            rows.append(["SB3 DDPG (Gymnasium Hopper-v4, CPU MuJoCo)", "1", err, "-", "-", "-"])
        else:
            rows.append([f"SB3 DDPG (Gymnasium Hopper-v4, CPU MuJoCo, updates on {sb3['device']})", "1",
                         _fmt(sb3["sps"], ",.0f"), _fmt(sb3["sps"], ",.0f"), "-",
                         _fmt(_hours(protocol_steps, sb3["sps"]), ",.1f")])
            rows.append(["SB3 collection only (before learning_starts; random actions, no updates)", "1",
                         _fmt(sb3["collect_sps"], ",.0f"), "-", "-", "-"])
            if results["norse_eager_ms"]:
                est = 1.0 / (1.0 / sb3["collect_sps"] + results["norse_eager_ms"] / 1e3)
                results["study_fsddpg_sps"] = est
                rows.append(["study FS-DDPG, estimate: SB3 collection + Norse eager update per step (lower bound "
                             "on time)", "1", _fmt(est, ",.0f"), _fmt(est, ",.0f"), "-",
                             _fmt(_hours(protocol_steps, est), ",.1f")])
    rep.draft(train_header, rows, train_heading)
    clock.lap("sb3")
    if "train" in skip:
        rows.append(["jsnn DDPG / FS-DDPG training", args.seeds, "skipped (--skip)", "-", "-", "-"])
    else:
        import bench_train

        for algo in args.train_algos:
            r, err = _try(bench_train.measure_training, algo, args.env, args.seeds, args.envs_per_seed,
                          args.train_chunk_steps, args.train_chunks, train_extra)
            train[algo] = r
            label = f"jsnn {algo.upper().replace('FSDDPG', 'FS-DDPG')} (MJX {args.env}, {args.envs_per_seed} envs/seed)"
            if r is None:
                rows.append([label, args.seeds, err, "-", "-", "-"])
            else:
                rows.append([label, args.seeds, _fmt(r["sps_all"], ",.0f"), _fmt(r["sps"], ",.0f"),
                             _fmt(r["ms_per_update"], ".3f"),
                             _fmt(_hours(protocol_steps, r["sps_all"]), ",.2f")])
            rep.draft(train_header, rows, train_heading)
    clock.lap("train")
    for line in train_heading:
        rep(line)
    rep.table(train_header, rows)
    study_h = [_hours(protocol_steps, sb3["sps"]) if sb3 else None, _hours(protocol_steps, results.get("study_fsddpg_sps"))]
    jsnn_h = [_hours(protocol_steps, (train.get(a) or {}).get("sps_all")) for a in ("ddpg", "fsddpg")]
    if all(h is not None for h in study_h + jsnn_h):
        rep(f"Whole protocol ({PROTOCOL_SEEDS} seeds x 1M steps x {PROTOCOL_ROBOTS} robots x 2 agents, HalfCheetah "
            f"assumed as fast as Hopper{'; ' + args.env if args.quick else ''}): study stack {sum(study_h):,.1f} h "
            f"(one run at a time), jsnn {sum(jsnn_h):,.2f} h ({sum(study_h) / sum(jsnn_h):,.0f}x).")
        rep()

    # ---- 3. ceilings
    rows = []
    rates = {}
    mjx, mjx_err = None, None
    flops = flops_of_config(ucfg)
    results["flops"] = flops
    if "matmul" not in skip:
        for prec in ("float32", "tensorfloat32", "bfloat16-inputs", "default"):
            rates[prec], err = _try(matmul_rate, args.matmul_n, prec, args.repeats)
    if "mjx" not in skip:
        import bench_envs
        import envs

        batch = args.seeds * args.envs_per_seed
        mjx, mjx_err = _try(lambda: bench_envs.bench_mjx(envs.make(args.env), batch, args.mjx_steps)[0])
    else:
        mjx_err = "skipped (--skip)"
    with _precision_ctx(fp):
        xla_cost, err = _try(xla_update_flops, ucfg)
    xla = (xla_cost or {}).get("xla")
    clock.lap("ceilings")
    rep(f"## 3. Ceilings (matmul: {args.matmul_n}^3)")
    rep()
    rep(f"FLOPs of one FS-DDPG update, one seed (`fsddpg_update_flops`): {flops['total'] / 1e9:.3f} GFLOP "
        f"(forward {flops['forward'] / 1e9:.3f}, critic backward {flops['critic_backward'] / 1e9:.3f}, actor "
        f"backward {flops['actor_backward'] / 1e9:.3f}; {flops['concatenated'] / 1e9:.3f} with a concatenated "
        f"join layer, whose input gradient includes the unneeded state-branch rows); XLA cost analysis of the update: "
        f"{_fmt(None if xla is None else xla / 1e9)} GFLOP (all ops, HLO before optimisation; ratio to the count "
        f"{_fmt(_ratio(xla, flops['total']), '.3f')}); matmuls of the lowered program "
        f"{_fmt(None if xla_cost is None else xla_cost['dots'] / 1e9)} GFLOP.")
    rep()
    for prec in PRECISIONS:
        ms = results["jsnn_S"].get(prec)
        rate = rates.get(prec)
        ceiling_ms = None if not rate else 1e3 * args.seeds * flops["total"] / rate
        rows.append([f"FS-DDPG update, {args.seeds} seeds", prec, _fmt(None if rate is None else rate / 1e12, ",.1f"),
                     _fmt(ceiling_ms, ".4f"), _fmt(ms), _fmt(_ratio(ms, ceiling_ms), ",.1f")])
        results.setdefault("ceiling_ms", {})[prec] = ceiling_ms
    if rates.get("bfloat16-inputs"):
        rows.append(["(matmul rate only)", "bfloat16 inputs", f"{rates['bfloat16-inputs'] / 1e12:,.1f}", "-", "-", "-"])
    for algo in ("ddpg", "fsddpg"):
        r = train.get(algo)
        rows.append([f"{algo} training env-steps/s (all seeds) vs raw MJX {args.env}, batch "
                     f"{args.seeds * args.envs_per_seed}", "-", "-",
                     _fmt(mjx, ",.0f") if mjx is not None else mjx_err,
                     _fmt(None if r is None else r["sps_all"], ",.0f"),
                     _fmt(_ratio(mjx, None if r is None else r["sps_all"]), ",.1f")])
    rep.table(["jsnn figure", "matmul precision", "matmul TFLOP/s", "ceiling (ms, or env-steps/s)", "measured",
               "x from ceiling"], rows)

    # ---- 4. goals
    def verdict(value, target, higher_is_better=True):
        if value is None:
            return "n/a"
        return "PASS" if (value >= target if higher_is_better else value <= target) else "FAIL"

    speedup = _ratio(results["norse_eager_ms"], results["jsnn_S"].get(fp))
    sb3x = _ratio((train.get("ddpg") or {}).get("sps_all"), sb3["sps"] if sb3 else None)
    off = {p: _ratio(results["jsnn_S"].get(p), results.get("ceiling_ms", {}).get(p)) for p in PRECISIONS}
    goal_rows = [
        [f"jsnn FS-DDPG update, {args.seeds} seeds vmapped ({fp}) vs Norse eager, 1 seed", f">= {GOAL_NORSE:.0f}x",
         _fmt(speedup, ",.1f") + ("x" if speedup else ""), verdict(speedup, GOAL_NORSE)],
        [f"jsnn DDPG training env-steps/s ({args.seeds} seeds) vs SB3 DDPG", f">= {GOAL_SB3:.0f}x",
         _fmt(sb3x, ",.1f") + ("x" if sb3x else ""), verdict(sb3x, GOAL_SB3)],
        [f"FS-DDPG update ({args.seeds} seeds) over its float32 FLOP ceiling", f"<= {GOAL_CEILING:.0f}x",
         _fmt(off.get("float32"), ",.1f") + ("x" if off.get("float32") else ""),
         verdict(off.get("float32"), GOAL_CEILING, False)],
        ["(same, tensorfloat32, which trains as well: RESULTS.md, session 46)", f"<= {GOAL_CEILING:.0f}x",
         _fmt(off.get("tensorfloat32"), ",.1f") + ("x" if off.get("tensorfloat32") else ""),
         verdict(off.get("tensorfloat32"), GOAL_CEILING, False)],
    ]
    rep("## 4. Goals (issue 7), this card, this run" + (" (--quick: tiny sizes, verdicts meaningless)" if args.quick else ""))
    rep()
    rep.table(["goal", "target", "measured", "result"], goal_rows)
    rep(clock.summary())
    rep.save()
    return results


if __name__ == "__main__":
    main()
