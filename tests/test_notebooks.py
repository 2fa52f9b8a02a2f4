"""The notebooks in experiments/notebooks/ run top to bottom in tiny mode (JSNN_NOTEBOOK_TINY=1) on a CPU.

Each notebook executes with nbclient in its own kernel, in one temporary working directory (so run directories
and figures stay out of the repository). The robustness notebook finds the quickstart's finished tiny run there
instead of training again, and in tiny mode its two grids share one compiled program; the kernels also use the
tests' persistent XLA compilation cache. Cold, both notebooks take about 125 s of CPU time (mostly MJX
compilation: the quickstart's training run compiles three programs).
"""

from __future__ import annotations

import os
import pathlib
import re
import sys
import tempfile
import time

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "experiments" / "notebooks"
TIMEOUT_S = 600  # per cell


def _cache_dir() -> str:
    return os.environ.get("JSNN_TEST_COMPILATION_CACHE") or os.path.join(tempfile.gettempdir(), "jsnn-test-xla-cache")


def _kernel_env(monkeypatch):
    """The kernel inherits this process's environment: tiny mode, CPU, the shared compilation cache."""
    monkeypatch.setenv("JSNN_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", _cache_dir())
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    # the kernel must import this checkout's jsnn even when it is not installed
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))


def _run(name: str, workdir: pathlib.Path):
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(workdir)}})
    t0 = time.time()
    try:
        client.execute()
    finally:
        seconds = time.time() - t0
        if os.environ.get("JSNN_NOTEBOOK_SAVE"):  # keep the executed notebook for a look at its outputs
            nbformat.write(nb, os.path.join(os.environ["JSNN_NOTEBOOK_SAVE"], f"{name}.ipynb"))
    print(f"{name}.ipynb (tiny mode): {seconds:.0f} s", file=sys.stderr)
    return nb, seconds


def _outputs(nb, kind: str):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == kind]


def _text(nb) -> str:
    parts = []
    for c in nb.cells:
        for o in c.get("outputs", []) if c.cell_type == "code" else []:
            parts.append(o.get("text", "") if o.get("output_type") == "stream" else
                         str(o.get("data", {}).get("text/plain", "")))
    return "\n".join(parts)


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
               for o in c.get("outputs", []))


def test_notebooks_are_valid_and_have_colab_badges():
    for name in ("quickstart", "robustness"):
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        nbformat.validate(nb)
        assert f"blob/main/experiments/notebooks/{name}.ipynb" in nb.cells[0].source
        assert not _outputs(nb, "error")
    readme = (ROOT / "README.md").read_text()
    for name in ("quickstart", "robustness"):
        assert (f"https://colab.research.google.com/github/jsnn-project/jsnn/blob/main/experiments/notebooks/"
                f"{name}.ipynb") in readme


def test_notebooks_run_in_tiny_mode(tmp_path, monkeypatch):
    """Both notebooks, in order, each in its own kernel, in one temporary working directory (the robustness
    notebook finds the quickstart's finished run there instead of training again); fails on any cell error."""
    _kernel_env(monkeypatch)
    quick_dir = robust_dir = tmp_path  # one working directory: the robustness notebook reuses the quickstart's run

    nb, t_quick = _run("quickstart", quick_dir)
    text = _text(nb)
    run = quick_dir / "runs" / "quickstart-fsddpg-inverted_pendulum"
    assert (run / "final_eval.json").is_file() and (run / "best" / "seed_0").is_dir()
    assert "tiny mode" in text and "final evaluation of the best models" in text
    assert ("rendered with MUJOCO_GL=" in text) or ("no OpenGL context" in text)
    # the rollout cell loads a shipped model (models/hopper-ddpg is checked in), not the tiny run
    assert re.search(r"models/hopper-(fs)?ddpg: (fs)?ddpg on hopper, 5 best model", text), text[-2000:]
    assert _images(nb) >= 4  # LIF, encoder raster, learning curve, rollout strip (or trajectory plot)

    nb, t_robust = _run("robustness", robust_dir)
    out = robust_dir / "runs" / "robustness-notebook-grids"
    for f in ("nb-impulse.csv", "nb-impulse_summary.csv", "nb-impulse_heatmap.png", "nb-impulse.png",
              "nb-mass.csv", "nb-mass.png", "overview.png"):
        assert (out / f).is_file(), f
    text = _text(nb)
    assert "my-mass-under-noise" in text and "models of the run runs/quickstart-fsddpg-inverted_pendulum" in text
    assert _images(nb) >= 4  # the noise grid's heatmap and curves, the physics grid's curves, the overview
    print(f"notebooks in tiny mode: quickstart {t_quick:.0f} s + robustness {t_robust:.0f} s", file=sys.stderr)
