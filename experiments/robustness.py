"""Robustness grids of SPEC section 6: `python experiments/robustness.py --experiment hc-impulse-back-angle`.

Evaluates every best model of both agents (default: the shipped models/<robot>-ddpg and models/<robot>-fsddpg;
`--models DIR ...` for others, run directories included) on every condition of an experiment's grid, in one
compiled program per experiment, and writes to --out (results/robustness/):

    <id>.csv            one row per (agent, seed, condition): grid coordinates c, p, the episode returns, their
                        mean and std, and the return relative to the same model's unperturbed return
    <id>_summary.csv    one row per (agent, condition): mean +- std over seeds (absolute and relative)
    <id>.png            return over c, absolute and relative, shaded std over seeds, one line per agent
    <id>_heatmap.png    impulse grids: p x c heatmaps, absolute and relative, both agents side by side
    magnitudes_<robot>.json   E19 magnitudes M from the DDPG models' unperturbed rollouts (cached)
    timing.json         seconds (the compiled run), compile_seconds, batch, env-steps/s and the device (`numerics`)
                        per experiment
    overview.png        every grid in --out at a glance: relative return over c, one panel each (`--overview`
                        redraws it alone)

Experiments: `--experiment all` (SPEC's table), `--list`, ids of the registry; add your own with
`--experiments-file FILE.yaml` (see experiments/configs/robustness_experiments.yaml) or
`--custom "robot=hopper kind=awgn indices=0,1 c=0.1,1 [p=..] [id=..] [physics=torso_mass:2]
[noise_kind=awgn noise_indices=7 noise_c=0.1] [torso_inertia=true]"` (repeatable). Kinds: awgn, impulse,
torso_mass, stiffness, friction, damping, gravity, actuator_gain. Torso mass is E22 as written (the mass alone;
torso_inertia=true also scales the torso's inertia). The grids step MuJoCo's solver up to 8 iterations
(`--solver-iterations`, `--ls-iterations`; 0: the model file's 100 / 50), not training's 4, which stops short
under perturbed physics (jsnn.robustness.EVAL_SOLVER_ITERATIONS).

Common random numbers: both agents (every seed) see the same initial states and the same noise draws for the
same (condition, episode); keys come from --seed and the episode index only. A grid repeats bit for bit from
--seed, on a GPU too: the script turns on XLA's deterministic GPU ops before JAX starts (`--no-deterministic`: off,
faster for branching robots, whose scatter-adds then make runs differ; RESULTS.md, session 45). `--gymnasium`
re-runs a few grid points in Gymnasium's CPU MuJoCo with the same noise model, draws and initial states.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
import warnings

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

REPO = pathlib.Path(__file__).resolve().parent.parent
_ENVS: dict = {}  # robot -> env, reused across calls so compiled programs are reused too
DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_xla_flags(flags: str, on: bool = True) -> str:
    """XLA_FLAGS with XLA's deterministic GPU ops added (`--deterministic`, the default: scatters without atomic
    additions, no autotuning; XLA's notes on determinism name scatter among the GPU's nondeterministic ops), or,
    `on=False` (`--no-deterministic`), removed where the environment had them."""
    kept = [f for f in flags.split() if f != DETERMINISTIC_FLAG]
    return " ".join(kept + [DETERMINISTIC_FLAG] if on else kept)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", nargs="+", default=None, metavar="ID",
                   help="experiment ids, or 'all' for every experiment of SPEC section 6's table")
    p.add_argument("--list", action="store_true", help="list the registry and exit")
    p.add_argument("--experiments-file", action="append", default=[], metavar="YAML",
                   help="add experiments from a YAML list (run them by id, or all of them without --experiment)")
    p.add_argument("--custom", action="append", default=[], metavar="'key=value ...'",
                   help="add (and run) an experiment given as key=value tokens")
    p.add_argument("--models", nargs="+", default=None, metavar="DIR",
                   help="model directories (run dirs or models/<robot>-<agent>); default the shipped models")
    p.add_argument("--out", default=str(REPO / "results" / "robustness"), help="output directory")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode keys (initial states, noise draws)")
    p.add_argument("--episodes", type=int, help="override every selected experiment's episodes per condition")
    p.add_argument("--episode-length", type=int, help="override the episode length (default 1000)")
    p.add_argument("--max-batch", type=int, default=16384,
                   help="most environments stepping at once; larger grids are chunked inside the program")
    p.add_argument("--independent-conditions", action="store_true",
                   help="draw fresh initial states and noise per condition (default: shared across conditions)")
    p.add_argument("--magnitudes", metavar="JSON",
                   help="E19 magnitudes file (magnitudes_<robot>.json) instead of computing them")
    p.add_argument("--recompute-magnitudes", action="store_true", help="ignore a cached magnitudes file")
    p.add_argument("--magnitude-episodes", type=int, default=15,
                   help="unperturbed episodes per DDPG model for the E19 magnitudes (default 15)")
    p.add_argument("--solver-iterations", type=int, default=None, metavar="N",
                   help="MuJoCo solver iterations of the grids' environments (default jsnn.robustness."
                        "EVAL_SOLVER_ITERATIONS, 8; training's 4 did not converge under perturbed physics; 0: the"
                        " model file's 100)")
    p.add_argument("--ls-iterations", type=int, default=None, metavar="N",
                   help="line-search iterations (default jsnn.robustness.EVAL_LS_ITERATIONS, 8; 0: the file's 50)")
    p.add_argument("--neuron-kernel", default=None, metavar="KERNEL",
                   help="how the loaded FS-DDPG models' spiking layers run (jsnn.neurons.KERNELS; default: the "
                        "fast one on this machine, jsnn.neurons.host_kernel)")
    p.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None,
                   help="XLA's deterministic GPU ops (%s; on by default): grids that repeat bit for bit on a GPU, "
                        "where HalfCheetah's did not without them (two runs differed by up to 0.36 in relative "
                        "return; with them identical, at 1.9x its running time: RESULTS.md, sessions 44-45). "
                        "--no-deterministic: faster, not repeatable on a GPU. XLA reads its flags when JAX starts: "
                        "the script sets them before; in a process whose JAX has started, set XLA_FLAGS first"
                   % DETERMINISTIC_FLAG)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--overview", action="store_true",
                   help="only redraw overview.png (every grid's relative-return curves, one panel each) from the "
                        "summaries already in --out, and exit (custom grids: give their --custom or "
                        "--experiments-file again)")
    p.add_argument("--time-twice", action="store_true",
                   help="run each compiled grid twice and report the second run's time (a warm one), for benchmarks; "
                        "compilation is timed apart either way (compile_seconds)")
    p.add_argument("--gymnasium", action="store_true",
                   help="spot check: re-run a few grid points in Gymnasium CPU MuJoCo (writes <id>_gymnasium.csv)")
    p.add_argument("--gymnasium-episodes", type=int, default=2)
    p.add_argument("--gymnasium-points", type=int, nargs="*", default=[],
                   help="condition indices to re-run (default: reference, middle, strongest)")
    return p.parse_args(argv)


def build_registry(args):
    from jsnn import robustness as rb

    registry = dict(rb.EXPERIMENTS)
    added = []
    for f in args.experiments_file:
        for e in rb.load_experiments_file(f):
            registry[e.id] = e
            added.append(e.id)
    for i, text in enumerate(args.custom):
        e = rb.parse_custom(text, number=i if len(args.custom) > 1 else 0)
        registry[e.id] = e
        added.append(e.id)
    if args.experiment is None:
        selected = added
    elif args.experiment == ["all"]:
        selected = list(rb.EXPERIMENTS) + [a for a in added if a not in rb.EXPERIMENTS]
    else:
        unknown = [x for x in args.experiment if x not in registry]
        if unknown:
            raise SystemExit(f"unknown experiment(s) {unknown}; known: {sorted(registry)} (or 'all')")
        selected = list(args.experiment) + [a for a in added if a not in args.experiment]
    overrides = {"episodes": args.episodes, "episode_length": args.episode_length}
    return registry, [registry[x].with_overrides(**overrides) for x in dict.fromkeys(selected)]


def get_env(robot, solver_iterations: int, ls_iterations: int):
    """The grids' environment: the solver caps of the evaluation (--solver-iterations, --ls-iterations; 0 = the
    model file's), not the training's: perturbed physics needs more solver iterations (jsnn.robustness)."""
    import envs

    key = (robot, solver_iterations, ls_iterations)
    if key not in _ENVS:
        _ENVS[key] = envs.make(robot, solver_iterations=solver_iterations or None, ls_iterations=ls_iterations or None)
    return _ENVS[key]


def load_agents(robot, model_dirs, neuron_kernel=None):
    """[EvalAgent] for `robot` from model directories (default the shipped DDPG and FS-DDPG), and the config."""
    from jsnn import robustness as rb
    from jsnn.models import load_models  # lazy: heavy, and only the CLI needs it

    dirs = model_dirs or [f"{robot}-ddpg", f"{robot}-fsddpg"]
    loaded = []
    for d in dirs:
        try:
            m = load_models(d, neuron_kernel)
        except Exception as err:  # noqa: BLE001 (report which directory failed)
            if model_dirs is None:
                raise SystemExit(f"{robot}: cannot load the shipped model {d!r} ({err}); train and export models "
                                 f"(python -m jsnn.models export RUN_DIR) or pass --models DIR ...") from None
            raise
        if m.env_name == robot:
            loaded.append(m)
    if not loaded:
        raise SystemExit(f"no models for {robot} among --models {model_dirs}")
    names = [m.algo for m in loaded]
    agents = [rb.EvalAgent.from_models(m, m.algo if names.count(m.algo) == 1 else f"{m.algo}:{m.path.name}")
              for m in loaded]
    return agents, loaded[0].config, ";".join(str(m.path) for m in loaded if m.algo == "ddpg")


def main(argv=None, agents=None):
    """CLI entry. `agents` ({robot: [EvalAgent]}) replaces loading models from disk (tests, notebooks)."""
    import numpy as np

    from jsnn import provenance
    from jsnn import robustness as rb
    from jsnn.checkpoint import atomic_write_text
    from jsnn.neurons import KERNELS

    args = parse_args(argv)
    if args.neuron_kernel is not None and args.neuron_kernel not in KERNELS:
        raise SystemExit(f"--neuron-kernel {args.neuron_kernel!r} is unknown; known: {list(KERNELS)}")
    for name, default in (("solver_iterations", rb.EVAL_SOLVER_ITERATIONS), ("ls_iterations", rb.EVAL_LS_ITERATIONS)):
        if getattr(args, name) is None:
            setattr(args, name, default)
        elif getattr(args, name) < 0:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 0 (0: the model file's), "
                             f"got {getattr(args, name)}")
    registry, selected = build_registry(args)
    if args.list:
        for e in registry.values():
            grid = f"c={list(e.c)}" + (f" x p={list(e.p)}" if e.p else "")
            print(f"{e.id:28s} {e.robot:12s} {e.kind:13s} indices={list(e.indices)} {grid} "
                  f"({e.num_conditions()} conditions) {e.fixed_description()}")
        return 0
    out = pathlib.Path(args.out)
    if args.overview:
        path = rb.overview_figure(list(registry.values()), out)
        if path is None:
            raise SystemExit(f"--overview: fewer than two experiments' summaries (<id>_summary.csv) in {out}")
        print(f"-> {path}")
        return 0
    if not selected:
        raise SystemExit("nothing to run: pass --experiment ID [ID ...] | all, --custom or --experiments-file "
                         "(--list shows the registry)")
    _check_determinism(args.deterministic)  # where grids will run
    out.mkdir(parents=True, exist_ok=True)
    timing_file = out / "timing.json"
    timing = json.loads(timing_file.read_text()) if timing_file.is_file() else {}
    t_all = time.perf_counter()
    by_robot: dict[str, list] = {}
    for e in selected:
        by_robot.setdefault(e.robot, []).append(e)
    results = []
    for robot, exps in by_robot.items():
        if agents is not None:
            if robot not in agents:
                raise SystemExit(f"no agents given for {robot}")
            robot_agents, source = list(agents[robot]), "in-process"
        else:
            robot_agents, _, source = load_agents(robot, args.models, args.neuron_kernel)
        env = get_env(robot, args.solver_iterations, args.ls_iterations)
        if args.magnitudes:
            try:
                doc = json.loads(pathlib.Path(args.magnitudes).read_text())
                mags = np.asarray(doc["magnitudes"] if isinstance(doc, dict) else doc, np.float64)
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise SystemExit(f"--magnitudes {args.magnitudes}: not a magnitudes file (a JSON list of M_i, or "
                                 f"{{\"magnitudes\": [...]}}): {e!r}") from None
            if mags.shape != (env.observation_size,):
                raise SystemExit(f"--magnitudes {args.magnitudes}: {mags.shape} values; {robot} has "
                                 f"{env.observation_size} observations")
            print(f"magnitudes M for {robot} from {args.magnitudes}")
        else:
            ddpg = next((a for a in robot_agents if not a.agent.spiking), None)
            mags = rb.load_or_compute_magnitudes(out, robot, env, ddpg, episodes=args.magnitude_episodes,
                                                 episode_length=args.episode_length
                                                 or max(x.episode_length for x in exps), seed=args.seed,
                                                 source=source, recompute=args.recompute_magnitudes)
        print(f"{robot}: M = {np.asarray(mags).tolist()}; solver caps {env.solver_iterations} / {env.ls_iterations}")
        for e in exps:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                res = rb.run_experiment(e, env, robot_agents, mags, out, seed=args.seed, max_batch=args.max_batch,
                                        independent_conditions=args.independent_conditions,
                                        make_figures=not args.no_figures, timing_repeat=2 if args.time_twice else 1)
            g = res.grid
            timing[e.id] = {"seconds": g.seconds, "timed_after_compile": True, "compile_seconds": g.compile_seconds,
                            "runs": 2 if args.time_twice else 1,
                            "neuron_kernels": {a.name: a.agent.kernel for a in robot_agents if a.agent.spiking},
                            "solver_iterations": env.solver_iterations, "ls_iterations": env.ls_iterations,
                            "conditions": len(res.conditions), "models": sum(a.num_seeds for a in robot_agents),
                            "episodes": e.episodes, "episode_length": e.episode_length, "batch": g.batch,
                            "chunks": g.num_chunks, "live_env_steps": res.env_steps,
                            "batched_env_steps": g.batched_env_steps,
                            "live_env_steps_per_s": g.steps_per_s(res.env_steps),
                            "batched_env_steps_per_s": g.steps_per_s(g.batched_env_steps),
                            "numerics": provenance.numerics(g.devices)}  # the device (the card) and versions
            # written after every experiment, so that a run stopped part way keeps the timings it has
            atomic_write_text(timing_file, json.dumps(timing, indent=2) + "\n")
            if args.gymnasium:
                rows = rb.gymnasium_spot_check(e, env, robot_agents, res.conditions, g, mags, seed=args.seed,
                                               points=args.gymnasium_points, episodes=args.gymnasium_episodes,
                                               independent_conditions=args.independent_conditions)
                path = rb.write_csv(out / f"{e.id}_gymnasium.csv", rows, rb.GYM_COLUMNS)
                for r in rows:
                    print(f"  gymnasium {r['agent']} cond {r['condition']} (c={r['c']:g}) ep {r['episode']}: "
                          f"mjx {r['mjx_return']:.1f} ({r['mjx_length']} steps) vs gymnasium "
                          f"{r['gymnasium_return']:.1f} ({r['gymnasium_length']} steps)")
                print(f"  -> {path}")
            results.append(res)
    timing["_last_run"] = {"experiments": [e.id for e in selected], "seconds": time.perf_counter() - t_all}
    atomic_write_text(timing_file, json.dumps(timing, indent=2) + "\n")
    overview = None if args.no_figures else rb.overview_figure(list(registry.values()), out)
    if overview is not None:
        print(f"overview of the grids in {out}: {overview}")
    print(f"done: {len(results)} experiment(s) in {time.perf_counter() - t_all:.1f} s -> {out}")
    return results


def _wants_determinism(argv) -> bool:
    """Whether the command line leaves XLA's deterministic ops on (the default; --no-deterministic turns them
    off): parse_args itself, which imports no JAX (a bad command line stops here, with its usual message)."""
    return parse_args(argv).deterministic is not False


def _check_determinism(asked: bool | None) -> None:
    """Where XLA_FLAGS lacks the deterministic ops and JAX has started (main() called in a process, a notebook),
    they cannot take effect: an error if --deterministic was given; by default a warning on a GPU, where
    HalfCheetah's grids then do not repeat bit for bit (a CPU's ops repeat either way)."""
    if asked is False or DETERMINISTIC_FLAG in os.environ.get("XLA_FLAGS", "").split():
        return
    if asked:
        raise SystemExit(f"--deterministic: XLA_FLAGS lacks {DETERMINISTIC_FLAG}, and JAX has started: give "
                         "--deterministic on the command line, or set XLA_FLAGS before JAX starts")
    import jax

    if jax.default_backend() == "gpu":
        warnings.warn(f"XLA_FLAGS lacks {DETERMINISTIC_FLAG} and JAX has started: HalfCheetah's grids will not "
                      "repeat bit for bit on this GPU (set XLA_FLAGS before importing JAX, or run the script; "
                      "--no-deterministic silences this)", stacklevel=3)


if __name__ == "__main__":
    # before anything imports JAX: on by default, off (even where XLA_FLAGS had them) with --no-deterministic
    os.environ["XLA_FLAGS"] = deterministic_xla_flags(os.environ.get("XLA_FLAGS", ""), _wants_determinism(sys.argv[1:]))
    from envs import CpuBatchLimitError
    from jsnn.models import ModelLoadError
    from jsnn.robustness import ExperimentError

    try:
        r = main()
    # a grid condition larger than the CPU can step at once (envs/cpu_batch.py), a bad experiment entry or --models
    except (CpuBatchLimitError, ExperimentError, ModelLoadError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    sys.exit(r if isinstance(r, int) else 0)
