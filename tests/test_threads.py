"""numba parallel kernels beside torch: torch's thread count is what they run on and what stays."""

import os
import subprocess
import sys

import numba
import pytest
import torch

from fedetr.nn.cpu_kernels import two_channel_attention
from fedetr.nn.deform import deform_conv2d


def test_compiled_kernels_run_on_torchs_thread_count_and_leave_it_alone():
    before = torch.get_num_threads()
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 4, 9, 11, generator=g)
    offset = torch.randn(1, 18, 9, 11, generator=g)
    weight = torch.randn(3, 4, 3, 3, generator=g)
    q = torch.randn(1, 2, 30, 2, generator=g)
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():
                deform_conv2d(x, offset, weight)
                two_channel_attention(q, q, q)
            assert torch.get_num_threads() == threads
            assert numba.get_num_threads() == threads  # what the last parallel loop ran on
    finally:
        torch.set_num_threads(before)


_CONCURRENT_CALLS = """
from concurrent.futures import ThreadPoolExecutor
import numba, torch
from fedetr.nn.cpu_kernels import two_channel_attention
g = torch.Generator().manual_seed(1)
queries = [torch.randn(1, 2, 2000, 2, generator=g) for _ in range(4)]
expected = [two_channel_attention(q, q, q) for q in queries]
with ThreadPoolExecutor(4) as pool:
    results = list(pool.map(lambda q: two_channel_attention(q, q, q), queries * 5))
assert all(torch.equal(got, expected[i % 4]) for i, got in enumerate(results))
print(numba.threading_layer())
"""


@pytest.mark.parametrize("layer", ["default", "workqueue"])
def test_kernels_called_from_several_python_threads_give_each_caller_its_result(layer):
    # numba's workqueue layer (no OpenMP, no TBB installed) aborts the whole process on
    # concurrent launches unless they take turns.
    env = dict(os.environ)
    if layer == "workqueue":
        env["NUMBA_THREADING_LAYER"] = "workqueue"
    done = subprocess.run([sys.executable, "-c", _CONCURRENT_CALLS], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    if layer == "workqueue":
        assert done.stdout.split()[-1] == "workqueue"
