"""`fedetr train` and `fedetr benchmark` run end to end from the command line on small data."""

from __future__ import annotations

import csv
import json

import torch

from fedetr.cli import main
from fedetr.nn.checkpoint import load_model
from fedetr.train.run import LAST_CHECKPOINT


def test_train_command_exports_loadable_weights(tmp_path):
    out = tmp_path / "run"
    weights = tmp_path / "mine.pt"
    assert main(["train", "--config", "tiny", "--out", str(out), "--weights", str(weights),
                 "--max-steps", "2", "--no-progress"]) == 0
    model = load_model(weights, fast=False)
    logits = model(torch.zeros(1, 1, 32, 48), torch.zeros(1, 10, 32, 48))
    assert logits.shape == (1, 10, 32, 48) and torch.isfinite(logits).all()
    assert torch.load(out / LAST_CHECKPOINT, weights_only=False)["global_step"] == 2


def _without_seconds(table):
    return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(open(table))]


def test_benchmark_command_writes_table_i(tmp_path, monkeypatch):
    monkeypatch.setenv("FEDETR_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench"
    assert main(["benchmark", "--mini", "--methods", "shitomasi-lk", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {"table.md", "table.csv", "sequences.csv", "results.json", "table.png"}
    rows = list(csv.DictReader(open(out / "table.csv")))
    assert sorted(r["condition"] for r in rows) == ["blur", "dark", "hdr", "overexposure"]
    assert all(r["method"] == "shitomasi-lk" for r in rows)
    assert len(list((out / "runs" / "shitomasi-lk").glob("*.h5"))) == 4  # what --resume reuses
    table = _without_seconds(out / "table.csv")
    for runs in (out / "runs").iterdir():
        for f in runs.glob("*.h5"):
            f.unlink()
    for k in (0, 1):  # two shards fill the run store, one --resume run over all writes the table
        assert main(["benchmark", "--mini", "--methods", "shitomasi-lk", "--out", str(out), "--shard", f"{k}/2"]) == 0
        assert len(list((out / "runs" / "shitomasi-lk").glob("*.h5"))) == 2 * (k + 1)
    assert main(["benchmark", "--mini", "--methods", "shitomasi-lk", "--out", str(out), "--resume"]) == 0
    assert _without_seconds(out / "table.csv") == table
    # other seeds: other sequences, run afresh (stored runs are keyed by the sequence)
    assert main(["benchmark", "--mini", "--seeds", "5", "--methods", "shitomasi-lk", "--out", str(out), "--resume"]) == 0
    names = {s["name"] for s in json.load(open(out / "results.json"))["sequences"]}
    assert names == {f"{c}/polygons_seed5" for c in ("overexposure", "dark", "hdr", "blur")}
    assert _without_seconds(out / "table.csv") != table
