"""The training engine: learning on a fixed batch, exact resume after a crash, two-process DDP on CPU."""

import csv
import math
from dataclasses import replace
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
from conftest import SHARED
import torch
from torch.utils.data import DataLoader

from fedetr.nn.checkpoint import load_model, save_checkpoint
from fedetr.train.config import load_config
from fedetr.train.data import StreamLoader
from fedetr.errors import CheckpointError, ConfigError
from fedetr.train.module import FedetrTrainModule, initialise_from, pair_validity
from fedetr.cli import main
from fedetr.detect import threshold_calibration
from fedetr.train.run import LAST_CHECKPOINT, build_trainer, export_weights, train


def test_pair_validity_cuts_pairs_across_videos():
    first = torch.tensor([[True, False, True], [False, False, False]])
    valid = pair_validity(first, channels=2)
    assert valid.tolist() == [[True, True, True, False, True], [True] * 5]


def test_fine_tuning_starts_from_the_trained_logits_of_a_calibrated_file(tmp_path):
    cfg = load_config("tiny")
    source = FedetrTrainModule(cfg).model.eval()
    with torch.no_grad():
        source.head.output.logits.bias.add_(0.3)   # any weights other than a fresh initialisation
    scale, shift = threshold_calibration(0.35, 0.42)
    save_checkpoint(source, tmp_path / "plain.pt")
    calibrated = FedetrTrainModule(cfg).model.eval()
    calibrated.load_state_dict(source.state_dict())
    calibrated.calibrate_logits(scale, shift)
    save_checkpoint(calibrated, tmp_path / "calibrated.pt",
                    metadata={"logit_calibration": {"scale": scale, "shift": shift, "keep": 0.35, "birth": 0.42}})
    frame, voxel = torch.rand(1, 1, 32, 48), torch.randn(1, 10, 32, 48)
    with torch.no_grad():
        want = source(frame, voxel)
    for name in ("plain.pt", "calibrated.pt"):
        module = FedetrTrainModule(replace(cfg, init_weights=str(tmp_path / name)))
        with torch.no_grad():
            got = module.model.eval()(frame, voxel)
        assert torch.allclose(got, want, atol=1e-4), name
    with pytest.raises(CheckpointError, match="network configuration.*fused_channels"):
        initialise_from(FedetrTrainModule(replace(cfg, model={"fused_channels": 8})).model, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not the released checkpoint"):
        initialise_from(source, SHARED / "weights" / "fedetr_official.ckpt")


@pytest.fixture
def one_thread():
    # one thread, as configs/tiny.yaml: on a loaded 2-core machine two threads run several times slower
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_loss_decreases_on_a_fixed_batch(tmp_path, one_thread):
    # the real training step, six times on the same batch (first window resets the state each time)
    cfg = load_config("tiny", overrides={"stage_a": {"lr": 1e-3}, "stage_b": {"epochs": 0},
                                         "trainer": {"checkpoint_every_n_steps": 100}})
    batch = next(iter(StreamLoader(cfg.data, seed=0, epoch=0, raw_frames=10)))
    assert batch["first"][:, 0].all()
    L.seed_everything(0, verbose=False)
    trainer = build_trainer(cfg, tmp_path)
    trainer.fit(FedetrTrainModule(cfg), train_dataloaders=DataLoader([batch] * 6, batch_size=None))
    losses = _losses(tmp_path)
    assert len(losses) == 6 and all(math.isfinite(v) for v in losses)
    assert losses[-1] < losses[0] - 1e-3


def test_corner_pretraining_learns_on_a_fixed_batch(tmp_path, one_thread):
    cfg = load_config("tiny", overrides={"pretrain": {"epochs": 1}, "stage_a": {"epochs": 0}, "stage_b": {"epochs": 0},
                                         "trainer": {"checkpoint_every_n_steps": 100}})
    batch = next(iter(StreamLoader(cfg.data, seed=0, epoch=0, raw_frames=10, corners=cfg.pretrain.corners)))
    assert batch["target"].shape == (1, 2, 10, 32, 48) and batch["target"].max() == 1.0
    L.seed_everything(0, verbose=False)
    trainer = build_trainer(cfg, tmp_path)
    trainer.fit(FedetrTrainModule(cfg), train_dataloaders=DataLoader([batch] * 6, batch_size=None))
    rows = list(csv.DictReader(open(next(tmp_path.glob("logs/version_*/metrics.csv")))))
    corners = [float(r["loss_corners"]) for r in rows if r.get("loss_corners")]
    assert len(corners) == 6 and all(math.isfinite(v) for v in corners)
    assert corners[-1] < corners[0] - 1e-2


def test_trainable_prefixes_train_only_those_weights_and_keep_the_frozen_statistics(tmp_path, one_thread):
    cfg = load_config("tiny", overrides={"pretrain": {"epochs": 1, "warp_weight": 1.0, "warp_teacher": "initial",
                                                      "flow_weight": 1.0},
                                         "stage_a": {"epochs": 0},
                                         "stage_b": {"epochs": 0}, "trainer": {"checkpoint_every_n_steps": 100},
                                         "trainable": ["head.offsets", "head.propagation"]})
    batch = next(iter(StreamLoader(cfg.data, seed=0, epoch=0, raw_frames=10, corners=cfg.pretrain.corners)))
    L.seed_everything(0, verbose=False)
    module = FedetrTrainModule(cfg)
    before = {k: v.clone() for k, v in module.model.state_dict().items()}
    build_trainer(cfg, tmp_path).fit(module, train_dataloaders=DataLoader([batch] * 3, batch_size=None))
    after = module.model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    trained = {k for k in changed if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))}
    assert trained and all(k.startswith(("head.offsets.", "head.propagation.")) for k in trained)
    assert any(k.startswith("head.offsets.") for k in trained)
    # the frozen BatchNorms kept their statistics; the trained steps' own BatchNorms updated theirs
    assert all(k.startswith("head.propagation.") for k in changed - trained) and changed - trained
    rows = list(csv.DictReader(open(next(tmp_path.glob("logs/version_*/metrics.csv")))))
    warp = [float(r["loss_warp"]) for r in rows if r.get("loss_warp")]
    assert len(warp) == 3 and all(math.isfinite(v) and v >= 0 for v in warp)
    flow = [float(r["loss_flow"]) for r in rows if r.get("loss_flow")]
    assert len(flow) == 3 and all(math.isfinite(v) and v > 0 for v in flow)
    # the frozen teacher is no part of the weights, and a checkpoint keeps its recurrent state
    assert set(after) == set(before) and not any("teacher" in k for k in after)
    state = torch.load(tmp_path / LAST_CHECKPOINT, weights_only=False)["fedetr"]["teacher_state"]
    assert len(state) == 1 and state[0][0].shape == module.model.recurrent_state[0][None].shape
    assert all(torch.equal(v, before[k]) for k, v in module._teacher[0].state_dict().items())  # the starting weights
    with pytest.raises(ConfigError, match="'head.motoin' names no parameter"):
        FedetrTrainModule(replace(cfg, trainable=["head.motoin"]))


class _Crash(L.Callback):
    """Simulates a kill: fails after the given step, past the last checkpoint."""

    def __init__(self, step):
        self.step = step

    def on_train_batch_end(self, trainer, *args):
        if trainer.global_step == self.step:
            raise RuntimeError("simulated kill")


def _weights(path):
    return load_model(path, fast=False).state_dict()


def test_interrupted_and_resumed_run_ends_with_the_same_weights(tmp_path):
    # tiny: 2 epochs (stage a, stage b) of 3 batches, checkpoint every 2 steps; stage b's own rate,
    # so that the resumed part crosses a change of learning rate
    cfg = load_config("tiny", overrides={"trainer": {"progress_bar": False}, "stage_b": {"lr": 1e-4}})
    full = train(cfg, tmp_path / "full")
    assert full.global_step == 6

    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = FedetrTrainModule(cfg)
    trainer = build_trainer(cfg, tmp_path / "cut")
    trainer.callbacks.append(_Crash(step=3))  # last checkpoint: step 2, mid epoch 0
    with pytest.raises(RuntimeError, match="simulated kill"):
        trainer.fit(module)
    assert torch.load(tmp_path / "cut" / LAST_CHECKPOINT, weights_only=False)["global_step"] == 2

    resumed = train(cfg, tmp_path / "cut", resume=True)
    assert resumed.global_step == 6
    assert [round(r, 8) for r in _rates(tmp_path / "full")] == [3e-4] * 3 + [1e-4] * 3
    assert [round(r, 8) for r in _rates(tmp_path / "cut", version=1)] == [3e-4] + [1e-4] * 3  # steps 2-5
    a, b = _weights(full.weights), _weights(resumed.weights)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed weights differ"
    # and training did change them
    fresh = FedetrTrainModule(cfg).model.state_dict()
    assert any(not torch.equal(fresh[k], a[k]) for k in a)
    # the resume point exports to the same weights
    exported = _weights(export_weights(tmp_path / "cut" / LAST_CHECKPOINT, tmp_path / "exported.pt"))
    assert all(torch.equal(a[k], exported[k]) for k in a)
    # ... or, calibrated, to the same weights but the last layer's, which the metadata records
    assert main(["train", "--export-only", "--out", str(tmp_path / "cut"), "--calibrate", "0.3/0.36",
                 "--weights", str(tmp_path / "calibrated.pt")]) == 0
    payload = torch.load(tmp_path / "calibrated.pt", weights_only=False)
    scale, shift = threshold_calibration(0.3, 0.36)
    assert payload["metadata"]["logit_calibration"] == {"scale": scale, "shift": shift, "keep": 0.3, "birth": 0.36}
    calibrated = payload["state_dict"]
    last = "head.output.logits."
    assert all(torch.equal(a[k], calibrated[k]) for k in a if not k.startswith(last))
    torch.testing.assert_close(calibrated[last + "bias"], scale * a[last + "bias"] + shift)
    # a calibrated weights file re-calibrates from its trained logits, not from the calibrated ones
    assert main(["train", "--export-only", "--resume", str(tmp_path / "calibrated.pt"), "--calibrate", "0.375/0.45",
                 "--weights", str(tmp_path / "recalibrated.pt")]) == 0
    payload = torch.load(tmp_path / "recalibrated.pt", weights_only=False)
    scale, shift = threshold_calibration(0.375, 0.45)
    assert payload["metadata"]["logit_calibration"]["keep"] == 0.375
    assert payload["metadata"]["recalibrated_from"] == "calibrated.pt"
    torch.testing.assert_close(payload["state_dict"][last + "bias"], scale * a[last + "bias"] + shift)
    torch.testing.assert_close(payload["state_dict"][last + "weight"], scale * a[last + "weight"])


def test_cli_errors_name_the_file(tmp_path, capsys):
    assert main(["train", "--config", "tiny", "--out", str(tmp_path), "--resume"]) == 2
    assert "last.ckpt: no checkpoint to resume from" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("trainer:\n  devises: 2\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.yaml: unknown key trainer.devises" in capsys.readouterr().err
    assert main(["train", "--export-only", "--out", str(tmp_path)]) == 2
    assert main(["train", "--config", "tiny", "--out", str(tmp_path), "--calibrate", "0.3/0.36"]) == 2
    assert "--calibrate needs --export-only" in capsys.readouterr().err
    assert main(["train", "--export-only", "--out", str(tmp_path), "--calibrate", "0.3"]) == 2
    assert "--calibrate takes KEEP/BIRTH" in capsys.readouterr().err


def _rates(out: Path, version: int = 0) -> list[float]:
    rows = list(csv.DictReader(open(out / f"logs/version_{version}/metrics.csv")))
    return [float(r["lr"]) for r in rows if r.get("lr")]


def _losses(out: Path) -> list[float]:
    rows = list(csv.DictReader(open(next(out.glob("logs/version_*/metrics.csv")))))
    return [float(r["loss"]) for r in rows if r.get("loss")]


def test_two_process_ddp_on_cpu(tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [str(Path(sys.executable).parent / "fedetr"), "train", "--config", "tiny", "--out", str(out), "--accelerator", "cpu",
           "--devices", "2", "--strategy", "ddp", "--max-steps", "2", "--no-progress"]
    # about 30 s on an idle 2-core machine; the limit only guards against a hang
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("trained 2 steps") == 1  # reported once, by process 0
    losses = _losses(out)
    assert len(losses) == 2 and all(math.isfinite(v) for v in losses)
    ckpt = torch.load(out / LAST_CHECKPOINT, weights_only=False)
    # both processes' recurrent states are in the checkpoint
    assert ckpt["fedetr"]["world_size"] == 2 and ckpt["fedetr"]["recurrent_state"][0].shape[0] == 2
    assert load_model(out / "fedetr.pt", fast=False) is not None
