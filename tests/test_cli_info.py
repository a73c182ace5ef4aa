"""``fedetr info``: table and JSON output, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from conftest import DVXPLORER_AEDAT4, make_recording
from fedetr.cli import main
from fedetr.io import write_recording


def _json(capsys, *argv):
    assert main(["info", *map(str, argv), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_of_synthetic_recording(tmp_path, capsys):
    rec = make_recording(n_events=4000, n_frames=5, frame_interval_us=10_000, exposure_us=2_000)
    rec.frames.exposure_start_us[2] -= 1000  # exposures 2000, 2000, 3000, 2000, 2000
    path = write_recording(rec, tmp_path / "r.h5")
    info = _json(capsys, path)
    assert info["sensor_size"] == [64, 48]
    assert info["events"] == 4000 and info["frames"] == 5 and info["imu"] == 50
    assert info["homographies"] == 21
    assert info["t_start_us"] == rec.t_start_us and info["t_end_us"] == rec.t_end_us
    assert info["frame_rate_hz"] == pytest.approx(100.0)
    assert info["exposure_us"] == {"min": 2000, "median": 2000.0, "max": 3000}
    assert info["event_rate_hz"] == pytest.approx(4000 / ((rec.events["t"][-1] - rec.events["t"][0]) / 1e6))
    assert info["source"] == str(path) and info["format"] is None
    assert info["detector_window_events"] is None  # frames set the detector steps


@pytest.mark.skipif(not DVXPLORER_AEDAT4.exists(), reason="../shared data not available")
def test_real_file_table_and_json(capsys):
    info = _json(capsys, DVXPLORER_AEDAT4)
    assert info["sensor_size"] == [320, 240] and info["events"] == 111_954
    assert info["frames"] == 0 and info["imu"] > 0 and info["frame_rate_hz"] is None
    assert info["detector_window_events"] == 38_400  # 0.5 events per pixel
    assert info["t_end_us"] - info["t_start_us"] == pytest.approx(589_917, abs=1000)
    assert main(["info", str(DVXPLORER_AEDAT4)]) == 0
    out = capsys.readouterr().out
    assert "320 x 240" in out and "111,954" in out and "IMU samples" in out
    assert "detector step  38,400 events, at most 200 ms" in out and "about 202 ms" in out


def test_empty_recording(tmp_path, capsys):
    from fedetr.recording import Recording, make_events

    path = write_recording(Recording(events=make_events([], [], [], []), sensor_size=(8, 8)), tmp_path / "e.h5")
    info = _json(capsys, path)
    assert info["events"] == 0 and info["t_start_us"] is None
    assert main(["info", str(path)]) == 0
    assert "empty recording" in capsys.readouterr().out


@pytest.mark.parametrize("content,name", [(b"", "empty.aedat4"), (b"garbage", "x.h5"), (b"x", "x.unknown")])
def test_errors_are_one_line_exit_2(tmp_path, capsys, content, name):
    p = tmp_path / name
    p.write_bytes(content)
    assert main(["info", str(p)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fedetr info: error: ") and str(p) in lines[0]


def test_console_script_has_no_traceback(tmp_path):
    p = tmp_path / "bad.aedat4"
    p.write_bytes(b"#!AER-DAT4.0\r\n\x00\x00")
    proc = subprocess.run([sys.executable, "-c", "import sys; from fedetr.cli import main; sys.exit(main())", "info", str(p)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert str(p) in proc.stderr


def test_events_repaired_on_reading_give_one_warning_line(tmp_path):
    """A late event is sorted in, a clock glitch dropped: `fedetr info` says so, in one stderr line."""
    folder = tmp_path / "seq"
    folder.mkdir()
    times = [0.001 * k for k in range(2000)]
    times[500] -= 0.003  # 3 ms late
    times[1500] -= 0.9  # its clock jumped back 0.9 s
    (folder / "events.txt").write_text("".join(f"{t + 1:.6f} 3 4 1\n" for t in times))
    proc = subprocess.run([sys.executable, "-c", "import sys; from fedetr.cli import main; sys.exit(main())", "info",
                           str(folder)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [f"fedetr: warning: {folder / 'events.txt'}: event times went back at 1 "
                                        f"place(s) and were sorted; 1 event(s) more than 50000 µs off the clock "
                                        f"were dropped"]
    assert re.search(r"^events +1,999 ", proc.stdout, re.M)
    assert re.search(r"^event order +repaired on reading: time went back at 1 places \(sorted\), 1 events more than "
                     r"50,000 µs off dropped$", proc.stdout, re.M)


@pytest.mark.parametrize("kind", [".aedat4", ".h5", ".bag", "ec", "ec without frames or size", "dvxplorer", "prophesee"])
def test_info_read_piece_by_piece_equals_that_of_the_whole_file(tmp_path, kind):
    """`fedetr info` sums pieces (a long file never in memory whole): the same summary as the whole."""
    from conftest import PROPHESEE_EVT2
    from fedetr.cli.info import describe
    from fedetr.io import read_recording
    from fedetr.io.stream import file_homographies, stream_recording

    if kind == "dvxplorer":
        path, piece_us = DVXPLORER_AEDAT4, 50_000
    elif kind == "prophesee":
        path, piece_us = PROPHESEE_EVT2, 20_000
    else:
        rec = make_recording(n_events=30_000, n_frames=24, frame_interval_us=12_500, exposure_us=3_000, n_imu=300)
        rec.frames.exposure_start_us[5] -= 4_000  # one longer exposure, for the minimum, median, maximum
        if kind == "ec without frames or size":
            rec.frames = None
        path = write_recording(rec, tmp_path / (f"r{kind}" if kind.startswith(".") else "ec"))
        if kind == "ec without frames or size":
            (path / "sensor_size.txt").unlink()
        piece_us = 40_000
    pieces = list(stream_recording(path, piece_us=piece_us).pieces())
    assert len(pieces) >= 4
    whole = describe(read_recording(path))
    hom = file_homographies(path)  # as `fedetr info` counts them
    assert describe(iter(pieces), 0 if hom is None else len(hom.t_us)) == whole
    assert whole["events"] > 0 and (kind in ("dvxplorer", "prophesee", "ec without frames or size")
                                    or whole["frames"] == 24)


def test_repairs_are_counted_once_over_pieces(tmp_path):
    """Late events and clock glitches near piece boundaries: the pieces' repairs add up to the whole's."""
    from fedetr.cli.info import describe
    from fedetr.io import read_recording
    from fedetr.io.stream import stream_recording

    folder = tmp_path / "seq"
    folder.mkdir()
    (folder / "sensor_size.txt").write_text("240 180\n")  # range reads, not one whole read
    times = [0.0002 * k for k in range(10_000)]  # 2 s
    for k in (2_497, 2_503, 5_003, 7_498):  # 3 ms late, around the 0.5 s piece boundaries
        times[k] -= 0.003
    for k in (2_500, 4_999, 7_000):  # clock glitches, one right at a boundary
        times[k] -= 0.9
    (folder / "events.txt").write_text("".join(f"{t + 1:.6f} 3 4 1\n" for t in times))
    with pytest.warns(Warning):
        whole = describe(read_recording(folder))
        pieces = describe(stream_recording(folder, piece_us=500_000).pieces())
    assert whole["event_repair"] == {"time_breaks": 4, "dropped": 3, "tolerance_us": 50_000}
    assert pieces == whole


def test_info_of_a_long_file_reads_it_in_pieces(tmp_path, capsys, monkeypatch):
    """`fedetr info` never reads more than a piece of the file at a time."""
    import fedetr.io

    rec = make_recording(n_events=50_000, n_frames=0, frame_interval_us=30_000_000, n_imu=0, homographies=False)
    path = write_recording(rec, tmp_path / "r.h5")
    reads = []
    range_read = fedetr.io.read_recording
    def read(*args, **kwargs):
        piece = range_read(*args, **kwargs)
        reads.append(len(piece.events))
        return piece
    monkeypatch.setattr(fedetr.io, "read_recording", read)
    info = _json(capsys, path)
    assert info["events"] == 50_000 and info["t_end_us"] == rec.t_end_us
    assert sum(n > 0 for n in reads) >= 3 and max(reads) < 20_000  # 30 s in pieces of 10 s


def test_info_counts_every_ground_truth_sample_of_a_simulated_file(tmp_path, capsys):
    """Homographies before the first event (the simulator samples from t = 0) are counted too."""
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "polygons", 0.3, seed=2, size=(64, 48))
    assert rec.homographies.t_us[0] < rec.t_start_us
    info = _json(capsys, write_recording(rec, tmp_path / "r.h5"))
    assert info["homographies"] == len(rec.homographies.t_us) > 50
