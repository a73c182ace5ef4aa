"""``fedetr demo`` end to end at a tiny size with the shipped weights, and its failures."""

from __future__ import annotations

import contextlib
import io

import imageio_ffmpeg
import pytest

from fedetr.cli import main
from fedetr.cli.demo import CONDITIONS


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = main(["demo", "--out", str(out), "--duration", "0.2", "--size", "64x48", "--seed", "3"])  # shipped weights
    return out, rc, stdout.getvalue()


def test_demo_writes_table_videos_and_plot(demo_run):
    out, rc, stdout = demo_run
    assert rc == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["results.md", "trajectories.png"] + [f"demo_{c}.{e}" for c in CONDITIONS for e in ("mp4", "png")])
    table = (out / "results.md").read_text()
    assert "the shipped default weights" in table
    for label in ("Dark", "Overexposure", "Blur"):
        assert label in table and label in stdout
    for method in ("FE-DeTr", "Shi-Tomasi+LK"):
        assert table.count(f"| {method} |") == len(CONDITIONS)
    header = next(line for line in table.splitlines() if line.startswith("| condition"))
    for column in ("RPE (RFM)", "Track Time", "GT median px"):
        assert column in header
    assert f"wrote {out / 'results.md'}" in stdout


def test_demo_videos_are_h264_side_by_side(demo_run):
    out, _, _ = demo_run
    for c in CONDITIONS:
        reader = imageio_ffmpeg.read_frames(str(out / f"demo_{c}.mp4"))
        meta = next(reader)
        n = sum(1 for _ in reader)
        assert meta["codec"] == "h264"
        w, h = meta["size"]
        assert w > 2 * 64 and h > 48  # two panels of at least the sensor size, plus titles
        assert n >= 1


def test_demo_without_weights_fails_in_one_line(tmp_path, monkeypatch, capsys):
    import fedetr.nn.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "DEFAULT_WEIGHTS", tmp_path / "missing" / "fedetr_default.pt")
    assert main(["demo", "--out", str(tmp_path / "out"), "--duration", "0.2", "--size", "64x48"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "weights" in err
    assert not (tmp_path / "out").exists()


def test_demo_out_must_be_a_folder(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "file"), "--size", "64x48"]) == 2
    assert "must be a folder" in capsys.readouterr().err


def test_demo_bad_weights_file_names_it(tmp_path, capsys):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["demo", "--out", str(tmp_path / "out"), "--weights", str(bad), "--size", "64x48"]) == 2
    assert str(bad) in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [(["--size", "64by48"], "WIDTHxHEIGHT"), (["--size", "16x16"], "at least 32x32"),
                                           (["--duration", "0.1"], "two Blur frames"), (["--duration", "x"], "seconds")])
def test_demo_rejects_bad_options(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo"] + argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_demo_rejects_an_unknown_device_in_one_line(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--device", "tpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--device" in err[0] and not (tmp_path / "d").exists()
