"""What machine a result came from, for results JSON (evaluation and benchmarks).

CPU closed-loop scores are not bit-portable: torch picks its CPU kernels by SIMD level (AVX-512,
AVX2 or scalar), their float sums round differently, and the closed loop amplifies that into
other final poses. The README's 30-episode map-nav command gives Overall E_pos 163.29 cm on an
AMD EPYC (AVX2) and 162.18 cm on an Intel Xeon VM (its level unrecorded); forcing the scalar kernels
(``ATEN_CPU_CAPABILITY=default``) on the EPYC gives 158.17 cm. So every result records the CPU
and its SIMD level, and nothing here imports torch (the versions come from package metadata).
"""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path

__all__ = ["cpu_model", "cpu_simd", "describe"]

_AVX512 = {"avx512f", "avx512bw", "avx512vl", "avx512dq"}  # what torch's AVX512 kernels need


def _cpuinfo_field(name: str) -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(name):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_model() -> str:
    return _cpuinfo_field("model name") or platform.processor() or platform.machine() or "unknown"


def cpu_simd() -> str:
    """The widest x86 SIMD level the CPU offers, in torch's names: "AVX512", "AVX2" or
    "DEFAULT" (torch may still be told to use less: ``ATEN_CPU_CAPABILITY``). Other CPUs report
    their architecture (e.g. "aarch64")."""
    flags = _cpuinfo_field("flags")
    if flags is None:
        return platform.machine() or "unknown"
    have = set(flags.split())
    if _AVX512 <= have:
        return "AVX512"
    return "AVX2" if {"avx2", "fma"} <= have else "DEFAULT"


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def describe(**extra) -> dict:
    """CPU model and SIMD level, cores (visible and usable), OS, Python, the versions of the
    packages that decide the numbers, the GL backend and the load average."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    info = {"cpu": cpu_model(), "cpu_simd": cpu_simd(), "cores_visible": os.cpu_count(),
            "cores_available": usable, "platform": platform.platform(),
            "python": platform.python_version(), "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
            "ATEN_CPU_CAPABILITY": os.environ.get("ATEN_CPU_CAPABILITY"),
            "load_avg_start": list(os.getloadavg())}
    for dist in ("mujoco", "torch", "numpy"):
        v = _version(dist)
        if v is not None:
            info[dist] = v
    info.update(extra)
    return info
