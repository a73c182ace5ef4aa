"""Training configuration: one YAML file (``src/fedetr/configs/*.yaml``) read into dataclasses.

Sections: ``seed``, ``model`` (:class:`fedetr.nn.FeDeTrConfig` overrides), ``init_weights`` (a
fedetr weights file to fine-tune instead of a random initialisation), ``data``, ``loss``,
``pretrain`` (fedetr's optional supervised corner stage), ``stage_a`` (consistency + peaky, stepped
schedule), ``stage_b`` (consistency + consistency-peaky), ``trainer``. Unknown keys and wrong types
raise :class:`~fedetr.errors.ConfigError` naming the file and the key. Epochs are numbered from 0:
the ``pretrain.epochs`` come first (none by default: the paper's schedule), then stage (a), then
stage (b); stage (a)'s milestones count from its own first epoch.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import yaml

from fedetr.errors import ConfigError
from fedetr.simulate.corners import CornerParams


@dataclass(frozen=True)
class DataConfig:
    """Simulated training streams.

    Attributes:
        height, width: training image size (pixels).
        batch_size: parallel video streams per device (process).
        steps: windows per batch T: the truncated-BPTT length (10 in the release).
        batches_per_epoch: batches per epoch and device.
        frames_per_video: range ``[lo, hi)`` of a video's length in simulator sub-frames (drawn per video).
        raw_frames_base, raw_frames_base_epochs, raw_frames_cycle: sub-frames per window ``R`` (the
            motion per step) as a curriculum: ``base`` for the first ``base_epochs`` epochs and the
            last one, otherwise ``cycle[epoch % len(cycle)]``.
        num_workers: DataLoader worker processes (0: in the training process).
        scenes: folder of images used as textures, or null for the built-in procedural scenes.
        exposure: range of the blur exposure as a fraction of the window (release 0.2 - 0.6).
        gamma: gamma values drawn per video (release list).
        pepper_probability: chance per video of pepper noise on the voxel grid.
        pepper_rate: per empty voxel cell, chance of a U(-1, 1) value.
        event_frame_probability: chance per video that the frame input is the event image of each
            window, as the detector feeds for blank frames and frameless recordings (fedetr's addition).
        overexposure_probability, overexposure_gain: chance per video that the frames are
            over-exposed, by a gain drawn log-uniformly from ``[lo, hi]`` before 8-bit clipping
            (fedetr's addition; the events are unchanged).
        hot_pixel_probability, hot_pixel_fraction, hot_pixel_hz: chance per video that the event
            camera has hot pixels, their share of the pixels and their ON-event rates (Hz), each
            drawn log-uniformly from ``[lo, hi]`` (fedetr's addition).
        randomize_noise: draw the event camera noise per video (release randomisation).
        max_flow_px: largest image motion between simulator sub-frames (pixels at the training size).
            The release bounds it by 1 px at the photo's original size (COCO, ~640 px wide) before
            resizing to 240 px, i.e. about 0.4 px at its training size.
    """

    height: int = 180
    width: int = 240
    batch_size: int = 2
    steps: int = 10
    batches_per_epoch: int = 2600
    frames_per_video: list[int] = field(default_factory=lambda: [200, 6000])
    raw_frames_base: int = 46
    raw_frames_base_epochs: int = 8
    raw_frames_cycle: list[int] = field(default_factory=lambda: [19, 46, 82])
    num_workers: int = 1
    scenes: str | None = None
    exposure: list[float] = field(default_factory=lambda: [0.2, 0.6])
    gamma: list[float] = field(default_factory=lambda: [0.1, 0.5, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15,
                                                        1.2, 2.0, 2.5, 4.0, 6.0])
    pepper_probability: float = 0.5
    pepper_rate: float = 5e-4
    event_frame_probability: float = 0.0
    overexposure_probability: float = 0.0
    overexposure_gain: list[float] = field(default_factory=lambda: [1.5, 12.0])
    hot_pixel_probability: float = 0.0
    hot_pixel_fraction: list[float] = field(default_factory=lambda: [1e-4, 2e-3])
    hot_pixel_hz: list[float] = field(default_factory=lambda: [50.0, 2000.0])
    randomize_noise: bool = True
    max_flow_px: float = 1.0


@dataclass(frozen=True)
class LossConfig:
    """Loss geometry (pixels): consistency patch and stride, peaky window, padding rule (see fedetr.train.losses)."""

    patch: int = 30
    stride: int = 15
    window: int = 31
    include_pad: bool = False


@dataclass(frozen=True)
class PretrainConfig:
    """Supervised corner pretraining (fedetr's addition, :mod:`fedetr.simulate.corners`).

    A focal loss (:func:`~fedetr.train.losses.corner_focal_loss`) between the logits and ground-truth
    corner heatmaps of the simulated plane, before the paper's self-supervised stages. ``epochs``
    (0: off); ``lr`` in its first epoch, multiplied by ``lr_gamma`` at each further one;
    ``corners``: the target settings (:class:`~fedetr.simulate.corners.CornerParams`);
    ``shape_weight``: weight of :func:`~fedetr.train.losses.blob_shape_loss` added to the focal loss
    (0: the focal loss alone); ``centroid_weight``: the same for
    :func:`~fedetr.train.losses.heat_centroid_loss` (per pixel of centroid error); ``warp_weight``:
    the same for :func:`~fedetr.train.losses.frame_instant_warp_loss` (each instant against the
    frame instant's heat moved by the true motion); ``warp_calibrate``: null, or ``[keep, birth]``:
    that loss then compares the heat the detector reads after an export with
    ``--calibrate KEEP/BIRTH`` (:func:`fedetr.detect.threshold_calibration`); ``warp_teacher``:
    ``"self"`` (the trained network's own frame instant teaches the other instants) or
    ``"initial"`` (a frozen copy of the starting weights teaches all instants, the frame instant
    included) or ``"initial-peak"`` (the same, with the copy's highest heat over the window's
    instants as its frame instant's; ``teacher_peak`` of the loss); ``flow_weight``: weight of
    :func:`~fedetr.train.losses.offset_flow_loss` (the deformable steps' mean offsets against the
    true image motion, pixels).
    """

    epochs: int = 0
    lr: float = 1e-3
    lr_gamma: float = 1.0
    corners: CornerParams = field(default_factory=CornerParams)
    shape_weight: float = 0.0
    centroid_weight: float = 0.0
    warp_weight: float = 0.0
    warp_calibrate: list[float] | None = None
    warp_teacher: str = "self"
    flow_weight: float = 0.0


@dataclass(frozen=True)
class StageAConfig:
    """Stage (a): ``L_consist + alpha · L_peaky``; at each milestone epoch lr ×= lr_gamma, alpha ×= alpha_gamma."""

    epochs: int = 30
    lr: float = 3e-4
    alpha: float = 0.25
    milestones: list[int] = field(default_factory=lambda: [6, 12, 18])
    lr_gamma: float = 0.75
    alpha_gamma: float = 2.0


@dataclass(frozen=True)
class StageBConfig:
    """Stage (b): ``L_consist + alpha · L_cp`` (consistency-weighted peaky) at a constant lr."""

    epochs: int = 1
    lr: float = 3e-4
    alpha: float = 2.0


@dataclass(frozen=True)
class TrainerConfig:
    """Lightning settings; ``accelerator``/``devices``/``num_nodes`` can be overridden on the command line."""

    accelerator: str = "auto"
    devices: int | str = 1
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    checkpoint_every_n_steps: int = 100
    log_every_n_steps: int = 10
    threads: int = 0
    progress_bar: bool = True
    max_steps: int = -1


@dataclass(frozen=True)
class TrainConfig:
    """The whole training run (see the module docstring).

    ``trainable``: null (train every weight) or the name prefixes of the parameters to train
    (``"head.motion"``, ``"head.offsets"``, ...); the others, and their BatchNorm statistics, stay
    as ``init_weights`` gives them (fine-tuning one part of the network).
    """

    seed: int = 0
    model: dict = field(default_factory=dict)
    init_weights: str | None = None
    trainable: list[str] | None = None
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    stage_a: StageAConfig = field(default_factory=StageAConfig)
    stage_b: StageBConfig = field(default_factory=StageBConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)

    @property
    def total_epochs(self) -> int:
        return self.pretrain.epochs + self.stage_a.epochs + self.stage_b.epochs

    def in_pretrain(self, epoch: int) -> bool:
        return epoch < self.pretrain.epochs

    def in_stage_b(self, epoch: int) -> bool:
        return epoch >= self.pretrain.epochs + self.stage_a.epochs

    def _milestones_passed(self, epoch: int) -> int:
        return sum(1 for m in self.stage_a.milestones if epoch - self.pretrain.epochs >= m)

    def alpha(self, epoch: int) -> float:
        """Peaky weight at ``epoch`` (0 in pretraining, which has no peaky term)."""
        if self.in_pretrain(epoch):
            return 0.0
        if self.in_stage_b(epoch):
            return self.stage_b.alpha
        return self.stage_a.alpha * self.stage_a.alpha_gamma ** self._milestones_passed(epoch)

    def lr(self, epoch: int) -> float:
        """Learning rate at ``epoch``."""
        if self.in_pretrain(epoch):
            return self.pretrain.lr * self.pretrain.lr_gamma ** epoch
        if self.in_stage_b(epoch):
            return self.stage_b.lr
        return self.stage_a.lr * self.stage_a.lr_gamma ** self._milestones_passed(epoch)

    def raw_frames(self, epoch: int) -> int:
        """Raw simulator frames per window (the motion-per-step curriculum)."""
        d = self.data
        if epoch < d.raw_frames_base_epochs or epoch >= self.total_epochs - 1:
            return d.raw_frames_base
        return d.raw_frames_cycle[epoch % len(d.raw_frames_cycle)]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _convert(value: Any, hint: Any, where: str, source: str | None) -> Any:
    origin = get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where, source)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list, got {value!r}", source)
        (item,) = get_args(hint)
        return [_convert(v, item, f"{where}[{i}]", source) for i, v in enumerate(value)]
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a mapping, got {value!r}", source)
        return dict(value)
    options = get_args(hint) or (hint,)
    lists = [t for t in options if get_origin(t) is list]
    if lists and value is not None:  # e.g. list[str] | None
        return _convert(value, lists[0], where, source)
    if value is None:
        if type(None) in options:
            return None
        raise ConfigError(f"{where} must not be null", source)
    for t in options:
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if t in (str, bool) and isinstance(value, t):
            return value
    names = " or ".join(getattr(t, "__name__", str(t)) for t in options)
    raise ConfigError(f"{where} must be {names}, got {value!r}", source)


def _build(cls, values: Any, where: str, source: str | None):
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(f"{where or 'the config'} must be a mapping, got {values!r}", source)
    hints = get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown key {where + '.' if where else ''}{unknown[0]} (known: {', '.join(sorted(known))})",
                          source)
    kwargs = {k: _convert(v, hints[k], f"{where + '.' if where else ''}{k}", source) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a section's own checks (e.g. CornerParams) know no file
        if exc.path is not None:
            raise
        raise ConfigError(f"{where}: {exc.problem}" if where else exc.problem, source) from None


def _validate(cfg: TrainConfig, source: str | None) -> TrainConfig:
    d = cfg.data
    checks = [
        (d.height >= 32 and d.width >= 32, "data.height and data.width must be at least 32 pixels"),
        (min(d.height, d.width) >= cfg.loss.patch, "the images are smaller than loss.patch"),
        (d.batch_size >= 1 and d.steps >= 1 and d.batches_per_epoch >= 1, "data sizes must be positive"),
        (len(d.frames_per_video) == 2 and 1 <= d.frames_per_video[0] < d.frames_per_video[1],
         "data.frames_per_video must be [lo, hi) with 1 <= lo < hi"),
        (d.raw_frames_base >= 10 and all(r >= 10 for r in d.raw_frames_cycle) and d.raw_frames_cycle,
         "raw frames per window must be at least 10 (one per heatmap)"),
        (len(d.exposure) == 2 and 0 < d.exposure[0] <= d.exposure[1] <= 1, "data.exposure must be [lo, hi] in (0, 1]"),
        (len(d.gamma) > 0 and all(g > 0 for g in d.gamma), "data.gamma must list positive values"),
        (0 <= d.pepper_probability <= 1 and 0 <= d.pepper_rate <= 1, "pepper probabilities must lie in [0, 1]"),
        (0 <= d.event_frame_probability <= 1, "data.event_frame_probability must lie in [0, 1]"),
        (0 <= d.overexposure_probability <= 1, "data.overexposure_probability must lie in [0, 1]"),
        (len(d.overexposure_gain) == 2 and 1 <= d.overexposure_gain[0] <= d.overexposure_gain[1],
         "data.overexposure_gain must be [lo, hi] with 1 <= lo <= hi"),
        (0 <= d.hot_pixel_probability <= 1 and len(d.hot_pixel_fraction) == 2 and len(d.hot_pixel_hz) == 2
         and 0 < d.hot_pixel_fraction[0] <= d.hot_pixel_fraction[1] <= 1 and 0 < d.hot_pixel_hz[0] <= d.hot_pixel_hz[1],
         "data.hot_pixel_probability must lie in [0, 1], hot_pixel_fraction and hot_pixel_hz be [lo, hi] > 0"),
        (d.num_workers >= 0, "data.num_workers must be >= 0"),
        (cfg.stage_a.epochs >= 0 and cfg.stage_b.epochs >= 0 and cfg.total_epochs >= 1, "at least one epoch"),
        (cfg.stage_a.lr > 0 and cfg.stage_b.lr > 0 and cfg.pretrain.lr > 0, "learning rates must be positive"),
        (cfg.pretrain.epochs >= 0 and cfg.pretrain.lr_gamma > 0, "pretrain.epochs must be >= 0, pretrain.lr_gamma > 0"),
        (cfg.pretrain.shape_weight >= 0, "pretrain.shape_weight must be >= 0"),
        (cfg.pretrain.centroid_weight >= 0, "pretrain.centroid_weight must be >= 0"),
        (cfg.pretrain.warp_weight >= 0 and cfg.pretrain.flow_weight >= 0,
         "pretrain.warp_weight and pretrain.flow_weight must be >= 0"),
        (cfg.pretrain.warp_calibrate is None or (len(cfg.pretrain.warp_calibrate) == 2
                                                 and 0 < cfg.pretrain.warp_calibrate[0] < cfg.pretrain.warp_calibrate[1] < 1),
         "pretrain.warp_calibrate must be null or [keep, birth] with 0 < keep < birth < 1"),
        (cfg.pretrain.warp_teacher in ("self", "initial", "initial-peak"),
         "pretrain.warp_teacher must be self, initial or initial-peak"),
        (cfg.trainable is None or len(cfg.trainable) > 0, "trainable must be null or list parameter name prefixes"),
        (cfg.loss.window % 2 == 1, "loss.window must be odd"),
        (cfg.trainer.checkpoint_every_n_steps >= 1, "trainer.checkpoint_every_n_steps must be >= 1"),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message, source)
    return cfg


def config_from_dict(values: dict, source: str | Path | None = None) -> TrainConfig:
    """Build and validate a :class:`TrainConfig` from a mapping (as read from YAML)."""
    src = None if source is None else str(source)
    return _validate(_build(TrainConfig, values, "", src), src)


def builtin_config_path(name: str) -> Path:
    """Path of a packaged config (``"default"``, ``"tiny"``, ``"cpu"``)."""
    path = Path(str(resources.files("fedetr") / "configs" / f"{name}.yaml"))
    if not path.is_file():
        raise ConfigError(f"no packaged config named {name!r}", path)
    return path


def load_config(path: str | Path, overrides: dict | None = None) -> TrainConfig:
    """Read a YAML config (a file path, or the name of a packaged config); ``overrides`` are merged per section."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and "/" not in str(path):
        p = builtin_config_path(str(path))
    try:
        values = yaml.safe_load(p.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError("config file not found", p) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML ({str(exc).splitlines()[0]})", p) from None
    if not isinstance(values, dict):
        raise ConfigError("the config must be a mapping of sections", p)
    for section, entries in (overrides or {}).items():
        if isinstance(entries, dict):
            values[section] = {**(values.get(section) or {}), **entries}
        else:
            values[section] = entries
    return config_from_dict(values, p)
