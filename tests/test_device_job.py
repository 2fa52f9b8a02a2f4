"""experiments/device_job.sh, the wrapper of every GPU command: what it brings back of the compilation cache
(only the entries written on the machine, not the carried-in ones that pushed the whole cache past the 16 MiB a
returned file may hold in session 45), and its artifacts. No GPU, no wheels: a stand-in site folder and command."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tarfile
import time

REPO = pathlib.Path(__file__).resolve().parent.parent


def _names(tgz: pathlib.Path) -> set[str]:
    with tarfile.open(tgz) as t:
        return {m.name.removeprefix("./") for m in t.getmembers() if m.isfile()}


def test_only_the_cache_entries_written_on_the_machine_come_back(tmp_path):
    root, site, out = _machine(tmp_path)
    (root / ".xla-cache").mkdir()
    (root / ".xla-cache" / "carried-entry").write_text("compiled elsewhere")  # carried in: not sent back
    (root / ".xla-cache-hc" / "sub").mkdir(parents=True)  # a second carried folder seeds the cache too
    (root / ".xla-cache-hc" / "sub" / "carried-hc").write_text("compiled elsewhere")
    cache = tmp_path / "cache"
    env = {**os.environ, "OUT": str(out), "JSNN_SITE": str(site), "JSNN_TOOL_LIMIT": "120", "JSNN_JOB_SECONDS": "60",
           "JSNN_XLA_CACHE": str(cache)}

    def job(command, fresh_out=True):  # fresh_out: a new tool call (its $OUT starts empty)
        if fresh_out:
            shutil.rmtree(out, ignore_errors=True)
        r = subprocess.run(["bash", "experiments/device_job.sh", "bash", "-c", command], cwd=root, env=env,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        return out / "xla-cache.tgz"

    tgz = job('c=$JAX_COMPILATION_CACHE_DIR; mkdir -p "$c/sub" runs/metrics && echo a > "$c/new-1" && '
              'echo b > "$c/sub/new-2" && echo 1 > runs/metrics/m.csv')
    assert _names(tgz) == {"new-1", "sub/new-2"}
    seeded = {p.relative_to(cache).as_posix() for p in cache.rglob("*")}
    assert {"carried-entry", "sub/carried-hc"} <= seeded
    assert "metrics/m.csv" in {n.removeprefix("runs/") for n in _names(out / "artifacts.tgz")}
    # a later call on the same warm machine returns only what it wrote itself
    assert _names(job('echo c > "$JAX_COMPILATION_CACHE_DIR/new-3"')) == {"new-3"}
    assert not job("true").exists()  # nothing compiled: no file
    # two jobs in one tool call (lease_hopper_fsddpg.sh start: the gate, then training): both jobs' entries
    job('echo d > "$JAX_COMPILATION_CACHE_DIR/new-4"')
    assert _names(job('echo e > "$JAX_COMPILATION_CACHE_DIR/new 5"', fresh_out=False)) == {"new-4", "new 5"}


def test_the_compilation_cache_has_one_path_wherever_the_checkout_lies(tmp_path):
    """JAX's cache key holds the cache directory's path (XLA's autotune cache inside it is a compile option), so
    device_job.sh puts the cache at a fixed path, not in the checkout, which may lie elsewhere on the next machine:
    two checkouts at different places name the same cache."""
    seen = []
    for place in ("a", "b/deeper"):
        root, site, out = _machine(tmp_path / place)
        env = {**os.environ, "OUT": str(out), "JSNN_SITE": str(site), "JSNN_TOOL_LIMIT": "120",
               "JSNN_JOB_SECONDS": "60"}
        env.pop("JSNN_XLA_CACHE", None)
        command = 'echo "cache=$JAX_COMPILATION_CACHE_DIR"'
        r = subprocess.run(["bash", "experiments/device_job.sh", "bash", "-c", command], cwd=root, env=env,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        seen += [line for line in (out / "log.txt").read_text().splitlines() if line.startswith("cache=")]
    assert seen == ["cache=/tmp/jsnn-xla-cache"] * 2


def _machine(tmp_path):
    """A stand-in machine: a repository holding device_job.sh, wheels marked installed, an $OUT folder."""
    root = tmp_path / "repo"
    (root / "experiments").mkdir(parents=True)
    shutil.copy(REPO / "experiments" / "device_job.sh", root / "experiments")
    site = tmp_path / "site"
    site.mkdir()
    (site / ".from.whl").touch()
    return root, site, tmp_path / "out"


def _detached_call(tmp_path, name, command, seconds, **extra):
    """One tool call of `device_job.sh bash -c COMMAND` as the detached job `name`: (exit status, log lines)."""
    root, site, out = tmp_path / "repo", tmp_path / "site", tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)  # each tool call's $OUT starts empty
    env = {**os.environ, "OUT": str(out), "JSNN_SITE": str(site), "JSNN_TOOL_LIMIT": "120",
           "JSNN_JOB_SECONDS": str(seconds), "JSNN_DETACH": name, "JSNN_XLA_CACHE": str(tmp_path / "cache"), **extra}
    r = subprocess.run(["bash", "experiments/device_job.sh", "bash", "-c", command], cwd=root, env=env,
                       capture_output=True, text=True, timeout=60)
    return r.returncode, (out / "log.txt").read_text().splitlines()


def test_a_detached_job_outlives_its_call_and_the_next_call_follows_it(tmp_path):
    """JSNN_DETACH=NAME: the first call starts the command in a session of its own and returns at its time limit
    (exit 124) with what it printed so far, leaving it running; the same command again waits for it, prints only
    the lines since, and returns its exit status; a third call reports the same end without starting it again."""
    root, _, out = _machine(tmp_path)
    command = "echo started >> runs/runs.txt; echo one; sleep 3; echo two; exit 5"
    t0 = time.monotonic()
    rc, log = _detached_call(tmp_path, "t1", command, 1)
    assert time.monotonic() - t0 < 2.5  # the job holds none of the call's output pipes (the tool would wait on them)
    assert rc == 124 and "one" in log and "two" not in log and "still running" in log[-2], log
    assert (out / "artifacts.tgz").exists()
    rc, log = _detached_call(tmp_path, "t1", command, 30)
    assert rc == 5 and "two" in log and "one" not in log and "detached job t1 ended: exit 5" in log, log
    rc, log = _detached_call(tmp_path, "t1", command, 30)
    assert rc == 5 and "two" not in log and "detached job t1 ended: exit 5" in log, log
    assert (root / "runs" / "runs.txt").read_text() == "started\n"  # started once


def test_a_detached_job_asked_to_stop_pauses(tmp_path):
    """JSNN_DETACH_STOP=1: the job's Python processes get SIGTERM (train.py's pause) and the call returns their
    status once the job has ended; the shell around them is left to finish."""
    root, _, _ = _machine(tmp_path)
    pause = "signal.signal(signal.SIGTERM, lambda *a: (print('paused', flush=True), sys.exit(3)))"
    (root / "job.py").write_text(f"import signal, sys, time\n{pause}\nprint('training', flush=True)\ntime.sleep(60)\n")
    command = f"{sys.executable} job.py; rc=$?; echo after; exit $rc"
    rc, log = _detached_call(tmp_path, "t2", command, 2)
    assert rc == 124 and "training" in log, log
    t0 = time.monotonic()
    rc, log = _detached_call(tmp_path, "t2", command, 30, JSNN_DETACH_STOP="1")
    assert rc == 3 and log[-4:-1] == ["paused", "after", "detached job t2 ended: exit 3"], log
    assert time.monotonic() - t0 < 20
