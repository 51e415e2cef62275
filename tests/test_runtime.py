"""The allocator settings: every ``entl`` command keeps freed memory in the heap for reuse; the
benchmark returns it to the kernel while it measures a step's memory."""

import ctypes
import platform

import pytest
import torch

from entl.runtime import keep_freed_memory

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


@glibc
def test_allocator_keeps_freed_memory_on_glibc():
    assert keep_freed_memory()


@glibc
def test_blocks_above_the_mmap_threshold_come_from_the_heap():
    """A 64 MB tensor (above glibc's largest mmap threshold) is not mmapped: an mmapped block
    goes back to the kernel when freed, and the next one faults in every page again."""
    libc = ctypes.CDLL("libc.so.6")
    if not hasattr(libc, "mallinfo2"):
        pytest.skip("glibc older than 2.33")
    libc.mallinfo2.restype = _MallInfo2
    assert keep_freed_memory()
    before = libc.mallinfo2().hblkhd
    x = torch.ones(16 << 20)  # 64 MB
    assert libc.mallinfo2().hblkhd - before < 8 << 20
    del x


@glibc
def test_returning_freed_memory_lets_resident_memory_fall_back():
    """For measuring: after ``return_freed_memory`` a freed 40 MB tensor leaves resident memory
    at once, where ``keep_freed_memory`` keeps it (run in a child: the setting is process-wide)."""
    import subprocess
    import sys

    code = """
import resource, torch
from entl.runtime import keep_freed_memory, return_freed_memory
def rss():
    return int(open('/proc/self/statm').read().split()[1]) * resource.getpagesize()
for mode in (return_freed_memory, keep_freed_memory):
    assert mode()
    before = rss()
    x = torch.ones(10 << 20)  # 40 MB, every page touched
    held = rss() - before
    del x
    print(mode.__name__, held >> 20, (rss() - before) >> 20)
"""
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
    returned, kept = dict(zip(out[0::3], zip(out[1::3], out[2::3]))).values()
    assert int(returned[0]) >= 38 and int(returned[1]) < 4  # back to where it was
    assert int(kept[0]) >= 38 and int(kept[1]) >= 38        # still resident for the next step
