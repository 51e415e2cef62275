"""The allocator setting of every ``entl`` command: freed memory stays in the heap for reuse."""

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
