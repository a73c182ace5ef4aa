"""Training configs: packaged files load, bad files fail with the file named, the schedule follows the release."""

from pathlib import Path

import pytest

from fedetr.errors import ConfigError
from fedetr.train.config import TrainConfig, builtin_config_path, load_config


@pytest.mark.parametrize("name", ["default", "cpu", "tiny"])
def test_packaged_configs_load(name):
    cfg = load_config(name)
    assert cfg == load_config(builtin_config_path(name))
    assert cfg.total_epochs >= 1


def test_default_is_the_release_schedule():
    cfg = load_config("default")
    assert (cfg.data.height, cfg.data.width, cfg.data.steps) == (180, 240, 10)
    assert [cfg.alpha(e) for e in (0, 5, 6, 12, 18, 29)] == [0.25, 0.25, 0.5, 1.0, 2.0, 2.0]
    assert [round(cfg.lr(e) / 3e-4, 6) for e in (0, 6, 12, 18)] == [1.0, 0.75, 0.5625, 0.421875]
    # stage (b): epoch 30, lr back to 3e-4, alpha 2, masked
    assert not cfg.in_stage_b(29) and cfg.in_stage_b(30)
    assert (cfg.lr(30), cfg.alpha(30)) == (3e-4, 2.0)
    # motion curriculum: 46 until epoch 8 and in the last epoch, else cycling 19/46/82
    assert [cfg.raw_frames(e) for e in (0, 7, 8, 9, 10, 30)] == [46, 46, 82, 19, 46, 46]
    assert cfg.data.max_flow_px == 0.4  # the release's 1 px at ~640 px wide, resized to 240


def test_pretraining_epochs_come_first_and_shift_the_stages():
    cfg = load_config("default", overrides={"pretrain": {"epochs": 2, "lr": 1e-3, "corners": {"sigma_px": 1.5}}})
    assert cfg.total_epochs == 33 and cfg.pretrain.corners.sigma_px == 1.5
    assert [cfg.in_pretrain(e) for e in (0, 1, 2)] == [True, True, False]
    assert [cfg.lr(e) for e in (0, 1)] == [1e-3, 1e-3] and cfg.alpha(0) == 0.0
    # stage (a)'s milestones count from its own first epoch (epoch 2 here)
    assert [cfg.alpha(e) for e in (2, 7, 8, 14, 20, 31)] == [0.25, 0.25, 0.5, 1.0, 2.0, 2.0]
    assert not cfg.in_stage_b(31) and cfg.in_stage_b(32)
    assert load_config("default").pretrain.epochs == 0  # the paper's schedule has none
    stepped = load_config("default", overrides={"pretrain": {"epochs": 3, "lr": 1e-3, "lr_gamma": 0.5}})
    assert [stepped.lr(e) for e in (0, 1, 2, 3)] == [1e-3, 5e-4, 2.5e-4, 3e-4]


def test_documented_experiment_config_loads():
    """docs/experiments/*.yaml, the CPU experiments of docs/MODEL_CARD.md."""
    experiments = Path(__file__).resolve().parents[1] / "docs" / "experiments"
    cfg = load_config(experiments / "cpu_128x96.yaml")
    assert (cfg.data.width, cfg.data.height, cfg.data.max_flow_px) == (128, 96, 0.25)
    assert cfg.total_epochs * cfg.data.batches_per_epoch == 1750
    earlier = load_config(experiments / "cpu_64x96_selfsup.yaml")
    assert (earlier.data.width, earlier.data.height, earlier.pretrain.epochs, earlier.total_epochs) == (96, 64, 0, 4)
    finetune = load_config(experiments / "cpu_event_frames_finetune.yaml")
    assert (finetune.init_weights, finetune.data.event_frame_probability, finetune.seed) == ("runs/step3500.pt", 0.3, 1)
    assert finetune.total_epochs * finetune.data.batches_per_epoch == 1200 and finetune.lr(0) == 1.25e-4
    over = load_config(experiments / "cpu_overexposure_finetune.yaml")
    assert (over.init_weights, over.data.overexposure_probability, over.data.overexposure_gain,
            over.data.event_frame_probability) == ("runs/step3500.pt", 0.4, [1.5, 12.0], 0.0)
    assert over.total_epochs * over.data.batches_per_epoch == 1200
    with pytest.raises(ConfigError, match="overexposure_gain"):
        load_config(experiments / "cpu_overexposure_finetune.yaml", overrides={"data": {"overexposure_gain": [0.5, 2]}})
    hot = load_config(experiments / "cpu_128x96.yaml", overrides={"data": {"hot_pixel_probability": 0.5}})
    from fedetr.train.data import stream_config

    streamed = stream_config(hot.data, 46)
    assert (streamed.hot_pixel_probability, streamed.hot_pixel_fraction, streamed.hot_pixel_hz) == (
        0.5, (1e-4, 2e-3), (50.0, 2000.0))
    with pytest.raises(ConfigError, match="hot_pixel"):
        load_config(experiments / "cpu_128x96.yaml", overrides={"data": {"hot_pixel_hz": [0, 100]}})
    shape = load_config(experiments / "cpu_subpixel_finetune.yaml")
    assert (shape.init_weights, shape.pretrain.shape_weight, shape.seed, shape.lr(0)) == ("runs/step3500.pt", 2.0, 2, 1.25e-4)
    assert shape.total_epochs * shape.data.batches_per_epoch == 1200 and over.pretrain.shape_weight == 0.0
    fast = load_config(experiments / "cpu_fast_motion_finetune.yaml")
    assert (fast.data.max_flow_px, fast.pretrain.shape_weight, fast.total_epochs * fast.data.batches_per_epoch) == (0.5, 2.0, 600)
    with pytest.raises(ConfigError, match="shape_weight"):
        load_config(experiments / "cpu_subpixel_finetune.yaml", overrides={"pretrain": {"shape_weight": -1}})
    centroid = load_config(experiments / "cpu_centroid_finetune.yaml")
    assert (centroid.pretrain.centroid_weight, centroid.pretrain.shape_weight, centroid.init_weights) == (3.0, 0.0, "runs/step3500.pt")
    with pytest.raises(ConfigError, match="centroid_weight"):
        load_config(experiments / "cpu_centroid_finetune.yaml", overrides={"pretrain": {"centroid_weight": -0.5}})
    consist = load_config(experiments / "cpu_consistency_finetune.yaml")
    assert (consist.pretrain.epochs, consist.stage_a.epochs, consist.stage_b.epochs, consist.init_weights) == (
        0, 1, 0, "runs/step3500.pt")
    assert (consist.lr(0), consist.alpha(0), consist.data.batches_per_epoch) == (5e-5, 0.25, 900)
    warp = load_config(experiments / "cpu_warp_finetune.yaml")
    assert (warp.pretrain.warp_weight, warp.trainable, warp.init_weights) == (
        4.0, ["head.motion", "head.offsets", "head.propagation"], "src/fedetr/weights/fedetr_default.pt")
    assert load_config("tiny").trainable is None
    photos = load_config(experiments / "cpu_photos_finetune.yaml")
    assert (photos.data.scenes, photos.init_weights, photos.seed, photos.lr(0)) == (
        "runs/photos", "src/fedetr/weights/fedetr_default.pt", 1, 1.25e-4)
    assert photos.total_epochs * photos.data.batches_per_epoch == 1200
    with pytest.raises(ConfigError, match="warp_weight"):
        load_config(experiments / "cpu_warp_finetune.yaml", overrides={"pretrain": {"warp_weight": -1}})
    assert warp.pretrain.warp_calibrate == [0.375, 0.45]
    flow = load_config(experiments / "cpu_flow_finetune.yaml")
    assert (flow.pretrain.flow_weight, flow.pretrain.warp_weight, flow.trainable) == (10.0, 0.0, ["head.motion", "head.offsets"])
    with pytest.raises(ConfigError, match="flow_weight"):
        load_config(experiments / "cpu_flow_finetune.yaml", overrides={"pretrain": {"flow_weight": -2}})
    with pytest.raises(ConfigError, match="warp_calibrate"):
        load_config(experiments / "cpu_warp_finetune.yaml", overrides={"pretrain": {"warp_calibrate": [0.5, 0.4]}})
    with pytest.raises(ConfigError, match=r"trainable\[0\] must be str"):
        load_config(experiments / "cpu_warp_finetune.yaml", overrides={"trainable": [3]})


def test_cpu_config_is_the_shipped_recipe():
    cfg = load_config("cpu")
    assert (cfg.data.width, cfg.data.height, cfg.data.batch_size, cfg.data.steps) == (128, 96, 2, 1)
    assert cfg.total_epochs == cfg.pretrain.epochs == 4 and not cfg.in_stage_b(3)
    assert [cfg.lr(e) for e in range(4)] == [1e-3, 5e-4, 2.5e-4, 1.25e-4]


def test_unknown_key_names_file_and_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("data:\n  hieght: 64\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*data\.hieght"):
        load_config(path)


@pytest.mark.parametrize("text, message", [
    ("data:\n  height: sixty\n", "data.height must be int"),
    ("stage_a:\n  milestones: 6\n", "stage_a.milestones must be a list"),
    ("data:\n  height: 20\n", "at least 32"),
    ("data: [1, 2\n", "not valid YAML"),
    ("- 1\n- 2\n", "mapping"),
])
def test_invalid_values_raise(tmp_path, text, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_missing_file_and_overrides(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.yaml")
    cfg = load_config("tiny", overrides={"data": {"height": 40}, "seed": 3})
    assert (cfg.data.height, cfg.data.width, cfg.seed) == (40, 48, 3)
    assert isinstance(cfg, TrainConfig)


def test_a_section_check_names_the_file_and_the_section(tmp_path):
    bad = tmp_path / "corners.yaml"
    bad.write_text("pretrain:\n  epochs: 1\n  corners:\n    peak_gain: 0.5\n")
    with pytest.raises(ConfigError, match=r"corners.yaml: pretrain.corners: corner target settings out of range"):
        load_config(bad)
