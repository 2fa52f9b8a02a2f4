#!/usr/bin/env bash
# The open FS-DDPG speed questions, for whichever card a lease brings (BENCHMARKS.md, sessions 22-24); run it
# through the job wrapper, carrying .whl:
#
#   JSNN_JOB_SECONDS=550 bash experiments/device_job.sh bash experiments/diagnose/card_probe.sh
#
# H200: is XLA's autotuner (misled by the machine's unreliable GPU timer) why FS-DDPG's update is 13-28x slower
#   there than on an H100? The 5-seed update with default flags, without autotuning, and without Triton GEMMs.
# H100 (or any other card): issue 4's FS-DDPG training row at 40 envs/seed, then where a training chunk's time
#   goes (profile_chunk.py: device time per kernel), then whether the autotuner explains the update without a seed
#   axis (794 ms per update on an H100, session 9).
set -uo pipefail
cd "$(dirname "$0")/../.."
nvidia-smi -L
nvidia-smi --query-gpu=clocks.sm,clocks.max.sm,mig.mode.current --format=csv
python3 -c "import jax; print('JAX', jax.__version__, jax.devices())"
if nvidia-smi -L | grep -q H200; then
  for flags in "" "--xla_gpu_autotune_level=0" "--xla_gpu_enable_triton_gemm=false"; do
    echo "=== kernel_probe.py, XLA_FLAGS='$flags'"
    XLA_FLAGS=$flags timeout 100 python3 experiments/diagnose/kernel_probe.py --kernels pallas --seeds 5 --repeats 2
  done
  echo "=== kernel_probe.py --kernels scan, XLA_FLAGS='--xla_gpu_autotune_level=0'"
  XLA_FLAGS=--xla_gpu_autotune_level=0 timeout 100 python3 experiments/diagnose/kernel_probe.py --kernels scan \
    --seeds 5 --repeats 2
  echo "=== profile_chunk.py (default flags)"
  timeout 150 python3 experiments/diagnose/profile_chunk.py --chunk-steps 5 --top 30
else
  timeout 200 python3 experiments/bench_train.py --algos fsddpg --envs-per-seed 40 --neuron-kernels pallas \
    --chunk-steps 2000 --chunks 1
  timeout 180 python3 experiments/diagnose/profile_chunk.py --chunk-steps 10 --top 30 --trace-out "${OUT:-/tmp}/trace"
  for flags in "" "--xla_gpu_autotune_level=0"; do  # the 794-ms update without a seed axis (session 9): autotuner?
    echo "=== kernel_probe.py --no-vmap, XLA_FLAGS='$flags'"
    XLA_FLAGS=$flags timeout 75 python3 experiments/diagnose/kernel_probe.py --kernels pallas --seeds 1 --no-vmap \
      --scan 5 --repeats 2
  done
fi
