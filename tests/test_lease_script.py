"""experiments/lease_hopper_fsddpg.sh, the script a GPU lease runs (BENCHMARKS.md, "Still to measure on a GPU"),
with a stand-in device_job.sh: the choice it makes from the kernel gate and kernel_probe.py's tables (a one-seed
run for good with the faster kernel that passed the gate, or the measurements that need no run), and what it hands
to reproduce.sh.
No JAX: the stand-in answers pytest and kernel_probe.py with canned output and records the training call."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import pytest

from scripts import path_with_this_python

REPO = pathlib.Path(__file__).resolve().parent.parent

# answers the gate and the probes from the environment (FAKE_*) and logs each call; anything else is real Python
ROW = "| %s | sequential | default | n | %s | 1 | %s | 1 / 1 / 1 |\\n"  # kernel_probe.py's row
FAKE_PYTHON = f"""#!/usr/bin/env bash
echo "python3 $*" >> "$CALLS"
table() {{ set -- $1; printf '{ROW * 2}' pallas "$1" True pallas_prefetch "$2" "$FAKE_FINITE"
  [[ -n ${{3:-}} ]] && printf '{ROW}' pallas_lean "$3" True; }}
case "$*" in
  *pytest*) echo "$FAKE_GATE" ;;
  *kernel_probe*"--seeds 1"*) table "$FAKE_MS1" ;;
  *kernel_probe*"--seeds 5"*) table "$FAKE_MS5" ;;
  *) exec "$REAL_PYTHON" "$@" ;;
esac
"""
# device_job.sh's stand-in: the training call is recorded with the variables it was given, not run
FAKE_DEVICE_JOB = """#!/usr/bin/env bash
if [[ " $* " == *" experiments/reproduce.sh "* ]]; then
  echo "TRAIN SEED_RUNS=${JSNN_SEED_RUNS:-} RUNS=${JSNN_RUNS:-} JOB=$JSNN_JOB_SECONDS $*" >> "$CALLS"
  exit 0
fi
if [[ $1 == bash && $2 == -c && $3 == *" experiments/train.py "* ]]; then  # the precision check's runs, side by side
  python3() {  # each run finishes, or ends with FAKE_TRAIN_RC (those whose --out ends in FAKE_TRAIN_ONLY, if given)
    echo "TRAIN JOB=$JSNN_JOB_SECONDS MEM=$XLA_PYTHON_CLIENT_MEM_FRACTION python3 $*" >> "$CALLS"
    local out rc=0
    out=$(sed -E 's/.*--out ([^ ]+).*/\\1/' <<<"$*")
    [[ -z ${FAKE_TRAIN_ONLY:-} || $out == *"$FAKE_TRAIN_ONLY" ]] && rc=${FAKE_TRAIN_RC:-0}
    mkdir -p "$out/checkpoints" && touch "$out/checkpoints/LATEST"
    [[ $rc == 0 ]] && echo "{}" > "$out/final_eval.json"
    [[ $rc == kill ]] && kill -KILL "$BASHPID"  # killed with its subshell: no exit status written
    return "$rc"
  }
  export -f python3
  exec bash -c "$3"
fi
if [[ "$*" == *robustness.py* ]]; then  # the determinism step: its real command, the programs in it stubbed
  echo "MEASURE JOB=$JSNN_JOB_SECONDS $*" >> "$CALLS"
  python3() {  # a grid writes its CSV (or fails, or meets the job's limit: FAKE_GRID_FAIL / FAKE_GRID_STOP)
    local out="" exp=""
    while (( $# )); do case $1 in --out) out=$2; shift ;; --experiment) exp=$2; shift ;; esac; shift; done
    [[ -n $out && -n $exp ]] || return 0
    [[ -n ${FAKE_GRID_STOP:-} && $out == *"$FAKE_GRID_STOP" ]] && exit 124
    [[ -n ${FAKE_GRID_FAIL:-} && $out == *"$FAKE_GRID_FAIL" ]] && return 1
    mkdir -p "$out" && touch "$out/$exp.csv" && echo "GRID $out" >> "$CALLS"
  }
  md5sum() { :; }
  export -f python3 md5sum
  [[ $1 == bash && $2 == -c ]] && exec bash -c "$3"
  exit 2
fi
PATH=$FAKE_BIN:$PATH "$@"
"""


@pytest.fixture
def lease(tmp_path):
    root = tmp_path / "repo"
    (root / "experiments").mkdir(parents=True)
    shutil.copy(REPO / "experiments" / "lease_hopper_fsddpg.sh", root / "experiments")
    (root / "experiments" / "device_job.sh").write_text(FAKE_DEVICE_JOB)
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir()
    (fake_bin / "python3").write_text(FAKE_PYTHON)
    (fake_bin / "python3").chmod(0o755)
    # the script's own `python3 -c` runs before device_job: a real Python first on PATH
    calls = tmp_path / "calls.txt"
    base = {"PATH": path_with_this_python(tmp_path), "FAKE_BIN": str(fake_bin), "REAL_PYTHON": sys.executable,
            "CALLS": str(calls), "OUT": str(tmp_path / "out"), "JSNN_LEASE_STATE": str(tmp_path / "state"),
            "FAKE_GATE": "9 passed, 17 deselected, 92 warnings in 40.1s", "FAKE_MS1": "1.15 0.50",
            "FAKE_MS5": "1.70 1.50", "FAKE_FINITE": "True", "JSNN_GPUS": "1"}
    (tmp_path / "state").mkdir()

    def run(mode, **env):
        full = {**{k: v for k, v in os.environ.items() if not k.startswith("JSNN_")}, **base, **env}
        r = subprocess.run(["bash", str(root / "experiments" / "lease_hopper_fsddpg.sh"), mode], env=full,
                           capture_output=True, text=True, timeout=60)
        lines = calls.read_text().splitlines() if calls.exists() else []
        calls.unlink(missing_ok=True)
        choice = tmp_path / "state" / "jsnn-lease-choice"
        return r, lines, choice.read_text().strip() if choice.exists() else None

    return run


def _train_call(lines):
    train = _train_calls(lines)
    assert len(train) == 1, lines
    return train[0]


def _train_calls(lines):
    return [x for x in lines if x.startswith("TRAIN ")]


def _precision_calls(lines):
    """The precision check's training calls of one continue, by precision."""
    return {x.split("matmul_precision=")[1].split()[0]: x for x in _train_calls(lines) if "matmul_precision" in x}


def test_a_fast_prefetch_kernel_that_passed_the_gate_trains_one_seed_for_good(lease):
    r, lines, choice = lease("start")
    assert r.returncode == 0, r.stderr
    assert choice == "seed pallas_prefetch"
    train = _train_call(lines)
    assert "SEED_RUNS=5 " in train and "neuron_kernel=pallas_prefetch" in train and "surrogate_beta" not in train
    assert not any("--seeds 5" in x for x in lines)  # the 5-seed probe only for the A/B
    job = int(train.split("JOB=")[1].split()[0])
    # the default tool limit (600 s) leaves 480 s less what start took (a second or two on a slow CI machine)
    assert 470 <= job <= 480
    r, lines, _ = lease("start", JSNN_TOOL_LIMIT="5000")
    assert r.returncode == 0 and int(_train_call(lines).split("JOB=")[1].split()[0]) == 480  # a long limit: default
    # a shorter tool limit leaves 120 s for the pause
    r, lines, _ = lease("start", JSNN_TOOL_LIMIT="500")
    assert r.returncode == 0 and 370 <= int(_train_call(lines).split("JOB=")[1].split()[0]) <= 380


def test_pallas_is_kept_where_it_is_faster_or_prefetch_has_no_finite_loss(lease):
    assert lease("start", FAKE_MS1="0.50 0.55")[2] == "seed pallas"
    assert lease("start", FAKE_MS1="0.55 0.40", FAKE_FINITE="False")[2] == "seed pallas"


def test_a_failed_gate_keeps_the_pallas_kernel(lease):
    r, lines, choice = lease("start", FAKE_GATE="1 failed, 8 passed in 40.1s", FAKE_MS1="0.55 0.40")
    assert r.returncode == 0, r.stderr
    assert choice == "seed pallas"
    r, lines, choice = lease("start", FAKE_GATE="8 passed, 1 error in 40.1s", FAKE_MS1="0.55 0.40")
    assert r.returncode == 0, r.stderr
    assert choice == "seed pallas"
    assert "neuron_kernel=pallas " in _train_call(lines) + " "


def test_a_slow_one_seed_update_measures_instead_of_training(lease):
    # session 45's H200 (pallas_prefetch 0.751 ms) and session 44's H100 (1.010): a cold seed's 1M steps do not fit
    for ms1 in ("1.156 0.751", "1.213 1.010"):
        assert lease("start", FAKE_MS1=ms1)[2].startswith("measure ")
    r, lines, choice = lease("start", FAKE_MS1="1.15 1.00", FAKE_MS5="1.60 1.70")
    assert r.returncode == 0, r.stderr
    assert choice == "measure pallas"
    assert not any(x.startswith("TRAIN") for x in lines)
    assert any("--seeds 5" in x and "pallas_lean" in x for x in lines)  # issue 7's three kernels for 5 seeds
    # continue 1, asked for: the determinism check (issue 6) and the prefetching kernels' one-seed updates
    r, lines, _ = lease("continue", JSNN_JOB_SECONDS="300", JSNN_DETERMINISM="1")
    assert r.returncode == 0, r.stderr
    measure = [x for x in lines if x.startswith("MEASURE")]
    assert len(measure) == 1 and "JOB=300 " in measure[0] and not any(x.startswith("TRAIN") for x in lines)
    assert measure[0].count("--deterministic") == 1 and "--neuron-kernel pallas " in measure[0]
    assert measure[0].count("--no-deterministic") == 1
    grids = [x.split()[1] for x in lines if x.startswith("GRID")]  # twice with deterministic ops, twice without
    assert grids == [f"runs/determinism/{d}" for d in ("on1", "off1", "on2", "off2")]
    assert "scatter_adds" in measure[0]
    assert "--kernels pallas_prefetch pallas_lean" in measure[0] and "--seeds 1" in measure[0]  # the gate passed
    mags = measure[0].split("--magnitudes ")[1].split()[0]
    assert (REPO / mags).is_file()  # the HalfCheetah magnitudes it reads are in the repository
    # continue 2, asked for: the precision check, float32 and the default side by side in one call, each 5 seeds to
    # 100k in the shipped layout with under half the card's memory
    r, lines, _ = lease("continue", JSNN_PRECISION="1")
    assert r.returncode == 0, r.stderr
    runs = _precision_calls(lines)
    assert sorted(runs) == ["default", "float32"] and len(_train_calls(lines)) == 2
    for precision, train in runs.items():
        for arg in ("total_steps=100000", "--seeds 5", "envs_per_seed=40", "early_steps=10000", "MEM=0.45 ",
                    "neuron_kernel=pallas ", f"--out runs/precision/{precision} ", "--max-minutes "):
            assert arg in train + " ", (arg, train)
        assert "--resume" not in train and 430 <= int(train.split("JOB=")[1].split()[0]) <= 480
    # every later continue: HalfCheetah FS-DDPG, 5 seeds in the GPU default layout, for the rest of the lease
    for _ in range(2):
        r, lines, _ = lease("continue")
        train = _train_call(lines)
        assert r.returncode == 0 and "reproduce.sh halfcheetah " in train and "SEED_RUNS= " in train
        assert "neuron_kernel=pallas" in train and "envs_per_seed" not in train and "matmul_precision" not in train


def test_stopped_steps_are_run_again_with_the_gated_kernel(lease):
    r, lines, choice = lease("start", FAKE_MS1="1.15 1.00", FAKE_GATE="1 failed, 8 passed in 40.1s")
    assert r.returncode == 0 and choice == "measure pallas"  # the gate failed: no prefetch anywhere below
    # the determinism step stopped part way by the job's limit: the next call runs only the grids not written
    r, lines, _ = lease("continue", FAKE_GRID_STOP="on2", JSNN_DETERMINISM="1")
    assert r.returncode == 124 and [x for x in lines if x.startswith("GRID")] == [
        "GRID runs/determinism/on1", "GRID runs/determinism/off1"]
    r, lines, _ = lease("continue", JSNN_DETERMINISM="1")
    measure = [x for x in lines if x.startswith("MEASURE")]
    assert r.returncode == 0 and "--neuron-kernel pallas " in measure[0]
    assert "pallas_prefetch" not in measure[0] and "pallas_lean" not in measure[0]
    assert [x for x in lines if x.startswith("GRID")] == ["GRID runs/determinism/on2", "GRID runs/determinism/off2"]
    r, lines, _ = lease("continue", JSNN_TOOL_LIMIT="250")  # too little left in the call for a training step
    assert r.returncode == 3 and not lines
    # both paused at --max-minutes, their checkpoints kept
    r, lines, _ = lease("continue", JSNN_PRECISION="1", FAKE_TRAIN_RC="3")
    assert r.returncode == 0 and sorted(_precision_calls(lines)) == ["default", "float32"]
    assert not any("--resume" in x for x in _train_calls(lines))
    r, lines, _ = lease("continue", JSNN_PRECISION="1", FAKE_TRAIN_RC="kill", FAKE_TRAIN_ONLY="default")  # killed
    runs = _precision_calls(lines)
    assert sorted(runs) == ["default", "float32"] and all(x.endswith("--resume") for x in runs.values())
    assert not any("pallas_prefetch" in x for x in runs.values())
    r, lines, _ = lease("continue", JSNN_PRECISION="1")  # the default alone, resumed
    train = _train_call(lines)
    assert "matmul_precision=default" in train and train.endswith("--resume")
    r, lines, _ = lease("continue")
    assert "reproduce.sh halfcheetah " in _train_call(lines) and "pallas_prefetch" not in _train_call(lines)
    # a new start on the same machine (its runs/ kept) does not repeat the steps done
    assert lease("start", FAKE_MS1="1.15 1.00")[0].returncode == 0
    r, lines, _ = lease("continue")
    assert "reproduce.sh halfcheetah " in _train_call(lines) and not any(x.startswith("MEASURE") for x in lines)


def test_no_one_seed_probe_when_the_lease_is_too_short_for_a_seed(lease):
    r, lines, choice = lease("start", JSNN_ONE_SEED_MS="0")
    assert r.returncode == 0, r.stderr
    assert choice == "measure pallas_prefetch"
    assert not any("--seeds 1" in x for x in lines) and any("--seeds 5" in x for x in lines)


def test_continue_needs_a_start_on_this_machine_and_time_left(lease):
    r, _, _ = lease("continue")
    assert r.returncode == 2 and "run start" in r.stderr
    assert lease("start")[0].returncode == 0
    r, lines, _ = lease("continue", JSNN_JOB_SECONDS="300")
    assert r.returncode == 0 and "JOB=300 " in _train_call(lines)
    r, lines, _ = lease("continue", JSNN_TOOL_LIMIT="100")
    assert r.returncode == 3 and not any(x.startswith("TRAIN") for x in lines)
    assert lease("stop")[0].returncode == 2


def test_a_fresh_machine_goes_on_with_the_earlier_start_s_choice(lease, tmp_path):
    r, lines, choice = lease("continue", JSNN_PRECISION="1", JSNN_LEASE_CHOICE="measure pallas_prefetch")
    assert r.returncode == 0, r.stderr
    assert choice == "measure pallas_prefetch"
    runs = _precision_calls(lines)  # the earlier gate is trusted
    assert len(runs) == 2 and all("neuron_kernel=pallas_prefetch " in x for x in runs.values())
    r, lines, _ = lease("continue", JSNN_DETERMINISM="1")
    assert "--kernels pallas_prefetch pallas_lean" in [x for x in lines if x.startswith("MEASURE ")][0]
    fresh = tmp_path / "fresh"  # another fresh machine: a mistyped choice is refused and leaves nothing behind
    fresh.mkdir()
    r, _, _ = lease("continue", JSNN_LEASE_CHOICE="measure scan", JSNN_LEASE_STATE=str(fresh))
    assert r.returncode == 2 and "bad JSNN_LEASE_CHOICE" in r.stderr and not list(fresh.iterdir())
    # start's choice where its gate failed (pallas): no prefetching kernel is trusted on the fresh machine
    shutil.rmtree(tmp_path / "repo" / "runs" / "determinism")  # (the first machine's step done above)
    r, lines, _ = lease("continue", JSNN_LEASE_CHOICE="measure pallas", JSNN_LEASE_STATE=str(fresh),
                        JSNN_DETERMINISM="1")
    measure = [x for x in lines if x.startswith("MEASURE ")][0]
    assert r.returncode == 0 and "--kernels pallas --" in measure and "pallas_prefetch" not in measure


def test_no_5_seed_probe_when_even_that_does_not_fit(lease):
    r, lines, choice = lease("start", JSNN_ONE_SEED_MS="0", JSNN_PROBE5="0")
    assert r.returncode == 0, r.stderr
    assert choice == "measure pallas_prefetch" and not any("kernel_probe" in x for x in lines)
    r, lines, choice = lease("start", JSNN_ONE_SEED_MS="0", JSNN_PROBE5="0", FAKE_GATE="1 failed, 8 passed in 4s")
    assert r.returncode == 0 and choice == "measure pallas"


def test_five_or_more_gpus_train_the_whole_5_seed_run_sharded(lease):
    for env in ({}, {"FAKE_MS1": "1.15 1.00"}, {"JSNN_ONE_SEED_MS": "0"}):  # whatever one seed's update takes
        r, lines, choice = lease("start", JSNN_GPUS="8", **env)
        assert r.returncode == 0, r.stderr
        assert choice == "full pallas_prefetch", env
        train = _train_call(lines)
        assert "SEED_RUNS= " in train and "reproduce.sh hopper " in train and "envs_per_seed=40" in train
        assert "neuron_kernel=pallas_prefetch" in train and not any("--seeds 5" in x for x in lines)
    r, lines, _ = lease("continue", JSNN_GPUS="8")  # resumed by reproduce.sh on the warm machine
    assert r.returncode == 0 and "reproduce.sh hopper " in _train_call(lines)
    r, lines, choice = lease("start", JSNN_GPUS="8", JSNN_ONE_SEED_MS="0", FAKE_GATE="1 failed, 8 passed in 4s")
    assert choice == "full pallas" and "neuron_kernel=pallas " in _train_call(lines) + " "
    assert lease("start", JSNN_GPUS="4")[2] == "seed pallas_prefetch"  # 4 GPUs: 2 seeds on some, as one GPU does


def test_one_card_can_take_the_5_seed_run_as_far_as_its_lease_goes(lease):
    """A one-card lease after issue 7's benchmark (session 48): the 5-seed Hopper run, without start's probes."""
    r, lines, choice = lease("continue", JSNN_LEASE_CHOICE="full pallas_prefetch")
    assert r.returncode == 0, r.stderr
    assert choice == "full pallas_prefetch"
    train = _train_call(lines)
    assert "SEED_RUNS= " in train and "reproduce.sh hopper " in train and "neuron_kernel=pallas_prefetch" in train
    assert not any("kernel_probe" in x or "pytest" in x for x in lines)
    r, lines, _ = lease("continue")  # the next call on the warm machine resumes it
    assert r.returncode == 0 and "reproduce.sh hopper " in _train_call(lines)


def test_pallas_lean_is_kept_where_the_5_seed_probe_has_it_fastest(lease):
    assert lease("start", FAKE_MS1="1.15 1.00", FAKE_MS5="2.27 2.01 1.90")[2] == "measure pallas_lean"
    assert lease("start", FAKE_MS1="1.15 1.00", FAKE_MS5="2.27 1.65 1.85")[2] == "measure pallas_prefetch"
    failed = "1 failed, 8 passed in 4s"  # the gate covers both prefetching kernels
    assert lease("start", FAKE_MS1="1.15 1.00", FAKE_MS5="2.27 2.01 1.90", FAKE_GATE=failed)[2] == "measure pallas"


def test_a_failing_determinism_grid_is_tried_twice_then_the_precision_check_runs(lease):
    assert lease("start", FAKE_MS1="1.15 1.00")[2] == "measure pallas_prefetch"
    for _ in range(2):  # one grid fails: the step is not done (no marker), tried again
        r, lines, _ = lease("continue", FAKE_GRID_FAIL="off1", JSNN_DETERMINISM="1")
        assert any(x.startswith("MEASURE") for x in lines) and not any(x.startswith("TRAIN") for x in lines)
    r, lines, _ = lease("continue", JSNN_PRECISION="1", FAKE_GRID_FAIL="off1", JSNN_DETERMINISM="1")
    assert "float32" in _precision_calls(lines) and not any(x.startswith("MEASURE") for x in lines)


def test_a_precision_run_that_fails_for_good_is_not_retried(lease):
    assert lease("start", FAKE_MS1="1.15 1.00")[2] == "measure pallas_prefetch"
    r, lines, _ = lease("continue")  # not asked for (answered in session 46): straight to HalfCheetah
    assert "reproduce.sh halfcheetah " in _train_call(lines) and not _precision_calls(lines)
    # e.g. the float32 run stopped by a NaN (not a time-out), the default finished
    r, lines, _ = lease("continue", JSNN_PRECISION="1", FAKE_TRAIN_RC="1", FAKE_TRAIN_ONLY="float32")
    assert r.returncode == 1 and sorted(_precision_calls(lines)) == ["default", "float32"]
    assert not any(x.startswith("MEASURE") for x in lines)  # the determinism step only when asked for
    r, lines, _ = lease("continue", JSNN_PRECISION="1")  # float32 failed for good, not retried: on to HalfCheetah
    assert "reproduce.sh halfcheetah " in _train_call(lines) and not _precision_calls(lines)
