"""fedetr: keypoint detection and tracking from image frames fused with event streams."""

import os
import sys

# Two OpenMP pools share the CPU in one process: torch's and numba's (the event simulator). With
# the default busy-waiting, idle threads of one pool spin on the cores the other needs: measured on
# the 2-core development VM, a training step took 18.9 s instead of 1.7 s and a network forward
# 4.3 s instead of 2.7 s. Passive waiting avoids that; it must be set before the OpenMP runtime
# starts, i.e. before torch is imported. A value the user has set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _keep_freed_memory() -> None:
    """Keep freed heap memory for reuse instead of handing it back to the OS (glibc only).

    glibc serves blocks above its mmap threshold (128 KiB, adapting up to 32 MiB) with fresh
    mmaps and trims the heap top when more than 128 KiB is free, so every large tensor of every
    network step is page-faulted in again: on the 2-core VM a 346x260 step took 1191 ms instead
    of 1040 ms (``benchmarks/bench_network.py``). Here no block comes from mmap and trimming is off,
    so large tensors are reused from the heap, and a long run's resident memory stays at its peak.
    (With the threshold at its 32 MiB maximum, as until the twenty-sixth session, the 50 MB
    features of a 346x260 step were still mapped afresh on most runs: 24 600 - 63 400 page faults
    per step, as ``benchmarks/bench_network.py`` prints them.) ``FEDETR_MALLOC_TUNING=0`` leaves
    glibc as is.
    """
    if os.environ.get("FEDETR_MALLOC_TUNING", "1") == "0" or not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl)
        return
    m_trim_threshold, m_top_pad, m_mmap_max = -1, -2, -4
    mallopt(m_mmap_max, 0)  # no block from mmap: blocks above 32 MiB, too, are reused from the heap
    mallopt(m_trim_threshold, -1)  # never trim
    mallopt(m_top_pad, 512 << 20)  # grow the heap in big steps


_keep_freed_memory()

from fedetr.errors import FedetrError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["FedetrError", "__version__", "load_model"]


def load_model(path=None, *, fast=True, device="cpu"):
    """:func:`fedetr.nn.checkpoint.load_model`, imported on first use so that ``import fedetr`` stays torch-free."""
    from fedetr.nn.checkpoint import load_model as _load_model

    return _load_model(path, fast=fast, device=device)
