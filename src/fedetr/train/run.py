"""Run a training: build the Lightning trainer from a :class:`TrainConfig`, fit, export the weights.

Output folder layout (``out``)::

    checkpoints/last.ckpt        Lightning checkpoint, rewritten atomically every N steps (resume point)
    logs/version_K/metrics.csv   CSV log of the losses, alpha and lr
    tensorboard/version_K/       TensorBoard log (when the tensorboard package is installed)
    config.yaml                  the resolved configuration
    fedetr.pt                    the final weights in fedetr's format (fedetr.load_model reads it)
"""

from __future__ import annotations

import importlib.util
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import lightning as L
import torch
import yaml
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from lightning.pytorch.plugins.io import TorchCheckpointIO

from fedetr.atomic import atomic_output
from fedetr.detect import threshold_calibration
from fedetr.errors import CheckpointError, ConfigError
from fedetr.nn.checkpoint import FORMAT, load_state, read_checkpoint, save_checkpoint
from fedetr.nn.model import FeDeTr
from fedetr.train.config import TrainConfig, config_from_dict
from fedetr.train.module import FedetrTrainModule, undo_calibration

LAST_CHECKPOINT = "checkpoints/last.ckpt"


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint I/O that writes through :func:`fedetr.atomic.atomic_output`: a kill
    during a save leaves the previous checkpoint intact."""

    def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
        with atomic_output(path) as tmp:
            torch.save(checkpoint, tmp)


@dataclass
class TrainResult:
    """What :func:`train` produced: exported weights (None on processes other than 0), the resume
    checkpoint, steps done, wall time of this run (s)."""

    weights: Path | None
    checkpoint: Path
    global_step: int
    seconds: float


def build_trainer(config: TrainConfig, out: Path) -> L.Trainer:
    """The Lightning trainer for ``config`` writing into ``out`` (see the module docstring)."""
    tc = config.trainer
    loggers = [CSVLogger(out, name="logs", flush_logs_every_n_steps=tc.checkpoint_every_n_steps)]
    if importlib.util.find_spec("tensorboard") is not None:
        loggers.append(TensorBoardLogger(out, name="tensorboard", default_hp_metric=False))
    checkpoints = ModelCheckpoint(dirpath=out / "checkpoints", filename="step{step}", auto_insert_metric_name=False,
                                  every_n_train_steps=tc.checkpoint_every_n_steps, save_last=True, save_top_k=0,
                                  save_on_train_epoch_end=True, enable_version_counter=False)
    return L.Trainer(accelerator=tc.accelerator, devices=tc.devices, num_nodes=tc.num_nodes, strategy=tc.strategy,
                     precision=tc.precision, max_epochs=config.total_epochs, max_steps=tc.max_steps,
                     logger=loggers, callbacks=[checkpoints], plugins=[AtomicCheckpointIO()],
                     log_every_n_steps=tc.log_every_n_steps, enable_progress_bar=tc.progress_bar,
                     reload_dataloaders_every_n_epochs=1, num_sanity_val_steps=0, limit_val_batches=0,
                     enable_model_summary=False, deterministic=False)


def train(config: TrainConfig, out: str | Path, *, resume: bool | str | Path = False,
          weights: str | Path | None = None) -> TrainResult:
    """Train (or continue training) and export the final weights.

    Args:
        config: the run's configuration.
        out: output folder (created).
        resume: False to start fresh; True to continue from ``out/checkpoints/last.ckpt``; or the
            path of a Lightning checkpoint to continue from.
        weights: where to export the final weights (default ``out/fedetr.pt``).

    Returns:
        :class:`TrainResult`. Only process 0 writes the exported weights.
    """
    out = Path(out)
    ckpt = None
    if resume:
        ckpt = out / LAST_CHECKPOINT if resume is True else Path(resume)
        if not ckpt.is_file():
            raise ConfigError("no checkpoint to resume from", ckpt)
    if config.trainer.threads > 0:
        torch.set_num_threads(config.trainer.threads)
    L.seed_everything(config.seed, workers=True, verbose=False)
    module = FedetrTrainModule(config)
    trainer = build_trainer(config, out)
    if trainer.is_global_zero:
        with atomic_output(out / "config.yaml") as tmp:
            tmp.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    start = time.perf_counter()
    with warnings.catch_warnings():
        # the stream position is restored by FedetrTrainModule's checkpoint hooks, not by the loader
        warnings.filterwarnings("ignore", message=".*resuming from a checkpoint that ended before the epoch ended.*")
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        trainer.fit(module, ckpt_path=ckpt)
    seconds = time.perf_counter() - start
    target = Path(weights) if weights is not None else out / "fedetr.pt"
    if trainer.is_global_zero:
        save_checkpoint(module.model.cpu().eval(), target,
                        metadata=_metadata(config, int(trainer.global_step), int(trainer.current_epoch)))
    return TrainResult(target if trainer.is_global_zero else None, out / LAST_CHECKPOINT, int(trainer.global_step),
                       seconds)


def _metadata(config: TrainConfig, global_step: int, epoch: int) -> dict:
    return {"trainer": "fedetr.train", "global_step": global_step, "epoch": epoch,
            "train_config": config.to_dict()}


def export_weights(checkpoint: str | Path, weights: str | Path,
                   calibrate: tuple[float, float] | None = None) -> Path:
    """Export the network of a training checkpoint (``checkpoints/*.ckpt``) to fedetr's weights format.

    The configuration stored in the checkpoint rebuilds the network; the weights file records the
    step, the epoch and that configuration in its metadata. ``calibrate = (keep, birth)`` folds the
    logit map of :func:`fedetr.detect.threshold_calibration` into the weights, so the detector's
    default thresholds select what ``keep`` / ``birth`` selected (recorded in the metadata).

    ``checkpoint`` may also be a fedetr weights file: its own calibration is undone first, so that
    ``calibrate`` re-calibrates the trained logits (``calibrate=None`` exports them uncalibrated).
    """
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise ConfigError("no training checkpoint to export", checkpoint)
    try:
        # our own Lightning checkpoint (optimizer state, loop state): not loadable with weights_only
        ckpt = torch.load(checkpoint, map_location="cpu", weights_only=False)
        if isinstance(ckpt, dict) and ckpt.get("format") == FORMAT:
            return _recalibrate(checkpoint, weights, calibrate)
        config = config_from_dict(ckpt["hyper_parameters"]["config"], checkpoint)
        module = FedetrTrainModule(config)
        module.load_state_dict(ckpt["state_dict"])
    except (KeyError, RuntimeError, EOFError) as exc:
        raise CheckpointError(f"not a fedetr training checkpoint ({exc})", checkpoint) from None
    return _save_calibrated(module.model.eval(), weights,
                            _metadata(config, int(ckpt["global_step"]), int(ckpt["epoch"])), calibrate)


def _recalibrate(source: Path, weights: str | Path, calibrate: tuple[float, float] | None) -> Path:
    """The fedetr weights file ``source`` with its logit calibration replaced by ``calibrate``."""
    config, state, _, metadata = read_checkpoint(source)
    model = FeDeTr(config)
    load_state(model, state, source, release=False)
    undo_calibration(model, metadata)
    metadata = {k: v for k, v in metadata.items() if k != "logit_calibration"}
    return _save_calibrated(model.eval(), weights, metadata | {"recalibrated_from": source.name}, calibrate)


def _save_calibrated(model: FeDeTr, weights: str | Path, metadata: dict,
                     calibrate: tuple[float, float] | None) -> Path:
    if calibrate is not None:
        scale, shift = threshold_calibration(*calibrate)
        model.calibrate_logits(scale, shift)
        metadata["logit_calibration"] = {"scale": scale, "shift": shift, "keep": calibrate[0], "birth": calibrate[1]}
    return save_checkpoint(model, weights, metadata=metadata)


def with_trainer_overrides(config: TrainConfig, **overrides) -> TrainConfig:
    """``config`` with the given ``trainer`` fields replaced (None values are ignored)."""
    values = {k: v for k, v in overrides.items() if v is not None}
    return replace(config, trainer=replace(config.trainer, **values)) if values else config
