"""ONNX export: the exported step graph reproduces the released weights' reference outputs in ONNX Runtime."""

import numpy as np
import pytest
import torch

from conftest import SHARED, make_recording
from fedetr import load_model
from fedetr.cli import main
from fedetr.detect import Detector, nms_mask
from fedetr.errors import CheckpointError, ConfigError, ModelInputError
from fedetr.io import write_recording
from fedetr.io.tracks import read_tracks
from fedetr.nn.export import CONFIG_KEY, OnnxStep, export_onnx, load_network

RELEASE = SHARED / "weights" / "fedetr_official.ckpt"
REFERENCE = SHARED / "reference" / "official_io_120x160.npz"


@pytest.fixture(scope="module")
def release_graph(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "release_120x160.onnx"
    model = load_model(RELEASE)
    export_onnx(model, path, 120, 160)
    assert model.recurrent_state is None  # export leaves the model's own state as it was
    return path


def test_exported_graph_reproduces_the_reference(release_graph):
    reference = np.load(REFERENCE)
    step = OnnxStep(release_graph, threads=1)
    for k in range(5):  # from a zero state, the state carried by OnnxStep
        logits = step.step(reference["frames"][k], reference["voxels"][k])[0]
        heat = torch.sigmoid(torch.from_numpy(logits)).numpy()
        np.testing.assert_allclose(heat, reference["heatmaps"][k], atol=1e-3, rtol=0)
        mask = nms_mask(torch.from_numpy(logits), 0.95, "block", 9).numpy()
        assert (mask == reference["keypoint_mask"][k].astype(bool)).mean() >= 0.999
    step.reset_state()
    heat = torch.sigmoid(torch.from_numpy(step.step(reference["frames"][1], reference["voxels"][1])[0])).numpy()
    np.testing.assert_allclose(heat, reference["step1_fresh_state"], atol=1e-3, rtol=0)


def test_export_rejects_bad_requests(tmp_path):
    model = load_model()
    with pytest.raises(ConfigError, match="onnx"):
        export_onnx(model, tmp_path / "model.pt", 32, 32)
    with pytest.raises(ConfigError, match="at least 16x16"):
        export_onnx(model, tmp_path / "model.onnx", 8, 32)
    with pytest.raises(ConfigError, match="GridSample"):
        export_onnx(model, tmp_path / "model.onnx", 32, 32, opset=13)
    with pytest.raises(ConfigError, match="eval-mode"):
        export_onnx(load_model(fast=False).train(), tmp_path / "model.onnx", 32, 32)
    assert list(tmp_path.iterdir()) == []


def test_onnx_step_rejects_other_files(tmp_path):
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a protobuf at all")
    with pytest.raises(CheckpointError, match="garbage.onnx"):
        OnnxStep(garbage)


def test_export_command_writes_a_runnable_graph(tmp_path, capsys):
    out = tmp_path / "shipped.onnx"
    assert main(["export", "-o", str(out), "--size", "48x32"]) == 0
    step = OnnxStep(out, threads=1)
    logits = step.step(np.zeros((1, 1, 32, 48), np.float32), np.zeros((1, 10, 32, 48), np.float32))
    with torch.inference_mode():
        expected = load_model()(torch.zeros(1, 1, 32, 48), torch.zeros(1, 10, 32, 48)).numpy()
    np.testing.assert_allclose(logits, expected, atol=1e-4, rtol=0)
    assert main(["export", "-o", str(tmp_path / "bad.onnx"), "--size", "48by32"]) == 2
    assert "--size" in capsys.readouterr().err
    assert not (tmp_path / "bad.onnx").exists()


def test_detector_runs_an_exported_graph_like_the_model(tmp_path):
    """``Detector(path.onnx)`` gives the torch model's heatmaps; the graph carries the model's config."""
    rec = make_recording(20_000, width=64, height=48, n_frames=4)
    path = export_onnx(load_model(), tmp_path / "shipped.onnx", 48, 64)
    network = load_network(path)
    assert isinstance(network, OnnxStep) and network.config == load_model().config
    by_torch = [hm.heat for hm in Detector(None).heatmaps(rec)]
    by_onnx = [hm.heat for hm in Detector(path).heatmaps(rec)]
    assert len(by_onnx) == len(by_torch) == 3
    for a, b in zip(by_torch, by_onnx):
        np.testing.assert_allclose(b, a, atol=1e-4, rtol=0)
    with pytest.raises(ModelInputError, match="fedetr export --size"):
        next(Detector(path).heatmaps(make_recording(2000, width=80, height=48, n_frames=2)))
    with pytest.raises(ConfigError, match="CPU"):
        Detector(path, device="meta")


def test_graph_without_fedetr_metadata_is_refused(tmp_path):
    import onnx

    path = export_onnx(load_model(), tmp_path / "g.onnx", 32, 32)
    graph = onnx.load(str(path))
    kept = [p for p in graph.metadata_props if p.key != CONFIG_KEY]
    del graph.metadata_props[:]
    graph.metadata_props.extend(kept)
    onnx.save(graph, str(tmp_path / "bare.onnx"))
    with pytest.raises(CheckpointError, match="bare.onnx.*metadata"):
        OnnxStep(tmp_path / "bare.onnx")


def test_track_command_takes_an_onnx_graph(tmp_path):
    rec = tmp_path / "rec.h5"
    write_recording(make_recording(20_000, width=64, height=48, n_frames=4), rec)
    graph = tmp_path / "g.onnx"
    assert main(["export", "-o", str(graph), "--size", "64x48"]) == 0
    for weights, name in ((None, "torch.csv"), (graph, "onnx.csv")):
        argv = ["track", str(rec), "-o", str(tmp_path / name)] + ([] if weights is None else ["--weights", str(weights)])
        assert main(argv) == 0
    a, b = read_tracks(tmp_path / "torch.csv"), read_tracks(tmp_path / "onnx.csv")
    assert len(a) > 0 and len(b) == len(a)
    np.testing.assert_allclose(b.rows["x"], a.rows["x"], atol=1e-3)
    np.testing.assert_array_equal(b.rows["id"], a.rows["id"])
