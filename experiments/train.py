"""Train DDPG or FS-DDPG: `python experiments/train.py --env hopper [--algo fsddpg] [--seeds 5] [--steps 1000000]`.

The study's hyperparameters for (algo, env) come from experiments/configs/<algo>_<env>.yaml; `--config FILE`
(YAML or JSON) and `--set key=value` override any field. All seeds train in one program (vmapped); on a GPU
`envs_per_seed` defaults to 8 environments per seed with as many updates per vector step (the study's one update
per environment step, 8x fewer sequential environment steps; 40 learned markedly slower on HalfCheetah and pinned a
quarter of Hopper's actors, RESULTS.md), except where a GPU run measured a layout that meets issue 4's time bars
(GPU_LAYOUTS: Hopper DDPG 80 after 10k steps at 1, Hopper FS-DDPG 200 after 10k at 8), 25 snapshots are evaluated
per batched rollout (`eval_group`, 10 on a CPU), the spiking neurons run as fused Pallas kernels
(`neuron_kernel=pallas_prefetch`; "scan" on a CPU) and FS-DDPG's chunk compiles with `xla_options`
jsnn.train.GPU_FSDDPG_XLA_OPTIONS; on a CPU envs_per_seed defaults to 1.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pathlib
import signal
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

# environments per seed on a GPU: as fast to learn per environment step as the study's one on HalfCheetah DDPG
# (5 paired seeds to 200k, 4 ahead of 40), where 40 learned markedly slower (RESULTS.md, "How many environments
# per seed"); 40 from the first step also pinned a quarter of DDPG's actors on Hopper ("Seed collapse"). A larger
# layout is a `--set envs_per_seed=N` away (with `early_steps` / `early_envs_per_seed` for an early phase at 8)
GPU_ENVS_PER_SEED = 8
# the GPU layout per (algo, robot) where a whole 5 x 1M run measured one that fits issue 4's time bars on one card
# (RESULTS.md): Hopper DDPG 2601 +- 460 in 9.7 min (H100, sessions 54 and 57), Hopper FS-DDPG 1514 +- 534 in 23.6 min
# (H200, session 58). A layout field given by --set or --config replaces the whole of it; --quick keeps
# GPU_ENVS_PER_SEED; a run it does not fit (e.g. --steps 10000) falls back to GPU_ENVS_PER_SEED with a note
LAYOUT_FIELDS = ("envs_per_seed", "early_steps", "early_envs_per_seed", "updates_per_vector_step")
GPU_LAYOUTS = {
    ("ddpg", "hopper"): {"envs_per_seed": 80, "early_steps": 10000, "early_envs_per_seed": 1},
    ("fsddpg", "hopper"): {"envs_per_seed": 200, "early_steps": 10000, "early_envs_per_seed": 8},
}
# snapshots per batched evaluation on a GPU: a rollout costs ~the same at 250 or 625 episodes (latency-bound MJX
# steps, BENCHMARKS.md), so 25 instead of 10 cuts a 1M-step run's evaluation ~2.5x (metrics every 250k steps)
GPU_EVAL_GROUP = 25


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="hopper or halfcheetah (or any robot of envs.ROBOTS)")
    p.add_argument("--algo", default="fsddpg", choices=["fsddpg", "ddpg"])
    p.add_argument("--seeds", type=int, help="number of seeds (vmapped); default from the config (5)")
    p.add_argument("--steps", type=int, help="environment steps per seed; default from the config (1M)")
    p.add_argument("--out", help="run directory (default runs/<algo>-<env>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--force", action="store_true",
                   help="overwrite a different run in --out (its checkpoints, best models, metrics and evaluations "
                        "are removed first; with --resume: continue it under the changed config)")
    p.add_argument("--config", help="YAML or JSON file overriding config fields")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config field")
    p.add_argument("--bounds", help="FS-DDPG: a DDPG run directory or bounds.npz with the encoder bounds (E11)")
    p.add_argument("--quick", action="store_true",
                   help="laptop mode: 2 seeds, 20k steps, evaluation every 5k steps, 3 episodes")
    p.add_argument("--max-minutes", type=float,
                   help="stop cleanly after this long, or before a chunk that would end past it (judged by the "
                        "fastest chunk of its layout so far; resume with --resume)")
    p.add_argument("--checkpoint-minutes", type=float, default=5.0,
                   help="checkpoint the full training state (replay included) this often (between the chunks of"
                        " a longer evaluation group too), plus at a --max-minutes stop and at the end; 0 = after every"
                        " evaluation group (default 5)")
    p.add_argument("--layout", choices=("auto", "gpu", "cpu"), default="auto",
                   help="the defaults above: 'auto' those of this machine's backend; 'gpu' / 'cpu' the GPU's / CPU's"
                        " on any machine (a seed trained on a CPU in the GPU's layout joins GPU-trained seeds: python"
                        " -m jsnn.models merge); the neuron kernel stays this machine's in every layout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--finalize", action="store_true",
                   help="do not train: give the run in --out that stopped for good and lost its checkpoints (a"
                        " machine taken back) its final evaluation from best/ (final_eval.json, bounds.npz)")
    args = p.parse_args(argv)
    from jsnn.run import check_minutes

    for flag in ("max_minutes", "checkpoint_minutes"):
        try:
            check_minutes("--" + flag.replace("_", "-"), getattr(args, flag))
        except ValueError as e:
            p.error(str(e))
    return args


def build_config(args):
    import jax

    from jsnn import config as config_lib
    from jsnn.neurons import host_kernel

    overrides = []
    if args.quick:
        overrides += ["seeds=2", "total_steps=20000", "eval_every=5000", "eval_episodes=3", "final_eval_episodes=3",
                      "learning_starts=1000", "eval_group=2"]
    if args.seeds is not None:
        overrides.append(f"seeds={args.seeds}")
    if args.steps is not None:
        overrides.append(f"total_steps={args.steps}")
    explicit = {kv.split("=", 1)[0].strip() for kv in args.set}
    if args.config:
        explicit |= set(config_lib.read_file(args.config))
    gpu_defaults = args.layout == "gpu" or (args.layout == "auto" and jax.default_backend() == "gpu")
    if gpu_defaults and "envs_per_seed" not in explicit:
        overrides.append(f"envs_per_seed={GPU_ENVS_PER_SEED}")
    if gpu_defaults and "eval_group" not in explicit:
        overrides.append(f"eval_group={GPU_EVAL_GROUP}")
    if "neuron_kernel" not in explicit:  # fused Pallas kernels on a GPU: an FS-DDPG update of 5 seeds 2.34 -> 1.73
        overrides.append(f"neuron_kernel={host_kernel()}")  # ms on an H100 (BENCHMARKS.md); no effect on DDPG
    from jsnn.train import check_compiler_options, host_xla_options

    if "xla_options" not in explicit and host_xla_options(args.algo):  # FS-DDPG on a GPU: ~12 % less per update
        overrides.append(f"xla_options={host_xla_options(args.algo)}")
    import envs

    try:  # the robot's canonical name (Gymnasium ids and aliases too), so that its study preset is found
        env = envs.get_spec(args.env).name
    except ValueError as e:
        raise config_lib.ConfigError(f"--env: {e}") from None

    def load(layout_overrides):  # --set last: what the user gives wins
        return config_lib.load(args.algo, env, args.config, overrides + layout_overrides + args.set,
                               preset=config_lib.preset_path(args.algo, env).is_file())

    config = load([])
    layout = GPU_LAYOUTS.get((args.algo, env)) if gpu_defaults and not args.quick else None
    if layout and not explicit & set(LAYOUT_FIELDS):
        try:
            config = load([f"{k}={v}" for k, v in layout.items()])
        except config_lib.ConfigError as e:
            print(f"note: {env}'s GPU layout ({_describe(layout)}) does not fit this run ({e}): "
                  f"{config.envs_per_seed} envs/seed instead", file=sys.stderr)
    check_compiler_options(config)  # xla_options this XLA refuses: a config error now, not a traceback later
    return config


def _describe(layout: dict) -> str:
    early = f" after {layout['early_steps']} steps at {layout['early_envs_per_seed']}" if layout["early_steps"] else ""
    return f"{layout['envs_per_seed']} envs/seed{early}"


@contextlib.contextmanager
def _pause_on_signals():
    """The first SIGINT (Ctrl-C) or SIGTERM (`timeout`, a job scheduler) asks train_run to pause after its current
    chunk, checkpointed with nothing lost (resume with --resume); a second SIGINT interrupts at once."""
    requested = []

    def handler(signum, frame):
        if requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        requested.append(signum)
        print(f"\n{signal.Signals(signum).name}: pausing after the current chunk (again with Ctrl-C: stop now)",
              file=sys.stderr, flush=True)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: bool(requested)
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def main(argv=None) -> int:
    args = parse_args(argv)
    from jsnn.config import ConfigError

    try:
        config = build_config(args)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    from envs import CpuBatchLimitError
    from jsnn.models import BOUNDS_FILE, MODELS_DIR
    from jsnn.run import RunDirError, TrainingDiverged, finalize_run, load_bounds, train_run

    out = pathlib.Path(args.out or f"runs/{config.algo}-{config.env}")
    if args.finalize:
        try:
            final = finalize_run(out)
        except RunDirError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        if (final["env"], final["algo"]) != (config.env, config.algo):
            print(f"note: {out} holds {final['algo']} on {final['env']} (its config.json was used)", file=sys.stderr)
        return 0
    bounds = None
    if config.algo == "fsddpg":
        if args.bounds:
            try:
                bounds = load_bounds(args.bounds)
            except (FileNotFoundError, ValueError) as e:
                print(f"--bounds: {e}", file=sys.stderr)
                return 2
            import envs

            obs_size = envs.make(config.env).observation_size
            if bounds[0].shape != (obs_size,):
                print(f"--bounds: {args.bounds} holds bounds for {bounds[0].shape[0]} observations; {config.env} has"
                      f" {obs_size} (bounds from another robot's DDPG run?)", file=sys.stderr)
                return 2
        elif not (args.resume and (out / BOUNDS_FILE).is_file()):
            shipped = MODELS_DIR / f"{config.env}-ddpg"
            print("FS-DDPG needs the encoder's observation bounds (SPEC E11) from a trained DDPG run:\n"
                  f"  python experiments/train.py --env {config.env} --algo ddpg --out runs/ddpg-{config.env}\n"
                  f"  python experiments/train.py --env {config.env} --bounds runs/ddpg-{config.env}"
                  + (f"\nor from the shipped DDPG models (the study's protocol, 5 seeds x 1M steps):\n"
                     f"  python experiments/train.py --env {config.env} --bounds {os.path.relpath(shipped)}"
                     if (shipped / BOUNDS_FILE).is_file() else ""), file=sys.stderr)
            return 2
    print(f"training {config.algo} on {config.env}: {config.seeds} seeds x {config.total_steps} steps, "
          f"{config.envs_per_seed} envs/seed, {config.updates_per_step} updates per vector step"
          + (f" (the first {config.early_steps} steps: {config.early_envs_per_seed} envs/seed)"
             if config.early_steps else "")
          + (f", neuron kernel {config.neuron_kernel}" if config.algo == "fsddpg" else "") + f" -> {out}")
    try:
        with _pause_on_signals() as stop_requested:
            result = train_run(config, out, bounds=bounds, resume=args.resume, force=args.force,
                               max_minutes=args.max_minutes, checkpoint_minutes=args.checkpoint_minutes,
                               progress=not args.no_progress, stop_requested=stop_requested)
    except (RunDirError, TrainingDiverged, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except CpuBatchLimitError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0 if result.finished else 3


if __name__ == "__main__":
    sys.exit(main())
