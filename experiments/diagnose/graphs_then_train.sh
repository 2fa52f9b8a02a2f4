#!/usr/bin/env bash
# One lease's plan for an H100 or H200 (session 25): is FS-DDPG's training chunk launch-bound enough that CUDA
# graphs around XLA's while loops and conditionals help (and on an H200, is the autotuner why FS-DDPG is 13-28x
# slower there), then FS-DDPG on Hopper (the study's protocol) with the fastest flags in the layout that finishes
# seeds for good. Run it through the job wrapper, carrying .whl, again and again on the warm machine: the A/B runs
# once per machine (its choices are kept in runs/), later commands only resume the training.
#
#   JSNN_JOB_SECONDS=560 bash experiments/device_job.sh bash experiments/diagnose/graphs_then_train.sh [TRAIN ARGS]
#
# 1. A/B: `bench_train.py --algos fsddpg --envs-per-seed 8` (5 seeds, the GPU layout) with XLA's default command
#    buffers and with WHILE and CONDITIONAL added (whole scans and the warm-up cond become CUDA graphs); on an
#    H200 also without autotuning. Where even the fastest variant is too slow to train FS-DDPG (JSNN_AB_MAX_MS,
#    default 5 ms per 5-seed update), the command's time goes to DDPG's chunk and a profile of the FS-DDPG chunk.
# 2. The same bench for one seed with the chosen flags, and the layout (experiments/diagnose/ab_choice.py): all
#    5 seeds in one run if 1M steps fit JSNN_LEASE_MINUTES (default 20: what a lease has left after the A/B), else
#    one run per seed if one seed fits (JSNN_SEED_RUNS=5: each finished for good, since a replay cannot outlive
#    its machine), else the 5-seed run as far as it goes.
# 3. reproduce.sh for JSNN_ROBOT (default hopper), FS-DDPG only, with the choices.
# A later lease skips steps 1-2 given JSNN_XLA_FLAGS (may be empty) and JSNN_LAYOUT (5, 1 or partial) from an
# earlier one; finished one-seed runs carried back in runs/fsddpg-<robot>-seeds are skipped by reproduce.sh.
#
# TRAIN ARGS go to train.py (through reproduce.sh); JSNN_AB_ARGS to bench_train.py; JSNN_RUNS is the runs folder
# (default runs). A CPU check of the whole plan: JSNN_AB_ARGS=--quick, JSNN_AB_MAX_MS=1000 and tiny networks in
# TRAIN ARGS (BENCHMARKS.md, session 25).
set -uo pipefail
cd "$(dirname "$0")/../.."
start=$(date +%s)
job_s=${JSNN_JOB_SECONDS:-560}
robot=${JSNN_ROBOT:-hopper}
graphs="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
graphs+=" --xla_gpu_graph_min_graph_size=1"
runs=${JSNN_RUNS:-runs}
export JSNN_MODELS=${JSNN_MODELS:-$runs/models}  # reproduce.sh's exports: never over the shipped models/
ab=$runs/ab.jsonl
mkdir -p "$runs"
bench() {  # bench XLA_FLAGS [bench_train args]: one row, appended to $ab
  local flags=$1; shift
  echo "=== bench_train.py fsddpg 8 envs/seed $*, XLA_FLAGS='$flags'"
  XLA_FLAGS=$flags timeout -k 5 "$limit" python3 experiments/bench_train.py --env "$robot" --algos fsddpg \
    --envs-per-seed 8 --chunk-steps "$steps" --chunks 1 --json "$ab" ${JSNN_AB_ARGS:-} "$@"
}
[[ -n ${JSNN_XLA_FLAGS+set} ]] && echo -n "$JSNN_XLA_FLAGS" > "$runs/xla-flags-choice"
[[ -n ${JSNN_LAYOUT:-} ]] && echo -n "$JSNN_LAYOUT" > "$runs/layout-choice"
if [[ ! -f $runs/xla-flags-choice ]]; then
  nvidia-smi -L 2>/dev/null
  rm -f "$ab"
  variants=("" "$graphs") steps=400 limit=200
  # H200s: FS-DDPG 13-28x slower per update than on an H100 (session 22); the autotuner lead, openxla/xla#26466
  if nvidia-smi -L 2>/dev/null | grep -q H200; then
    variants=("" "--xla_gpu_autotune_level=0" "$graphs" "$graphs --xla_gpu_autotune_level=0") steps=200 limit=130
  fi
  for flags in "${variants[@]}"; do bench "$flags"; done
  python3 experiments/diagnose/ab_choice.py flags "$ab" --max-ms "${JSNN_AB_MAX_MS:-5}" > "$runs/xla-flags-choice"
fi
flags=$(cat "$runs/xla-flags-choice")
echo "=== XLA_FLAGS for training: '$flags'"
if [[ $flags == unusable ]]; then
  echo "=== bench_train.py ddpg 8 envs/seed (the warm-up cond's check against session 21's 1.951 ms, H200)"
  timeout -k 5 150 python3 experiments/bench_train.py --algos ddpg --envs-per-seed 8 --chunk-steps 4000 --chunks 2
  echo "=== profile_chunk.py (default flags)"
  timeout -k 5 150 python3 experiments/diagnose/profile_chunk.py --chunk-steps 5 --top 30
  exit 0
fi
if [[ ! -f $runs/layout-choice ]]; then
  steps=400 limit=200
  # the A/B's 5-seed rows are not here when JSNN_XLA_FLAGS skipped it: time 5 seeds with those flags too
  [[ $(python3 experiments/diagnose/ab_choice.py seeds "$ab") -gt 1 ]] || bench "$flags"
  bench "$flags" --seeds 1
  python3 experiments/diagnose/ab_choice.py layout "$ab" --minutes "${JSNN_LEASE_MINUTES:-20}" > "$runs/layout-choice"
fi
layout=$(cat "$runs/layout-choice")
export XLA_FLAGS=$flags
seed_runs=0
[[ $layout == 1 ]] && seed_runs=5
# what is left of this command, less the pause (a chunk, the pending evaluations, the checkpoint) and packing
minutes=$(python3 -c "print(round(($job_s - ($(date +%s) - $start) - 100) / 60, 2))")
echo "=== reproduce.sh $robot $minutes, FS-DDPG, layout $layout (JSNN_SEED_RUNS=$seed_runs), XLA_FLAGS='$XLA_FLAGS'"
JSNN_RUNS=$runs JSNN_ALGOS=fsddpg JSNN_SEED_RUNS=$seed_runs JSNN_MIN_START_MINUTES=2 \
  bash experiments/reproduce.sh "$robot" "$minutes" -- "$@"
