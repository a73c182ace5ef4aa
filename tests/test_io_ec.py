"""EC dataset folders: parsing, exact times, round trip, time range."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import make_recording
from fedetr.io import read_recording, write_recording
from fedetr.io.ec import G, read_events_txt


def _tiny_ec(folder, with_images=True):
    folder.mkdir()
    (folder / "events.txt").write_text(
        "0.000000000 10 20 1\n"
        "0.0000015 11 21 0\n"      # 1.5 µs rounds half up to 2
        "0.000002499 12 22 1\n"    # rounds down to 2
        "1.25 239 179 0\r\n"       # CRLF, short fraction
        "\n"
        "  2 0 0 1  \n")           # integer seconds, blanks
    if with_images:
        (folder / "images").mkdir()
        img = np.arange(180 * 240, dtype=np.uint32).reshape(180, 240).astype(np.uint8)
        cv2.imwrite(str(folder / "images" / "frame_00000000.png"), img)
        cv2.imwrite(str(folder / "images" / "frame_00000001.png"), 255 - img)
        (folder / "images.txt").write_text("0.5 images/frame_00000000.png\n1.0 images/frame_00000001.png\n")
        (folder / "imu.txt").write_text("0.1 0 0 9.80665 0 0 3.14159265358979\n0.2 1 2 3 4 5 6\n")
        (folder / "calib.txt").write_text("199.0 199.0 132.0 110.0 -0.3 0.1 0 0 0\n")
    return folder


def test_tiny_folder(tmp_path):
    rec = read_recording(_tiny_ec(tmp_path / "seq"))
    assert rec.sensor_size == (240, 180)
    np.testing.assert_array_equal(rec.events["t"], [0, 2, 2, 1_250_000, 2_000_000])
    np.testing.assert_array_equal(rec.events["x"], [10, 11, 12, 239, 0])
    np.testing.assert_array_equal(rec.events["p"], [1, -1, 1, -1, 1])
    assert len(rec.frames) == 2
    np.testing.assert_array_equal(rec.frames.exposure_end_us, [500_000, 1_000_000])
    np.testing.assert_array_equal(rec.frames.exposure_start_us, rec.frames.exposure_end_us)
    assert rec.frames.images.dtype == np.uint8 and rec.frames.images.shape == (2, 180, 240)
    assert len(rec.imu) == 2
    assert rec.imu["az"][0] == pytest.approx(1.0) and rec.imu["gz"][0] == pytest.approx(180.0)
    assert rec.imu["ax"][1] == pytest.approx(1 / G)
    # events.txt path works too
    again = read_recording(tmp_path / "seq" / "events.txt")
    np.testing.assert_array_equal(again.events, rec.events)


def test_event_only_folder_sensor_size(tmp_path):
    rec = read_recording(_tiny_ec(tmp_path / "ev", with_images=False))
    assert rec.frames is None and rec.imu is None and rec.sensor_size == (240, 180)
    (tmp_path / "big").mkdir()
    (tmp_path / "big" / "events.txt").write_text("0.1 345 259 1\n")
    assert read_recording(tmp_path / "big").sensor_size == (346, 260)


def test_round_trip(tmp_path):
    rec = make_recording(n_events=50_000, width=240, height=180)
    folder = write_recording(rec, tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert {p.name for p in folder.iterdir()} >= {"events.txt", "images.txt", "images", "imu.txt"}
    back = read_recording(folder)
    np.testing.assert_array_equal(back.events, rec.events)
    np.testing.assert_array_equal(back.frames.images, rec.frames.images)
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us)
    np.testing.assert_array_equal(back.imu["t"], rec.imu["t"])
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        np.testing.assert_allclose(back.imu[name], rec.imu[name], rtol=1e-6, atol=1e-6)
    first = (folder / "events.txt").read_text().splitlines()[0].split()
    assert len(first[0].split(".")[1]) == 9 and first[3] in ("0", "1")
    # a non-EC-default sensor size survives through sensor_size.txt
    small = make_recording(n_frames=0, width=64, height=48)
    assert read_recording(write_recording(small, tmp_path / "small")).sensor_size == (64, 48)


def test_time_range(tmp_path):
    rec = make_recording(n_events=5000, width=240, height=180)
    folder = write_recording(rec, tmp_path / "out")
    part = read_recording(folder, t_start_us=1_010_000, t_end_us=1_030_000)
    np.testing.assert_array_equal(part.events, rec.events_between(1_010_000, 1_030_000))
    np.testing.assert_array_equal(part.frames.exposure_end_us, [1_010_000, 1_020_000])


def test_parser_is_exact_on_many_lines(tmp_path):
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 10**13, 20_000))
    lines = [f"{v // 10**6}.{v % 10**6:06d}{rng.integers(0, 1000):03d} {v % 300} {v % 200} {v % 2}"
             for v in t]
    (tmp_path / "events.txt").write_text("\n".join(lines))
    ev = read_events_txt(tmp_path / "events.txt")
    expected = np.array([int(s.split()[0].split(".")[0]) * 10**6 + int(s.split()[0].split(".")[1][:6])
                         + (int(s.split()[0].split(".")[1][6]) >= 5) for s in lines])
    np.testing.assert_array_equal(ev["t"], expected)


def test_imu_times_parse_exactly_in_bulk(tmp_path):
    """The vectorised seconds parser equals exact decimal rounding, and odd spellings still parse."""
    from fedetr.errors import CorruptFileError
    from fedetr.io.ec import _seconds_to_us, _seconds_to_us_many

    texts = ["0", "1.5", "12.0000004", "12.0000005", "3.999999951", "1504645177.123456789", "7.", "2e-3",
             "0.0000015", "+1.25"]
    got = _seconds_to_us_many(texts, list(range(1, len(texts) + 1)), tmp_path / "imu.txt")
    want = [_seconds_to_us(t, tmp_path / "imu.txt", k) for k, t in enumerate(texts, 1)]
    assert got.tolist() == want == [0, 1_500_000, 12_000_000, 12_000_001, 4_000_000, 1_504_645_177_123_457, 7_000_000,
                                    2_000, 2, 1_250_000]
    with pytest.raises(CorruptFileError, match="line 2: '-1.0' is not a non-negative time"):
        _seconds_to_us_many(["1.0", "-1.0"], [1, 2], tmp_path / "imu.txt")


# ------------------------------------------------------ folders prepared by deep_ev_tracker
def _one_column_times(folder):
    """Rewrite images.txt as deep_ev_tracker's rectify_ec.py does: its times alone, ``np.savetxt``'s format."""
    times = [float(line.split()[0]) for line in (folder / "images.txt").read_text().splitlines()]
    np.savetxt(folder / "images.txt", times)


def _corrected_view(folder):
    """Add undistorted copies as deep_ev_tracker writes them: events_corrected.txt, images_corrected/."""
    (folder / "events_corrected.txt").write_text("0.100000000 5 6 1\n0.700000000 7 8 0\n1.500000000 9 9 1\n")
    (folder / "images_corrected").mkdir()
    for k, name in enumerate(sorted(p.name for p in (folder / "images").glob("*.png"))):
        cv2.imwrite(str(folder / "images_corrected" / name), np.full((180, 240), 40 + 100 * k, np.uint8))
    return folder


def test_one_column_images_txt_times_the_frames_in_name_order(tmp_path):
    folder = _tiny_ec(tmp_path / "seq")
    listed = read_recording(folder)
    _one_column_times(folder)
    assert (folder / "images.txt").read_text().startswith("5.000000000000000000e-01\n")
    rec = read_recording(folder)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, [500_000, 1_000_000])
    np.testing.assert_array_equal(rec.frames.images, listed.frames.images)
    np.testing.assert_array_equal(rec.events, listed.events)
    part = read_recording(folder, t_start_us=600_000, t_end_us=1_500_000)
    np.testing.assert_array_equal(part.frames.images, listed.frames.images[1:])


def test_images_txt_whose_frames_do_not_match_is_one_error(tmp_path):
    from fedetr.errors import CorruptFileError

    folder = _tiny_ec(tmp_path / "seq")
    (folder / "images.txt").write_text("0.5\n")  # two frames, one time (prepare_ec_subseq drops the first)
    with pytest.raises(CorruptFileError, match=r"images.txt: holds 1 times \(one per line\) but images/ holds 2 PNG"):
        read_recording(folder)
    (folder / "images.txt").write_text("0.5 images/frame_00000000.png\n1.0\n")
    with pytest.raises(CorruptFileError, match=r"line 2: expected 't path' or 't' on every line, got '1.0'"):
        read_recording(folder)


@pytest.mark.parametrize("one_column", [False, True])
def test_corrected_view(tmp_path, one_column):
    from fedetr.io.stream import stream_recording

    folder = _corrected_view(_tiny_ec(tmp_path / "seq"))
    if one_column:
        _one_column_times(folder)
    raw = read_recording(folder)
    assert "camera" not in raw.metadata and raw.events["x"][0] == 10
    rec = read_recording(folder, camera="corrected")
    assert rec.metadata["camera"] == "corrected"
    np.testing.assert_array_equal(rec.events["t"], [100_000, 700_000, 1_500_000])
    np.testing.assert_array_equal(rec.events["x"], [5, 7, 9])
    np.testing.assert_array_equal(rec.frames.exposure_end_us, [500_000, 1_000_000])
    np.testing.assert_array_equal(rec.frames.images[:, 0, 0], [40, 140])
    np.testing.assert_array_equal(rec.imu, raw.imu)
    part = read_recording(folder, t_start_us=600_000, t_end_us=1_200_000, camera="corrected")
    np.testing.assert_array_equal(part.events["x"], [7])
    np.testing.assert_array_equal(part.frames.images[:, 0, 0], [140])
    pieces = list(stream_recording(folder, piece_us=400_000, camera="corrected").pieces())
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), rec.events)


def test_views_that_are_not_there_are_one_error(tmp_path):
    from fedetr.errors import FedetrError

    folder = _tiny_ec(tmp_path / "seq")
    with pytest.raises(FedetrError, match=r"seq: has no corrected view: events_corrected.txt and images_corrected/ "
                                          r"missing \(deep_ev_tracker's rectify_ec.py writes them\)"):
        read_recording(folder, camera="corrected")
    with pytest.raises(FedetrError, match=r"an EC folder's views are 'raw' and 'corrected', not 'left'"):
        read_recording(folder, camera="left")
    _corrected_view(folder)
    (folder / "images_corrected" / "frame_00000001.png").unlink()
    with pytest.raises(FedetrError, match=r"line 2: image 'images_corrected/frame_00000001.png' is missing"):
        read_recording(folder, camera="corrected")


def test_cli_reads_a_chosen_view(tmp_path, capsys):
    import json

    from fedetr.cli import main

    folder = _corrected_view(_tiny_ec(tmp_path / "seq"))
    assert main(["info", str(folder), "--camera", "corrected", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["camera"] == "corrected" and info["events"] == 3 and info["frames"] == 2
    assert main(["info", str(folder), "--camera", "right"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("seq: an EC folder's views are 'raw' and 'corrected', not 'right'") and "\n" not in err


def test_png_frames_compare_numbers_as_numbers(tmp_path):
    from fedetr.io.ec import png_frames

    for name in ("frame_10.png", "frame_9.png", "frame_100.png", "frame_0.png", "notes.txt", "a.png"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in png_frames(tmp_path)] == ["a.png", "frame_0.png", "frame_9.png", "frame_10.png",
                                                       "frame_100.png"]
    padded = tmp_path / "padded"
    padded.mkdir()
    names = [f"frame_{k:08d}.png" for k in (12, 3, 100, 0)]
    for name in names:
        (padded / name).write_bytes(b"")
    assert [p.name for p in png_frames(padded)] == sorted(names)
