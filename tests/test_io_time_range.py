"""Time-range reads: every format gives what slicing the whole file gives, absolute or relative."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import DVXPLORER_AEDAT4, PROPHESEE_EVT2, assert_same_recording, make_recording
from fedetr.errors import CorruptFileError
from fedetr.io import read_recording, write_recording
from fedetr.recording import HEAD_EVENTS, REORDER_TOLERANCE_US


def _evt3(path, n=200_000, t0=7_000_000):
    faery = pytest.importorskip("faery")
    ev = np.zeros(n, dtype=faery.EVENTS_DTYPE)
    ev["t"] = t0 + np.arange(n) // 2  # 0.1 s, several decoder packets
    ev["x"] = np.arange(n) % 640
    ev["y"] = (np.arange(n) // 7) % 480
    ev["on"] = np.arange(n) % 3 == 0
    with faery.evt.Encoder(path, "evt3", False, (640, 480), True) as enc:
        enc.write({"events": ev})
    return path


def _dv_file(rec, path, compression, packet=100_000):
    """Events (packets of ``packet``) and IMU of ``rec`` written by dv-processing itself."""
    import dv_processing as dv

    cfg = dv.io.MonoCameraWriter.Config("c", getattr(dv.CompressionType, compression))
    cfg.addEventStream(rec.sensor_size)
    if rec.imu is not None:
        cfg.addImuStream()
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    ev = rec.events
    for lo in range(0, len(ev), packet):
        store = dv.EventStore()
        block = ev[lo:lo + packet]
        for tup in zip(block["t"].tolist(), block["x"].tolist(), block["y"].tolist(), (block["p"] > 0).tolist()):
            store.push_back(tup)
        writer.writeEvents(store)
    for s in ([] if rec.imu is None else rec.imu.tolist()):
        writer.writeImu(dv.IMU(s[0], 0.0, *s[1:], 0.0, 0.0, 0.0))
    del writer
    return path


def _file(kind, tmp_path):
    rec = make_recording(n_events=60_000, width=160, height=120, n_frames=8, frame_interval_us=12_500,
                         exposure_us=3_000, n_imu=400)
    if kind == "hdf5":
        return write_recording(rec, tmp_path / "r.h5")
    if kind == "aedat4":  # LZ4: events and IMU go through our decoder, frames through dv-processing
        return write_recording(rec, tmp_path / "r.aedat4")
    if kind == "aedat4-zstd":  # events and IMU through dv-processing
        return _dv_file(rec, tmp_path / "z.aedat4", "ZSTD")
    if kind == "ec":  # read whole, then sliced
        return write_recording(rec, tmp_path / "ec")
    if kind == "rosbag":
        return write_recording(rec, tmp_path / "r.bag")
    if kind == "evt3":
        return _evt3(tmp_path / "r.raw")
    if kind in ("metavision", "metavision-no-size"):  # the /CD/events table, sensor size in the attributes or not
        import h5py

        rows = np.zeros(len(rec.events), [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
        for name in "xyt":
            rows[name] = rec.events[name]
        rows["p"] = rec.events["p"] > 0
        with h5py.File(tmp_path / "m.hdf5", "w") as f:
            f.create_dataset("CD/events", data=rows, chunks=(4096,), compression="gzip")
            if kind == "metavision":
                f.attrs["geometry"] = "160x120"
        return tmp_path / "m.hdf5"
    path = {"dvxplorer": DVXPLORER_AEDAT4, "gen3": PROPHESEE_EVT2}[kind]
    if not path.exists():
        pytest.skip("../shared data not available")
    return path


@pytest.mark.parametrize("kind", ["hdf5", "aedat4", "aedat4-zstd", "ec", "evt3", "metavision", "metavision-no-size",
                                  "rosbag", "dvxplorer", "gen3"])
def test_ranged_read_equals_slice_of_whole(kind, tmp_path):
    path = _file(kind, tmp_path)
    full = read_recording(path)
    t0, span = full.t_start_us, full.t_end_us + 1 - full.t_start_us
    ranges = [(None, t0 + span // 3), (t0 + span // 2, None), (t0 + span // 5, t0 + 3 * span // 5),
              (t0 - 10_000, t0 - 1), (full.t_end_us + 1, full.t_end_us + 10_000)]
    for lo, hi in ranges:
        want = full.slice(t0 if lo is None else lo, full.t_end_us + 1 if hi is None else hi)
        assert_same_recording(read_recording(path, t_start_us=lo, t_end_us=hi), want, metadata=False)
    inner = read_recording(path, t_start_us=t0 + span // 5, t_end_us=t0 + 3 * span // 5)
    assert 0 < len(inner.events) < len(full.events)
    # relative: counted from the whole file's first time stamp
    for lo, hi in [(span // 4, span // 2), (None, span // 3), (span // 2, None)]:
        want = full.slice(t0 + (lo or 0), full.t_end_us + 1 if hi is None else t0 + hi)
        got = read_recording(path, t_start_us=lo, t_end_us=hi, relative=True)
        assert_same_recording(got, want, metadata=False)


@pytest.mark.parametrize("kind", ["aedat4", "aedat4-zstd"])
def test_aedat4_relative_read_opens_the_file_once(kind, tmp_path, monkeypatch):
    """The first time stamp and the range come from one opened file: one walk of the packet headers,
    one IMU decode, and the frame or event batches the probe read are still read."""
    from fedetr.io import aedat4

    path = _file(kind, tmp_path)
    full = read_recording(path)
    calls = {"scan": 0, "imu": 0}
    scan, decode_imu = aedat4.scan_container, aedat4.decode_imu

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(aedat4, "scan_container", counted("scan", scan))
    monkeypatch.setattr(aedat4, "decode_imu", counted("imu", decode_imu))
    got = read_recording(path, t_start_us=0, t_end_us=30_000, relative=True)
    assert calls == {"scan": 1, "imu": 1 if kind == "aedat4" else 0}
    assert_same_recording(got, full.slice(full.t_start_us, full.t_start_us + 30_000), metadata=False)


def test_aedat4_frames_start_the_recording(tmp_path):
    """The first time stamp is the first frame's exposure start when that precedes every event."""
    rec = make_recording(n_events=2_000, n_frames=4, exposure_us=4_000, n_imu=0)
    rec.events["t"] += 8_000  # events start after the first exposure opens (at 1_006_000 µs)
    path = write_recording(rec, tmp_path / "f.aedat4")
    t0 = int(rec.frames.exposure_start_us[0])
    full = read_recording(path)
    assert full.t_start_us == t0
    got = read_recording(path, t_start_us=0, t_end_us=20_000, relative=True)
    assert_same_recording(got, full.slice(t0, t0 + 20_000), metadata=False)
    assert len(got.frames) >= 1  # the frame the probe read is kept


def test_aedat4_ranged_read_stops_before_a_damaged_tail(tmp_path):
    """Decoding stops after the range: a damaged last event packet fails a whole read only."""
    from fedetr.io.aedat4 import scan_container

    rec = make_recording(n_events=300_000, n_frames=0, n_imu=0, frame_interval_us=1_000_000)
    path = _dv_file(rec, tmp_path / "e.aedat4", "NONE")  # packets are plain flatbuffers
    cont = scan_container(path)
    assert len(cont.start) >= 3
    raw = bytearray(path.read_bytes())
    raw[int(cont.start[-1]) + 4:int(cont.start[-1]) + 8] = b"\xff\xff\xff\x7f"  # root table offset past the end
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match="corrupt"):
        read_recording(path)
    t0 = rec.t_start_us
    part = read_recording(path, t_start_us=t0, t_end_us=t0 + 100_000)
    np.testing.assert_array_equal(part.events, rec.events_between(t0, t0 + 100_000))


def _ec_text_folder(tmp_path, lines: list[str], frames: bool = True):
    """An EC folder whose events.txt is ``lines``, with a sensor_size.txt (and no frames) or none."""
    folder = tmp_path / "ec_text"
    folder.mkdir()
    (folder / "events.txt").write_text("".join(lines))
    if frames:
        (folder / "sensor_size.txt").write_text("64 48\n")
    return folder


def test_ec_range_read_bisects_comments_blanks_and_equal_times(tmp_path):
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 300, 4000)) * 1000 + 5_000_000  # many events share a time stamp
    lines = [f"{v / 1e6:.6f} {rng.integers(0, 64)} {rng.integers(0, 48)} {rng.integers(0, 2)}\n" for v in t]
    for k in (0, 17, 1999, 3000):  # comments, blank and CRLF lines anywhere
        lines[k] = "# a comment\n\n" + lines[k].replace("\n", "\r\n")
    folder = _ec_text_folder(tmp_path, lines)
    full = read_recording(folder)
    assert len(full.events) == 4000
    for lo, hi in [(5_000_000, 5_001_000), (5_100_000, 5_150_000), (None, 5_000_000), (5_299_000, None),
                   (5_299_001, None), (int(t[1999]), int(t[1999]) + 1), (0, 10)]:
        want = full.slice(full.t_start_us if lo is None else lo, full.t_end_us + 1 if hi is None else hi)
        assert_same_recording(read_recording(folder, t_start_us=lo, t_end_us=hi), want, metadata=False)


def test_ec_range_read_parses_only_its_lines(tmp_path):
    """A malformed line outside the range fails a whole read only; inside, the error names its line."""
    lines = [f"{1 + k * 1e-4:.6f} 3 4 1\n" for k in range(10_000)]  # 1 s from t = 1 s
    lines[8000] = "1.8000 x y 1\n"
    folder = _ec_text_folder(tmp_path, lines)
    with pytest.raises(CorruptFileError, match="line 8001"):
        read_recording(folder)
    part = read_recording(folder, t_start_us=1_100_000, t_end_us=1_200_000)
    assert len(part.events) == 1000 and int(part.events["t"][0]) == 1_100_000
    with pytest.raises(CorruptFileError, match="line 8001"):
        read_recording(folder, t_start_us=1_700_000, t_end_us=1_900_000)


def test_ec_range_read_without_a_known_sensor_size_reads_all(tmp_path):
    """Without frames or sensor_size.txt the size comes from all events, so a range read is a slice."""
    lines = [f"{1 + k * 1e-3:.6f} {300 if k == 900 else 3} 4 1\n" for k in range(1000)]
    folder = _ec_text_folder(tmp_path, lines, frames=False)
    full = read_recording(folder)
    part = read_recording(folder, t_start_us=1_000_000, t_end_us=1_100_000)
    assert full.sensor_size == part.sensor_size == (301, 5)
    assert_same_recording(part, full.slice(1_000_000, 1_100_000), metadata=False)


def test_ec_range_bisection_stops_at_a_malformed_line(tmp_path):
    """Every line the bisection lands on is checked: a bad one is an error, never a wrong bound."""
    lines = [f"{1 + k * 1e-4:.6f} 3 4 1\n" for k in range(4096)]
    lines[2048] = "# note\nnot a line\n"  # where the first probe of a bisection lands
    folder = _ec_text_folder(tmp_path, lines)
    with pytest.raises(CorruptFileError, match="line 2050: cannot parse 'not a line'"):
        read_recording(folder, t_start_us=1_300_000, t_end_us=1_350_000)


def test_metavision_hdf5_range_reads_only_that_part(tmp_path, monkeypatch):
    import h5py

    n = 400_000
    rows = np.zeros(n, [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    rows["t"] = 3_000_000 + np.arange(n) * 10  # 4 s, 100 events per ms
    with h5py.File(tmp_path / "big.hdf5", "w") as f:
        f.create_dataset("CD/events", data=rows, chunks=(4096,), compression="gzip")
        f.attrs["geometry"] = "640x480"
    read = []
    getitem = h5py.Dataset.__getitem__
    monkeypatch.setattr(h5py.Dataset, "__getitem__", lambda self, key, **kw: read.append(
        np.size(out := getitem(self, key, **kw))) or out)
    rec = read_recording(tmp_path / "big.hdf5", t_start_us=2_000_000, t_end_us=2_001_000, relative=True)
    np.testing.assert_array_equal(rec.events["t"], rows["t"][200_000:200_100])
    margin = 2 * REORDER_TOLERANCE_US // 10  # a range read decodes 50 ms more on each side (time_ordered)
    head = HEAD_EVENTS  # the first events' times, where the stream starts (ordered_start_us)
    assert sum(read) < head + 100 + margin + 2 * 4096 + 200, sum(read)


def test_aedat4_ranged_read_skips_the_packets_before_it(tmp_path):
    """Packets wholly before the range are bisected over, not decoded: a damaged early packet
    (one the bisection does not land on) fails a whole read only."""
    from fedetr.io.aedat4 import scan_container

    rec = make_recording(n_events=320_000, n_frames=0, n_imu=0, frame_interval_us=1_000_000)
    path = _dv_file(rec, tmp_path / "e.aedat4", "NONE")
    cont = scan_container(path)
    per_packet = len(rec.events) // len(cont.start)  # dv-processing writes 10,000 events per packet
    assert len(cont.start) >= 16 and per_packet * len(cont.start) == len(rec.events)
    raw = bytearray(path.read_bytes())
    raw[int(cont.start[1]) + 4:int(cont.start[1]) + 8] = b"\xff\xff\xff\x7f"  # packet 1's root table offset
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match="corrupt"):
        read_recording(path)
    lo = int(rec.events["t"][(len(cont.start) - 1) * per_packet + 100])  # inside the last packet
    part = read_recording(path, t_start_us=lo, t_end_us=lo + 1_000)
    np.testing.assert_array_equal(part.events, rec.events_between(lo, lo + 1_000))
    assert len(part.events) > 0


@pytest.mark.parametrize("interval_us, exposure_us", [
    (10_000, 9_000),          # long exposures: the frame that starts before the range ends inside it
    (3_000_000, 2_500_000),   # sparse frames: the index look-up must reach back more than 1 s
    (1_000_000, 5_000_000),   # overlapping exposures, longer than the look-up reaches: read one after another
])
def test_aedat4_frames_of_a_range(tmp_path, interval_us, exposure_us):
    from fedetr.recording import Frames

    n = 12
    rec = make_recording(n_events=5_000, n_frames=n, frame_interval_us=interval_us, n_imu=0)
    starts = rec.t_start_us + interval_us * np.arange(n)
    rec.frames = Frames(rec.frames.images, starts, starts + exposure_us)
    path = write_recording(rec, tmp_path / "f.aedat4")
    full = read_recording(path)
    for k in (3, 7):
        for lo in (int(starts[k]) + exposure_us // 2, int(starts[k]) + 1, int(starts[k])):
            hi = lo + interval_us // 3
            want = full.slice(lo, hi)
            got = read_recording(path, t_start_us=lo, t_end_us=hi)
            assert_same_recording(got, want, metadata=False)
    lo = int(starts[5]) + exposure_us - 1  # frame 5 starts long before this range and ends inside it
    got = read_recording(path, t_start_us=lo, t_end_us=lo + 2)
    np.testing.assert_array_equal(got.frames.exposure_start_us, starts[5:6])


def _events_out_of_order(n=30_000):
    """Events as a camera may deliver them (unique times 7 µs apart, 0.21 s): event 9001 is 3 ms
    late, event 21001's clock jumped back by 0.9 s. Returns (file order, what a read must give)."""
    from fedetr.recording import make_events

    i = np.arange(n)
    ev = make_events(2_000_000 + 7 * i, i % 64, (i // 64) % 48, np.where(i % 3, 1, -1))
    disordered = ev.copy()
    disordered["t"][9001] -= 3_000
    disordered["t"][21001] -= 900_000
    want = np.delete(disordered, 21001)
    return disordered, want[np.argsort(want["t"], kind="stable")]


def _patched_aedat4(path, events, disordered):
    """An uncompressed AEDAT4 file of ``events`` (6 packets), its time stamps then patched in place
    (a packet's first and last time stamps also stand in the file's packet index: patched there too)."""
    from fedetr.recording import Recording

    _dv_file(Recording(events, (64, 48)), path, "NONE", packet=5_000)
    buf = bytes(path.read_bytes())
    for k in np.flatnonzero(events["t"] != disordered["t"]):
        old = np.int64(events["t"][k]).tobytes()
        assert buf.count(old) == 1 + (k % 5_000 in (0, 4_999))
        buf = buf.replace(old, np.int64(disordered["t"][k]).tobytes())
    path.write_bytes(buf)
    return path


def _file_of_disordered(kind, disordered, tmp_path):
    """An EC folder, AEDAT4, ROS bag or Metavision HDF5 file holding the events ``disordered`` in file order."""
    import h5py

    from fedetr.recording import make_events

    if kind == "rosbag":
        from test_io_rosbag import bag_of_events

        return bag_of_events(tmp_path / "u.bag", disordered)
    if kind == "ec":
        return _ec_text_folder(tmp_path, [f"{t / 1e6:.6f} {x} {y} {int(p > 0)}\n" for t, x, y, p in disordered.tolist()])
    if kind == "aedat4":
        i = np.arange(len(disordered))
        return _patched_aedat4(tmp_path / "u.aedat4", make_events(2_000_000 + 7 * i, disordered["x"], disordered["y"],
                                                                  disordered["p"]), disordered)
    rows = np.zeros(len(disordered), [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    for name in "xyt":
        rows[name] = disordered[name]
    rows["p"] = disordered["p"] > 0
    with h5py.File(tmp_path / "m.hdf5", "w") as f:
        f.create_dataset("CD/events", data=rows, chunks=(4096,))
        f.attrs["geometry"] = "64x48"
    return tmp_path / "m.hdf5"


@pytest.mark.filterwarnings("ignore::fedetr.errors.RepairedDataWarning")
@pytest.mark.parametrize("kind", ["ec", "metavision", "rosbag"])
def test_a_clock_glitch_where_a_range_read_bisects_loses_no_events(kind, tmp_path):
    _, want = _events_out_of_order()
    ordered = want.copy()  # events 7 µs apart; as text, the glitched time keeps its line's length
    if kind == "ec":  # the line where the bisection's first probe lands
        text = "".join(f"{t / 1e6:.6f} {x} {y} {int(p > 0)}\n" for t, x, y, p in ordered.tolist()).encode()
        first_probe = text[:len(text) // 2].count(b"\n") + 1
    elif kind == "rosbag":  # the middle event of the middle message of 1000 (the bisection's first)
        first_probe = -(-len(ordered) // 1000) // 2 * 1000 + 500
    else:
        first_probe = len(ordered) // 2
    glitched = ordered.copy()
    glitched["t"][first_probe] -= 900_000  # its clock jumped back: compared, it says "search later"
    path = _file_of_disordered(kind, glitched, tmp_path)
    full = read_recording(path)
    np.testing.assert_array_equal(full.events, np.delete(ordered, first_probe))
    lo, hi = int(ordered["t"][first_probe // 2]), int(ordered["t"][first_probe + 100])  # the range spans the probe
    part = read_recording(path, t_start_us=lo, t_end_us=hi)
    assert len(part.events) == first_probe + 100 - first_probe // 2 - 1
    np.testing.assert_array_equal(part.events, full.slice(lo, hi).events)


@pytest.mark.filterwarnings("ignore::fedetr.errors.RepairedDataWarning")
def test_clock_glitches_where_an_aedat4_range_read_looks_lose_no_events(tmp_path):
    """Six packets of 5000 events 100 µs apart (0.5 s each): the bisection over packets first looks at
    packet 3's last event, the range's first packet is cut at its events' times."""
    from fedetr.recording import make_events

    i = np.arange(30_000)
    ordered = make_events(2_000_000 + 100 * i, i % 64, (i // 64) % 48, np.where(i % 3, 1, -1))
    glitched = ordered.copy()
    for k in (19_999, 7_500):  # packet 3's last event, and the middle of packet 1
        glitched["t"][k] -= 900_000
    path = _patched_aedat4(tmp_path / "u.aedat4", ordered, glitched)
    full = read_recording(path)
    np.testing.assert_array_equal(full.events, np.delete(ordered, [7_500, 19_999]))
    lo, hi = int(ordered["t"][7_000]), int(ordered["t"][26_000])
    part = read_recording(path, t_start_us=lo, t_end_us=hi)
    assert len(part.events) == 26_000 - 7_000 - 2
    np.testing.assert_array_equal(part.events, full.slice(lo, hi).events)


@pytest.mark.filterwarnings("ignore::fedetr.errors.RepairedDataWarning")
@pytest.mark.parametrize("kind", ["ec", "aedat4", "metavision", "rosbag"])
def test_stale_first_events_do_not_move_the_origin_of_relative_range_reads(kind, tmp_path):
    disordered, _ = _events_out_of_order()
    disordered["t"][:3] += 5_000_000  # left in the camera's buffer from the run before
    path = _file_of_disordered(kind, disordered, tmp_path)
    full = read_recording(path)
    assert full.t_start_us == 2_000_021 and full.metadata["event_repair"]["dropped"] == 4
    for lo, hi in [(0, 30_000), (100_000, 100_500)]:
        part = read_recording(path, t_start_us=lo, t_end_us=hi, relative=True)
        assert len(part.events) > 50
        np.testing.assert_array_equal(part.events, full.cut(lo, hi, relative=True).events)


@pytest.mark.filterwarnings("ignore::fedetr.errors.RepairedDataWarning")  # range reads repair again
@pytest.mark.parametrize("kind", ["ec", "aedat4", "metavision", "rosbag"])
def test_events_out_of_order_are_sorted_in_whole_and_range_reads(kind, tmp_path):
    from fedetr.errors import RepairedDataWarning

    disordered, want = _events_out_of_order()
    path = _file_of_disordered(kind, disordered, tmp_path)
    with pytest.warns(RepairedDataWarning, match=r"went back at 1 place\(s\) and were sorted; 1 event\(s\) more than 50000 µs off"):
        full = read_recording(path)
    np.testing.assert_array_equal(full.events, want)
    assert full.metadata["event_repair"] == {"time_breaks": 1, "dropped": 1, "tolerance_us": 50_000}
    t = want["t"]
    for lo, hi in [(None, 2_060_000), (2_060_000, 2_063_000), (2_062_005, 2_063_010), (2_150_000, None)]:
        part = read_recording(path, t_start_us=lo, t_end_us=hi)
        keep = ((t >= lo) if lo is not None else True) & ((t < hi) if hi is not None else True)
        np.testing.assert_array_equal(part.events, want[keep])
