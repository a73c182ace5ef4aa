"""The harness: methods by name, evaluation with and without ground truth, the mini benchmark table."""

import csv
import json
from pathlib import Path

import pytest

from fedetr.errors import ConfigError
from conftest import SHARED
from fedetr.harness import (METHODS, count_passes, evaluate, run_benchmark, run_method, run_methods, table_rows,
                            write_tables)
from fedetr.simulate.benchmark import SequenceSpec, extreme_corner_specs, load_sequence
from test_baselines import planar_recording, superpoint_weights

WEIGHTS = SHARED / "weights" / "fedetr_official.ckpt"


@pytest.fixture(scope="module")
def mini_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("FEDETR_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def test_run_method_and_evaluate():
    rec = planar_recording()
    tr = run_method("shitomasi-lk", rec)
    assert tr.metadata["method"] == "shitomasi-lk" and tr.sensor_size == rec.sensor_size
    res = evaluate(tr, rec, interval_us=25_000)
    assert set(res["rpe_px"]) == {"25000", "50000", "100000", "150000", "200000"}
    assert 0 < res["rpe_px"]["25000"] < 2 and res["gt"]["per_delta_t"]["100000"]["median_px"] < 0.5
    json.dumps(res)  # JSON-ready
    no_gt = evaluate(tr, type(rec)(rec.events, rec.sensor_size, frames=rec.frames))
    assert "gt" not in no_gt
    with pytest.raises(ConfigError, match="unknown method"):
        run_method("sift", rec)


def test_mini_benchmark_table(mini_cache, tmp_path):
    res = run_benchmark(extreme_corner_specs(mini=True), ["shitomasi-lk"], track_dir=tmp_path / "tracks")
    assert list(res["conditions"]) == ["overexposure", "dark", "hdr", "blur"]
    paths = write_tables(res, tmp_path / "out")
    assert [p.name for p in paths] == ["table.md", "table.csv", "sequences.csv", "results.json", "table.png"]
    md = (tmp_path / "out" / "table.md").read_text().splitlines()
    assert len(md) == 2 + 4 and "RPE (RFM)" in md[0] and "GT median px @100 ms" in md[0]
    rows = list(csv.DictReader(open(tmp_path / "out" / "table.csv")))
    dark = [r for r in rows if r["condition"] == "dark"][0]
    assert 0 < float(dark["gt_median_px_100000"]) < 3 and int(dark["n_tracks_longer_0.1s"]) > 10
    per_sequence = list(csv.DictReader(open(tmp_path / "out" / "sequences.csv")))
    assert [r["name"] for r in per_sequence] == [s.name for s in extreme_corner_specs(mini=True)]
    for r in per_sequence:  # one sequence per condition: its cells are the pooled ones
        pooled = [t for t in rows if t["condition"] == r["condition"]][0]
        assert r["gt_delta_t_us"] == "100000" and r["method"] == "shitomasi-lk"
        assert (r["gt_median_px"], r["gt_within_3px"], r["n_tracks_longer_0.1s"]) == (
            pooled["gt_median_px_100000"], pooled["gt_within_3px_100000"], pooled["n_tracks_longer_0.1s"])
    assert (tmp_path / "out" / "table.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "out" / "results.json").read_text())["interval_us"] == 25_000
    assert len(list((tmp_path / "tracks").rglob("*.csv"))) == 4


def test_benchmark_of_superpoint_without_weights_says_so(mini_cache):
    with pytest.raises(ConfigError, match="superpoint_v1.pth"):
        run_benchmark([SequenceSpec("dark", "polygons", 0, duration_s=0.075, size=(64, 48))], ["superpoint"])


def test_run_methods_reports_every_frame_of_every_pass(mini_cache):
    rec = load_sequence(SequenceSpec("dark", "polygons", 0, duration_s=0.075, size=(64, 48)))
    names = ["shitomasi-lk", "fedetr", "fedetr-paper", "fedetr-events-only"]
    assert count_passes(names) == 3  # fedetr and fedetr-paper share one network pass
    calls = []
    run_methods(names, rec, weights=WEIGHTS, progress=lambda: calls.append(1))
    assert len(calls) == 3 * len(rec.frames)


def _without_seconds(obj):
    if isinstance(obj, dict):
        return {k: _without_seconds(v) for k, v in obj.items() if k != "seconds"}
    if isinstance(obj, list):
        return [_without_seconds(v) for v in obj]
    return json.dumps(obj)  # NaN == NaN


def test_an_interrupted_benchmark_resumes_from_its_stored_runs(mini_cache, tmp_path, monkeypatch):
    """Stored runs are reused only when sequence, weights, version and code match; the tables are the same."""
    import fedetr.harness as harness

    specs = [SequenceSpec("dark", "polygons", 0, duration_s=0.075, size=(64, 48)),
             SequenceSpec("hdr", "polygons", 0, duration_s=0.075, size=(64, 48))]
    methods = ["fedetr-release", "shitomasi-lk"]
    runs = tmp_path / "runs"
    whole = run_benchmark(specs, methods, weights=WEIGHTS, run_dir=runs)
    assert sorted(p.relative_to(runs).as_posix() for p in runs.rglob("*.h5")) == sorted(
        f"{m}/{s.filename[:-3]}.h5" for m in methods for s in specs)
    calls = []
    real = harness.run_methods
    monkeypatch.setattr(harness, "run_methods", lambda names, rec, **kw: calls.append((names, rec.source))
                        or real(names, rec, **kw))
    (runs / "shitomasi-lk" / f"{specs[1].filename[:-3]}.h5").write_bytes(b"cut short")  # killed mid-write
    resumed = run_benchmark(specs, methods, weights=WEIGHTS, run_dir=runs, resume=True)
    assert [names for names, _ in calls] == [["shitomasi-lk"]]  # only the damaged run is redone
    assert _without_seconds(resumed) == _without_seconds(whole)  # the redone run's wall time differs
    calls.clear()
    run_benchmark(specs, methods, run_dir=runs, resume=True)  # other (the shipped) weights
    assert [names for names, _ in calls] == [["fedetr-release"], ["fedetr-release"]]
    calls.clear()
    monkeypatch.setattr(harness, "code_digest", lambda: "changed code, same version number")
    run_benchmark(specs, methods, weights=WEIGHTS, run_dir=runs, resume=True)
    assert [names for names, _ in calls] == [methods, methods]  # nothing stored by other code is reused


def test_the_code_digest_changes_with_any_source_file(tmp_path, monkeypatch):
    """The run store's code stamp: a copy of the package digests the same, an edited copy differently."""
    import shutil

    import fedetr
    import fedetr.harness as harness

    harness.code_digest.cache_clear()
    installed = harness.code_digest()
    copy = tmp_path / "fedetr"
    shutil.copytree(Path(fedetr.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__", "*.pt"))
    monkeypatch.setattr(fedetr, "__file__", str(copy / "__init__.py"))
    try:
        harness.code_digest.cache_clear()
        assert harness.code_digest() == installed
        with open(copy / "track.py", "a") as f:
            f.write("# a change that keeps the version number\n")
        harness.code_digest.cache_clear()
        assert harness.code_digest() != installed
    finally:
        harness.code_digest.cache_clear()  # the installed package's digest for the other tests


def test_every_method_on_a_micro_benchmark(mini_cache, tmp_path):
    """All methods through the benchmark on two tiny sequences (the CPU network is the cost).

    XFeat goes through the harness in test_baselines (it is slow to load on CPU); SuperPoint runs
    with random weights (fedetr ships none)."""
    import torch

    torch.set_num_threads(2)
    specs = [SequenceSpec("dark", "polygons", 0, duration_s=0.075, size=(64, 48)),
             SequenceSpec("blur", "polygons", 0, duration_s=0.2, size=(64, 48))]
    methods = [m for m in METHODS if m != "xfeat"]
    res = run_benchmark(specs, methods, weights=WEIGHTS,
                        superpoint_weights=superpoint_weights(tmp_path / "superpoint_v1.pth"))
    for cond in ("dark", "blur"):
        assert list(res["conditions"][cond]) == methods
        for m, r in res["conditions"][cond].items():
            assert "gt" in r and set(r["rpe_px"]) == {"25000", "50000", "100000", "150000", "200000"}, (cond, m)
    # the shared network pass gives exactly what a separate run gives
    rec = load_sequence(specs[1])
    alone = run_method("fedetr-release", rec, weights=WEIGHTS)
    shared = [s for s in res["sequences"] if s["method"] == "fedetr-release" and s["condition"] == "blur"][0]
    assert len(alone) == shared["n_rows"] and alone.n_tracks == shared["n_tracks"]
    header, rows = table_rows(res)
    assert len(rows) == 2 * len(methods) and header[:2] == ["condition", "method"]
