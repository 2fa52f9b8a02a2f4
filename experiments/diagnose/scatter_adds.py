"""The scatter-adds in each robot's compiled, batched environment step: on a GPU, XLA lowers a scatter that adds
into possibly repeated indices to atomic additions, whose order (and so the float rounding) can change from run
to run and from one batch lane to another. Session 44 found HalfCheetah's robustness grids not bit-reproducible on
an H100 and Hopper's reproducible to the last digit (RESULTS.md, "all 14 grids with both agents in one run"); this
counts, per robot, the scatters in the optimised program, how many of them reduce with an addition, and in which
MJX stage those are. (On this CPU: none in Hopper's step, a chain of bodies; 18 in HalfCheetah's, Walker2d's and
Ant's, whose trees branch, all in the position / velocity / acceleration passes over the body tree, where two
children add into one parent; none in the contacts.)

    python experiments/diagnose/scatter_adds.py                 # this machine's backend (CPU here, GPU on a card)
    python experiments/diagnose/scatter_adds.py --batch 1260 --robots halfcheetah

The counts are of the program XLA optimised for the backend it runs on; on the CPU they say which robot's step
has scatter-adds left after optimisation, not how the GPU executes them.
"""

from __future__ import annotations

import argparse
import collections
import pathlib
import re
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))  # the repository: envs
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # hlo_traffic
import envs  # noqa: E402
from hlo_traffic import computations  # noqa: E402

_TO_APPLY = re.compile(r"to_apply=%?([\w.\-]+)")
_OP_NAME = re.compile(r'op_name="([^"]+)"')


def adding_scatters(hlo_text: str) -> tuple[int, list[str]]:
    """(scatters, the op_name of each scatter whose reduction computation adds) in an optimised HLO module's
    text ("?" where the instruction carries no metadata)."""
    comps = computations(hlo_text)
    scatters = [line for body in comps.values() for _, op, _, line in body if op == "scatter"]
    adds = []
    for line in scatters:
        m = _TO_APPLY.search(line)
        if m and any(op == "add" for _, op, _, _ in comps.get(m.group(1), [])):
            name = _OP_NAME.search(line)
            adds.append(name.group(1) if name else "?")
    return len(scatters), adds


def _stage(op_name: str) -> str:
    """The MJX stage an op_name comes from, e.g. ".../step/forward/fwd_position/vmap()/scatter-add" -> fwd_position."""
    parts = [x for x in op_name.split("/") if x.startswith(("fwd_", "euler", "implicit", "rungekutta"))]
    return parts[-1] if parts else "other"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", nargs="+", default=["hopper", "halfcheetah", "walker2d", "ant"])
    p.add_argument("--batch", type=int, default=4, help="environments in the batch (default 4)")
    p.add_argument("--solver-iterations", type=int, default=8, help="the grids' solver cap (default 8)")
    p.add_argument("--ls-iterations", type=int, default=8, help="the grids' line-search cap (default 8)")
    args = p.parse_args(argv)
    if args.batch < 1 or args.solver_iterations < 1 or args.ls_iterations < 1:
        p.error("--batch, --solver-iterations and --ls-iterations must be positive")
    device = jax.devices()[0]
    print(f"{device.device_kind} ({device.platform}), jax {jax.__version__}, batch {args.batch}, "
          f"solver caps {args.solver_iterations} / {args.ls_iterations}\n")
    print("| robot | scatters | of them adding | where the adding ones are (MJX stage: count) |\n|---|---:|---:|---|")
    for robot in args.robots:
        try:
            env = envs.make(robot, solver_iterations=args.solver_iterations, ls_iterations=args.ls_iterations)
        except ValueError as e:
            p.error(f"--robots: {e}")
        keys = jax.random.split(jax.random.PRNGKey(0), args.batch)
        states = jax.vmap(env.reset)(keys)
        actions = jnp.zeros((args.batch, env.action_size))
        text = jax.jit(jax.vmap(env.step)).lower(states, actions).compile().as_text()
        total, adds = adding_scatters(text)
        stages = collections.Counter(_stage(a) for a in adds)
        where = ", ".join(f"{k}: {v}" for k, v in stages.most_common()) or "-"
        print(f"| {robot} | {total} | {len(adds)} | {where} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
