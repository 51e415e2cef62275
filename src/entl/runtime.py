"""Process-wide settings the ``entl`` commands apply at start-up.

:func:`keep_freed_memory`: glibc gives large freed blocks back to the kernel (``munmap`` above
its mmap threshold, heap trimming below it), so each training step's fresh activation tensors
fault in every page again. On this kind of CPU that costs a few milliseconds per 10 MB tensor:
a third of an ``entl-50m`` bf16 step went to page faults (`entl bench train`). Keeping freed
memory in the heap (as jemalloc or tcmalloc would) removes them; resident memory stays at
its peak instead of shrinking between steps.
"""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
MMAP_THRESHOLD_MAX = 32 << 20  # glibc's upper bound on 64-bit: blocks above it are still mmapped


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed blocks up to 32 MB for reuse; False where there is no glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX)) and bool(
            libc.mallopt(M_TRIM_THRESHOLD, ctypes.c_int(2 ** 31 - 1)))
    except (OSError, AttributeError):  # another C library (musl): leave it as it is
        return False
