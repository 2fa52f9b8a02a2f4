#!/usr/bin/env bash
# The study's protocol for one robot (SPEC section 5, issue 5): DDPG, then FS-DDPG with the encoder bounds of
# DDPG's best models (E11), 5 seeds x 1M steps each; the best models are exported to models/<robot>-<algo>/
# and evaluated in Gymnasium's CPU MuJoCo (experiments/evaluate.py --gymnasium).
#
#   bash experiments/reproduce.sh ROBOT [MINUTES] [-- extra train.py arguments]
#
# Resumable: it skips finished runs and resumes paused ones (checkpoints in runs/<algo>-<robot>/), so a GPU
# that allows 10-minute commands runs it again and again with MINUTES ~8 until it prints "protocol done"
# (exit 0); it exits 3 when MINUTES ran out first. A run is started only with at least 3 minutes left (resumed:
# 1.5; JSNN_MIN_START_MINUTES / JSNN_MIN_RESUME_MINUTES), since its first chunk, compilation included, cannot
# be cut short. Everything it runs is printed.
#
# JSNN_ALGOS (default "ddpg fsddpg") picks the agents, e.g. JSNN_ALGOS=fsddpg to train only the spiking agent,
# whose encoder bounds then come from runs/ddpg-<robot> if that run finished, else from the exported
# $JSNN_MODELS/<robot>-ddpg, else from the shipped models/<robot>-ddpg/bounds.npz (JSNN_SHIPPED_MODELS).
#
# JSNN_SEED_RUNS=N trains the seeds as N separate one-seed runs (seed 0 .. N-1, runs/<algo>-<robot>-seeds/
# seed_<k>/), one after another, then joins them into runs/<algo>-<robot> (python -m jsnn.models merge): for a
# run of all seeds that does not fit one machine lease, whose replay cannot outlive it (BENCHMARKS.md). Every
# command then finishes one seed (or more) for good. JSNN_PARALLEL=K (default 1) runs up to K of those one-seed
# runs at once, as K processes sharing the card (each given 0.85/K of its memory). Measured on an H200 (session 10,
# BENCHMARKS.md): 2 processes each ran 2.17x slower than one alone (time-sliced), so it gains nothing there.
set -euo pipefail
robot=${1:?usage: reproduce.sh ROBOT [MINUTES] [-- train.py args]}
shift
minutes=600
if [[ $# -gt 0 && $1 != "--" ]]; then minutes=$1; shift; fi
[[ $# -gt 0 && $1 == "--" ]] && shift
extra=("$@")
runs=${JSNN_RUNS:-runs}
models=${JSNN_MODELS:-models}
shipped=${JSNN_SHIPPED_MODELS:-models}  # the models checked in with the repository (bounds of last resort)
seed_runs=${JSNN_SEED_RUNS:-0}
parallel=${JSNN_PARALLEL:-1}
[[ $parallel =~ ^[1-9][0-9]*$ ]] || { echo "JSNN_PARALLEL must be a positive integer, not '$parallel'" >&2; exit 2; }
start=$(date +%s)
left() { python3 -c "print(max(0.0, $minutes - ($(date +%s) - $start) / 60))"; }
say() { echo "+ $*" >&2; "$@"; }

# train RUN_DIR ALGO [train.py args]: finish or continue one run; exits 3 (whole script) when time is up
train() {
  local run=$1 algo=$2; shift 2
  [[ -f $run/final_eval.json ]] && return 0
  local budget need
  budget=$(left)
  # a run's first chunk (compilation included) cannot be cut short: start a run only with time for it
  need=${JSNN_MIN_START_MINUTES:-3}
  [[ -f $run/checkpoints/LATEST ]] && need=${JSNN_MIN_RESUME_MINUTES:-1.5}
  if python3 -c "import sys; sys.exit(0 if $budget < $need else 1)"; then
    echo "time is up before $run ($budget min left, $need needed); run again to continue" >&2; exit 3
  fi
  local args=(--env "$robot" --algo "$algo" --out "$run" --no-progress --max-minutes "$budget" "${extra[@]}" "$@")
  if [[ -f $run/checkpoints/LATEST ]]; then
    args+=(--resume)
  elif [[ $algo == fsddpg ]]; then
    local bounds=$runs/ddpg-$robot
    [[ -f $bounds/bounds.npz && -f $bounds/final_eval.json ]] || bounds=$models/$robot-ddpg
    [[ -f $bounds/bounds.npz ]] || bounds=$shipped/$robot-ddpg
    [[ -f $bounds/bounds.npz ]] || { echo "FS-DDPG needs DDPG's bounds: no $runs/ddpg-$robot nor shipped" \
      "$shipped/$robot-ddpg (run with JSNN_ALGOS=ddpg first)" >&2; exit 2; }
    args+=(--bounds "$bounds")
  fi
  local rc=0
  say python3 experiments/train.py "${args[@]}" || rc=$?
  [[ $rc == 3 ]] && { echo "paused: run again to continue" >&2; exit 3; }
  [[ $rc != 0 ]] && exit "$rc"
  return 0
}

for algo in ${JSNN_ALGOS:-ddpg fsddpg}; do
  [[ $algo == ddpg || $algo == fsddpg ]] || { echo "JSNN_ALGOS: unknown agent '$algo' (ddpg, fsddpg)" >&2; exit 2; }
  run=$runs/$algo-$robot
  if [[ $seed_runs -gt 0 && ! -f $run/final_eval.json ]]; then
    parts=()
    for ((k = 0; k < seed_runs; k++)); do parts+=("$runs/$algo-$robot-seeds/seed_$k"); done
    if [[ $parallel -le 1 ]]; then
      for ((k = 0; k < seed_runs; k++)); do train "${parts[k]}" "$algo" --seeds 1 --set "seed=$k"; done
    else
      # waves of up to $parallel unfinished seeds, each a background process whose output is prefixed with its seed
      todo=()
      for ((k = 0; k < seed_runs; k++)); do [[ -f ${parts[k]}/final_eval.json ]] || todo+=("$k"); done
      share=$(python3 -c "print(round(0.85 / $parallel, 3))")
      export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$share}
      for ((i = 0; i < ${#todo[@]}; i += parallel)); do
        pids=()
        for k in "${todo[@]:i:parallel}"; do
          ( train "${parts[k]}" "$algo" --seeds 1 --set "seed=$k" ) > >(sed -u "s/^/[seed $k] /") 2>&1 &
          pids+=("$!")
        done
        worst=0
        for pid in "${pids[@]}"; do
          rc=0; wait "$pid" || rc=$?
          # 3 (time is up / paused) wins over success; any other failure wins over both
          if [[ $rc != 0 && $rc != 3 ]]; then worst=$rc; elif [[ $rc == 3 && $worst == 0 ]]; then worst=3; fi
        done
        [[ $worst == 3 ]] && { echo "paused: run again to continue" >&2; exit 3; }
        [[ $worst != 0 ]] && exit "$worst"
      done
    fi
    say python3 -m jsnn.models merge "${parts[@]}" --out "$run" --force
  fi
  train "$run" "$algo"
  if [[ ! -f $models/$robot-$algo/config.json || $run/final_eval.json -nt $models/$robot-$algo/config.json ]]; then
    say python3 -m jsnn.models export "$run" "$models/$robot-$algo" --overwrite
    say python3 experiments/evaluate.py "$run" --gymnasium
  fi
done
echo "protocol done for $robot"
