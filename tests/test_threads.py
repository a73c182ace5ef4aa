"""numba parallel kernels beside torch: torch's thread count is what they run on and what stays."""

import numba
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
