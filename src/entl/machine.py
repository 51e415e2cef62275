"""What machine a run, a benchmark or a study invocation ran on.

Timings mean little without it: the same 2-core CPU machine kind has come as an Intel Xeon with
AMX, an AMD EPYC with AVX512-BF16 and an AMD EPYC with AVX2 only, and the same stage took up to
3x longer on one than on another. Run configs, benchmark JSON, demo timings and each study
invocation record :func:`describe`'s dict, so a figure can be read against its machine.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def _cpuinfo() -> tuple[str | None, set[str]]:
    """The CPU's model name and flags from Linux's ``/proc/cpuinfo`` (None and {} elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None, set()
    model, flags = None, set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model is None:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    return model, flags


def cpu_bf16(flags: set[str]) -> str | None:
    """The CPU's bf16 matmul instructions: ``amx`` (AMX tiles), ``avx512_bf16``, or None (emulated)."""
    if "amx_bf16" in flags:
        return "amx"
    if "avx512_bf16" in flags:
        return "avx512_bf16"
    return None


def cores() -> int:
    """CPU cores this process may run on (its affinity mask, where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def describe() -> dict:
    """``cpu`` (model name), ``cores``, ``cpu_bf16``, ``gpu`` (None without CUDA), ``torch``, ``python``."""
    import torch

    model, flags = _cpuinfo()
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": model or platform.processor() or platform.machine(), "cores": cores(),
            "cpu_bf16": cpu_bf16(flags), "gpu": gpu, "torch": torch.__version__,
            "python": platform.python_version()}


def summary(machine: dict | None) -> str:
    """One line for tables and logs: ``AMD EPYC, 2 cores, avx512_bf16`` (``not recorded`` for None)."""
    if not machine:
        return "not recorded"
    parts = [str(machine.get("cpu") or "unknown CPU"), f"{machine.get('cores', '?')} cores",
             machine.get("cpu_bf16") or "no native bf16"]
    if machine.get("gpu"):
        parts.append(str(machine["gpu"]))
    return ", ".join(parts)
