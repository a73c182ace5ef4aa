"""Event lists in text files: the CSV and text layouts that DV, Metavision, faery and v2e write."""

import numpy as np
import pytest

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.io import read_recording
from fedetr.io.stream import stream_recording


def _events(n=500, seed=0):
    rng = np.random.default_rng(seed)
    t = 1_000_000 + np.sort(rng.integers(0, 200_000, n))
    return t, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n)


def dv_csv(path, n=2000):
    """``n`` events as DV's CSV export writes them (``timestamp,x,y,polarity``, µs); their columns."""
    t, x, y, p = _events(n)
    path.write_text("timestamp,x,y,polarity\n" + "\n".join(f"{a},{b},{c},{d}" for a, b, c, d in zip(t, x, y, p)) + "\n")
    return t, x, y, p


def _check(rec, t, x, y, p):
    np.testing.assert_array_equal(rec.events["t"], t)
    np.testing.assert_array_equal(rec.events["x"], x)
    np.testing.assert_array_equal(rec.events["y"], y)
    np.testing.assert_array_equal(rec.events["p"], np.where(p > 0, 1, -1))


@pytest.mark.parametrize("layout", ["dv", "metavision", "headerless", "seconds", "header-ns", "semicolon"])
def test_layouts(tmp_path, layout):
    t, x, y, p = _events()
    rows = {
        "dv": ("timestamp,x,y,polarity", [f"{a},{b},{c},{d}" for a, b, c, d in zip(t, x, y, p)]),
        "metavision": (None, [f"{b},{c},{d},{a}" for a, b, c, d in zip(t, x, y, p)]),
        "headerless": (None, [f"{a},{b},{c},{d}" for a, b, c, d in zip(t, x, y, p)]),
        "seconds": ("# v2e-style comment", [f"{a / 1e6:.6f} {b} {c} {d}" for a, b, c, d in zip(t, x, y, p)]),
        "header-ns": ("x,y,t_ns,extra,p", [f"{b},{c},{a * 1000},7,{2 * d - 1}" for a, b, c, d in zip(t, x, y, p)]),
        "semicolon": ("t [us]; x; y; on", [f"{a};{b};{c};{d}" for a, b, c, d in zip(t, x, y, p)]),
    }[layout]
    path = tmp_path / ("events.csv" if layout != "seconds" else "dvs-events.txt")
    path.write_text("\n".join(([rows[0]] if rows[0] else []) + rows[1]) + "\n")
    rec = read_recording(path)
    _check(rec, t, x, y, p)
    assert rec.sensor_size == (int(x.max()) + 1, int(y.max()) + 1) and rec.metadata["format"] == "text"
    part = read_recording(path, t_start_us=1_050_000, t_end_us=1_100_000)
    keep = (t >= 1_050_000) & (t < 1_100_000)
    _check(part, t[keep], x[keep], y[keep], p[keep])
    pieces = list(stream_recording(path, piece_us=30_000).pieces())
    np.testing.assert_array_equal(np.concatenate([q.events for q in pieces]), rec.events)


def test_faery_csv_gives_the_sensor_size(tmp_path):
    faery = pytest.importorskip("faery")
    t, x, y, p = _events()
    ev = np.zeros(len(t), faery.EVENTS_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["on"] = t, x, y, p > 0
    faery.events_stream_from_array(ev, dimensions=(346, 260)).to_file(tmp_path / "ev.csv", zero_t0=False)
    rec = read_recording(tmp_path / "ev.csv")
    assert rec.sensor_size == (346, 260) and rec.metadata["sensor_size_from"] == "header"
    _check(rec, t, x, y, p)


@pytest.mark.parametrize("text, message", [
    ("", "the file is empty"),
    ("# only a comment\n", "no event lines"),
    ("timestamp,x,y,polarity\n", "no events and no sensor size"),
    ("x,y,t,id\n1,2,3,4\n", "names no column for p: p / pol / polarity / on"),
    ("1,2,3\n4,5,6\n", "line 1: 3 fields and no header line"),
    ("5,1,1,1\n4,2,2,0\n", "four integer columns in no order known here"),
    ("t,x,y,p\n1,2,3,1\n2,abc,3,1\n", "cannot parse as event lines"),
    ("t,x,y,p\n1,2\n", "cannot parse as event lines"),
    ("t,x,y,p\n1,2.5,3,1\n", "x, y whole pixels"),
])
def test_bad_text_files(tmp_path, text, message):
    import warnings

    path = tmp_path / "bad.csv"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing but the one error
        with pytest.raises(CorruptFileError, match=f"bad.csv: .*{message}"):
            read_recording(path)


def test_a_binary_file_named_csv(tmp_path):
    path = tmp_path / "bag.csv"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(20))
    with pytest.raises(UnknownFormatError, match="bag.csv: expected an event list in text, but .* look like rosbag"):
        read_recording(path)


def test_damaged_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    dv_csv(tmp_path / "source.csv")
    read_damaged_copies((tmp_path / "source.csv").read_bytes(), tmp_path / "damaged.csv", "csv")
