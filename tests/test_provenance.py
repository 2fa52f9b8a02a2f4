"""jsnn.provenance: the settings that decide a run's float rounding (recorded per resumed segment)."""

from __future__ import annotations

import jax

from jsnn import provenance


def _isa(path):
    return provenance._cpu_isa(provenance._cpuinfo(path))


def _model(path):
    return provenance._cpu_model(provenance._cpuinfo(path))


def test_cpu_isa_lists_the_hosts_vector_extensions_widest_first(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse sse2 sse4_1 sse4_2 avx fma avx2 bmi2\n\nprocessor\t: 1\n"
                    "flags\t\t: fpu sse sse2 sse4_1 sse4_2 avx fma avx2 bmi2\n")
    assert _isa(info) == "avx2+fma+avx+sse4_2"
    info.write_text("flags\t: fpu avx512f avx512bw avx2 avx sse4_2\n")
    assert _isa(info) == "avx512f+avx2+avx+sse4_2"
    info.write_text("Features\t: fp asimd\n")  # an ARM host: no x86 flags line
    assert _isa(info) == "unknown"
    assert _isa(tmp_path / "absent") == "unknown"


def test_cpu_model_names_the_first_processor_and_its_family_model_stepping(tmp_path):
    info = tmp_path / "cpuinfo"
    block = ("processor\t: {}\nvendor_id\t: AuthenticAMD\ncpu family\t: {}\nmodel\t\t: 2\n"
             "model name\t: AMD EPYC\nstepping\t: 1\nflags\t\t: fpu avx2\n")
    info.write_text(block.format(0, 26) + "\n" + block.format(1, 23))  # only the first processor counts
    assert _model(info) == "AMD EPYC (AuthenticAMD 26/2/1)"
    info.write_text(block.format(0, 23))
    assert _model(info) == "AMD EPYC (AuthenticAMD 23/2/1)"  # another family: another processor
    arm = "processor\t: {}\nBogoMIPS\t: 108.00\nCPU part\t: 0xd08\n"
    board = "Revision\t: c03114\nModel\t\t: Raspberry Pi 4 Model B Rev 1.4\n"  # an ARM board: after the cores
    info.write_text(arm.format(0) + "\n" + arm.format(1) + "\n" + board)
    assert _model(info) == "Raspberry Pi 4 Model B Rev 1.4"
    info.write_text("processor\t: 0\nflags\t: fpu\n")
    assert _model(info) == "unknown"
    assert _model(tmp_path / "absent") == "unknown"


def test_numerics_names_versions_backend_devices_and_the_cpus_isa(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    now = provenance.numerics(devices=4)
    assert now["jax"] == jax.__version__ and now["platform"] == jax.default_backend() == "cpu"
    assert now["devices"] == 4 and now["device_kind"] == jax.devices()[0].device_kind
    assert "cpu_isa" in now and "cpu_model" in now and "xla_flags" not in now
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX")
    assert provenance.numerics()["xla_flags"] == "--xla_cpu_max_isa=AVX"


def test_extend_starts_a_segment_only_where_the_settings_change():
    a = {"jax": "0.10.2", "platform": "cpu", "device_kind": "cpu", "devices": 1, "cpu_isa": "avx2+fma"}
    history, change = provenance.extend([], a, 0)
    assert history == [{"from_step": 0, **a}] and change == []
    assert provenance.extend(history, a, 50_000) == (history, [])  # the same machine: nothing new
    gpu = {"jax": "0.11.2", "platform": "gpu", "device_kind": "NVIDIA H200", "devices": 1}
    history2, change = provenance.extend(history, gpu, 60_000)
    assert history2 == [*history, {"from_step": 60_000, **gpu}]
    assert change == ["cpu_isa: avx2+fma -> -", "device_kind: cpu -> NVIDIA H200", "jax: 0.10.2 -> 0.11.2",
                      "platform: cpu -> gpu"]
