"""The FE-DeTr network (Wang, Chen et al., ICRA 2024) in one file: :class:`FeDeTr`.

Layer by layer it is the released ``FrameEventNet`` (shared/spec/network.md (a)), with our own
module names (``fedetr.nn.checkpoint`` maps the release's keys onto them)::

    frame [B,1,H,W] --frame_encoder--> 8 ch ---.
                                                 fusion (cross gating, CMT attention) --> F 16 ch
    voxel [B,10,H,W] --event_encoder--> E 36 ch -'                                        |
                      |                                              head.recurrent (ConvLSTM, F + h)
                      |                                              head.static --> S 14 ch
                      '--> head.motion --> M 63 ch --> head.offsets --> 9 offset maps
                 S --deform 0--> D0 --deform 1--> ... --> D8   (offsets of step i from M[63-7(i+1):63-7i])
                 [D8, ..., D0, S] --SE--> grouped output head --> logits [B,10,H,W]

Output channel ``N - 1`` is the end of the event window (the frame instant), channel 0 the oldest
instant. The network returns logits: apply the sigmoid outside. It is recurrent: the ConvLSTM state
lives in the module, is zero at the first call, and is kept across calls until
:meth:`FeDeTr.reset_state`. Random initialisation follows the release's rules (CMT block: normal
conv init; deformable convs: kaiming-uniform(relu); the rest PyTorch defaults), so seeding with
``torch.manual_seed`` makes it reproducible.

Two implementation switches do not change the function, only the speed (:class:`FeDeTrConfig`):
``deform`` ("gather": :func:`fedetr.nn.deform.deform_conv2d`, multithreaded, any device;
"torchvision": ``torchvision.ops.deform_conv2d`` as the release) and ``attention`` ("sdpa":
``scaled_dot_product_attention``; "matmul": the release's explicit softmax(QKᵀ)). :meth:`FeDeTr.fuse`
turns an eval model into the fast inference form (BN folded, offset predictors fused).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval, fuse_conv_bn_weights

from fedetr.errors import ModelInputError
from fedetr.nn.cpu_kernels import (KERNEL_HEAD_DIM, LANES, compiled_kernel_applies, concat_leading_channels,
                                   coarse_bottleneck, grouped_conv1x1_relu, grouped_conv3x3_planar,
                                   grouped_conv_relu_logits, inverted_residual_ffn, layer_norm_chain,
                                   lstm_residual_step, softmax_pooled,
                                   two_channel_attention, winograd_applies, winograd_conv3x3, winograd_kernel)
from fedetr.nn.deform import deform_conv2d


PROPAGATION_LANES = LANES
"""A fused model pads the propagated features to a multiple of this many channels (one AVX-512
vector of float32, two AVX2 ones)."""


@dataclass(frozen=True)
class FeDeTrConfig:
    """Architecture of :class:`FeDeTr`; the defaults are the released network's.

    Attributes:
        frame_channels: input frame channels (1: grey level in [0, 1]).
        event_bins: voxel-grid time bins (input event channels).
        num_heatmaps: output heatmaps N per step; N - 1 deformable propagation steps.
        frame_stem, frame_features: frame extractor widths (7x7 stem, bottleneck output).
        event_stem, event_features: event extractor widths; ``event_features`` = E channels.
        fusion_channels: width of the two gated branches of the fusion extractor.
        fused_channels: width F of the fused feature, the attention and the ConvLSTM state.
        attention_heads, attention_reduction, ffn_ratio: CMT block (heads, key/value stride, MLP ratio).
        static_channels: channels of the static feature S and of each propagated feature D_i.
        motion_channels_per_step: motion channels feeding each offset predictor.
        se_reduction: squeeze-excitation reduction of the concatenated features.
        voxel_convention: time binning the weights expect ("released" or "paper", see fedetr.events).
        frame_scale: frames are ``grey / frame_scale`` (255: uint8 grey levels to [0, 1]).
        deform: deformable-conv implementation, "gather" (ours) or "torchvision".
        attention: attention implementation, "sdpa" or "matmul".
    """

    frame_channels: int = 1
    event_bins: int = 10
    num_heatmaps: int = 10
    frame_stem: int = 8
    frame_features: int = 8
    event_stem: int = 10
    event_features: int = 36
    fusion_channels: int = 32
    fused_channels: int = 16
    attention_heads: int = 8
    attention_reduction: int = 16
    ffn_ratio: int = 4
    static_channels: int = 14
    motion_channels_per_step: int = 7
    se_reduction: int = 14
    voxel_convention: str = "released"
    frame_scale: float = 255.0
    deform: str = "gather"
    attention: str = "sdpa"

    def to_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------------------- functions
def channel_layer_norm(x: Tensor, weight: Tensor, bias: Tensor, eps: float = 1e-5) -> Tensor:
    """Normalise ``[B, C, H, W]`` over channels at every pixel (biased variance), then ``* weight + bias`` ([C])."""
    return F.layer_norm(x.permute(0, 2, 3, 1), x.shape[1:2], weight, bias, eps).permute(0, 3, 1, 2)


def attention(q: Tensor, k: Tensor, v: Tensor, impl: str = "sdpa") -> Tensor:
    """Softmax attention ``softmax(q kᵀ / sqrt(d)) v`` on ``[B, heads, L, d]`` tensors.

    ``"sdpa"`` is the fast form: for CPU float32 inference with heads of
    :data:`~fedetr.nn.cpu_kernels.KERNEL_HEAD_DIM` channels (as the released network's) our compiled
    kernel, otherwise torch's fused SDPA (blocked, never holds the ``[L, S]`` matrix). ``"matmul"``
    is the release's explicit formulation.
    """
    if impl == "sdpa":
        if q.shape[-1] == KERNEL_HEAD_DIM and compiled_kernel_applies(q, k, v):
            return two_channel_attention(q, k, v)
        # contiguous: SDPA's CPU kernel is about 4x slower on transposed views
        return F.scaled_dot_product_attention(q.contiguous(), k, v)
    scores = torch.matmul(q, k.transpose(-1, -2) * q.shape[-1] ** -0.5)
    return torch.matmul(scores.softmax(dim=-1), v)


def lstm_cell(gates: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """ConvLSTM update from pre-activations ``gates`` [B, 4F, H, W] in the order i, f, o, g; returns (h, c)."""
    i, f, o, g = gates.chunk(4, dim=1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


@contextlib.contextmanager
def flush_denormals():
    """Flush denormal floats to zero on CPU inside the block, then restore the previous mode.

    Near-zero activations of the trained network hit the slow denormal path of x86 FPUs (up to 10x
    slower convolutions); flushing them changes values by less than 1e-38.
    """
    was_on = (torch.tensor([1e-39]) * 1.0).item() == 0.0  # torch has a setter but no getter
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(was_on)


# ----------------------------------------------------------------------------------------- modules
WINOGRAD_MIN_INPUTS = 16
"""A fused model's dense 3x3 convs with at least this many input channels take Winograd's F(2x2, 3x3)
(:class:`WinogradConv2d`); below it the transforms cost more than the multiplies they save (346x260, Zen 3 VM,
``benchmarks/bench_kernels.py --repeats 3 --threads 2``: 8 -> 32 channels 4.3 against oneDNN's 3.7 ms, 16 -> 16 3.2
against 3.6, 16 -> 64 9.6 against 14.4, 36 -> 63 18.7 against 31.5)."""


class WinogradConv2d(nn.Conv2d):
    """A 3x3 "same" conv (stride 1, one group) that on CPU float32 inference runs Winograd's F(2x2, 3x3)
    (:func:`~fedetr.nn.cpu_kernels.winograd_conv3x3`, its transformed kernel kept in a buffer), elsewhere
    ``nn.Conv2d``'s own forward. ``forward(x, relu=False)``: ``relu`` applies a ReLU as the kernel stores. The
    transformed kernel is computed once, from the weights at :meth:`FeDeTr.fuse` (a fused model's weights stay as
    they are)."""

    def __init__(self, conv: nn.Conv2d):
        if not self.takes(conv):
            raise ValueError(f"not a dense 3x3 'same' conv: {conv}")
        # built on the meta device (no initialisation drawn from torch's generator), then given conv's parameters
        super().__init__(conv.in_channels, conv.out_channels, 3, padding=1, bias=conv.bias is not None, device="meta")
        self.weight, self.bias = conv.weight, conv.bias
        self.register_buffer("kernel", winograd_kernel(conv.weight), persistent=False)

    @staticmethod
    def takes(conv: nn.Module) -> bool:
        """Whether ``conv`` is a dense 3x3 conv, stride 1, zero padding 1, of :data:`WINOGRAD_MIN_INPUTS` or more
        inputs."""
        return (type(conv) is nn.Conv2d and conv.kernel_size == (3, 3) and conv.stride == (1, 1)
                and conv.padding == (1, 1) and conv.dilation == (1, 1) and conv.groups == 1
                and conv.padding_mode == "zeros" and conv.in_channels >= WINOGRAD_MIN_INPUTS)

    def forward(self, x: Tensor, relu: bool = False) -> Tensor:
        if winograd_applies(x) and self.kernel.device.type == "cpu":
            return winograd_conv3x3(x, self.kernel, self.bias, self.out_channels, relu=relu)
        y = super().forward(x)
        return y.relu_() if relu else y


def conv3x3(x: Tensor | tuple[Tensor, ...], weight: Tensor, bias: Tensor | None = None,
            kernel: Tensor | None = None) -> Tensor:
    """``F.conv2d(x, weight, bias, padding=1)`` by Winograd's F(2x2, 3x3) where it applies (CPU float32
    inference, :data:`WINOGRAD_MIN_INPUTS` inputs or more), with ``kernel`` its transformed weight if known
    (:func:`~fedetr.nn.cpu_kernels.winograd_kernel`): for weights made per sample (the motion conv's channel
    weights, the fusion's composed merge). ``x`` may be a tuple of maps to take as their concatenation along the
    channels (which the Winograd kernel never writes)."""
    if weight.shape[1] >= WINOGRAD_MIN_INPUTS and winograd_applies(x):
        return winograd_conv3x3(x, winograd_kernel(weight) if kernel is None else kernel, bias, weight.shape[0])
    return F.conv2d(torch.cat(x, dim=1) if isinstance(x, tuple) else x, weight, bias, padding=1)


class ConvNormAct(nn.Module):
    """Conv2d ("same" padding) -> BatchNorm2d (or nothing) -> activation (or nothing).

    :meth:`fold` folds an eval BN into the conv (``torch.nn.utils.fusion``).
    """

    def __init__(self, cin: int, cout: int, kernel: int, *, groups: int = 1, bias: bool = True,
                 norm: bool = True, act: nn.Module | None = None):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, padding=kernel // 2, groups=groups, bias=bias)
        self.norm = nn.BatchNorm2d(cout) if norm else nn.Identity()
        self.act = act if act is not None else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        if (isinstance(self.conv, WinogradConv2d) and isinstance(self.norm, nn.Identity)
                and isinstance(self.act, nn.ReLU)):
            return self.conv(x, relu=True)  # the ReLU as the kernel stores
        return self.act(self.norm(self.conv(x)))

    def fold(self) -> None:
        if isinstance(self.norm, nn.BatchNorm2d):
            self.conv = fuse_conv_bn_eval(self.conv, self.norm)
            self.norm = nn.Identity()
        if isinstance(self.act, nn.ReLU):
            self.act.inplace = True  # on the conv's fresh output: no second feature map allocated


class ChannelLayerNorm(nn.Module):
    """Per-pixel LayerNorm over channels of ``[B, C, H, W]`` (the CMT block's norm)."""

    def __init__(self, channels: int, eps: float = 1e-5):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.eps = eps

    def forward(self, x: Tensor) -> Tensor:
        return channel_layer_norm(x, self.weight, self.bias, self.eps)


class CoarseExtractor(nn.Module):
    """7x7 stem conv, then a ResNet bottleneck (width ``cout // 4``) whose shortcut is a biased 1x1 conv.

    ``[B, cin, H, W] -> [B, cout, H, W]``; there is no activation after the stem.
    """

    def __init__(self, cin: int, stem: int, cout: int):
        super().__init__()
        width = cout // 4
        self.stem = nn.Conv2d(cin, stem, 7, padding=3)
        self.reduce = ConvNormAct(stem, width, 1, bias=False, act=nn.ReLU())
        self.spatial = ConvNormAct(width, width, 3, bias=False, act=nn.ReLU())
        self.expand = ConvNormAct(width, cout, 1, bias=False)
        self.shortcut = nn.Conv2d(stem, cout, 1)
        self.compiled_bottleneck = False  # set by FeDeTr.fuse(): CPU float32 inference takes coarse_bottleneck

    def forward(self, x: Tensor) -> Tensor:
        x = self.stem(x)
        folded = all(isinstance(m.norm, nn.Identity) and m.conv.bias is not None
                     for m in (self.reduce, self.spatial, self.expand))
        if (self.compiled_bottleneck and folded and self.reduce.conv.out_channels <= LANES
                and compiled_kernel_applies(x)):
            layers = ((m.conv.weight, m.conv.bias) for m in (self.reduce, self.spatial, self.expand))
            return coarse_bottleneck(x, *layers, (self.shortcut.weight, self.shortcut.bias))
        return self.expand(self.spatial(self.reduce(x))).add_(self.shortcut(x)).relu_()

    @torch.no_grad()
    def widen_stem(self, multiple: int) -> None:
        """Pad the stem's output with zero channels up to a multiple of ``multiple``, and the two 1x1
        convs that read it with zero weights for them: the same function (folded models only).

        Why: oneDNN's channels-last 7x7 conv of the 10 voxel bins to 10 channels ran at half its rate
        for 16 outputs (13.5 against 9.9 ms at 346x260, Zen 3 VM): its output vectors were part empty.
        """
        stem = self.stem
        s, wide = stem.out_channels, -(-stem.out_channels // multiple) * multiple
        if wide == s:
            return
        if not isinstance(self.reduce.norm, nn.Identity) or self.reduce.conv.bias is None:
            raise RuntimeError("widen_stem() needs the BatchNorms folded (fuse() first)")
        widened = nn.Conv2d(stem.in_channels, wide, stem.kernel_size, padding=stem.padding).to(stem.weight)
        widened.weight.zero_()[:s] = stem.weight
        widened.bias.zero_()[:s] = stem.bias
        self.stem = widened
        for owner, name in ((self.reduce, "conv"), (self, "shortcut")):
            conv = getattr(owner, name)
            reader = nn.Conv2d(wide, conv.out_channels, 1).to(conv.weight)
            reader.weight.zero_()[:, :s] = conv.weight
            reader.bias.copy_(conv.bias)
            setattr(owner, name, reader)


class SpatialReductionAttention(nn.Module):
    """Multi-head attention of every pixel onto a stride-``reduction`` summary of the map (CMT's LMHSA).

    Keys and values come from a ``reduction x reduction`` stride-``reduction`` conv, channel-LN'd;
    a depthwise 3x3 conv of that summary is added to the keys only (positional encoding).
    ``[B, C, H, W] -> [B, C, H, W]``; needs ``H, W >= reduction``.
    """

    def __init__(self, channels: int, heads: int, reduction: int, impl: str = "sdpa"):
        super().__init__()
        self.heads = heads
        self.impl = impl
        self.query = nn.Conv2d(channels, channels, 1, bias=False)
        self.key = nn.Conv2d(channels, channels, 1, bias=False)
        self.value = nn.Conv2d(channels, channels, 1, bias=False)
        self.reduce = nn.Conv2d(channels, channels, reduction, stride=reduction)
        self.reduce_norm = ChannelLayerNorm(channels)
        self.key_position = nn.Conv2d(channels, channels, 3, padding=1, groups=channels)
        self.proj = nn.Conv2d(channels, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        b, c, h, w = x.shape
        d = c // self.heads
        summary = self.reduce_norm(self.reduce(x))
        # [B, heads, L, d] views, channel = head * d + j: of channels-last maps (fast model), no copies
        q = self.query(x).permute(0, 2, 3, 1).reshape(b, h * w, self.heads, d).transpose(1, 2)
        k = (self.key(summary) + self.key_position(summary)).view(b, self.heads, d, -1).transpose(-1, -2).contiguous()
        v = self.value(summary).view(b, self.heads, d, -1).transpose(-1, -2).contiguous()
        out = attention(q, k, v, self.impl)  # [B, heads, H*W, d]
        # into channels-last memory (no copy after our kernel, whose output is laid out so; one
        # after SDPA): the 1x1 proj conv ran 3x slower on a channels-first input beside channels-last
        # weights (fast model)
        return self.proj(out.transpose(1, 2).reshape(b, h, w, c).permute(0, 3, 1, 2))


class InvertedResidualFFN(nn.Module):
    """CMT's IRFFN: 1x1 expand (GELU, BN), + depthwise 3x3 residual (GELU, BN), 1x1 project (BN)."""

    def __init__(self, channels: int, ratio: int):
        super().__init__()
        hidden = channels * ratio
        self.expand = nn.Sequential(nn.Conv2d(channels, hidden, 1), nn.GELU(), nn.BatchNorm2d(hidden))
        self.depthwise = nn.Sequential(nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden), nn.GELU(),
                                       nn.BatchNorm2d(hidden))
        self.project = ConvNormAct(hidden, channels, 1)
        self.compiled = False  # set by FeDeTr.fuse(): CPU float32 inference takes inverted_residual_ffn

    def forward(self, x: Tensor) -> Tensor:
        if (self.compiled and compiled_kernel_applies(x) and x.shape[1] == LANES
                and self.expand[0].out_channels % LANES == 0
                and isinstance(self.project.norm, nn.Identity) and isinstance(self.project.act, nn.Identity)):
            expand, depthwise, project = self.expand[0], self.depthwise[0], self.project.conv
            return inverted_residual_ffn(x, (expand.weight, expand.bias), _batch_norm_affine(self.expand[2]),
                                         (depthwise.weight, depthwise.bias), _batch_norm_affine(self.depthwise[2]),
                                         (project.weight, project.bias))
        y = self.expand(x)
        return self.project(y + self.depthwise(y))


def _batch_norm_affine(norm: nn.BatchNorm2d) -> tuple[Tensor, Tensor]:
    """An eval BatchNorm as ``(scale, shift)``: ``norm(x) = x * scale + shift`` per channel."""
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    return scale, norm.bias - norm.running_mean * scale


class CMTBlock(nn.Module):
    """One CMT layer between two block norms: norm_in, x + attn(LN x), x + ffn(LN x), norm_out."""

    def __init__(self, channels: int, heads: int, reduction: int, ffn_ratio: int, impl: str = "sdpa"):
        super().__init__()
        self.norm_in = ChannelLayerNorm(channels)
        self.attn_norm = ChannelLayerNorm(channels)
        self.attn = SpatialReductionAttention(channels, heads, reduction, impl)
        self.ffn_norm = ChannelLayerNorm(channels)
        self.ffn = InvertedResidualFFN(channels, ffn_ratio)
        self.norm_out = ChannelLayerNorm(channels)
        self.apply(_cmt_init)
        self.compiled_norms = False  # set by FeDeTr.fuse(): CPU float32 inference takes layer_norm_chain

    def forward(self, x: Tensor) -> Tensor:
        if self.compiled_norms and x.shape[1] == LANES and compiled_kernel_applies(x):
            # the norms and residual sums in three passes: (norm_in, attn_norm), (+ attn, ffn_norm), (+ ffn, norm_out)
            x, normed = layer_norm_chain(x, None, [_norm_args(self.norm_in), _norm_args(self.attn_norm)])
            x, normed = layer_norm_chain(x, self.attn(normed), [_norm_args(self.ffn_norm)])
            return layer_norm_chain(x, self.ffn(normed), [_norm_args(self.norm_out)], keep_sum=False)[0]
        x = self.norm_in(x)
        x = x + self.attn(self.attn_norm(x))
        x = x + self.ffn(self.ffn_norm(x))
        return self.norm_out(x)


def _norm_args(norm: ChannelLayerNorm) -> tuple[Tensor, Tensor, float]:
    return norm.weight, norm.bias, norm.eps


def _cmt_init(m: nn.Module) -> None:
    """The CMT block's own init: conv normal(0, sqrt(2 / fan_out)) with zero bias; norms weight 1, bias 0."""
    if isinstance(m, nn.Conv2d):
        fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, (ChannelLayerNorm, nn.BatchNorm2d)):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


class FusionFeatureExtractor(nn.Module):
    """Fuse frame and event coarse features into F ``[B, fused, H, W]``.

    Cross gating: each branch (3x3 conv-BN-ReLU) is scaled by ``1 + k`` where ``k`` is a channel
    vector computed from the *other* modality's globally pooled coarse feature (no sigmoid), then a
    1x1 conv; the two are concatenated (frame first), merged by a 3x3 conv, passed through the CMT
    block and a 3x3 conv-BN-ReLU.
    """

    def __init__(self, cfg: FeDeTrConfig):
        super().__init__()
        fc = cfg.fusion_channels
        self.frame_proj = ConvNormAct(cfg.frame_features, fc, 3, act=nn.ReLU())
        self.event_proj = ConvNormAct(cfg.event_features, fc, 3, act=nn.ReLU())
        # The release uses a 3x3 conv on the 1x1 pooled map; only its centre tap sees data, so it
        # is a linear layer, initialised with the 3x3 conv's default bound 1 / sqrt(9 * fan_in).
        self.frame_gate = _pooled_linear(cfg.frame_features, fc, taps=9)
        self.event_gate = _pooled_linear(cfg.event_features, fc, taps=9)
        self.frame_mix = nn.Conv2d(fc, fc, 1)
        self.event_mix = nn.Conv2d(fc, fc, 1)
        self.merge = nn.Conv2d(2 * fc, cfg.fused_channels, 3, padding=1)
        self.transformer = CMTBlock(cfg.fused_channels, cfg.attention_heads, cfg.attention_reduction,
                                    cfg.ffn_ratio, cfg.attention)
        self.output = ConvNormAct(cfg.fused_channels, cfg.fused_channels, 3, act=nn.ReLU())
        self.composed_mix = False  # set by FeDeTr.fuse(): the gates and 1x1 mixes go into the merge's weights

    def forward(self, frame_feat: Tensor, event_feat: Tensor) -> Tensor:
        k_frame = self.frame_gate(frame_feat.mean(dim=(2, 3)))
        k_event = self.event_gate(event_feat.mean(dim=(2, 3)))
        frame_proj, event_proj = self.frame_proj(frame_feat), self.event_proj(event_feat)
        if self.composed_mix and min(frame_proj.shape[2:]) >= 3:
            merged = self._composed_merge((frame_proj, event_proj), 1 + k_event, 1 + k_frame)
        else:
            frame_branch = self.frame_mix(frame_proj * (1 + k_event)[:, :, None, None])
            event_branch = self.event_mix(event_proj * (1 + k_frame)[:, :, None, None])
            merged = self.merge(torch.cat([frame_branch, event_branch], dim=1))
        return self.output(self.transformer(merged))

    def _composed_merge(self, projected: tuple[Tensor, Tensor], frame_scale: Tensor, event_scale: Tensor) -> Tensor:
        """``merge(cat(frame_mix(a * frame_scale), event_mix(b * event_scale)))`` for ``projected =
        (a, b)``, each ``[B, fusion, H, W]`` (H, W >= 3), scales ``[B, fusion]``: one 3x3 conv per
        sample whose weights hold the gates and the 1x1 mixes (no gated or mixed map is written, nor, where the
        Winograd kernel takes it, the concatenation of a and b).

        The mixes' biases pass through the merge's zero padding, so their share of the output is
        constant inside and different on the border rows and columns: the conv adds the inside
        value, the eight border cases (from the merge of a constant 3x3 map) are added after."""
        merge, frame_mix, event_mix = self.merge, self.frame_mix, self.event_mix
        mix_bias = torch.cat([frame_mix.bias, event_mix.bias])
        border = F.conv2d(mix_bias.view(1, -1, 1, 1).expand(1, -1, 3, 3), merge.weight, merge.bias, padding=1)
        inside = border[0, :, 1, 1]
        border = border - inside.view(1, -1, 1, 1)  # [1, out, 3, 3], 0 at its centre
        samples = []
        for n in range(projected[0].shape[0]):
            mix = torch.block_diag(frame_mix.weight[:, :, 0, 0] * frame_scale[n],
                                   event_mix.weight[:, :, 0, 0] * event_scale[n])
            weight = torch.einsum("omyx,mc->ocyx", merge.weight, mix).contiguous(memory_format=torch.channels_last)
            samples.append(conv3x3(tuple(part[n:n + 1] for part in projected), weight, inside))
        out = samples[0] if len(samples) == 1 else torch.cat(samples)
        spans = (slice(0, 1), slice(1, -1), slice(-1, None))
        for i, rows in enumerate(spans):
            for j, cols in enumerate(spans):
                if (i, j) != (1, 1):
                    out[:, :, rows, cols] += border[:, :, i:i + 1, j:j + 1]
        return out


def _pooled_linear(cin: int, cout: int, taps: int) -> nn.Linear:
    layer = nn.Linear(cin, cout)
    bound = 1.0 / math.sqrt(cin * taps)
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)
    return layer


class ConvLSTMResidual(nn.Module):
    """``x + h`` where (h, c) is a ConvLSTM state updated from x (3x3 conv-BN-ReLU gate input).

    The state is a plain attribute (not a buffer, not saved): zero at the first call and whenever
    the batch or image size changes, kept across calls otherwise.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.input_conv = ConvNormAct(channels, 4 * channels, 3, act=nn.ReLU())
        self.hidden_conv = nn.Conv2d(channels, 4 * channels, 3, padding=1)
        self.state: tuple[Tensor, Tensor] | None = None
        self.compiled_update = False  # set by FeDeTr.fuse(): CPU float32 inference takes lstm_residual_step

    def forward(self, x: Tensor) -> Tensor:
        if self.state is None or self.state[0].shape != x.shape or self.state[0].device != x.device:
            zeros = torch.zeros_like(x)
            self.state = (zeros, zeros)
        h, c = self.state
        if self.compiled_update and compiled_kernel_applies(x, h, c):
            # the input conv's activation (a ReLU) and the gates' sum run inside the kernel
            y, h, c = lstm_residual_step(self.input_conv.norm(self.input_conv.conv(x)), self.hidden_conv(h), c, x)
        else:
            h, c = lstm_cell(self.input_conv(x) + self.hidden_conv(h), c)
            y = x + h
        self.state = (h, c)
        return y

    def reset(self, mask: Tensor | None = None) -> None:
        if mask is None or self.state is None:
            self.state = None
            return
        keep = (~mask.to(device=self.state[0].device, dtype=torch.bool)).to(self.state[0].dtype).view(-1, 1, 1, 1)
        self.state = (self.state[0] * keep, self.state[1] * keep)

    def detach(self) -> None:
        if self.state is not None:
            self.state = (self.state[0].detach(), self.state[1].detach())


class MotionExtractor(nn.Module):
    """Motion features M ``[B, steps * per_step, H, W]`` from the event feature E.

    Spatial softmax pooling gives a context vector; a two-layer channel MLP (LayerNorm, ReLU)
    with a sigmoid gives channel weights a; ``M = conv3x3(E * a)`` (no bias). With ``scaled_conv``
    (set by :meth:`FeDeTr.fuse`) a goes into the conv's weights, per sample, and ``E * a`` is never written,
    and on the CPU the context comes from one compiled pass (:func:`~fedetr.nn.cpu_kernels.softmax_pooled`).
    """

    def __init__(self, channels: int, out_channels: int):
        super().__init__()
        self.spatial_logits = nn.Conv2d(channels, 1, 1, bias=False)
        self.channel_fc1 = nn.Linear(channels, channels, bias=False)
        self.channel_norm = nn.LayerNorm(channels)
        self.channel_fc2 = nn.Linear(channels, channels, bias=False)
        self.output = nn.Conv2d(channels, out_channels, 3, padding=1, bias=False)
        self.scaled_conv = False

    def forward(self, e: Tensor) -> Tensor:
        b, c, h, w = e.shape
        if self.scaled_conv and compiled_kernel_applies(e, self.spatial_logits.weight):
            context = softmax_pooled(e, self.spatial_logits.weight.view(c))  # one pass, float64 sums
        else:
            weights = self.spatial_logits(e).view(b, h * w, 1).softmax(dim=1).view(b, 1, h, w)
            # A cascaded sum, not a bmm: over 19,200 pixels a bmm's float32 dot products were 3.5e-5 off
            # (torch 2.5, channels-last), which the deformable steps grow to 1.7e-3 of heat against the
            # release's reference; with the sum both paths stay within 2.5e-4 of it.
            context = (e * weights).sum(dim=(2, 3))
        a = torch.sigmoid(self.channel_fc2(F.relu(self.channel_norm(self.channel_fc1(context)))))
        if self.scaled_conv:
            weight, kernel = self.output.weight, getattr(self.output, "kernel", None)
            # the channel weights scale the conv's inputs: the transformed kernel's too (position, input, output)
            samples = [conv3x3(e[n:n + 1], weight * a[n, None, :, None, None], None,
                               None if kernel is None else kernel * a[n, None, :, None]) for n in range(b)]
            return samples[0] if b == 1 else torch.cat(samples)
        return self.output(e * a[:, :, None, None])


class OffsetPredictors(nn.Module):
    """Per-step offsets ``[B, 2 * 9, H, W]`` for the deformable steps: a 3x3 conv then a 1x1 conv each.

    Step i reads motion channels ``[C - per_step * (i + 1), C - per_step * i)``: step 0 the last.
    :meth:`fused` returns the equivalent single grouped conv.
    """

    def __init__(self, steps: int, per_step: int, taps: int = 9):
        super().__init__()
        self.per_step = per_step
        self.steps = nn.ModuleList(
            nn.Sequential(nn.Conv2d(per_step, 2 * taps, 3, padding=1), nn.Conv2d(2 * taps, 2 * taps, 1))
            for _ in range(steps))

    def forward(self, motion: Tensor) -> list[Tensor]:
        c = motion.shape[1]
        p = self.per_step
        return [m(motion[:, c - p * (i + 1):c - p * i]) for i, m in enumerate(self.steps)]

    def fused(self) -> "FusedOffsetPredictors":
        return FusedOffsetPredictors(self)


class FusedOffsetPredictors(nn.Module):
    """:class:`OffsetPredictors` as one grouped 3x3 conv over all motion channels (same outputs).

    Each step's 1x1 conv is composed into its 3x3 conv (there is no activation between them), and
    group g of the grouped conv holds step ``steps - 1 - g``, the step that reads channel block g.
    For CPU float32 inference (``compiled_conv``, the default) the conv is
    :func:`~fedetr.nn.cpu_kernels.grouped_conv3x3_planar`, whose planar offsets the deformable
    kernel reads in place.
    """

    def __init__(self, source: OffsetPredictors):
        super().__init__()
        steps = len(source.steps)
        weights, biases = [], []
        for spatial, mix in reversed(list(source.steps)):
            a = mix.weight.flatten(1)  # [out, mid]
            weights.append(torch.einsum("om,mcyx->ocyx", a, spatial.weight))
            biases.append(a @ spatial.bias + mix.bias)
        first = source.steps[0][0]
        self.steps = steps
        self.conv = nn.Conv2d(first.in_channels * steps, first.out_channels * steps, 3, padding=1, groups=steps)
        with torch.no_grad():
            self.conv.weight.copy_(torch.cat(weights))
            self.conv.bias.copy_(torch.cat(biases))
        self.conv.to(first.weight.device)
        self.compiled_conv = True

    def forward(self, motion: Tensor) -> list[Tensor]:
        if self.compiled_conv and motion.shape[3] >= LANES and compiled_kernel_applies(motion):
            out = grouped_conv3x3_planar(motion, self.conv.weight, self.conv.bias)
        else:
            out = self.conv(motion)
        n = out.shape[1] // self.steps
        return [out[:, (self.steps - 1 - i) * n:(self.steps - i) * n] for i in range(self.steps)]


class DeformConvNormAct(nn.Module):
    """3x3 deformable conv (no bias, mmcv/torchvision offset layout) -> BN -> ReLU.

    ``impl`` is "gather" (:func:`fedetr.nn.deform.deform_conv2d`) or "torchvision". :meth:`fold`
    folds an eval BN into the kernel and a bias.
    """

    def __init__(self, channels: int, impl: str = "gather"):
        super().__init__()
        self.impl = impl
        self.weight = nn.Parameter(torch.empty(channels, channels, 3, 3))
        nn.init.kaiming_uniform_(self.weight, nonlinearity="relu")  # mmcv DeformConv2d's init
        self.register_parameter("bias", None)
        self.norm: nn.Module = nn.BatchNorm2d(channels)

    def forward(self, x: Tensor, offset: Tensor, channel_sums: Tensor | None = None) -> Tensor:
        """``[B, C, H, W]`` features and ``[B, 18, H, W]`` offsets to ``[B, C, H, W]``; the output's
        channel sums over the pixels go into ``channel_sums`` (float64 ``[B, C]``) if given (a folded
        "gather" step: from the kernel, with its ReLU, as it stores the output)."""
        if self.impl == "gather" and isinstance(self.norm, nn.Identity):
            return deform_conv2d(x, offset, self.weight, self.bias, relu=True, channel_sums=channel_sums)
        if self.impl == "torchvision":
            import torchvision  # only the faithful path needs it (and its import is slow)

            y = torchvision.ops.deform_conv2d(x, offset, self.weight, self.bias, padding=(1, 1))
        else:
            y = deform_conv2d(x, offset, self.weight, self.bias)
        y = self.norm(y).relu_()
        if channel_sums is not None:
            channel_sums.copy_(y.detach().sum(dim=(2, 3), dtype=torch.float64))
        return y

    def fold(self) -> None:
        if isinstance(self.norm, nn.BatchNorm2d):
            n = self.norm
            w, b = fuse_conv_bn_weights(self.weight, self.bias, n.running_mean, n.running_var, n.eps,
                                        n.weight, n.bias)
            self.weight, self.bias, self.norm = w, b, nn.Identity()


class SqueezeExcite(nn.Module):
    """Channel attention weights: global average pool, Linear-ReLU-Linear (no biases), sigmoid.

    ``[B, C, H, W] -> [B, C]`` in (0, 1); the consumer rescales its input's channels by them
    (:class:`GroupedOutputHead`, which on its compiled path never writes the rescaled map).
    """

    def __init__(self, channels: int, reduction: int):
        super().__init__()
        self.squeeze = nn.Linear(channels, channels // reduction, bias=False)
        self.excite = nn.Linear(channels // reduction, channels, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        return self.of_means(x.mean(dim=(2, 3)))

    def of_means(self, means: Tensor) -> Tensor:
        """The weights ``[B, C]`` from the input's channel means ``[B, C]``."""
        return torch.sigmoid(self.excite(F.relu(self.squeeze(means))))


class GroupedOutputHead(nn.Module):
    """Per-instant logits: everything grouped (``groups`` = N), so logit g sees only feature group g.

    Grouped bottleneck (1x1 halve, 3x3, 1x1 restore, identity, ReLU), 3x3 conv + ReLU, 1x1 to one
    logit per group. ``[B, N * C, H, W] -> [B, N, H, W]``, the input's channels first rescaled by
    ``channel_scale`` ``[B, N * C]`` if given (the SE weights).
    """

    def __init__(self, channels: int, groups: int):
        super().__init__()
        mid = channels // 2
        self.reduce = ConvNormAct(channels, mid, 1, groups=groups, act=nn.ReLU())
        self.spatial = ConvNormAct(mid, mid, 3, groups=groups, act=nn.ReLU())
        self.expand = ConvNormAct(mid, channels, 1, groups=groups)
        self.refine = nn.Conv2d(channels, channels, 3, padding=1, groups=groups)
        self.logits = nn.Conv2d(channels, groups, 1, groups=groups)
        self.compiled_tail = False  # set by FeDeTr.fuse(): CPU float32 inference takes grouped_conv_relu_logits

    def forward(self, x: Tensor, channel_scale: Tensor | None = None) -> Tensor:
        if (self.compiled_tail and compiled_kernel_applies(x) and isinstance(self.expand.norm, nn.Identity)
                and max(self.refine.in_channels, self.refine.out_channels) <= LANES * self.refine.groups):
            # the scale goes into the first conv's weights and the kernel's residual; the expansion
            # (its BN folded) runs in the kernel: the scaled map, the expansion, the residual sum and
            # its ReLU are never written (140-channel maps)
            scale = channel_scale if channel_scale is not None else x.new_ones(x.shape[:2])
            reduced = self._scaled_reduce(x, scale)
            spatial = self.spatial
            if isinstance(spatial.norm, nn.Identity) and isinstance(spatial.act, nn.ReLU) and x.shape[3] >= LANES:
                # groups of 7 channels: oneDNN's vectors of 16 output channels straddle groups
                bottleneck = grouped_conv3x3_planar(reduced, spatial.conv.weight, spatial.conv.bias, relu=True)
            else:
                bottleneck = spatial(reduced)
            return grouped_conv_relu_logits(bottleneck, self.refine.weight, self.refine.bias, self.logits.weight,
                                            self.logits.bias, residual=x, residual_scale=scale,
                                            expand=(self.expand.conv.weight, self.expand.conv.bias))
        if channel_scale is not None:
            x = x * channel_scale[:, :, None, None]
        x = self.expand(self.spatial(self.reduce(x))).add_(x).relu_()
        return self.logits(self.refine(x).relu_())

    def _scaled_reduce(self, x: Tensor, scale: Tensor) -> Tensor:
        """``self.reduce(x * scale[:, :, None, None])`` with the scale in the conv's weights, per sample."""
        conv = self.reduce.conv
        out_channels, per_group = conv.weight.shape[:2]
        groups = conv.groups
        # weight [o, j] of group g multiplies input channel g * per_group + j
        per_weight = scale.view(-1, groups, 1, per_group).expand(-1, groups, out_channels // groups, per_group)
        weights = conv.weight.flatten(1) * per_weight.reshape(-1, out_channels, per_group)  # [B, out, per_group]
        if (isinstance(self.reduce.norm, nn.Identity) and isinstance(self.reduce.act, nn.ReLU) and conv.bias is not None
                and out_channels // groups <= LANES):
            return grouped_conv1x1_relu(x, weights, conv.bias)
        samples = [self.reduce.act(self.reduce.norm(F.conv2d(x[n:n + 1], weights[n, :, :, None, None], conv.bias,
                                                             groups=groups))) for n in range(x.shape[0])]
        return samples[0] if len(samples) == 1 else torch.cat(samples)


class MotionAwareHead(nn.Module):
    """Recurrent residual, static feature, motion-guided deformable propagation to N instants, SE, logits."""

    def __init__(self, cfg: FeDeTrConfig):
        super().__init__()
        steps = cfg.num_heatmaps - 1
        s = cfg.static_channels
        self.recurrent = ConvLSTMResidual(cfg.fused_channels)
        self.static = ConvNormAct(cfg.fused_channels, s, 3, act=nn.ReLU())
        self.motion = MotionExtractor(cfg.event_features, steps * cfg.motion_channels_per_step)
        self.offsets: nn.Module = OffsetPredictors(steps, cfg.motion_channels_per_step)
        self.propagation = nn.ModuleList(DeformConvNormAct(s, cfg.deform) for _ in range(steps))
        self.se = SqueezeExcite(s * cfg.num_heatmaps, cfg.se_reduction)
        self.output = GroupedOutputHead(s * cfg.num_heatmaps, cfg.num_heatmaps)
        self.static_channels = s
        self.sums_in_steps = False  # set by FeDeTr.fuse(): the SE's means from the deformable steps' channel sums

    def forward(self, fused: Tensor, event_feat: Tensor) -> Tensor:
        static = self.static(self.recurrent(fused))
        offsets = self.offsets(self.motion(event_feat))
        features = [static]
        # fused: the SE's means come from the channel sums the deformable kernel adds up as it stores
        # each step's output, not from a pass over the 140-channel map (2.3 ms at 346x260)
        # (not while tracing or exporting: the sums are written into a buffer, outside the graph)
        sums = static.new_zeros(len(self.propagation) + 1, *static.shape[:2], dtype=torch.float64) \
            if self.sums_in_steps and compiled_kernel_applies(static) else None
        for i, (step, offset) in enumerate(zip(self.propagation, offsets)):
            features.append(step(features[-1], offset, None if sums is None else sums[i + 1]))
        s = self.static_channels  # the padding channels of a widened chain (always 0) are dropped here
        if sums is not None and static.shape[1] == LANES and s >= 8:
            stacked = concat_leading_channels(features[::-1], s)  # [D_last, ..., D0, S]
        else:
            stacked = torch.cat([f[:, :s] for f in features[::-1]], dim=1)
        if sums is None:
            return self.output(stacked, self.se(stacked))
        sums[0] = static.sum(dim=(2, 3), dtype=torch.float64)
        pixels = static.shape[2] * static.shape[3]
        means = sums.flip(0)[:, :, :s].transpose(0, 1).reshape(stacked.shape[0], -1) / pixels  # [B, N * s]
        return self.output(stacked, self.se.of_means(means.to(stacked.dtype)))

    @torch.no_grad()
    def widen_propagation(self, multiple: int) -> None:
        """Pad S and every D_i with zero channels up to a multiple of ``multiple`` (folded models only).

        The static conv gets zero output channels (ReLU keeps them 0) and each deformable step zero
        input and output channels, so the first ``static_channels`` of every feature are unchanged.
        Why: at 14 channels the deformable gather's channel loop and its band matmul
        ``[pixels, 9 * 14] x [9 * 14, 14]`` run partial vector widths; at 16 both run whole ones
        (``benchmarks/bench_kernels.py``: 9 steps at 346x260 take about a quarter less).
        """
        conv = self.static.conv
        s, wide = conv.out_channels, -(-conv.out_channels // multiple) * multiple
        if wide == s:
            return
        if not (isinstance(self.static.norm, nn.Identity) and conv.bias is not None
                and all(step.bias is not None for step in self.propagation)):
            raise RuntimeError("widen_propagation() needs the BatchNorms folded (fuse() first)")
        widened = nn.Conv2d(conv.in_channels, wide, conv.kernel_size, padding=conv.padding).to(conv.weight)
        widened.weight.zero_()[:s] = conv.weight
        widened.bias.zero_()[:s] = conv.bias
        self.static.conv = widened
        for step in self.propagation:
            weight = step.weight.new_zeros(wide, wide, *step.weight.shape[2:])
            weight[:s, :s] = step.weight
            bias = step.bias.new_zeros(wide)
            bias[:s] = step.bias
            step.weight, step.bias = nn.Parameter(weight), nn.Parameter(bias)


class FeDeTr(nn.Module):
    """The FE-DeTr detector network (see the module docstring).

    ``forward(frame [B, frame_channels, H, W] in [0, 1], voxel [B, event_bins, H, W])`` returns
    logits ``[B, num_heatmaps, H, W]``; channel ``N - 1`` is the end of the event window.
    """

    def __init__(self, config: FeDeTrConfig | None = None):
        super().__init__()
        cfg = config or FeDeTrConfig()
        if cfg.deform not in ("gather", "torchvision") or cfg.attention not in ("sdpa", "matmul"):
            raise ValueError(f"unknown implementation deform={cfg.deform!r} attention={cfg.attention!r}")
        self.config = cfg
        self.is_fused = False
        self.frame_encoder = CoarseExtractor(cfg.frame_channels, cfg.frame_stem, cfg.frame_features)
        self.event_encoder = CoarseExtractor(cfg.event_bins, cfg.event_stem, cfg.event_features)
        self.fusion = FusionFeatureExtractor(cfg)
        self.head = MotionAwareHead(cfg)

    def forward(self, frame: Tensor, voxel: Tensor) -> Tensor:
        tracing = torch.jit.is_tracing() or torch.compiler.is_compiling()
        if not tracing:
            self.check_inputs(frame, voxel)
        if self.is_fused and not tracing:
            # the fused model's weights are channels-last (see fuse()); so are its activations, and
            # the logits go back to the usual layout, which callers may .view()
            frame = frame.contiguous(memory_format=torch.channels_last)
            voxel = voxel.contiguous(memory_format=torch.channels_last)
            with flush_denormals() if frame.device.type == "cpu" else contextlib.nullcontext():
                return self._forward(frame, voxel).contiguous()
        return self._forward(frame, voxel)

    def _forward(self, frame: Tensor, voxel: Tensor) -> Tensor:
        event_feat = self.event_encoder(voxel)
        fused = self.fusion(self.frame_encoder(frame), event_feat)
        return self.head(fused, event_feat)

    def check_inputs(self, frame: Tensor, voxel: Tensor) -> None:
        """Raise :class:`ModelInputError` for wrong ranks, channel counts, sizes or non-finite values."""
        cfg = self.config
        for name, t, ch in (("frame", frame, cfg.frame_channels), ("voxel", voxel, cfg.event_bins)):
            if not isinstance(t, Tensor) or t.ndim != 4 or t.shape[1] != ch:
                shape = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
                raise ModelInputError(f"{name} must be a [B, {ch}, H, W] tensor, got {shape}")
        if frame.shape[0] != voxel.shape[0] or frame.shape[2:] != voxel.shape[2:]:
            raise ModelInputError(f"frame {tuple(frame.shape)} and voxel {tuple(voxel.shape)} differ in batch or size")
        r = cfg.attention_reduction
        if frame.shape[2] < r or frame.shape[3] < r:
            raise ModelInputError(f"images must be at least {r}x{r} pixels, got {frame.shape[3]}x{frame.shape[2]}")
        for name, t in (("frame", frame), ("voxel", voxel)):
            # a finite sum means finite values (a NaN or inf would carry into it): one pass over the
            # input where torch.isfinite is four (0.08 against 1.26 ms at 346x260,
            # benchmarks/bench_kernels.py); only an overflowing sum of finite values needs the full check
            if not (bool(torch.isfinite(t.sum())) or bool(torch.isfinite(t).all())):
                raise ModelInputError(f"{name} holds NaN or infinite values")

    def reset_state(self, mask: Tensor | None = None) -> None:
        """Clear the recurrent state: all of it, or where ``mask`` ([B] bool) is True."""
        self.head.recurrent.reset(mask)

    def detach_state(self) -> None:
        """Cut the recurrent state from the autograd graph (truncated BPTT between batches)."""
        self.head.recurrent.detach()

    @property
    def recurrent_state(self) -> tuple[Tensor, Tensor] | None:
        """The ConvLSTM state ``(h, c)``, each ``[B, fused_channels, H, W]``, or None before the first step."""
        return self.head.recurrent.state

    @recurrent_state.setter
    def recurrent_state(self, state: tuple[Tensor, Tensor] | None) -> None:
        self.head.recurrent.state = None if state is None else (state[0], state[1])

    @torch.no_grad()
    def calibrate_logits(self, scale: float, shift: float) -> "FeDeTr":
        """Fold ``logits <- scale · logits + shift`` into the last layer, in place; returns ``self``.

        A monotonic map (``scale > 0``): the keypoint ranking and the local maxima are unchanged,
        only which heat values the detector's thresholds select (see
        :func:`fedetr.detect.threshold_calibration`).
        """
        if not scale > 0 or not math.isfinite(scale) or not math.isfinite(shift):
            raise ValueError(f"calibration needs a finite scale > 0 and a finite shift, got {scale}, {shift}")
        layer = self.head.output.logits
        layer.weight.mul_(scale)
        layer.bias.mul_(scale).add_(shift)
        return self

    @torch.no_grad()
    def fuse(self) -> "FeDeTr":
        """Turn this eval-mode model into its fast inference form, in place; returns ``self``.

        Folds every BatchNorm that follows a conv into it, composes the fusion's gates and 1x1
        mixes into its merge conv (per sample, :meth:`FusionFeatureExtractor._composed_merge`),
        replaces the nine offset predictors by one grouped conv, takes the SE's means from the channel
        sums the deformable kernel adds up as it stores each step's output (its ReLU there too),
        gives that conv, the ConvLSTM update, the output head's bottleneck end and
        last layers, the whole IRFFN, the CMT block's norms and the event encoder's bottleneck to compiled kernels
        (:func:`~fedetr.nn.cpu_kernels.grouped_conv3x3_planar`,
        :func:`~fedetr.nn.cpu_kernels.lstm_residual_step`,
        :func:`~fedetr.nn.cpu_kernels.grouped_conv_relu_logits`, :func:`~fedetr.nn.cpu_kernels.inverted_residual_ffn`,
        :func:`~fedetr.nn.cpu_kernels.layer_norm_chain`, :func:`~fedetr.nn.cpu_kernels.coarse_bottleneck`; CPU float32
        inference only), widens
        the propagation chain and the event encoder's stem to :data:`PROPAGATION_LANES` channels
        (:meth:`MotionAwareHead.widen_propagation`, :meth:`CoarseExtractor.widen_stem`), takes the motion
        extractor's context in one compiled pass (:func:`~fedetr.nn.cpu_kernels.softmax_pooled`) and the
        output head's input in another (:func:`~fedetr.nn.cpu_kernels.concat_leading_channels`), runs the dense 3x3
        convs of 16 inputs or more by Winograd's F(2x2, 3x3) (:class:`WinogradConv2d`, :func:`conv3x3`), stores the
        weights channels-last (its forward runs channels-last; with the widening, a 346x260 step went from 520 to
        350 ms on the Zen 5
        VM, docs/performance.md) and selects the fast implementations (our deformable conv, SDPA); on CPU its forward flushes
        denormals (:func:`flush_denormals`). The function is unchanged up to
        float rounding; a fused model cannot be trained or saved.
        """
        if self.training:
            raise RuntimeError("fuse() needs an eval-mode model (call model.eval() first)")
        if self.is_fused:
            return self
        # the layers it builds (then overwrites) draw their initialisation from a forked generator: fusing leaves
        # torch's random state as it was
        with torch.random.fork_rng(devices=[]):
            for m in self.modules():
                if isinstance(m, (ConvNormAct, DeformConvNormAct)):
                    m.fold()
                if isinstance(m, DeformConvNormAct):
                    m.impl = "gather"
                if isinstance(m, SpatialReductionAttention):
                    m.impl = "sdpa"
            self.head.offsets = self.head.offsets.fused()
            self.head.recurrent.compiled_update = True
            self.head.motion.scaled_conv = True
            self.head.sums_in_steps = True
            self.head.output.compiled_tail = True
            self.fusion.composed_mix = True
            self.fusion.transformer.ffn.compiled = True
            # the event encoder's (9 wide, 36 out); the frame encoder's (2 wide, 8 out) fills too few lanes to gain
            # (346x260, Zen 3 VM: 2.6 against 2.2 ms for its torch layers)
            self.event_encoder.compiled_bottleneck = True
            self.fusion.transformer.compiled_norms = True
            self.head.widen_propagation(PROPAGATION_LANES)
            self.event_encoder.widen_stem(PROPAGATION_LANES)
            for parent in list(self.modules()):
                for name, child in list(parent.named_children()):
                    if WinogradConv2d.takes(child):
                        setattr(parent, name, WinogradConv2d(child))
            self.to(memory_format=torch.channels_last)
            self.config = replace(self.config, deform="gather", attention="sdpa")
        self.is_fused = True
        return self
