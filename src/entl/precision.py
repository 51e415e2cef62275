"""Choosing and entering bf16 autocast.

CPUs with AMX or AVX512-BF16 and bf16-capable GPUs run matmuls and convolutions several times
faster in bf16. Elsewhere (e.g. AVX2-only CPUs) PyTorch emulates bf16, and a bf16 matmul runs
tens of times *slower* than fp32, so ``auto``, the default of every ``--precision``, picks fp32
there. Run configs record the resolved value, never ``auto``.
"""

from __future__ import annotations

import functools
import sys
from typing import TYPE_CHECKING

from entl.errors import check_choice

if TYPE_CHECKING:  # torch is imported where used, so CLI parsers can import this module cheaply
    import torch

PRECISIONS = ("auto", "fp32", "bf16")
PRECISION_HELP = ("auto: bf16 where the device runs it natively (AMX / AVX512-BF16 CPUs, bf16 GPUs), "
                  "else fp32")


@functools.cache
def cpu_has_native_bf16() -> bool:
    """True where the CPU has bf16 matmul instructions (Linux ``/proc/cpuinfo`` flags)."""
    from entl.machine import _cpuinfo, cpu_bf16

    return cpu_bf16(_cpuinfo()[1]) is not None  # not Linux: no flags, so emulated rather than a guess


def resolve_device(device: str | torch.device) -> torch.device:
    """``auto`` -> ``cuda`` when available, else ``cpu``; a device this machine lacks is refused."""
    import torch

    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        out = torch.device(device)
    except RuntimeError:
        raise ValueError(f"unknown --device {device!r}; valid: auto, cpu, cuda, cuda:N") from None
    if out.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: this machine has no CUDA GPU that torch can use; "
                         "use --device cpu (or auto)")
    if out.type not in ("cpu", "cuda"):
        raise ValueError(f"--device {device}: ENTL runs on cpu or cuda; use --device auto")
    return out


def native_bf16(device: str | torch.device) -> bool:
    import torch

    device = resolve_device(device)
    if device.type == "cuda":  # Ampere (8.x) and later; older cards emulate it (is_bf16_supported says True)
        return torch.cuda.get_device_properties(device).major >= 8
    return device.type == "cpu" and cpu_has_native_bf16()


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """``auto`` -> ``bf16`` where it is fast on ``device``, else ``fp32``."""
    check_choice("precision", precision, PRECISIONS)
    if precision != "auto":
        return precision
    return "bf16" if native_bf16(device) else "fp32"


def warn_if_emulated(precision: str, device: str | torch.device) -> bool:
    """Say on stderr when bf16 was asked for (or kept by a resumed run) where it is emulated."""
    if precision != "bf16" or native_bf16(device):
        return False
    print(f"entl: warning: bf16 on {resolve_device(device)}, which has no native bf16: each step runs many "
          "times slower than in fp32 (--precision fp32 or auto; a resumed run keeps its precision)", file=sys.stderr)
    return True


def autocast(device: str | torch.device, precision: str):
    """Autocast context for a resolved precision (disabled for fp32)."""
    import torch

    check_choice("precision", precision, ("fp32", "bf16"))
    return torch.autocast(resolve_device(device).type, dtype=torch.bfloat16, enabled=precision == "bf16")
