"""``import fedetr``: the process-wide settings it makes (glibc's allocator)."""

import os
import platform
import subprocess
import sys

import pytest

_HEAP_SCRIPT = """
import ctypes, resource, torch
from fedetr.nn import FeDeTr

torch.manual_seed(0)
model = FeDeTr().eval().fuse()
frame, voxel = torch.rand(1, 1, 260, 346), torch.rand(1, 10, 260, 346)
faults = []
with torch.no_grad():
    for _ in range(5):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        model(frame, voxel)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]

mallinfo2 = ctypes.CDLL(None).mallinfo2
mallinfo2.restype = MallInfo2
mapped = mallinfo2().hblkhd
block = torch.empty(1 << 28)  # 1 GiB, more than the heap has free: glibc's default maps it
print(mallinfo2().hblkhd - mapped >= 1 << 30, *faults[1:])
"""


def _glibc_at_least(version: tuple[int, int]) -> bool:
    name, found = platform.libc_ver()
    return name == "glibc" and tuple(int(n) for n in found.split(".")[:2]) >= version


@pytest.mark.skipif(not _glibc_at_least((2, 33)), reason="mallopt and mallinfo2 are glibc's (2.33 or later)")
def test_import_makes_glibc_reuse_large_blocks_from_the_heap():
    # By default glibc maps each block above its mmap threshold (32 MiB at most) afresh and unmaps
    # it when freed, so the 50 MB features of a 346x260 fused step were faulted in again, page by
    # page, at every step. `import fedetr` turns mapping off: a large block comes from the heap, and
    # once the heap has grown to the steps' peak (2 - 3 steps) a step reuses freed memory as it is.
    def run(**env: str) -> tuple[bool, list[int]]:
        result = subprocess.run([sys.executable, "-c", _HEAP_SCRIPT], capture_output=True, text=True, check=True,
                                env={**os.environ, **env})
        mapped, *faults = result.stdout.split()
        return mapped == "True", [int(n) for n in faults]

    mapped, _ = run(FEDETR_MALLOC_TUNING="0")
    assert mapped
    mapped, faults = run()
    assert not mapped
    assert min(faults) < 500
