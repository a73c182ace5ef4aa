"""Training batches: shapes, determinism, worker independence, resume position, per-rank streams."""

import dataclasses

import torch

from fedetr.simulate.corners import CornerParams
from fedetr.train.config import load_config
from fedetr.train.data import StreamLoader


def _data(**changes):
    return dataclasses.replace(load_config("tiny").data, **changes)


def _epoch(data, **kw):
    return list(StreamLoader(data, seed=kw.pop("seed", 0), epoch=kw.pop("epoch", 0), raw_frames=10, **kw))


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_batch_layout():
    data = _data(batch_size=2, batches_per_epoch=2)
    batches = _epoch(data)
    assert len(batches) == 2 == len(StreamLoader(data, 0, 0, 10))
    b = batches[1]
    assert b["frame"].shape == (2, 2, 1, 32, 48) and b["voxel"].shape == (2, 2, 10, 32, 48)
    assert b["homography"].shape == (2, 2, 10, 3, 3) and b["homography"].dtype == torch.float64
    assert b["first"].shape == (2, 2) and b["first"].dtype == torch.bool
    assert b["index"].tolist() == [1, 1]
    assert 0 <= b["frame"].min() and b["frame"].max() <= 1
    assert batches[0]["first"][:, 0].all()  # every stream starts a video
    assert not torch.equal(b["voxel"][0], b["voxel"][1])  # slots are different streams


def test_corner_targets_only_when_asked():
    data = _data(batch_size=2, batches_per_epoch=1)
    plain, = _epoch(data)
    with_targets, = _epoch(data, corners=CornerParams())
    assert "target" not in plain
    assert with_targets["target"].shape == (2, 2, 10, 32, 48) and with_targets["target"].dtype == torch.float32
    assert _same(plain, {k: with_targets[k] for k in plain})  # the rest of the batch is unchanged


def test_same_seed_same_bytes_other_seed_or_epoch_differs():
    data = _data(batches_per_epoch=2)
    a, b = _epoch(data), _epoch(data)
    assert all(_same(x, y) for x, y in zip(a, b))
    assert not _same(a[0], _epoch(data, seed=1)[0])
    assert not _same(a[0], _epoch(data, epoch=1)[0])


def test_workers_do_not_change_the_data():
    data = _data(batch_size=2, batches_per_epoch=2)
    serial = _epoch(data)
    parallel = _epoch(dataclasses.replace(data, num_workers=2))
    assert all(_same(x, y) for x, y in zip(serial, parallel))


def test_resume_start_continues_the_same_streams():
    data = _data(batches_per_epoch=3, frames_per_video=[25, 80])
    full = _epoch(data)
    resumed = _epoch(data, start=2)
    assert len(resumed) == 1 and _same(resumed[0], full[2])


def test_ranks_get_different_streams():
    data = _data(batches_per_epoch=1)
    assert not _same(_epoch(data, rank=0, world_size=2)[0], _epoch(data, rank=1, world_size=2)[0])
