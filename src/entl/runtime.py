"""Process-wide settings the ``entl`` commands apply at start-up.

:func:`keep_freed_memory`: glibc gives large freed blocks back to the kernel (``munmap`` above
its mmap threshold, heap trimming below it), so each training step's fresh activation tensors
fault in every page again. On this kind of CPU that costs a few milliseconds per 10 MB tensor:
a third of an ``entl-50m`` bf16 step went to page faults (`entl bench train`). Keeping freed
memory in the heap (as jemalloc or tcmalloc would) removes them; resident memory stays at
its peak instead of shrinking between steps.

Blocks above glibc's largest mmap threshold (32 MB) would still be mmapped afresh each time,
and ``entl-50m`` at batch 8 has such tensors (a 10,800 × 2048 MLP activation is 44 MB): the
maximum number of mmapped blocks is therefore set to 0, so they too come from the heap and are
reused. glibc still maps memory when the heap cannot grow, so nothing fails for want of it.

:func:`return_freed_memory` is the opposite, for measuring memory: resident memory then
follows the memory in use, so a step's peak resident memory above what it held before is the
memory the step itself needed.
"""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_MMAP_MAX = -1, -3, -4  # glibc's mallopt parameters
MMAP_THRESHOLD_MAX = 32 << 20  # glibc's upper bound on 64-bit: blocks above it are still mmapped


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed blocks of any size for reuse; False where there is no glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return (bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX))
                and bool(libc.mallopt(M_TRIM_THRESHOLD, ctypes.c_int(2 ** 31 - 1)))
                and bool(libc.mallopt(M_MMAP_MAX, 0)))
    except (OSError, AttributeError):  # another C library (musl): leave it as it is
        return False


def return_freed_memory() -> bool:
    """Tell glibc's malloc to map every block of 64 kB or more on its own and unmap it when freed
    (a fixed threshold: glibc's own rises as blocks are freed); False where there is no glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return (bool(libc.mallopt(M_MMAP_THRESHOLD, 64 << 10))
                and bool(libc.mallopt(M_TRIM_THRESHOLD, 128 << 10))
                and bool(libc.mallopt(M_MMAP_MAX, 1 << 20)))
    except (OSError, AttributeError):
        return False
