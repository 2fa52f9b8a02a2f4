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
# command then finishes one seed (or more) for good. JSNN_SEED_GROUPS="3 2" trains runs of several seeds each
# instead (here seeds 0-2 vmapped in one run, runs/<algo>-<robot>-seeds/seeds_0-2/, then seeds 3-4), joined the
# same way: for seeds that fit a lease in groups but not all together (HalfCheetah FS-DDPG, BENCHMARKS.md, session
# 59); JSNN_SEED_RUNS=N is JSNN_SEED_GROUPS of N ones. JSNN_PARALLEL=K (default 1) runs up to K of those runs at
# once, as K processes sharing the card (each given 0.85/K of its memory). Measured on an H200 (session 10,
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
seed_groups=${JSNN_SEED_GROUPS:-}
parallel=${JSNN_PARALLEL:-1}
[[ $parallel =~ ^[1-9][0-9]*$ ]] || { echo "JSNN_PARALLEL must be a positive integer, not '$parallel'" >&2; exit 2; }
[[ $seed_runs =~ ^[0-9]+$ ]] || {
  echo "JSNN_SEED_RUNS must be a number of one-seed runs, not '$seed_runs'" >&2; exit 2; }
if [[ -n $seed_groups ]]; then
  [[ $seed_runs == 0 ]] || { echo "JSNN_SEED_RUNS and JSNN_SEED_GROUPS both set: give one" >&2; exit 2; }
  [[ $seed_groups =~ ^[[:space:]]*[1-9][0-9]*([[:space:]]+[1-9][0-9]*)*[[:space:]]*$ ]] || {
    echo "JSNN_SEED_GROUPS must be positive seed counts separated by spaces, e.g. \"3 2\"; not '$seed_groups'" >&2
    exit 2; }
else
  for ((k = 0; k < seed_runs; k++)); do seed_groups+=" 1"; done
fi
read -r -a group_sizes <<<"$seed_groups"
[[ ${#group_sizes[@]} != 1 ]] || { echo "JSNN_SEED_GROUPS / JSNN_SEED_RUNS: one run has nothing to join (got" \
  "'${seed_groups# }'); give two or more, or neither for a plain run" >&2; exit 2; }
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
  if [[ ${#group_sizes[@]} -gt 0 && ! -f $run/final_eval.json ]]; then
    # part i: seeds first[i] .. first[i] + size[i] - 1 in one run (seed_<k>/ if one seed, seeds_<k>-<last>/)
    parts=() firsts=() labels=() k=0
    for g in "${group_sizes[@]}"; do
      if ((g > 1)); then label="seeds $k-$((k + g - 1))"; else label="seed $k"; fi
      name=${label/ /_}
      parts+=("$runs/$algo-$robot-seeds/$name") firsts+=("$k") labels+=("$label")
      k=$((k + g))
    done
    part() { train "${parts[$1]}" "$algo" --seeds "${group_sizes[$1]}" --set "seed=${firsts[$1]}"; }
    if [[ $parallel -le 1 ]]; then
      for i in "${!parts[@]}"; do part "$i"; done
    else
      # waves of up to $parallel unfinished parts, each a background process whose output is prefixed with its seeds
      todo=()
      for i in "${!parts[@]}"; do [[ -f ${parts[i]}/final_eval.json ]] || todo+=("$i"); done
      share=$(python3 -c "print(round(0.85 / $parallel, 3))")
      export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$share}
      for ((w = 0; w < ${#todo[@]}; w += parallel)); do
        pids=()
        for i in "${todo[@]:w:parallel}"; do
          ( part "$i" ) > >(sed -u "s/^/[${labels[i]}] /") 2>&1 &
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
