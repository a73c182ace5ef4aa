"""SuperPoint (DeTone, Malisiewicz, Rabinovich, CVPRW 2018) keypoints matched frame to frame.

fedetr ships no SuperPoint weights and never downloads any (MagicLeap's pretrained weights carry a
non-commercial licence): the user passes the path of their own ``superpoint_v1.pth``.

Weights format: MagicLeap's SuperPointPretrainedNetwork release, a plain state dict of the 12
convolutions ``conv1a`` ... ``conv4b``, ``convPa``, ``convPb``, ``convDa``, ``convDb`` (``.weight``
and ``.bias`` each, see :data:`LAYERS`). LightGlue's ``superpoint_v1.pth`` (cvg/LightGlue loads it
strictly into a module with these same layer names) has the same keys and loads as it is; so does a
file for glue-factory's ``superpoint`` extractor (same layer names) if it holds exactly these keys.
Other layouts (glue-factory's ``superpoint_open``, a checkpoint wrapping the state dict, prefixed
keys) are refused with a :class:`~fedetr.errors.CheckpointError`.

The network is written here from the paper: a VGG-style encoder (3x3 convs + ReLU, three 2x2 max
pools: 1/8 resolution), a detector head whose 65 channels are a softmax over the 64 pixels of an 8x8
cell plus a "no keypoint" dustbin, and a descriptor head giving 256-d unit vectors per cell, sampled
bilinearly at the keypoints. Detection follows MagicLeap's demo: threshold, greedy NMS, border removal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fedetr.baselines.frames import chain_matches
from fedetr.errors import CheckpointError, ConfigError
from fedetr.recording import Recording
from fedetr.track import Tracks

CELL = 8
"""Side of a detector / descriptor cell in pixels (three 2x2 poolings)."""

LAYERS = (
    ("conv1a", 1, 64, 3), ("conv1b", 64, 64, 3),
    ("conv2a", 64, 64, 3), ("conv2b", 64, 64, 3),
    ("conv3a", 64, 128, 3), ("conv3b", 128, 128, 3),
    ("conv4a", 128, 128, 3), ("conv4b", 128, 128, 3),
    ("convPa", 128, 256, 3), ("convPb", 256, CELL * CELL + 1, 1),
    ("convDa", 128, 256, 3), ("convDb", 256, 256, 1),
)
"""``(name, in channels, out channels, kernel)`` of every convolution (stride 1, 'same' padding).
The first eight are the encoder (a 2x2 max pool after ``conv1b``, ``conv2b``, ``conv3b``); ``P``
is the detector head, ``D`` the descriptor head. The names are the state-dict keys."""

NO_WEIGHTS = ("SuperPoint needs the path of your own weights file, MagicLeap's superpoint_v1.pth "
              "(fedetr track --weights PATH, fedetr benchmark --superpoint-weights PATH); "
              "fedetr ships and downloads no SuperPoint weights")


def build_superpoint():
    """A randomly initialised SuperPoint network in eval mode on CPU.

    Returns:
        ``torch.nn.ModuleDict`` of the convolutions of :data:`LAYERS`, by name; its state dict has
        MagicLeap's keys. Run it with :func:`superpoint_maps`.
    """
    import torch

    return torch.nn.ModuleDict({name: torch.nn.Conv2d(c_in, c_out, k, padding=k // 2)
                                for name, c_in, c_out, k in LAYERS}).eval()


def _names(keys) -> str:
    """The first four of ``keys`` (sorted) and how many more, for error messages."""
    keys = sorted(map(str, keys))
    return ", ".join(keys[:4]) + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")


def load_superpoint(path: str | Path):
    """The SuperPoint network with the user's weights, strictly loaded (see the module docstring).

    The file is read with ``torch.load(weights_only=True)``: no code in it is executed.

    Raises:
        CheckpointError: naming the file, when it does not exist, cannot be read, is not a state
            dict of tensors, or has missing / unexpected keys or tensors of the wrong shape.
    """
    import torch

    from fedetr.nn.checkpoint import read_torch_dict

    state = read_torch_dict(Path(path), "SuperPoint weights")
    odd = [k for k, v in state.items() if not torch.is_tensor(v)]
    if odd:
        raise CheckpointError(f"not a SuperPoint state dict: no tensor under {_names(odd)}", path)
    net = build_superpoint()
    expected = net.state_dict()
    missing, unexpected = set(expected) - set(state), set(state) - set(expected)
    if missing or unexpected:
        parts = ([f"missing keys {_names(missing)}"] if missing else []) + \
                ([f"unexpected keys {_names(unexpected)}"] if unexpected else [])
        raise CheckpointError("not MagicLeap's SuperPoint state dict: " + "; ".join(parts), path)
    wrong = [f"{k} {list(state[k].shape)} (expected {list(v.shape)})" for k, v in expected.items()
             if state[k].shape != v.shape]
    if wrong:
        raise CheckpointError("SuperPoint tensors of the wrong shape: " + ", ".join(wrong), path)
    net.load_state_dict(state, strict=True)
    return net


def _encode(net, image):
    """Encoder: ``[B, 1, H, W]`` (H, W multiples of 8) -> ``[B, 128, H/8, W/8]`` features."""
    import torch.nn.functional as F

    x = image
    for i, (name, *_) in enumerate(LAYERS[:8]):
        x = F.relu(net[name](x))
        if i in (1, 3, 5):
            x = F.max_pool2d(x, 2)
    return x


def _heat(logits):
    """Detector logits ``[B, 65, Hc, Wc]`` -> keypoint probability ``[B, 8 Hc, 8 Wc]`` in [0, 1].

    Softmax over the 64 cell pixels and the dustbin, dustbin dropped, channel ``8 dy + dx`` moved to
    pixel ``(8 row + dy, 8 col + dx)`` (depth to space).
    """
    import torch.nn.functional as F

    prob = F.softmax(logits, dim=1)[:, :-1]
    return F.pixel_shuffle(prob, CELL)[:, 0]


def superpoint_maps(net, image):
    """Dense SuperPoint outputs of a batch of gray images.

    Args:
        net: from :func:`build_superpoint` or :func:`load_superpoint`.
        image: ``[B, 1, H, W]`` float tensor, intensity in [0, 1]; any H, W (padded on the right and
            bottom by edge replication to multiples of 8, the heat map cropped back).

    Returns:
        ``(heat, descriptors)``: ``[B, H, W]`` keypoint probability in [0, 1], and
        ``[B, 256, ceil(H/8), ceil(W/8)]`` descriptors, unit-norm along dim 1, one per 8x8 cell of
        the padded image.
    """
    import torch.nn.functional as F

    h, w = image.shape[-2:]
    x = F.pad(image, (0, -w % CELL, 0, -h % CELL), mode="replicate")
    feat = _encode(net, x)
    heat = _heat(net["convPb"](F.relu(net["convPa"](feat))))[:, :h, :w]
    desc = F.normalize(net["convDb"](F.relu(net["convDa"](feat))), dim=1)
    return heat, desc


def nms_keypoints(heat: np.ndarray, *, threshold: float, radius: int, border_px: int,
                  top_k: int) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints of a heat map: threshold, greedy NMS, border removal, best ``top_k``.

    Pixels above ``threshold`` are visited by decreasing score (ties: row-major order); each one
    not within ``radius`` px (Chebyshev: a (2 radius + 1)² square) of an already kept one is kept.
    Keypoints closer than ``border_px`` to the image border are then dropped.

    Args:
        heat: ``[H, W]`` keypoint probability.

    Returns:
        ``(keypoints, scores)``: ``[N, 2]`` int64 ``(x, y)`` px and ``[N]`` heat values, by
        decreasing score, N <= top_k.
    """
    h, w = heat.shape
    ys, xs = np.nonzero(heat > threshold)
    order = np.argsort(-heat[ys, xs], kind="stable")
    taken = np.zeros((h + 2 * radius, w + 2 * radius), bool)  # padded: windows never leave it
    kept = []
    for y, x in zip(ys[order].tolist(), xs[order].tolist()):
        if not taken[y + radius, x + radius]:
            kept.append((x, y))
            taken[y:y + 2 * radius + 1, x:x + 2 * radius + 1] = True
    kp = np.array(kept, np.int64).reshape(-1, 2)
    inside = (kp[:, 0] >= border_px) & (kp[:, 0] < w - border_px) & \
             (kp[:, 1] >= border_px) & (kp[:, 1] < h - border_px)
    kp = kp[inside][:top_k]
    return kp, heat[kp[:, 1], kp[:, 0]]


def sample_descriptors(desc, keypoints: np.ndarray):
    """Bilinearly interpolated descriptors at keypoints.

    Args:
        desc: ``[256, Hc, Wc]`` descriptor map (one per 8x8 cell; cell ``(i, j)`` covers pixels
            ``8 i .. 8 i + 7`` by ``8 j .. 8 j + 7``, its centre is pixel ``(8 j + 3.5, 8 i + 3.5)``).
        keypoints: ``[N, 2]`` ``(x, y)`` px.

    Returns:
        ``[N, 256]`` float tensor, unit-norm rows (edge cells extend to the image border).
    """
    import torch
    import torch.nn.functional as F

    _, hc, wc = desc.shape
    xy = torch.as_tensor(keypoints, dtype=desc.dtype)
    size = torch.tensor([wc, hc], dtype=desc.dtype) * CELL
    grid = (2 * (xy + 0.5) / size - 1)[None, None]  # pixel centres, align_corners=False
    out = F.grid_sample(desc[None], grid, mode="bilinear", padding_mode="border", align_corners=False)
    return F.normalize(out[0, :, 0].T, dim=1)


def detect_superpoint(net, img: np.ndarray, *, threshold: float = 0.015, nms_radius: int = 4,
                      border_px: int = 4, top_k: int = 500):
    """SuperPoint keypoints and descriptors of one frame.

    Args:
        net: from :func:`load_superpoint`.
        img: ``[H, W]`` uint8 gray frame.
        threshold, nms_radius, border_px, top_k: see :func:`nms_keypoints`.

    Returns:
        ``(keypoints, descriptors)``: ``[N, 2]`` float64 ``(x, y)`` px (whole pixels) and ``[N, 256]``
        unit-norm float tensor, by decreasing score.
    """
    import torch

    with torch.inference_mode():
        heat, desc = superpoint_maps(net, torch.from_numpy(img)[None, None].float() / 255.0)
        kp, _ = nms_keypoints(heat[0].numpy(), threshold=threshold, radius=nms_radius, border_px=border_px,
                              top_k=top_k)
        return kp.astype(np.float64), sample_descriptors(desc[0], kp)


def track_superpoint(recording: Recording, *, weights, threshold: float = 0.015, nms_radius: int = 4,
                     border_px: int = 4, top_k: int = 500, min_cossim: float = 0.755,
                     max_displacement_px: float = 30.0, progress=None) -> Tracks:
    """Detect SuperPoint keypoints in every frame and chain mutual nearest-neighbour descriptor matches.

    Args:
        recording: a recording with frames; rows are stamped with each frame's exposure end (µs).
        weights: path of the user's ``superpoint_v1.pth`` (see the module docstring); required.
        threshold: minimum keypoint probability (MagicLeap's demo: 0.015).
        nms_radius: NMS half-window in px (the demo's 4).
        border_px: keypoints closer to the image border are dropped (the demo's 4).
        top_k: at most this many keypoints per frame, the best-scoring.
        min_cossim: minimum descriptor cosine similarity of a match; 0.755 is the demo's descriptor
            distance threshold 0.7 (for unit vectors, cos = 1 - d² / 2).
        max_displacement_px: matches moving farther between consecutive frames are rejected.
        progress: optional callable called once per frame.

    Returns:
        :class:`Tracks` as :func:`~fedetr.baselines.frames.chain_matches` builds them.

    Raises:
        ConfigError: ``weights`` is None. CheckpointError: see :func:`load_superpoint`.
    """
    if weights is None:
        raise ConfigError(NO_WEIGHTS)
    net = load_superpoint(weights)

    def detect(img: np.ndarray):
        return detect_superpoint(net, img, threshold=threshold, nms_radius=nms_radius, border_px=border_px,
                                 top_k=top_k)

    return chain_matches(recording, "superpoint", detect, min_cossim=min_cossim,
                         max_displacement_px=max_displacement_px, progress=progress)
