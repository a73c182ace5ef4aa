"""Checkpoints: the released weights reproduce the reference outputs; our format round-trips; bad files fail clearly."""

import numpy as np
import pytest
import torch

from conftest import SHARED
from fedetr import load_model
from fedetr.detect import nms_mask
from fedetr.errors import CheckpointError
from fedetr.nn import FeDeTr, checkpoint
from fedetr.nn.checkpoint import FORMAT, read_checkpoint, release_key, save_checkpoint

RELEASE = SHARED / "weights" / "fedetr_official.ckpt"
REFERENCE = SHARED / "reference" / "official_io_120x160.npz"


@pytest.fixture(scope="module")
def reference():
    return dict(np.load(REFERENCE))


@pytest.mark.parametrize("fast", [False, True], ids=["faithful", "fast"])
def test_release_weights_reproduce_the_reference(reference, fast):
    model = load_model(RELEASE, fast=fast)
    assert not model.training and model.is_fused == fast
    with torch.inference_mode():
        for step in range(5):  # from a zero state, no reset between steps
            logits = model(torch.from_numpy(reference["frames"][step]), torch.from_numpy(reference["voxels"][step]))[0]
            np.testing.assert_allclose(torch.sigmoid(logits).numpy(), reference["heatmaps"][step], atol=1e-3, rtol=0)
            np.testing.assert_allclose(logits.numpy(), reference["logits"][step], atol=1e-2, rtol=0)
            mask = nms_mask(logits, 0.95, "block", 9).numpy()
            assert (mask == reference["keypoint_mask"][step].astype(bool)).mean() >= 0.999
        if fast:
            model.reset_state()  # step 1 from a fresh state differs from step 1 after step 0
            logits = model(torch.from_numpy(reference["frames"][1]), torch.from_numpy(reference["voxels"][1]))[0]
            np.testing.assert_allclose(torch.sigmoid(logits).numpy(), reference["step1_fresh_state"], atol=1e-3, rtol=0)


@pytest.mark.parametrize("size", [(37, 53), (130, 173), (19, 16)])
def test_fast_path_matches_the_faithful_one_at_odd_sizes(size):
    """The released weights at sizes whose widths are no multiple of the kernels' 16 lanes (173 is
    346 / 2, a DAVIS346's width halved) nor of the attention's 16-pixel reduction: heatmaps of three
    recurrent steps within 1e-3 (1.2e-4 measured)."""
    faithful, fast = load_model(RELEASE, fast=False), load_model(RELEASE, fast=True)
    g = torch.Generator().manual_seed(size[0])
    with torch.inference_mode():
        for _ in range(3):
            frame = torch.rand(1, 1, *size, generator=g)
            voxel = torch.randint(-2, 3, (1, 10, *size), generator=g).float()
            torch.testing.assert_close(torch.sigmoid(fast(frame, voxel)), torch.sigmoid(faithful(frame, voxel)),
                                       atol=1e-3, rtol=0)


def test_fast_path_matches_the_faithful_one_on_a_davis346_recording():
    """At the full 346x260 of a DAVIS346, where the attention has 336 keys and other kernel paths
    run than at the small sizes above: three recurrent steps of a simulated recording (its frames
    and voxel grids as the weights' config asks), heatmaps within 1e-3 (3.4e-4 measured) and the
    keypoint masks of the true local-maximum NMS and of the release's block NMS equal (to 99.9 %)."""
    from fedetr.events import voxel_grid
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "polygons", 0.15, seed=3, size=(346, 260))
    faithful, fast = load_model(RELEASE, fast=False), load_model(RELEASE, fast=True)
    cfg = fast.config
    with torch.inference_mode():
        for interval in list(rec.intervals())[:3]:
            frame = torch.from_numpy(np.asarray(interval.frame, np.float32) / cfg.frame_scale)[None, None]
            voxel = torch.from_numpy(voxel_grid(interval.events, interval.t_start_us, interval.t_end_us, cfg.event_bins,
                                                height=rec.height, width=rec.width,
                                                convention=cfg.voxel_convention))[None]
            expected, got = faithful(frame, voxel)[0], fast(frame, voxel)[0]
            torch.testing.assert_close(torch.sigmoid(got), torch.sigmoid(expected), atol=1e-3, rtol=0)
            for mode in ("local", "block"):
                masks = nms_mask(got, 0.95, mode, 9), nms_mask(expected, 0.95, mode, 9)
                assert int(masks[1].sum()) > 100  # a scene with corners, not a blank test
                assert (masks[0] == masks[1]).float().mean() >= 0.999


def test_release_keys_map_one_to_one_onto_ours():
    _, state, is_release, meta = read_checkpoint(RELEASE)
    assert is_release and len(state) == 254 and meta["global_step"] == 125
    names = [release_key(k) for k in state]
    assert len(set(names)) == len(names)
    assert set(names) == set(FeDeTr().state_dict())


def _random_model(seed=0):
    torch.manual_seed(seed)
    model = FeDeTr()
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 2)
    return model


def test_own_format_round_trip(tmp_path):
    model = _random_model()
    path = save_checkpoint(model, tmp_path / "w.pt", metadata={"epochs": 3, "seed": 0})
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT and raw["voxel_convention"] == "released"
    assert raw["frame_normalisation"] == "frame / 255"
    loaded = load_model(path, fast=False)
    assert loaded.checkpoint_metadata == {"epochs": 3, "seed": 0}
    assert loaded.config.voxel_convention == "released" and loaded.config.deform == "torchvision"
    for (name, a), b in zip(model.state_dict().items(), loaded.state_dict().values()):
        assert torch.equal(a, b), name
    assert list(tmp_path.iterdir()) == [path]


def test_save_is_atomic_and_refuses_fused_models(tmp_path):
    target = tmp_path / "w.pt"
    with pytest.raises(Exception):
        save_checkpoint(FeDeTr(), target, metadata={"bad": lambda: None})  # not picklable
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(CheckpointError, match="fused"):
        save_checkpoint(FeDeTr().eval().fuse(), target)


def test_default_weights(monkeypatch, tmp_path):
    monkeypatch.setattr(checkpoint, "DEFAULT_WEIGHTS", tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="no default weights"):
        load_model()
    shipped = save_checkpoint(_random_model(1), tmp_path / "fedetr_default.pt")
    monkeypatch.setattr(checkpoint, "DEFAULT_WEIGHTS", shipped)
    assert load_model(fast=False).state_dict()["head.static.conv.weight"].abs().sum() > 0


def _release_state():
    return dict(torch.load(RELEASE, weights_only=True, map_location="cpu"))


@pytest.mark.parametrize("edit, message", [
    (lambda sd: sd.pop("model.head.static_conv.0.weight"), "missing key head.static.conv.weight"),
    (lambda sd: sd.__setitem__("model.head.extra.weight", torch.zeros(1)), "unexpected key head.extra.weight"),
    (lambda sd: sd.__setitem__("model.head.static_conv.0.weight", torch.zeros(14, 16, 5, 5)), "does not fit"),
])
def test_release_checkpoint_that_does_not_fit(tmp_path, edit, message):
    ckpt = _release_state()
    ckpt["state_dict"] = dict(ckpt["state_dict"])
    edit(ckpt["state_dict"])
    torch.save(ckpt, tmp_path / "bad.ckpt")
    with pytest.raises(CheckpointError, match=message) as info:
        load_model(tmp_path / "bad.ckpt")
    assert "bad.ckpt" in str(info.value)


@pytest.mark.parametrize("content, message", [
    (None, "no such checkpoint"),
    (b"not a torch file at all", "not a readable PyTorch checkpoint"),
    ({"weights": torch.zeros(3)}, "neither a fedetr checkpoint"),
    ([1, 2, 3], "not a checkpoint dictionary"),
    ({"format": FORMAT, "version": 99, "state_dict": {}}, "version 99"),
    ({"format": FORMAT, "version": 1, "state_dict": {}, "config": {"depth": 3}}, "unknown config fields"),
    ({"format": FORMAT, "version": 1, "state_dict": {}, "config": {}}, "missing key"),
])
def test_unknown_or_broken_files(tmp_path, content, message):
    path = tmp_path / "x.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        torch.save(content, path)
    with pytest.raises(CheckpointError, match=message):
        load_model(path)
