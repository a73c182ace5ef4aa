"""The Lightning module: truncated BPTT over the simulated streams with the FE-DeTr losses.

Pretraining epochs (``pretrain.epochs``, fedetr's addition) use a different loss: the focal loss
of :func:`~fedetr.train.losses.corner_focal_loss` between the logits and the ground-truth corner
heatmaps of the batch (``target``), plus ``pretrain.shape_weight`` times
:func:`~fedetr.train.losses.blob_shape_loss` and ``pretrain.centroid_weight`` times
:func:`~fedetr.train.losses.heat_centroid_loss` against the same targets, and ``pretrain.warp_weight``
times :func:`~fedetr.train.losses.frame_instant_warp_loss` (the instants against the frame
instant's heat, moved by the true homographies). With ``trainable`` set, only the parameters
under those name prefixes train (:func:`freeze_all_but`).

A batch holds ``T`` consecutive windows of ``B`` video streams (:mod:`fedetr.train.data`). The
ConvLSTM state is carried from batch to batch (detached, spec/network.md (c)) and reset for the
streams whose video starts at a window (``first``). The ``10·T`` heatmaps of a batch form one
time-ordered list for the losses; pairs that straddle two videos are left out.

Exact resume: besides Lightning's own state (weights, Adam, scheduler, loop counters), a checkpoint
holds every process's recurrent state and the stream position, so a resumed run sees the same
batches from the same state as an uninterrupted one.
"""

from __future__ import annotations

import copy
from pathlib import Path

import lightning as L
import torch

from fedetr.detect import threshold_calibration
from fedetr.errors import CheckpointError, ConfigError
from fedetr.nn import FeDeTr, FeDeTrConfig
from fedetr.nn.checkpoint import load_state, read_checkpoint
from fedetr.train.config import TrainConfig
from fedetr.train.data import StreamLoader
from fedetr.train.losses import (FedetrLoss, blob_shape_loss, corner_focal_loss, frame_instant_warp_loss,
                                 heat_centroid_loss, offset_flow_loss)
from fedetr.train.warp import relative_homographies

CHECKPOINT_KEY = "fedetr"


IMPLEMENTATION_KEYS = ("deform", "attention")
"""``FeDeTrConfig`` fields that choose how the network is computed, not what it computes."""


def initialise_from(model: FeDeTr, path: str | Path) -> None:
    """Copy the weights of the fedetr weights file ``path`` into ``model`` (fine-tuning), in place.

    The file's network configuration must equal ``model``'s. A logit calibration folded into the
    file at export (``metadata["logit_calibration"]``) is undone, so that training goes on from the
    trained logits and a new export can calibrate afresh.

    Raises:
        CheckpointError: unreadable file, another configuration, or the authors' released
            checkpoint (fedetr's weights must not derive from it).
    """
    config, state, release, metadata = read_checkpoint(path)
    if release:
        raise CheckpointError("init_weights must be fedetr weights, not the released checkpoint", path)
    mine = {k: v for k, v in model.config.to_dict().items() if k not in IMPLEMENTATION_KEYS}
    theirs = {k: v for k, v in config.to_dict().items() if k not in IMPLEMENTATION_KEYS}
    if mine != theirs:
        changed = sorted(k for k in mine if mine[k] != theirs.get(k))
        raise CheckpointError(f"init_weights has another network configuration ({', '.join(changed)})", path)
    load_state(model, state, Path(path), release=False)
    undo_calibration(model, metadata)


def undo_calibration(model: FeDeTr, metadata: dict) -> None:
    """Undo, in place, the logit calibration a weights file's ``metadata["logit_calibration"]`` records
    (folded in at export), so that ``model`` gives the trained logits again; nothing without one."""
    calibration = metadata.get("logit_calibration")
    if calibration is not None:
        scale, shift = float(calibration["scale"]), float(calibration["shift"])
        with torch.no_grad():
            model.calibrate_logits(1.0 / scale, -shift / scale)


def freeze_all_but(model: torch.nn.Module, prefixes: list[str]) -> list[torch.nn.Module]:
    """Turn off the gradients of every parameter of ``model`` whose name starts with none of
    ``prefixes``; returns the BatchNorm layers left without a trainable parameter (to keep in eval
    mode, so that their running statistics stay as loaded).

    Raises:
        ConfigError: a prefix that names no parameter.
    """
    names = [name for name, _ in model.named_parameters()]
    for prefix in prefixes:
        if not any(name.startswith(prefix) for name in names):
            raise ConfigError(f"trainable: {prefix!r} names no parameter of the network")
    for name, parameter in model.named_parameters():
        parameter.requires_grad_(any(name.startswith(prefix) for prefix in prefixes))
    return [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
            and not any(p.requires_grad for p in m.parameters())]


def pair_validity(first: torch.Tensor, channels: int) -> torch.Tensor:
    """``[B, T]`` new-video flags → ``[B, T·channels − 1]`` validity of consecutive heatmap pairs.

    The pair (10t − 1, 10t) is invalid when step ``t >= 1`` starts a new video.
    """
    batch, steps = first.shape
    valid = torch.ones(batch, steps * channels - 1, dtype=torch.bool, device=first.device)
    if steps > 1:
        valid[:, channels - 1::channels] = ~first[:, 1:]
    return valid


class FedetrTrainModule(L.LightningModule):
    """Self-supervised training of :class:`fedetr.nn.FeDeTr` (stage (a) then stage (b), by epoch)."""

    def __init__(self, config: TrainConfig):
        super().__init__()
        self.config = config
        self.save_hyperparameters({"config": config.to_dict()})
        self.model = FeDeTr(FeDeTrConfig(**config.model))
        if config.init_weights is not None:
            initialise_from(self.model, config.init_weights)
        self._frozen_norms = [] if config.trainable is None else freeze_all_but(self.model, config.trainable)
        # the warp loss's frozen teacher: a list, so that it is no submodule (neither trained nor exported)
        pretrain = config.pretrain
        self._teacher = ([copy.deepcopy(self.model).eval().requires_grad_(False)]
                         if pretrain.warp_weight and pretrain.warp_teacher != "self" else [])
        self._offsets: list[list[torch.Tensor]] = []  # the deformable steps' offsets of each window of a batch
        if pretrain.flow_weight:
            self.model.head.offsets.register_forward_hook(lambda module, inputs, out: self._offsets.append(out))
        lc = config.loss
        self.loss = FedetrLoss(lc.patch, lc.stride, lc.window, lc.include_pad)
        self._next_batch = 0
        self._restored: dict | None = None

    # ------------------------------------------------------------------ data
    def train_dataloader(self) -> StreamLoader:
        epoch = self.current_epoch
        cfg = self.config
        start = 0
        if self._restored is not None and self._restored["epoch"] == epoch:
            start = self._restored["next_batch"] % cfg.data.batches_per_epoch
        self._next_batch = start
        corners = cfg.pretrain.corners if cfg.in_pretrain(epoch) else None
        return StreamLoader(cfg.data, seed=cfg.seed, epoch=epoch, raw_frames=cfg.raw_frames(epoch),
                            rank=self.global_rank, world_size=self.trainer.world_size, start=start, corners=corners)

    # ------------------------------------------------------------------ step
    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        frames, voxels, first = batch["frame"], batch["voxel"], batch["first"]
        steps = first.shape[1]
        epoch = self.current_epoch
        pretraining = self.config.in_pretrain(epoch)
        self.model.detach_state()
        teachers = self._teacher if pretraining else []  # only the pretraining losses use one
        self._offsets.clear()
        logits, taught = [], []
        for t in range(steps):
            if bool(first[:, t].any()):
                for network in [self.model, *teachers]:
                    network.reset_state(first[:, t])
            logits.append(self.model(frames[:, t], voxels[:, t]))
            for network in teachers:
                with torch.no_grad():
                    taught.append(network(frames[:, t], voxels[:, t]))
        logits = torch.cat(logits, dim=1).float()                              # [B, T*C, H, W]
        teacher = torch.cat(taught, dim=1).float() if taught else None
        self._next_batch = int(batch["index"][0]) + 1
        lr = self.optimizers().param_groups[0]["lr"]
        if pretraining:
            target = batch["target"].flatten(1, 2).to(logits)
            focal = corner_focal_loss(logits, target)
            pretrain = self.config.pretrain
            shape = blob_shape_loss(logits, target) if pretrain.shape_weight else torch.zeros_like(focal)
            centroid = heat_centroid_loss(logits, target) if pretrain.centroid_weight else torch.zeros_like(focal)
            levels = pretrain.warp_calibrate
            calibration = (1.0, 0.0) if levels is None else threshold_calibration(*levels)
            warp = (frame_instant_warp_loss(logits, batch["homography"], calibration, teacher,
                                            teacher_peak=pretrain.warp_teacher == "initial-peak")
                    if pretrain.warp_weight else torch.zeros_like(focal))
            flow = (torch.stack([offset_flow_loss(o, batch["homography"][:, t]) for t, o in enumerate(self._offsets)]).mean()
                    if pretrain.flow_weight else torch.zeros_like(focal))
            total = (focal + pretrain.shape_weight * shape + pretrain.centroid_weight * centroid
                     + pretrain.warp_weight * warp + pretrain.flow_weight * flow)
            self.log("loss", total, prog_bar=True)
            self.log_dict({"loss_corners": focal, "loss_shape": shape, "loss_centroid": centroid, "loss_warp": warp,
                           "loss_flow": flow, "lr": lr})
            return total
        heat = torch.sigmoid(logits)
        channels = heat.shape[1] // steps
        pair_h = relative_homographies(batch["homography"].flatten(1, 2).double()).float()
        alpha = self.config.alpha(epoch)
        terms = self.loss(heat, pair_h, alpha, self.config.in_stage_b(epoch), pair_validity(first, channels))
        self.log("loss", terms.total, prog_bar=True)
        self.log_dict({"loss_consistency": terms.consistency, "loss_peaky": terms.peaky, "alpha": alpha, "lr": lr})
        return terms.total

    def configure_optimizers(self):
        return torch.optim.Adam([p for p in self.model.parameters() if p.requires_grad], lr=self.config.lr(0))

    def on_train_batch_start(self, batch: dict, batch_idx: int) -> None:
        # The schedule is a function of the epoch, applied at every batch rather than by an
        # epoch-interval LR scheduler or an epoch-start hook: Lightning runs neither for an epoch
        # resumed in its middle, and a resumed run would keep the rate of its checkpoint.
        rate = self.config.lr(self.current_epoch)
        for group in self.optimizers().param_groups:
            group["lr"] = rate
        for norm in self._frozen_norms:  # Lightning puts the whole model in train mode at each epoch
            norm.eval()

    # ------------------------------------------------------------------ exact resume
    def _gathered_state(self, network: FeDeTr) -> list[torch.Tensor] | None:
        """``network``'s recurrent state of every process's streams (``[world_size, ...]`` each)."""
        state = network.recurrent_state
        if state is None:
            return None
        return [self.all_gather(s.detach()).cpu() if self.trainer.world_size > 1 else s.detach().cpu()[None]
                for s in state]

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[CHECKPOINT_KEY] = {"epoch": self.current_epoch, "next_batch": self._next_batch,
                                      "world_size": self.trainer.world_size,
                                      "recurrent_state": self._gathered_state(self.model),
                                      "teacher_state": [self._gathered_state(m) for m in self._teacher]}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self._restored = checkpoint.get(CHECKPOINT_KEY)

    def on_train_start(self) -> None:
        for network in self._teacher:  # not a submodule: Lightning does not move it
            network.to(self.device)
        restored = self._restored
        if restored is None or restored["recurrent_state"] is None:
            return
        if restored["world_size"] != self.trainer.world_size:
            self.print("fedetr: the process count changed since the checkpoint; the recurrent state starts from zero")
            return
        rank = self.global_rank
        self.model.recurrent_state = tuple(s[rank].to(self.device) for s in restored["recurrent_state"])
        for network, state in zip(self._teacher, restored.get("teacher_state", [])):
            network.recurrent_state = None if state is None else tuple(s[rank].to(self.device) for s in state)
