"""What decides a run's float rounding, recorded with its checkpoints, so that a resume on other hardware says so.

A run resumed on the machine that trained it gives the uninterrupted run's numbers bit for bit (`jsnn.run`). On
another one it goes on correctly, but not bit for bit: XLA compiles for the device it finds (on a CPU for the host's
processor and its vector instructions: the same HalfCheetah steps under random actions give training returns of
-283.5, -270.5 and -256.6 with AVX2 + FMA, AVX and SSE4.2 on one processor, and -258.8 under AVX2 on another one,
RESULTS.md, "Numbers across machines"), the seeds' sharding changes the per-device batch, and training carries
such rounding differences far. A run's `numerics` is the list of the settings it trained under, each with the step
it started from.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any

import jax
import jaxlib

# the x86 vector extensions XLA's CPU code generator uses, widest first (those of the host it runs on)
_CPU_ISA = ("avx512f", "avx2", "fma", "avx", "sse4_2")


def _cpuinfo(path: pathlib.Path = pathlib.Path("/proc/cpuinfo")) -> dict[str, str]:
    """/proc/cpuinfo's fields, each as the first processor gives it; fields only later lines give (an ARM board's
    trailing 'Model') as they give them. Empty off Linux."""
    try:
        text = path.read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    return fields


def _cpu_isa(cpuinfo: dict[str, str]) -> str:
    """The host's vector extensions among _CPU_ISA, e.g. 'avx2+fma+avx+sse4_2'; 'unknown' off Linux or x86."""
    flags = cpuinfo.get("flags", "").split()
    return "+".join(f for f in _CPU_ISA if f in flags) or "unknown"


def _cpu_model(cpuinfo: dict[str, str]) -> str:
    """The host processor's name and x86 family/model/stepping, e.g. 'AMD EPYC (AuthenticAMD 26/2/1)'; 'unknown'
    where /proc/cpuinfo does not say. XLA tunes its CPU code for the processor, not only for its extensions: with
    the extensions pinned (`--xla_cpu_max_isa`), two processors still round differently (RESULTS.md, "Numbers
    across machines")."""
    name = cpuinfo.get("model name") or cpuinfo.get("Model") or cpuinfo.get("CPU part")
    if not name:
        return "unknown"
    ids = [cpuinfo[k] for k in ("vendor_id", "cpu family", "model", "stepping") if k in cpuinfo]
    return f"{name} ({ids[0]} {'/'.join(ids[1:])})" if len(ids) == 4 else name


def numerics(devices: int = 1) -> dict[str, Any]:
    """The settings that decide this process's float rounding: JAX and jaxlib versions, the backend, the first
    device's kind, how many devices the seeds are sharded over, XLA_FLAGS where set, and on a CPU its vector
    extensions and the processor (the GPU programs do not depend on the host's)."""
    platform = jax.default_backend()
    info = {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "platform": platform,
            "device_kind": jax.devices()[0].device_kind, "devices": int(devices)}
    if platform == "cpu":
        cpuinfo = _cpuinfo()
        info["cpu_isa"] = _cpu_isa(cpuinfo)
        info["cpu_model"] = _cpu_model(cpuinfo)
    if os.environ.get("XLA_FLAGS"):
        info["xla_flags"] = os.environ["XLA_FLAGS"]
    return info


def changed(before: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """'field: before -> now' for each setting that differs (the step a segment started from is not a setting)."""
    keys = sorted((set(before) | set(now)) - {"from_step"})
    return [f"{k}: {before.get(k, '-')} -> {now.get(k, '-')}" for k in keys if before.get(k) != now.get(k)]


def extend(history: list[dict[str, Any]], now: dict[str, Any], step: int) -> tuple[list[dict[str, Any]], list[str]]:
    """The run's numerics history with this process's settings, and what changed: a new segment from `step` when
    they differ from the last one's (or the history is empty: a new run, or one checkpointed before it was kept)."""
    if history and not changed(history[-1], now):
        return history, []
    return [*history, {"from_step": int(step), **now}], changed(history[-1], now) if history else []
