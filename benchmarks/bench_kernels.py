"""The fast path's hand-written CPU kernels against the library operators they replace.

    .venv/bin/python benchmarks/bench_kernels.py [--size 260x346] [--threads 1 2] [--repeats 3]

At the released network's shapes for one interval:

* attention: ``[1, 8, H*W, 2]`` queries against ``[1, 8, (H/16)*(W/16), 2]`` keys (the CMT block's
  spatial reduction), :func:`fedetr.nn.cpu_kernels.two_channel_attention` (its expansion over
  cells of query space, and its direct loop) against torch's ``scaled_dot_product_attention``; the
  queries vary smoothly over the map, as the query conv's do (a random 1/16-scale map, bilinearly
  upsampled, in channels-last memory), the keys are random;
* deformable convolution: the nine 3x3 propagation steps,
  :func:`fedetr.nn.deform.deform_conv2d` against ``torchvision.ops.deform_conv2d``, at the released
  width (14 channels: our column gather and band matmul) and at the 16 channels a fused model pads
  them to (:meth:`fedetr.nn.model.MotionAwareHead.widen_propagation`; our fused-taps kernel);
* ConvLSTM update: :func:`fedetr.nn.cpu_kernels.lstm_residual_step` (with the input gates' ReLU and
  the gates' sum) against the torch cell (:func:`fedetr.nn.model.lstm_cell` after the same ReLU and sum,
  plus the residual) on the released 16-channel state, channels-last;
* the output head's tail: :func:`fedetr.nn.cpu_kernels.grouped_conv_relu_logits` against its three
  torch layers (3x3 conv of 10 groups of 14 channels, ReLU, grouped 1x1 conv to 10 logits), channels-last;
* the IRFFN: :func:`fedetr.nn.cpu_kernels.inverted_residual_ffn` (one pass) against its torch layers (1x1
  conv to 64 channels, GELU, eval BN, depthwise 3x3, GELU, BN, residual, 1x1 conv) on a 16-channel map;
* the CMT block's norms: :func:`fedetr.nn.cpu_kernels.layer_norm_chain` three times (two LayerNorms,
  then sum + LayerNorm twice) against torch's four LayerNorms and two sums on its 16-channel map.
* the offset predictors' grouped conv: :func:`fedetr.nn.cpu_kernels.grouped_conv3x3_planar` against
  oneDNN's ``conv2d`` (63 channels in 9 groups to 162 offsets, 3x3), channels-last input.
* the dense 3x3 convs by Winograd F(2x2, 3x3): :func:`fedetr.nn.cpu_kernels.winograd_conv3x3` against oneDNN's
  ``conv2d`` at the motion conv's shape (36 channels to 63), the ConvLSTM gates' (16 to 64), the static conv's
  (16 to 16) and the frame projection's (8 to 32, which stays with oneDNN: below 16 inputs), channels-last;
* the network's input check: :meth:`fedetr.nn.model.FeDeTr.check_inputs` (one sum per input)
  against ``torch.isfinite(t).all()`` of the frame and the voxel grid.

Prints the best of ``--repeats`` wall times (ms) per thread count and the largest difference of
the outputs. Inputs are seeded random tensors (offsets of a few pixels, as the network predicts).
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F
import torchvision

from fedetr.nn.cpu_kernels import (grouped_conv3x3_planar, grouped_conv_relu_logits, inverted_residual_ffn,
                                  layer_norm_chain, lstm_residual_step, two_channel_attention, winograd_conv3x3,
                                  winograd_kernel)
from fedetr.nn.deform import deform_conv2d
from fedetr.nn.model import FeDeTr, InvertedResidualFFN, _batch_norm_affine, channel_layer_norm, lstm_cell

STEPS = 9
"""Deformable propagation steps per interval (N - 1 heatmaps)."""


def best_ms(fn, repeats: int) -> float:
    fn()  # compilation / cache load, not timed
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="260x346", help="HxW")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    g = torch.Generator().manual_seed(0)
    coarse = torch.randn(1, 16, h // 16 + 1, w // 16 + 1, generator=g) * 1.5
    q = (F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=True)
         .permute(0, 2, 3, 1).reshape(1, h * w, 8, 2).transpose(1, 2))  # the network's layout
    k = torch.randn(1, 8, (h // 16) * (w // 16), 2, generator=g)
    v = torch.randn(1, 8, (h // 16) * (w // 16), 2, generator=g)
    offset = torch.randn(1, 18, h, w, generator=g) * 2  # planar, as the fused offset conv writes them
    steps = {}
    for channels in (14, 16):
        x = torch.randn(1, channels, h, w, generator=g).contiguous(memory_format=torch.channels_last)
        steps[channels] = (x, torch.randn(channels, channels, 3, 3, generator=g) * 0.1)
    input_gates, hidden_gates, cell, fused = (
        torch.randn(1, n, h, w, generator=g).contiguous(memory_format=torch.channels_last) for n in (64, 64, 16, 16))

    tail_input = torch.randn(1, 140, h, w, generator=g).contiguous(memory_format=torch.channels_last)
    tail = (torch.randn(140, 14, 3, 3, generator=g) * 0.1, torch.randn(140, generator=g),
            torch.randn(10, 14, 1, 1, generator=g), torch.randn(10, generator=g))

    def torch_tail():
        return F.conv2d(F.conv2d(tail_input, tail[0], tail[1], padding=1, groups=10).relu_(), tail[2], tail[3],
                        groups=10)

    torch.manual_seed(0)
    ffn = InvertedResidualFFN(16, 4).eval()
    for norm in (ffn.expand[2], ffn.depthwise[2], ffn.project.norm):  # statistics away from the identity
        norm.running_mean.normal_(generator=g)
        norm.running_var.uniform_(0.5, 2, generator=g)
    ffn.project.fold()
    ffn_in = torch.randn(1, 16, h, w, generator=g).contiguous(memory_format=torch.channels_last) * 2
    ffn_args = ((ffn.expand[0].weight, ffn.expand[0].bias), _batch_norm_affine(ffn.expand[2]),
                (ffn.depthwise[0].weight, ffn.depthwise[0].bias), _batch_norm_affine(ffn.depthwise[2]),
                (ffn.project.conv.weight, ffn.project.conv.bias))
    ffn.to(memory_format=torch.channels_last)

    def torch_ffn():
        return ffn(ffn_in)

    def our_ffn():
        return inverted_residual_ffn(ffn_in, *ffn_args)

    cmt_map, attn_out, ffn_out = (torch.randn(1, 16, h, w, generator=g).contiguous(memory_format=torch.channels_last)
                                  for _ in range(3))
    cmt_norms = [(torch.rand(16, generator=g) + 0.5, torch.randn(16, generator=g), 1e-5) for _ in range(4)]

    def torch_norms():
        x = channel_layer_norm(cmt_map, *cmt_norms[0])
        channel_layer_norm(x, *cmt_norms[1])
        x = x + attn_out
        channel_layer_norm(x, *cmt_norms[2])
        return channel_layer_norm(x + ffn_out, *cmt_norms[3])

    def our_norms():
        x, _ = layer_norm_chain(cmt_map, None, cmt_norms[:2])
        x, _ = layer_norm_chain(x, attn_out, cmt_norms[2:3])
        return layer_norm_chain(x, ffn_out, cmt_norms[3:], keep_sum=False)[0]

    motion = torch.randn(1, 63, h, w, generator=g).contiguous(memory_format=torch.channels_last)
    offsets_conv = ((torch.randn(162, 7, 3, 3, generator=g) * 0.1).contiguous(memory_format=torch.channels_last),
                    torch.randn(162, generator=g))

    def torch_offsets():
        return F.conv2d(motion, *offsets_conv, padding=1, groups=9)

    dense = {}  # (inputs, outputs) -> (x, weight, bias, transformed kernel)
    for cin, cout in ((36, 63), (16, 64), (16, 16), (8, 32)):
        weight = (torch.randn(cout, cin, 3, 3, generator=g) * 0.1).contiguous(memory_format=torch.channels_last)
        dense[cin, cout] = (torch.randn(1, cin, h, w, generator=g).contiguous(memory_format=torch.channels_last),
                            weight, torch.randn(cout, generator=g), winograd_kernel(weight))

    checked = FeDeTr()
    frame, voxel = torch.rand(1, 1, h, w, generator=g), torch.randn(1, 10, h, w, generator=g)

    def isfinite_check():
        return [bool(torch.isfinite(t).all()) for t in (frame, voxel)]

    def torch_lstm():
        hidden, c = lstm_cell(input_gates.relu() + hidden_gates, cell)
        return fused + hidden, hidden, c

    with torch.no_grad():
        lstm_diff = max((a - b).abs().max() for a, b in zip(lstm_residual_step(input_gates, hidden_gates, cell, fused), torch_lstm()))
        attn_diff = " / ".join(f"{(two_channel_attention(q, k, v, expansion=e) - exact).abs().max():.1e}"
                               for exact in [F.scaled_dot_product_attention(q.double(), k.double(), v.double())]
                               for e in (True, False))
        # 14 channels: the column gather (float64 corners); 16: the fused taps (float32, as torchvision's)
        deform_diff = " / ".join(f"{(deform_conv2d(x, offset, weight) - tv).abs().max():.1e}" for x, weight in steps.values()
                                 for tv in [torchvision.ops.deform_conv2d(x, offset, weight, padding=(1, 1))])
        print(f"{w}x{h}: attention {q.shape[2]} queries x {k.shape[2]} keys x 8 heads; {STEPS} deformable steps")
        tail_diff = (grouped_conv_relu_logits(tail_input, *tail) - torch_tail()).abs().max()
        ffn_diff = (our_ffn() - torch_ffn()).abs().max()
        norms_diff = (our_norms() - torch_norms()).abs().max()
        offsets_diff = (grouped_conv3x3_planar(motion, *offsets_conv) - torch_offsets()).abs().max()
        dense_diff = max((winograd_conv3x3(x, kernel, bias, weight.shape[0]) - F.conv2d(x, weight, bias, padding=1))
                         .abs().max() for x, weight, bias, kernel in dense.values())
        print(f"largest difference (from float64 / torch float32): attention (expansion / direct) {attn_diff}, deformable (14 / 16 channels) {deform_diff}, ConvLSTM {lstm_diff:.1e}, "
              f"output tail {tail_diff:.1e}, IRFFN {ffn_diff:.1e}, CMT norms {norms_diff:.1e}, "
              f"offsets conv {offsets_diff:.1e}, Winograd 3x3 {dense_diff:.1e}")
        print("| threads | attention: expansion / direct loop / SDPA ms | 9 deformable steps, 14 channels: ours / torchvision ms "
              "| 16 channels: ours / torchvision ms | ConvLSTM update: ours / torch ms | output tail: ours / torch ms "
              "| IRFFN: ours / torch ms | CMT norms: ours / torch ms "
              "| offsets conv: ours / oneDNN ms | 3x3 36 -> 63, 16 -> 64, 16 -> 16, 8 -> 32: Winograd / oneDNN ms "
              "| input check: ours / isfinite ms |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for threads in args.threads:
            torch.set_num_threads(threads)
            expanded = best_ms(lambda: two_channel_attention(q, k, v), args.repeats)
            direct = best_ms(lambda: two_channel_attention(q, k, v, expansion=False), args.repeats)
            sdpa = best_ms(lambda: F.scaled_dot_product_attention(q, k, v), args.repeats)
            row = f"| {threads} | {expanded:.1f} / {direct:.0f} / {sdpa:.0f} |"
            for x, weight in steps.values():
                ours = best_ms(lambda: [deform_conv2d(x, offset, weight) for _ in range(STEPS)], args.repeats)
                tv = best_ms(lambda: [torchvision.ops.deform_conv2d(x, offset, weight, padding=(1, 1))
                                      for _ in range(STEPS)], args.repeats)
                row += f" {ours:.0f} / {tv:.0f} |"
            ours_lstm = best_ms(lambda: lstm_residual_step(input_gates, hidden_gates, cell, fused), args.repeats)
            ours_tail = best_ms(lambda: grouped_conv_relu_logits(tail_input, *tail), args.repeats)
            print(row + f" {ours_lstm:.1f} / {best_ms(torch_lstm, args.repeats):.1f} |"
                  f" {ours_tail:.1f} / {best_ms(torch_tail, args.repeats):.1f} |"
                  f" {best_ms(our_ffn, args.repeats):.1f} / {best_ms(torch_ffn, args.repeats):.1f} |"
                  f" {best_ms(our_norms, args.repeats):.1f} / {best_ms(torch_norms, args.repeats):.1f} |"
                  f" {best_ms(lambda: grouped_conv3x3_planar(motion, *offsets_conv), args.repeats):.1f}"
                  f" / {best_ms(torch_offsets, args.repeats):.1f} |"
                  + ",".join(f" {best_ms(lambda: winograd_conv3x3(x, kernel, bias, weight.shape[0]), args.repeats):.1f}"
                             f" / {best_ms(lambda: F.conv2d(x, weight, bias, padding=1), args.repeats):.1f}"
                             for x, weight, bias, kernel in dense.values()) + " |"
                  f" {best_ms(lambda: checked.check_inputs(frame, voxel), args.repeats):.2f}"
                  f" / {best_ms(isfinite_check, args.repeats):.2f} |")


if __name__ == "__main__":
    main()
