#!/usr/bin/env bash
# Links the wheels that training, evaluation and the jsnn benchmarks import from .whl/ (made by
# ../shared/device/wheels.sh; see BENCHMARKS.md) into .whl-core/ (git-ignored), leaving out the peers' stack (Norse,
# NIR, Stable-Baselines3, h5py) and MuJoCo's viewer (mujoco-studio, its wasm, PyOpenGL, websockets): ~21 MiB
# instead of ~43 (pytest stays: the kernel tests run compiled on the card), so that a device call can carry
# .xla-cache (the compilation cache, up to 16 MiB) beside the tracked files within the 64-MiB limit:
#
#   bash experiments/core_wheels.sh
#   JSNN_WHEELS=.whl-core bash experiments/device_job.sh ...      carry [".whl-core", ".xla-cache"]
#
# It also links the peers' wheels that .whl-core leaves out (Norse, NIR, NIRTorch, Stable-Baselines3, h5py) into
# .whl-peers/ (~7 MiB): carry [".whl-core", ".whl-peers"] (~51 MiB with the tracked files) for experiments/bench.py's
# whole run (experiments/peers/README.md), where .whl/ alone reached the 64-MiB limit.
#
# (`import mujoco` does not import mujoco-studio; its renderer's import of PyOpenGL is optional.)
set -euo pipefail
cd "$(dirname "$0")/.."
[[ -d .whl ]] || { echo "no .whl/: run bash ../shared/device/wheels.sh first" >&2; exit 1; }
peers='^(h5py|norse|nir|nirtorch|stable_baselines3)-'  # the peers' stack: .whl-peers
viewer='^(mujoco_studio|mujoco_studio_wasm|pyopengl|websockets)-'  # MuJoCo's viewer: neither folder
shopt -s nocasematch  # wheel names as saved: PyOpenGL-... in older pip downloads
rm -rf .whl-core .whl-peers && mkdir .whl-core .whl-peers
for f in .whl/*.whl; do
  name=$(basename "$f")
  if [[ $name =~ $viewer ]]; then continue; elif [[ $name =~ $peers ]]; then d=.whl-peers; else d=.whl-core; fi
  ln "$f" "$d/$name" 2>/dev/null || cp "$f" "$d/$name"
done
for d in .whl-core .whl-peers; do echo "$d: $(ls $d | wc -l) wheels, $(du -sh --apparent-size $d | cut -f1)"; done
