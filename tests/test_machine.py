"""uniwam_sim.machine: the CPU's SIMD level is read from /proc/cpuinfo's flags, in torch's names."""

import json
import subprocess
import sys

import pytest

from uniwam_sim import machine


@pytest.mark.parametrize("flags, level", [
    ("fpu sse2 avx avx2 fma avx512f avx512dq avx512bw avx512vl", "AVX512"),
    ("fpu sse2 avx avx2 fma avx512f", "AVX2"),  # AVX512F alone is not enough for torch's kernels
    ("fpu sse2 avx avx2 fma", "AVX2"),
    ("fpu sse2 avx", "DEFAULT"),
])
def test_simd_level_from_cpu_flags(monkeypatch, flags, level):
    monkeypatch.setattr(machine, "_cpuinfo_field", lambda name: flags if name == "flags" else None)
    assert machine.cpu_simd() == level


def test_simd_level_agrees_with_torch_on_this_cpu():
    torch = pytest.importorskip("torch")
    cap = torch.backends.cpu.get_cpu_capability()  # what torch picked: the widest it was built for
    if cap not in ("AVX512", "AVX2", "DEFAULT"):
        pytest.skip(f"torch reports {cap!r}")
    assert machine.cpu_simd() == cap


def test_describe_names_versions_without_importing_torch():
    code = ("import json, sys; from uniwam_sim.machine import describe; d = describe(k=1); "
            "print(json.dumps([d, 'torch' in sys.modules]))")
    info, torch_imported = json.loads(subprocess.run([sys.executable, "-c", code], check=True,
                                                     capture_output=True, text=True).stdout)
    assert not torch_imported  # the evaluator's main process need not load torch for this
    assert info["torch"] and info["mujoco"] and info["numpy"] and info["k"] == 1
    assert info["cpu_simd"] == machine.cpu_simd()
