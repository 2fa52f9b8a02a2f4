#!/usr/bin/env bash
# One GPU command that answers where FS-DDPG's training time goes (BENCHMARKS.md, sessions 6-8), most important
# part first, each under its own time limit so one slow part cannot take the others down; everything is also
# written to $OUT/diagnosis.txt.
#
#   bash experiments/diagnose/gpu_diagnosis.sh          (after the device prefix that installs .whl/)
#   JSNN_DIAG_SHORT=1 bash experiments/diagnose/gpu_diagnosis.sh    parts 1-2 only (~3 min): bytes, update 5 vs 1 seed
set -uo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-/tmp/device-out}/diagnosis.txt
mkdir -p "$(dirname "$out")"
part() { local limit=$1; shift; echo "=== $* (limit ${limit}s)" | tee -a "$out"; timeout "$limit" "$@" 2>&1 \
  | grep -v "^WARNING\|Failed to import\|warn(" | tee -a "$out"; }
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader | tee -a "$out"
# 1. bytes an update moves (bandwidth floor), 1 and 5 seeds: compiled only
part 50 python3 experiments/diagnose/update_bytes.py --seeds 1 5
# 2. the update alone: 5 seeds (both schedules), then 1 seed (bandwidth-bound updates cost ~seeds x)
part 80 python3 experiments/diagnose/kernel_probe.py --kernels pallas --schedules sequential paired --repeats 2
part 50 python3 experiments/diagnose/kernel_probe.py --kernels pallas --seeds 1 --repeats 2
[[ -n ${JSNN_DIAG_SHORT:-} ]] && exit 0
# 3. the real chunk of 1 seed (does a one-seed run fit a lease?)
part 80 python3 experiments/diagnose/vector_step_probe.py --algos fsddpg --seeds 1 --chunk-buffers 0 \
  --chunk-steps 10 --chunks-only
# 4. the real 5-seed chunk under the profiler: per-stream and per-kernel sums
part 140 python3 experiments/diagnose/profile_chunk.py --chunk-steps 10 --top 25
# 5. bfloat16 matmuls; CUDA graphs for the loops
part 50 python3 experiments/diagnose/kernel_probe.py --kernels pallas --precisions bfloat16 --repeats 2
XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL \
--xla_gpu_graph_min_graph_size=1" part 70 python3 experiments/diagnose/vector_step_probe.py --algos fsddpg \
  --seeds 1 --chunk-buffers 0 --chunk-steps 10 --chunks-only
