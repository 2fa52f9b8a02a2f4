"""Time of one orbax checkpoint (jsnn.checkpoint.CheckpointDir.save) of a DDPG-sized replay buffer of random rows.

    python experiments/diagnose/checkpoint_cost.py [--seeds 5] [--rows 1000000] [--action-size 3] [--saves 2]

Rows hold obs and next_obs (Hopper: 11 each), the action representation (DDPG: 3; FS-DDPG Hopper: T x n_act =
90) and the reward. Random values, since zeros compress to nothing on disk. Prints the seconds of each save
(the first includes orbax's start-up) and the size on disk.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--obs-size", type=int, default=11)
    p.add_argument("--action-size", type=int, default=3)
    p.add_argument("--saves", type=int, default=2)
    args = p.parse_args(argv)
    import jax

    from jsnn.checkpoint import CheckpointDir

    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    shape = (args.seeds, args.rows)
    tree = {"obs": jax.random.normal(keys[0], (*shape, args.obs_size)),
            "next_obs": jax.random.normal(keys[1], (*shape, args.obs_size)),
            "action": jax.random.normal(keys[2], (*shape, args.action_size)),
            "reward": jax.random.normal(keys[3], shape)}
    root = pathlib.Path(tempfile.mkdtemp(prefix="jsnn-ckpt-cost-"))
    try:
        ckpt = CheckpointDir(root)
        for i in range(args.saves):
            t0 = time.time()
            path = ckpt.save(i, {"train": tree}, {"steps": i})
            print(f"save {i}: {time.time() - t0:.1f} s")
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        print(f"{args.seeds} x {args.rows} rows, {size / 2**20:.0f} MiB on disk ({jax.default_backend()})")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
