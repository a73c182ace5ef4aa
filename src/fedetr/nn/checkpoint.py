"""Loading and saving FE-DeTr weights: :func:`load_model`, :func:`save_checkpoint`.

Two formats load:

* **ours** (written by :func:`save_checkpoint`): a torch file holding a dict with ``format`` =
  :data:`FORMAT`, ``version``, ``state_dict`` (our key names), ``config`` (:class:`FeDeTrConfig`
  fields, including the voxel convention and the frame scale the weights expect) and ``metadata``
  (training information, free-form).
* **the authors' release** (a PyTorch Lightning checkpoint whose ``state_dict`` keys all start
  with ``model.``): the keys are mapped onto ours by :data:`RELEASE_KEY_MAP`. Tensors the release
  stores as convs on 1x1 maps become linear layers (the centre tap is the only one that sees data;
  spec/network.md A.3, A.5) and its ``[1, C, 1, 1]`` norm parameters become ``[C]``.

Loading is strict: every stored key must be used and every model tensor filled with the right
shape, or a :class:`~fedetr.errors.CheckpointError` lists the problems. Files are read with
``torch.load(weights_only=True)``: no code in a checkpoint is ever executed.
"""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path

import torch

from fedetr.atomic import atomic_output
from fedetr.errors import CheckpointError
from fedetr.nn.model import FeDeTr, FeDeTrConfig

FORMAT = "fedetr-checkpoint"
VERSION = 1
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "fedetr_default.pt"
"""Weights shipped with the package (``path=None`` in :func:`load_model`)."""

RELEASE_KEY_MAP: list[tuple[str, str]] = [
    (r"frame_coarse_feature_extractor\.", "frame_encoder."),
    (r"event_coarse_feature_extractor\.", "event_encoder."),
    (r"(frame|event)_encoder\.input_layer\.0\.", r"\1_encoder.stem."),
    (r"(frame|event)_encoder\.extractor\.0\.conv1\.", r"\1_encoder.reduce.conv."),
    (r"(frame|event)_encoder\.extractor\.0\.bn1\.", r"\1_encoder.reduce.norm."),
    (r"(frame|event)_encoder\.extractor\.0\.conv2\.", r"\1_encoder.spatial.conv."),
    (r"(frame|event)_encoder\.extractor\.0\.bn2\.", r"\1_encoder.spatial.norm."),
    (r"(frame|event)_encoder\.extractor\.0\.conv3\.", r"\1_encoder.expand.conv."),
    (r"(frame|event)_encoder\.extractor\.0\.bn3\.", r"\1_encoder.expand.norm."),
    (r"(frame|event)_encoder\.extractor\.0\.downsample\.", r"\1_encoder.shortcut."),
    (r"backbone\.(frame|event)_CBR\.0\.", r"fusion.\1_proj.conv."),
    (r"backbone\.(frame|event)_CBR\.1\.", r"fusion.\1_proj.norm."),
    (r"backbone\.K_f_generator\.1\.", "fusion.frame_gate."),
    (r"backbone\.K_e_generator\.1\.", "fusion.event_gate."),
    (r"backbone\.f_e_conv\.", "fusion.frame_mix."),
    (r"backbone\.e_f_conv\.", "fusion.event_mix."),
    (r"backbone\.cmt_block\.0\.", "fusion.merge."),
    (r"backbone\.cmt_block\.1\.norm1\.", "fusion.transformer.norm_in."),
    (r"backbone\.cmt_block\.1\.norm2\.", "fusion.transformer.norm_out."),
    (r"backbone\.cmt_block\.1\.layer\.0\.norm1\.", "fusion.transformer.attn_norm."),
    (r"backbone\.cmt_block\.1\.layer\.0\.norm2\.", "fusion.transformer.ffn_norm."),
    (r"backbone\.cmt_block\.1\.layer\.0\.attn\.sr\.", "fusion.transformer.attn.reduce."),
    (r"backbone\.cmt_block\.1\.layer\.0\.attn\.norm\.", "fusion.transformer.attn.reduce_norm."),
    (r"backbone\.cmt_block\.1\.layer\.0\.attn\.cpeg\.proj\.", "fusion.transformer.attn.key_position."),
    (r"backbone\.cmt_block\.1\.layer\.0\.attn\.(query|key|value|proj)\.", r"fusion.transformer.attn.\1."),
    (r"backbone\.cmt_block\.1\.layer\.0\.ffn\.conv1\.", "fusion.transformer.ffn.expand."),
    (r"backbone\.cmt_block\.1\.layer\.0\.ffn\.conv2\.", "fusion.transformer.ffn.depthwise."),
    (r"backbone\.cmt_block\.1\.layer\.0\.ffn\.conv3\.0\.", "fusion.transformer.ffn.project.conv."),
    (r"backbone\.cmt_block\.1\.layer\.0\.ffn\.conv3\.1\.", "fusion.transformer.ffn.project.norm."),
    (r"backbone\.output_BCR\.0\.", "fusion.output.conv."),
    (r"backbone\.output_BCR\.1\.", "fusion.output.norm."),
    (r"head\.recurrent_layer\.recurrent_module\.conv_x2h\.0\.", "head.recurrent.input_conv.conv."),
    (r"head\.recurrent_layer\.recurrent_module\.conv_x2h\.1\.", "head.recurrent.input_conv.norm."),
    (r"head\.recurrent_layer\.recurrent_module\.timepool\.conv_h2h\.", "head.recurrent.hidden_conv."),
    (r"head\.static_conv\.0\.", "head.static.conv."),
    (r"head\.static_conv\.1\.", "head.static.norm."),
    (r"head\.motion_extractor\.conv_mask\.", "head.motion.spatial_logits."),
    (r"head\.motion_extractor\.channel_mul_conv\.0\.", "head.motion.channel_fc1."),
    (r"head\.motion_extractor\.channel_mul_conv\.1\.", "head.motion.channel_norm."),
    (r"head\.motion_extractor\.channel_mul_conv\.3\.", "head.motion.channel_fc2."),
    (r"head\.motion_extractor\.output_layer\.0\.", "head.motion.output."),
    (r"head\.deformable_conv_offset_predictor_list\.(\d+)\.", r"head.offsets.steps.\1."),
    (r"head\.deformable_conv_list\.(\d+)\.weight", r"head.propagation.\1.weight"),
    (r"head\.deformable_BR_list\.(\d+)\.0\.", r"head.propagation.\1.norm."),
    (r"head\.output_atten\.fc\.0\.", "head.se.squeeze."),
    (r"head\.output_atten\.fc\.2\.", "head.se.excite."),
    (r"head\.output_layer\.0\.conv1\.", "head.output.reduce.conv."),
    (r"head\.output_layer\.0\.bn1\.", "head.output.reduce.norm."),
    (r"head\.output_layer\.0\.conv2\.", "head.output.spatial.conv."),
    (r"head\.output_layer\.0\.bn2\.", "head.output.spatial.norm."),
    (r"head\.output_layer\.0\.conv3\.", "head.output.expand.conv."),
    (r"head\.output_layer\.0\.bn3\.", "head.output.expand.norm."),
    (r"head\.output_layer\.1\.", "head.output.refine."),
    (r"head\.output_layer\.3\.", "head.output.logits."),
]
"""Regex substitutions (applied in order, each at the start of the key) from the release's
``FrameEventNet`` names (``model.`` stripped) to :class:`FeDeTr` names."""


def release_key(key: str) -> str:
    """Our name for a release state-dict key (``model.`` already stripped)."""
    for pattern, repl in RELEASE_KEY_MAP:
        key = re.sub("^" + pattern, repl, key)
    return key


def _fit(name: str, value: torch.Tensor, target: torch.Tensor) -> torch.Tensor | str:
    """The release tensor ``value`` in the shape of our ``target``, or a problem description."""
    if value.shape == target.shape:
        return value
    if value.ndim == 4 and target.ndim == 2 and value.shape[:2] == target.shape:
        return value[:, :, value.shape[2] // 2, value.shape[3] // 2]  # conv on a 1x1 map: centre tap
    if value.numel() == target.numel() and [s for s in value.shape if s != 1] == [s for s in target.shape if s != 1]:
        return value.reshape(target.shape)  # [1, C, 1, 1] / [C, 1, 1] norm parameters -> [C]
    return f"{name}: shape {tuple(value.shape)} does not fit {tuple(target.shape)}"


def _problems_message(problems: list[str]) -> str:
    shown = "; ".join(problems[:8])
    more = f" (and {len(problems) - 8} more)" if len(problems) > 8 else ""
    return f"the weights do not fit the FE-DeTr network: {shown}{more}"


def load_state(model: FeDeTr, state: dict, path: Path, *, release: bool) -> None:
    """Copy ``state`` into ``model`` strictly; raise :class:`CheckpointError` listing every problem."""
    own = model.state_dict()
    converted, problems = {}, []
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            problems.append(f"{key}: not a tensor")
            continue
        name = release_key(key) if release else key
        if name not in own:
            problems.append(f"unexpected key {key}")
            continue
        fitted = _fit(key, value, own[name]) if release else value
        if isinstance(fitted, str) or fitted.shape != own[name].shape:
            problems.append(fitted if isinstance(fitted, str) else
                            f"{key}: shape {tuple(value.shape)}, expected {tuple(own[name].shape)}")
            continue
        converted[name] = fitted
    problems += [f"missing key {k}" for k in own if k not in converted]
    if problems:
        raise CheckpointError(_problems_message(problems), path)
    model.load_state_dict(converted, strict=True)


def read_torch_dict(path: Path, kind: str = "checkpoint") -> dict:
    """The dictionary saved in the PyTorch file ``path``, loaded with ``weights_only=True`` (no code runs).

    Raises :class:`CheckpointError` naming the file and ``kind`` (e.g. "checkpoint") when it does
    not exist, cannot be read, or holds something other than a dictionary.
    """
    if not path.is_file():
        raise CheckpointError(f"no such {kind} file", path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike
        raise CheckpointError(f"not a readable PyTorch {kind} file ({type(exc).__name__}: {exc})".split("\n")[0],
                              path) from None
    if not isinstance(data, dict):
        raise CheckpointError(f"not a {kind} dictionary (got {type(data).__name__})", path)
    return data


def _config(raw, path: Path) -> FeDeTrConfig:
    if not isinstance(raw, dict):
        raise CheckpointError("the checkpoint's config is not a dictionary", path)
    known = {f.name for f in fields(FeDeTrConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise CheckpointError(f"unknown config fields {unknown}", path)
    try:
        return FeDeTrConfig(**raw)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"invalid config: {exc}", path) from None


RELEASE_SOURCE = "FE-DeTr release (Lightning checkpoint)"
"""``checkpoint_metadata["source"]`` of a model loaded from the authors' released checkpoint."""


def is_release_model(model) -> bool:
    """Whether ``model`` (a :class:`FeDeTr` from :func:`load_model`) holds the authors' released weights."""
    return (getattr(model, "checkpoint_metadata", None) or {}).get("source") == RELEASE_SOURCE


def read_checkpoint(path: str | Path) -> tuple[FeDeTrConfig, dict, bool, dict]:
    """Parse a checkpoint file: ``(config, state_dict, is_release, metadata)``; nothing is built."""
    path = Path(path)
    data = read_torch_dict(path)
    if data.get("format") == FORMAT:
        if data.get("version") != VERSION:
            raise CheckpointError(f"fedetr checkpoint version {data.get('version')!r} is not supported "
                                  f"(this fedetr reads version {VERSION})", path)
        state = data.get("state_dict")
        if not isinstance(state, dict):
            raise CheckpointError("the checkpoint has no state_dict", path)
        return _config(data.get("config", {}), path), state, False, dict(data.get("metadata") or {})
    state = data.get("state_dict")
    if isinstance(state, dict) and state and all(isinstance(k, str) and k.startswith("model.") for k in state):
        meta = {"source": RELEASE_SOURCE, "epoch": data.get("epoch"),
                "global_step": data.get("global_step"), "hyper_parameters": data.get("hyper_parameters")}
        return FeDeTrConfig(), {k[len("model."):]: v for k, v in state.items()}, True, meta
    raise CheckpointError(f"neither a fedetr checkpoint (format {FORMAT!r}) nor the FE-DeTr release's "
                          "Lightning checkpoint (state_dict keys 'model.*')", path)


def load_model(path: str | Path | None = None, *, fast: bool = True, device: str | torch.device = "cpu") -> FeDeTr:
    """Build :class:`FeDeTr` from a checkpoint, in eval mode, on ``device``.

    Args:
        path: our checkpoint or the authors' released Lightning checkpoint; None loads the weights
            shipped with the package (``fedetr/weights/fedetr_default.pt``).
        fast: fuse the model for inference (:meth:`FeDeTr.fuse`: BN folded, our multithreaded
            deformable conv, SDPA). False keeps the faithful form (torchvision's deformable conv,
            explicit attention, nothing fused), which is also the trainable one.
        device: torch device.

    Returns:
        the model; ``model.config`` says which voxel convention and frame scale it expects and
        ``model.checkpoint_metadata`` holds the checkpoint's metadata.

    Raises:
        CheckpointError: missing or unreadable file, unknown format, or weights that do not fit.
    """
    if path is None:
        if not DEFAULT_WEIGHTS.is_file():
            raise CheckpointError("no default weights are shipped with this fedetr installation yet; "
                                  "pass the path of a checkpoint (ours or the FE-DeTr release's)", DEFAULT_WEIGHTS)
        path = DEFAULT_WEIGHTS
    path = Path(path)
    config, state, release, metadata = read_checkpoint(path)
    impl = {"deform": "gather", "attention": "sdpa"} if fast else {"deform": "torchvision", "attention": "matmul"}
    config = FeDeTrConfig(**{**config.to_dict(), **impl})
    model = FeDeTr(config)
    load_state(model, state, path, release=release)
    model.checkpoint_metadata = metadata
    model.eval()
    if fast:
        model.fuse()
    return model.to(device)


def save_checkpoint(model: FeDeTr, path: str | Path, *, metadata: dict | None = None) -> Path:
    """Write ``model`` as a fedetr checkpoint (atomically) and return the path.

    Args:
        model: an unfused :class:`FeDeTr` (the state dict of a fused model has no BN layers).
        path: output file (conventionally ``.pt``).
        metadata: training information to keep with the weights (data, epochs, seed, git commit...);
            plain Python values and tensors only.
    """
    if model.is_fused:
        raise CheckpointError("a fused model cannot be saved; save the model before calling fuse()", path)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    payload = {"format": FORMAT, "version": VERSION, "config": model.config.to_dict(), "state_dict": state,
               "voxel_convention": model.config.voxel_convention,
               "frame_normalisation": f"frame / {model.config.frame_scale:g}", "metadata": dict(metadata or {})}
    path = Path(path)
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)
    return path
