"""Running numba ``parallel=True`` kernels beside torch on one OpenMP runtime.

numba's OpenMP threading layer and torch (pip wheels: GNU OpenMP) load the same ``libgomp``, so a
numba parallel loop runs on the same worker threads that torch's last operator left spinning: no
second pool competes for the cores. (Python threads running ``nogil`` kernels did compete: after
every torch matmul, torch's idle OpenMP workers spin for a while, and the deformable
convolution's gather-then-matmul bands alternated with them 99 times per interval.)
"""

from __future__ import annotations

import sys
import threading

import numba

_LAUNCH = threading.Lock()
"""One parallel launch at a time: numba's fallback "workqueue" layer (where no OpenMP or TBB is
installed) aborts the process when two Python threads launch kernels at once."""


def run_parallel(kernel, *args):
    """Call a numba ``parallel=True`` kernel on torch's thread count, and leave torch's as it was.

    Launching numba's pool sets the caller's OpenMP thread count to numba's own (every core by
    default), and torch then ran on that too: one simulator call turned ``torch.set_num_threads(1)``
    into 2 threads, so a training configured for one thread ran its backward on two and a resume no
    longer matched bit for bit. Where nothing has imported torch, numba keeps its own count.
    Launches from several Python threads take turns. Returns what the kernel returns.
    """
    torch = sys.modules.get("torch")
    with _LAUNCH:
        if torch is None:
            return kernel(*args)
        threads = torch.get_num_threads()
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        try:
            return kernel(*args)
        finally:
            torch.set_num_threads(threads)
