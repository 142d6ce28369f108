"""model: SunnyParking and its baselines, their training, open-loop metrics and closed-loop evaluation.

Importing this package pins torch's CPU kernels to AVX2 (:func:`pin_cpu_isa`), so that a training gives
the same weights bit for bit on every x86-64 CPU with AVX2, AVX-512 or not (measured: one epoch of
``cpu/transfuser`` on the 562 set gives val L2 1.2695 m with the AVX-512 kernels an AVX-512 CPU picks,
1.2431 m with AVX2, the figure of an AVX2-only machine; docs/results.md).
"""

from __future__ import annotations

import os
import platform

ISA_VARS = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}


def _has_avx2() -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        return False
    return " avx2" in flags and " fma" in flags


def pin_cpu_isa(environ=os.environ) -> dict:
    """Ask torch (ATen, oneDNN, MKL) for AVX2 kernels on a CPU that has AVX2, unless the user set any of
    :data:`ISA_VARS` or ``PARKSIM_NATIVE_ISA=1`` (the CPU's widest kernels: faster on some machines, and
    another rounding). Takes effect only before torch's first CPU operation. Returns what it set."""
    if environ.get("PARKSIM_NATIVE_ISA") == "1" or any(k in environ for k in ISA_VARS) or not _has_avx2():
        return {}
    environ.update(ISA_VARS)
    return dict(ISA_VARS)


pin_cpu_isa()
