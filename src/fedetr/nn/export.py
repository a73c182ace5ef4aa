"""ONNX export of one recurrent step of :class:`~fedetr.nn.model.FeDeTr`.

ONNX graphs hold no state, so the exported graph takes the ConvLSTM state as inputs and returns
the next one::

    (frame [B, 1, H, W] in [0, 1], voxel [B, bins, H, W], h [B, F, H, W], c [B, F, H, W])
        -> (logits [B, N, H, W], h [B, F, H, W], c [B, F, H, W])

Start a recording with ``h = c = 0`` (F = ``config.fused_channels``); feed each step's ``h, c``
to the next. The size ``B x H x W`` is fixed at export (one file per sensor size). The deformable
convolutions export as ONNX ``GridSample`` plus ``MatMul`` (our grid-sample gather,
:mod:`fedetr.nn.deform`), which every ONNX runtime implements, rather than the ``DeformConv`` op
that few runtimes support. Needs the extra ``fedetr[onnx]`` (onnx, onnxscript; onnxruntime to run).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from fedetr.atomic import atomic_output
from fedetr.errors import CheckpointError, ConfigError, FedetrError, ModelInputError
from fedetr.nn.model import FeDeTr, FeDeTrConfig

STATE_NAMES = ("h", "c")
INPUT_NAMES = ("frame", "voxel", *STATE_NAMES)
OUTPUT_NAMES = ("logits", "h_next", "c_next")
CONFIG_KEY = "fedetr_config"
"""Metadata key of the graph's :class:`FeDeTrConfig` (JSON)."""


class RecurrentStep(nn.Module):
    """``FeDeTr`` with its recurrent state passed in and out explicitly (see the module docstring)."""

    def __init__(self, model: FeDeTr):
        super().__init__()
        self.model = model

    def forward(self, frame: Tensor, voxel: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        self.model.recurrent_state = (h, c)
        logits = self.model(frame, voxel)
        h_next, c_next = self.model.recurrent_state
        return logits, h_next, c_next


def zero_state(model: FeDeTr, height: int, width: int, batch: int = 1) -> tuple[Tensor, Tensor]:
    """The start state ``(h, c)``: zeros ``[batch, fused_channels, height, width]`` float32."""
    zeros = torch.zeros(batch, model.config.fused_channels, height, width)
    return zeros, zeros.clone()


def export_onnx(model: FeDeTr, path: str | os.PathLike, height: int, width: int, *, batch: int = 1,
                opset: int = 18) -> Path:
    """Write ``model`` as an ONNX graph of one step (see the module docstring) to ``path``, atomically.

    Args:
        model: an eval-mode network (fused or not; its state is restored afterwards).
        path: output ``.onnx`` file.
        height, width: the fixed input size (pixels, >= ``config.attention_reduction``).
        batch: the fixed batch size.
        opset: ONNX opset (>= 16, the first with ``GridSample``).

    Returns:
        The written path. Raises :class:`ConfigError` for a bad size or opset and
        :class:`FedetrError` when the ONNX extra is missing.
    """
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        raise FedetrError("ONNX export needs the optional extra: pip install 'fedetr[onnx]'") from None
    path = Path(path)
    if path.suffix.lower() != ".onnx":
        raise ConfigError("the output must be an .onnx file", path)
    if opset < 16:
        raise ConfigError(f"opset {opset} has no GridSample; use 16 or later")
    r = model.config.attention_reduction
    if min(height, width) < r or batch < 1:
        raise ConfigError(f"export size must be at least {r}x{r} pixels and batch >= 1, got {width}x{height}, {batch}")
    if model.training:
        raise ConfigError("export an eval-mode model (call model.eval() first)")
    frame = torch.zeros(batch, model.config.frame_channels, height, width)
    voxel = torch.zeros(batch, model.config.event_bins, height, width)
    saved = model.recurrent_state
    try:
        with atomic_output(path) as tmp, torch.no_grad():
            program = torch.onnx.export(RecurrentStep(model).eval(), (frame, voxel, *zero_state(model, height, width, batch)),
                                        input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                                        opset_version=opset, dynamo=True, external_data=False, verbose=False)
            # the network's config (voxel convention, frame scale, widths) travels with the graph
            config = {**model.config.to_dict(), "deform": "gather", "attention": "sdpa"}
            program.model.metadata_props[CONFIG_KEY] = json.dumps(config)
            program.save(str(tmp))
    finally:
        model.recurrent_state = saved
    return path


def load_network(path: str | os.PathLike | None = None, device: str | torch.device = "cpu") -> "FeDeTr | OnnxStep":
    """The network for inference: an exported ``.onnx`` graph (:class:`OnnxStep`, CPU) or a checkpoint.

    Checkpoints (ours, the release's, None for the shipped weights) go to
    :func:`fedetr.nn.checkpoint.load_model` (fast path). Both results stream through
    :class:`fedetr.detect.Detector` alike.
    """
    if path is not None and Path(path).suffix.lower() == ".onnx":
        return OnnxStep(path).to(device)
    from fedetr.nn.checkpoint import load_model

    return load_model(path, device=device)


class OnnxStep:
    """Run an exported step graph with ONNX Runtime (CPU), keeping the recurrent state like ``FeDeTr``.

    Args:
        path: ``.onnx`` file written by :func:`export_onnx`.
        threads: intra-op threads (0: ONNX Runtime's default).

    ``step(frame [B, 1, H, W], voxel [B, bins, H, W])`` (float32 numpy) returns logits
    ``[B, N, H, W]``; :meth:`reset_state` starts a new recording. Calling it with torch tensors
    returns a tensor, so :class:`fedetr.detect.Detector` runs it like the model; ``config`` is the
    exported network's :class:`FeDeTrConfig`. The size is the one fixed at export.
    """

    def __init__(self, path: str | os.PathLike, threads: int = 0):
        try:
            import onnxruntime as ort
        except ImportError:
            raise FedetrError("running ONNX graphs needs onnxruntime: pip install 'fedetr[onnx]'") from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        # Idle pool threads sleep instead of spinning: they would steal the cores from torch, numba
        # and the tracker running in the same process between steps.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own untyped errors
            raise CheckpointError(f"not a loadable ONNX graph ({str(e).splitlines()[0][:200]})", path) from None
        shapes = {i.name: i.shape for i in self.session.get_inputs()}
        if set(shapes) != set(INPUT_NAMES):
            raise CheckpointError(f"not a fedetr step graph (inputs {sorted(shapes)})", path)
        self.state_shape = tuple(shapes["h"])
        self.input_shapes = {name: tuple(shapes[name]) for name in ("frame", "voxel")}
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            self.config = FeDeTrConfig(**json.loads(meta[CONFIG_KEY]))
        except (KeyError, TypeError, ValueError):
            raise CheckpointError(f"the graph carries no valid {CONFIG_KEY!r} metadata (export it with fedetr export)",
                                  path) from None
        self.path = Path(path)
        self.reset_state()

    def to(self, device: str | torch.device) -> "OnnxStep":
        if torch.device(device).type != "cpu":
            raise ConfigError(f"ONNX graphs run on the CPU here, not on {device}", self.path)
        return self

    def eval(self) -> "OnnxStep":
        return self

    def reset_state(self) -> None:
        self.state = (np.zeros(self.state_shape, np.float32), np.zeros(self.state_shape, np.float32))

    def __call__(self, frame: Tensor, voxel: Tensor) -> Tensor:
        for name, t in (("frame", frame), ("voxel", voxel)):
            if tuple(t.shape) != self.input_shapes[name]:
                raise ModelInputError(f"{name} {tuple(t.shape)} does not fit the graph's {self.input_shapes[name]}: "
                                      "export it again for this sensor size (fedetr export --size)", self.path)
        return torch.from_numpy(self.step(frame.cpu().numpy(), voxel.cpu().numpy()))

    def step(self, frame: np.ndarray, voxel: np.ndarray) -> np.ndarray:
        logits, h, c = self.session.run(None, {"frame": np.asarray(frame, np.float32),
                                               "voxel": np.asarray(voxel, np.float32),
                                               "h": self.state[0], "c": self.state[1]})
        self.state = (h, c)
        return logits
