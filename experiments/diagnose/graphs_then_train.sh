#!/usr/bin/env bash
# One lease's plan for an H100 or H200 (session 25): is FS-DDPG's training chunk launch-bound enough that CUDA
# graphs around XLA's while loops and conditionals help (and on an H200, is the autotuner why FS-DDPG is 13-28x
# slower there), then Hopper FS-DDPG (5 seeds, the study's protocol) with the fastest flags for the rest of the
# command. Run through the job wrapper, carrying .whl, again and again on the warm machine: the A/B runs once
# (its choice is kept in runs/xla-flags-choice), later commands only resume the training.
#
#   JSNN_JOB_SECONDS=560 bash experiments/device_job.sh bash experiments/diagnose/graphs_then_train.sh [TRAIN ARGS]
#
# TRAIN ARGS go to train.py (through reproduce.sh); JSNN_AB_ARGS to bench_train.py, JSNN_RUNS is the runs folder
# (default runs): e.g. a CPU check of this script with JSNN_AB_ARGS=--quick and tiny networks in TRAIN ARGS.
#
# The A/B: `bench_train.py --algos fsddpg --envs-per-seed 8` (5 seeds, the GPU layout) with XLA's default
# command buffers and with WHILE and CONDITIONAL added (whole scans and the warm-up cond become CUDA graphs).
# Where even the fastest variant is too slow to train FS-DDPG (>= 5 ms per 5-seed update), the command's time
# goes to DDPG's chunk and a profile of the FS-DDPG chunk instead (JSNN_AB_MAX_MS: that bound).
set -uo pipefail
cd "$(dirname "$0")/../.."
start=$(date +%s)
job_s=${JSNN_JOB_SECONDS:-560}
graphs="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
graphs+=" --xla_gpu_graph_min_graph_size=1"
runs=${JSNN_RUNS:-runs}
choice=$runs/xla-flags-choice ab=$runs/ab.jsonl
mkdir -p "$runs"
if [[ ! -f $choice ]]; then
  nvidia-smi -L
  rm -f "$ab"
  variants=("" "$graphs") steps=400 limit=200
  # H200s: FS-DDPG 13-28x slower per update than on an H100 (session 22); the autotuner lead, openxla/xla#26466
  if nvidia-smi -L | grep -q H200; then
    variants=("" "--xla_gpu_autotune_level=0" "$graphs" "$graphs --xla_gpu_autotune_level=0") steps=200 limit=130
  fi
  for flags in "${variants[@]}"; do
    echo "=== bench_train.py fsddpg 8 envs/seed, XLA_FLAGS='$flags'"
    XLA_FLAGS=$flags timeout -k 5 $limit python3 experiments/bench_train.py --algos fsddpg --envs-per-seed 8 \
      --chunk-steps $steps --chunks 1 --json "$ab" ${JSNN_AB_ARGS:-}
  done
  python3 - "$choice" "$ab" "${JSNN_AB_MAX_MS:-5}" <<'EOF'
import json, pathlib, sys
ab = pathlib.Path(sys.argv[2])
rows = [json.loads(line) for line in ab.read_text().splitlines()] if ab.is_file() else []
for r in rows:
    print(f"ab: {r['ms_per_update']:.3f} ms per update, {r['sps']:.0f} env-steps/s per seed, "
          f"compile {r['compile_s']:.0f} s, XLA_FLAGS='{r['xla_flags']}'")
best = min(rows, key=lambda r: r["ms_per_update"]) if rows else {"xla_flags": "", "ms_per_update": 0.0}
# 5 ms per 5-seed update is 1M steps in ~45 min of chunks; slower (the H200s' 48.9 ms) trains nothing worth it
usable = best["ms_per_update"] < float(sys.argv[3])
pathlib.Path(sys.argv[1]).write_text(best["xla_flags"] if usable else "unusable")
print(f"ab: best XLA_FLAGS='{best['xla_flags']}'" + ("" if usable else ": too slow to train FS-DDPG on this card"))
EOF
fi
if [[ $(cat "$choice") == unusable ]]; then
  echo "=== bench_train.py ddpg 8 envs/seed (the warm-up cond's check against session 21's 1.951 ms, H200)"
  timeout -k 5 150 python3 experiments/bench_train.py --algos ddpg --envs-per-seed 8 --chunk-steps 4000 --chunks 2
  echo "=== profile_chunk.py (default flags)"
  timeout -k 5 150 python3 experiments/diagnose/profile_chunk.py --chunk-steps 5 --top 30
  exit 0
fi
XLA_FLAGS=$(cat "$choice")
export XLA_FLAGS
# what is left of this command, less the pause (a chunk, the pending evaluations, the checkpoint) and packing
minutes=$(python3 -c "print(round(($job_s - ($(date +%s) - $start) - 100) / 60, 2))")
echo "=== reproduce.sh hopper $minutes (FS-DDPG, 5 seeds), XLA_FLAGS='$XLA_FLAGS'"
JSNN_RUNS=$runs JSNN_ALGOS=fsddpg JSNN_MIN_START_MINUTES=2 bash experiments/reproduce.sh hopper "$minutes" -- "$@"
