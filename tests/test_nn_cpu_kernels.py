"""The compiled small-head attention against exact softmax attention, and its dispatch."""

import pytest
import torch
import torch.nn.functional as F

from fedetr.nn import model
from fedetr.nn.cpu_kernels import MAX_HEAD_DIM, small_head_attention


def _exact(q, k, v):
    """Float64 softmax attention, the reference."""
    q, k, v = (t.double() for t in (q, k, v))
    scores = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
    return (scores.softmax(-1) @ v).float()


@pytest.mark.parametrize("b, heads, length, keys, d, spread", [
    (1, 8, 1000, 42, 2, 1.0),   # the released block's shape (smaller map)
    (2, 3, 257, 37, 3, 2.0),    # batch > 1, odd sizes
    (1, 2, 64, 1, MAX_HEAD_DIM, 1.0),  # one key: weights are exactly 1
    (1, 1, 1, 5, 1, 4.0),       # one row: a single band
])
def test_matches_exact_attention(b, heads, length, keys, d, spread):
    g = torch.Generator().manual_seed(length)
    q, k, v = (torch.randn(b, heads, n, d, generator=g) * s
               for n, s in ((length, spread), (keys, spread), (keys, 1.0)))
    out = small_head_attention(q, k, v)
    torch.testing.assert_close(out, _exact(q, k, v), atol=2e-6, rtol=1e-5)
    torch.testing.assert_close(out, F.scaled_dot_product_attention(q, k, v), atol=1e-5, rtol=1e-5)


def test_loose_shift_bound_falls_back_to_the_true_maximum():
    # Keys (+A, -A), (-A, +A), (1, 1): for q = (1, 1) the per-channel bound is 2A / sqrt(2) while
    # the scores are 0, 0, sqrt(2), so every exp(score - bound) underflows to the clamp and the
    # weights would come out equal; the true maximum gives the exact softmax.
    a = 80.0
    k = torch.tensor([[a, -a], [-a, a], [1.0, 1.0]]).view(1, 1, 3, 2)
    v = torch.tensor([[1.0, 2.0], [3.0, 6.0], [-4.0, 5.0]]).view(1, 1, 3, 2)
    q = torch.ones(1, 1, 3, 2)
    out = small_head_attention(q, k, v)
    torch.testing.assert_close(out, _exact(q, k, v), atol=1e-6, rtol=1e-6)
    assert not torch.allclose(out, v.mean(dim=2, keepdim=True).expand_as(out), atol=0.1)


def test_large_scores_stay_accurate():
    g = torch.Generator().manual_seed(3)
    q, k, v = (torch.randn(1, 2, 300, 2, generator=g) * s for s in (30.0, 30.0, 1.0))
    k = k[:, :, :40]
    v = v[:, :, :40]
    torch.testing.assert_close(small_head_attention(q, k, v), _exact(q, k, v), atol=1e-4, rtol=1e-4)


def test_attention_dispatch_keeps_autograd_and_large_heads_on_sdpa():
    g = torch.Generator().manual_seed(4)
    q, k, v = (torch.randn(1, 2, 20, 2, generator=g, requires_grad=True) for _ in range(3))
    out = model.attention(q, k, v, "sdpa")
    assert out.grad_fn is not None  # training goes through torch's differentiable SDPA
    out.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()
    with torch.no_grad():
        fast = model.attention(q, k, v, "sdpa")
        wide = torch.randn(1, 2, 20, MAX_HEAD_DIM + 1, generator=g)
        torch.testing.assert_close(model.attention(wide, wide, wide, "sdpa"),
                                   F.scaled_dot_product_attention(wide, wide, wide))
    torch.testing.assert_close(fast, out.detach(), atol=1e-6, rtol=1e-5)
