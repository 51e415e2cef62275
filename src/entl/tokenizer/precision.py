"""Choosing and entering bf16 autocast: AMX CPUs and bf16-capable GPUs run convolutions
several times faster in bf16; elsewhere bf16 is emulated and slower, so ``auto`` picks fp32.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

from entl.errors import check_choice

PRECISIONS = ("auto", "fp32", "bf16")


@functools.lru_cache(maxsize=None)
def cpu_has_amx_bf16() -> bool:
    try:
        return "amx_bf16" in Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: assume no AMX rather than guess
        return False


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """``auto`` -> ``bf16`` where it is fast on ``device``, else ``fp32``."""
    check_choice("precision", precision, PRECISIONS)
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and cpu_has_amx_bf16() else "fp32"


def autocast(device: torch.device | str, precision: str):
    """Autocast context for a resolved precision (disabled for fp32)."""
    device = torch.device(device)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")
