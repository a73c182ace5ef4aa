"""Training batches: parallel simulated video streams (:class:`fedetr.simulate.stream.TrainingStream`).

A batch is ``T`` consecutive windows of each of ``B`` streams ("slots"); batch ``k + 1`` continues
every slot where batch ``k`` stopped, so the recurrent state can be carried across batches
(truncated BPTT). A slot's stream is an endless sequence of videos; a video may start inside a
batch (its window has ``first = True`` and the model resets that slot there).

Determinism: slot ``s`` of process ``rank`` in epoch ``e`` is the stream seeded by
``(seed, e, rank · B + s)``: the data depend neither on the number of loader workers nor on where
a run was interrupted. Resuming at batch ``k`` re-simulates the epoch's first ``k`` batches and
drops them (simulation is a small fraction of the cost of training on them).

Parallelism: with ``W`` workers, worker ``w`` simulates slots ``w, w + W, ...`` and yields its part
of each batch; :class:`StreamLoader` joins the ``W`` parts in worker order (the slot order of a
batch is therefore fixed for the whole epoch).

Batch layout (a dict of tensors): ``frame`` ``[B, T, 1, H, W]`` float32 in [0, 1]; ``voxel``
``[B, T, bins, H, W]`` float32; ``homography`` ``[B, T, N, 3, 3]`` float64 reference-to-image
homographies at the ``N`` heatmap instants (pixels); ``first`` ``[B, T]`` bool; ``index`` ``[B]``
int64 batch index in the epoch; with corner targets (pretraining epochs) also ``target``
``[B, T, N, H, W]`` float32 ground-truth corner heatmaps in [0, 1].
"""

from __future__ import annotations

from itertools import islice
from typing import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from fedetr.simulate.corners import CornerParams
from fedetr.simulate.scenes import image_folder, scene_names
from fedetr.simulate.stream import StreamConfig, TrainingStream, TrainingWindow
from fedetr.train.config import DataConfig


def stream_config(data: DataConfig, raw_frames: int, corners: CornerParams | None = None) -> StreamConfig:
    """The simulator settings of ``data`` with window length ``raw_frames`` (sub-frames per window)
    and, with ``corners``, ground-truth corner targets."""
    return StreamConfig(size=(data.width, data.height), raw_frames=(int(raw_frames),),
                        frames_per_video=tuple(data.frames_per_video), blur_ratio=tuple(data.exposure),
                        gammas=tuple(data.gamma), pepper_probability=data.pepper_probability,
                        pepper_fraction=data.pepper_rate, event_frame_probability=data.event_frame_probability,
                        overexposure_probability=data.overexposure_probability,
                        overexposure_gain=tuple(data.overexposure_gain),
                        hot_pixel_probability=data.hot_pixel_probability,
                        hot_pixel_fraction=tuple(data.hot_pixel_fraction), hot_pixel_hz=tuple(data.hot_pixel_hz),
                        randomize_noise=data.randomize_noise,
                        max_flow_px=data.max_flow_px, corners=corners)


def scene_list(data: DataConfig) -> list[str]:
    """Texture names: the images of ``data.scenes`` or the built-in scenes."""
    return [str(p) for p in image_folder(data.scenes)] if data.scenes else scene_names()


def slot_seed(seed: int, epoch: int, slot: int) -> int:
    """The stream seed of global slot ``slot`` in ``epoch``."""
    return int(np.random.SeedSequence([int(seed), int(epoch), int(slot)]).generate_state(1)[0])


def _collate(windows: list[list[TrainingWindow]], index: int) -> dict[str, torch.Tensor]:
    """``windows[slot][t]`` → the batch dict (see the module docstring)."""
    def stack(get, dtype=None):
        return torch.from_numpy(np.stack([np.stack([get(w) for w in slot]) for slot in windows]).astype(dtype))
    batch = {"frame": stack(lambda w: w.frame[None], np.float32), "voxel": stack(lambda w: w.voxels, np.float32),
             "homography": stack(lambda w: w.homographies, np.float64), "first": stack(lambda w: w.first, bool),
             "index": torch.full((len(windows),), index, dtype=torch.int64)}
    if windows[0][0].targets is not None:
        batch["target"] = stack(lambda w: w.targets, np.float32)
    return batch


class StreamDataset(IterableDataset):
    """Batch parts of the slots a worker owns, for batch indices ``start .. batches - 1``.

    Args:
        data: the data settings.
        seed, epoch: seed the slots (see the module docstring).
        raw_frames: sub-frames per window for this epoch.
        first_slot: global index of this process's first slot (``rank · batch_size``).
        start: first batch index to yield (resume); earlier ones are simulated and dropped.
        corners: add ground-truth corner targets with these settings (None: none).
    """

    def __init__(self, data: DataConfig, seed: int, epoch: int, raw_frames: int, first_slot: int = 0, start: int = 0,
                 corners: CornerParams | None = None):
        self.data, self.seed, self.epoch, self.raw_frames = data, seed, epoch, raw_frames
        self.first_slot, self.start, self.corners = first_slot, start, corners

    def slots(self, worker: int, workers: int) -> list[int]:
        """Local slot indices simulated by ``worker`` of ``workers``."""
        return list(range(self.data.batch_size))[worker::workers]

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        cfg = stream_config(self.data, self.raw_frames, self.corners)
        scenes = scene_list(self.data)
        steps = self.data.steps
        streams = [iter(TrainingStream(scenes, cfg, seed=slot_seed(self.seed, self.epoch, self.first_slot + s)))
                   for s in self.slots(worker, workers)]
        for stream in streams:  # resume: replay and drop the batches already trained on
            for _ in islice(stream, self.start * steps):
                pass
        for index in range(self.start, self.data.batches_per_epoch):
            yield _collate([list(islice(stream, steps)) for stream in streams], index)


class StreamLoader:
    """An epoch of batches from :class:`StreamDataset`, simulated by ``data.num_workers`` processes.

    Iterable with ``len()`` = batches per epoch (Lightning counts the resumed part as done).

    Args:
        data: the data settings; seed, epoch, raw_frames: as :class:`StreamDataset`.
        rank, world_size: this process among the DDP processes (each gets its own slots).
        start: batch index to start from (resume); corners: as :class:`StreamDataset`.
    """

    def __init__(self, data: DataConfig, seed: int, epoch: int, raw_frames: int, rank: int = 0, world_size: int = 1,
                 start: int = 0, corners: CornerParams | None = None):
        self.data, self.start = data, start
        self.workers = min(data.num_workers, data.batch_size)
        self._dataset = StreamDataset(data, seed, epoch, raw_frames, first_slot=rank * data.batch_size, start=start,
                                      corners=corners)

    def __len__(self) -> int:
        return self.data.batches_per_epoch

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        if self.workers == 0:
            yield from self._dataset
            return
        # spawn, not fork: the simulator's compiled kernels use OpenMP, which does not survive a fork
        parts = iter(DataLoader(self._dataset, batch_size=None, num_workers=self.workers, prefetch_factor=2,
                                multiprocessing_context="spawn"))
        for _ in range(self.start, self.data.batches_per_epoch):
            group = [next(parts) for _ in range(self.workers)]
            yield {key: torch.cat([g[key] for g in group]) for key in group[0]}
