"""Where the test suite's time goes: the tiny run of tests/test_training_runs.py's smoke test (its TINY config,
placeholder bounds [-1.5, 1.5]) with JAX's compile log, as a table of seconds tracing, lowering and compiling
each jitted program, then the whole run's wall time. Compare XLA flags by running it twice, e.g.

    python experiments/diagnose/compile_times.py [--algo fsddpg] [--env hopper]
    XLA_FLAGS=--xla_backend_optimization_level=1 python experiments/diagnose/compile_times.py

(BENCHMARKS.md "Session 30": -O1 compiled 2-27% faster in three paired runs, but is not what users run). No
compilation cache is used, so every program is compiled here.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import logging
import os
import pathlib
import re
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
PHASES = {"tracing": r"Finished tracing (?:\+ transforming )?(\S+) for", "lowering": r"Finished jaxpr to MLIR module "
          r"conversion jit\((\S+)\)", "compiling": r"Finished XLA compilation of jit\((\S+)\)"}
SECONDS = re.compile(r" in ([0-9.eE+-]+) sec")


class _CompileLog(logging.Handler):
    """Sums JAX's `jax_log_compiles` records: seconds[(program, phase)]."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.seconds: dict[tuple[str, str], float] = collections.defaultdict(float)

    def emit(self, record):
        msg = record.getMessage()
        sec = SECONDS.search(msg)
        for phase, pattern in PHASES.items():
            if sec and (m := re.search(pattern, msg)):
                self.seconds[(m.group(1), phase)] += float(sec.group(1))


@contextlib.contextmanager
def compile_log():
    """`jax_log_compiles` on inside the block, its records summed into the yielded `_CompileLog` (not printed)."""
    import jax

    log, logger = _CompileLog(), logging.getLogger("jax")
    was = (jax.config.jax_log_compiles, logger.propagate)
    logger.addHandler(log)
    logger.propagate = False
    jax.config.update("jax_log_compiles", True)
    try:
        yield log
    finally:
        jax.config.update("jax_log_compiles", was[0])
        logger.propagate = was[1]
        logger.removeHandler(log)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="fsddpg", choices=["ddpg", "fsddpg"])
    p.add_argument("--env", default="hopper", choices=["hopper", "halfcheetah"])
    p.add_argument("--min-seconds", type=float, default=0.5, help="list programs with at least this much time")
    args = p.parse_args(argv)
    from jsnn import config as config_lib
    from jsnn.run import train_run

    sys.path.insert(0, str(ROOT / "tests"))
    from test_training_runs import TINY, _bounds

    cfg = config_lib.load(args.algo, args.env, overrides=[f"{k}={v}" for k, v in TINY.items()])
    bounds = _bounds(args.env) if args.algo == "fsddpg" else None
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, compile_log() as log:
        train_run(cfg, pathlib.Path(tmp) / "run", bounds=bounds, progress=False, tensorboard=False)
    wall = time.perf_counter() - t0
    programs = sorted({name for name, _ in log.seconds})
    total = {ph: sum(log.seconds[(n, ph)] for n in programs) for ph in PHASES}
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; {args.algo} on {args.env}, TINY config")
    print(f"{'program':24s}" + "".join(f"{ph:>11s}" for ph in PHASES))
    for name in programs:
        row = [log.seconds[(name, ph)] for ph in PHASES]
        if sum(row) >= args.min_seconds:
            print(f"{name[:24]:24s}" + "".join(f"{s:11.1f}" for s in row))
    print(f"{'all programs':24s}" + "".join(f"{total[ph]:11.1f}" for ph in PHASES))
    print(f"train_run wall {wall:.1f} s (running: about {wall - sum(total.values()):.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
