"""ECF: Metavision's compressed HDF5 event tables decoded without Prophesee's plugin."""

import numpy as np
import pytest

from fedetr.errors import CorruptFileError
from fedetr.io import read_recording
from fedetr.io.ecf import RAW_CD_DTYPE, CD_DTYPE, ECF_FILTER_ID, decode_block

MODES = ("yxp", "xp", "masked")


def _u16(v: int) -> bytes:
    return int(v).to_bytes(2, "little")


def _runs(values):
    """(value, length) of each run of equal values."""
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate(([0], edges))
    return [(int(values[s]), int(e - s)) for s, e in zip(starts, np.concatenate((edges, [len(values)])))]


def ecf_encode(events: np.ndarray, mode: str) -> bytes:
    """One ECF block of ``events`` (CD_DTYPE, times non-decreasing) with the (y, x, p) layout ``mode``
    (the encoder is the test's: the codec's layout written from its description, as the decoder)."""
    n = len(events)
    out = bytearray(((n << 2) | ((mode == "yxp") << 1) | (mode == "xp")).to_bytes(4, "little"))
    t = events["t"].astype(np.int64)
    out += int(t[0]).to_bytes(8, "little")
    cur = int(t[0])
    for value, run in _runs(t):
        if value - cur >= 15:  # a jump: 4 bits per byte, least significant first
            jump = value - cur
            while jump:
                out.append(0xF0 | (jump & 15))
                jump >>= 4
            cur = value
        step, cur = value - cur, value
        while run:
            part = min(run, 65535)
            out += bytes([(step << 4) | 15]) + _u16(part) if part >= 15 else bytes([(step << 4) | part])
            run -= part
            step = 0
    x, y, p = (events[k].astype(np.int64) for k in ("x", "y", "p"))
    padded = lambda a: np.concatenate((a, np.zeros(-len(a) % 4, np.int64)))  # noqa: E731
    if mode == "yxp":
        v = padded((y << 12) | (x << 1) | p).reshape(-1, 4)
        for a, b, c, d in v:
            out += b"".join(int(w).to_bytes(4, "little") for w in
                            ((a << 8) | (b & 0xFF), ((b >> 8) << 16) | (c & 0xFFFF), ((c >> 16) << 24) | d))
        return bytes(out)
    for value, run in _runs(y):
        out += _u16((value << 5) | 31) + _u16(run) if run >= 31 else _u16((value << 5) | run)
    if mode == "xp":
        v = padded((x << 1) | p).reshape(-1, 4)
        for a, b, c, d in v:
            out += _u16((a << 4) | (b & 0xF)) + _u16(((b >> 4) << 8) | (c & 0xFF)) + _u16(((c >> 8) << 12) | d)
        return bytes(out)
    i = 0
    while i < n:
        base, mask = int(x[i]), 0
        i += 1
        for j in range(5):
            if i < n and x[i] == base + j + 1:
                mask |= 1 << (4 - j)
                i += 1
        out += _u16((base << 5) | mask)
    for value, run in _runs(p):
        out += bytes([(value << 7) | 127]) + _u16(run) if run >= 127 else bytes([(value << 7) | run])
    return bytes(out)


def _events(n: int, seed: int = 0, t0: int = 5_000_000) -> np.ndarray:
    """Sorted events with the runs and jumps the codec has cases for: equal stamps (runs over 15),
    steps of 0-14 µs and jumps (one over 2^32 µs), rows of one y (runs over 31 and 65535 / 127),
    neighbouring x (the masked layout's five-column masks), long polarity runs."""
    rng = np.random.default_rng(seed)
    steps = rng.choice([0, 0, 0, 1, 3, 14, 15, 16, 300, 70_000], n)
    steps[n // 3] = 1 << 33
    ev = np.zeros(n, CD_DTYPE)
    ev["t"] = t0 + np.cumsum(steps)
    ev["y"] = np.repeat(rng.integers(0, 2048, n), rng.integers(1, 40, n))[:n]
    ev["x"] = np.where(rng.random(n) < 0.5, np.arange(n) % 2048, rng.integers(0, 2048, n))
    ev["p"] = np.repeat(rng.integers(0, 2, n), rng.integers(1, 200, n))[:n]
    return ev


@pytest.mark.parametrize("mode", MODES)
def test_block_round_trip(mode):
    ev = _events(5000, seed=MODES.index(mode))
    block = np.frombuffer(ecf_encode(ev, mode), np.uint8)
    np.testing.assert_array_equal(decode_block(block, len(ev)), ev)
    single = ev[:1]
    np.testing.assert_array_equal(decode_block(np.frombuffer(ecf_encode(single, mode), np.uint8), 1), single)


@pytest.mark.parametrize("mode", MODES)
def test_damaged_blocks_are_reported(mode):
    ev = _events(300)
    block = np.frombuffer(ecf_encode(ev, mode), np.uint8)
    for cut in (13, len(block) // 2, len(block) - 1):
        assert decode_block(block[:cut], len(ev)) is None
    assert decode_block(block, len(ev) - 7) is None  # runs overrun the count


def _ecf_hdf5_blocks(path, rows, chunk, blocks, t0s=None, masks=None, userblock=0, **attrs):
    """A Metavision event file of ``rows`` events whose /CD/events chunks are ``blocks`` (bytes as
    stored; None: the chunk is not written), written raw as Metavision does; ``t0s`` replaces each
    block's first time stamp (bytes 4-11), ``masks`` gives the chunks' filter masks (1: unfiltered)."""
    import h5py

    with h5py.File(path, "w", userblock_size=userblock) as f:
        ds = f.create_dataset("CD/events", shape=(rows,), dtype=CD_DTYPE, chunks=(chunk,),
                              compression=ECF_FILTER_ID, allow_unknown_filter=True)
        for k, block in enumerate(blocks):
            if block is None:
                continue
            if t0s is not None:
                block = block[:4] + int(t0s[k]).to_bytes(8, "little") + block[12:]
            ds.id.write_direct_chunk((k * chunk,), block, filter_mask=0 if masks is None else masks[k])
        f.create_dataset("CD/indexes", data=np.zeros(1, [("id", "<u8"), ("ts", "<i8")]))
        f.attrs.update(attrs)
    return path


def _ecf_hdf5(path, events, chunk, modes, raw_chunk=None, drop_chunk=None, userblock=0, **attrs):
    """``events`` as ECF chunks of ``chunk`` events, the layouts ``modes`` in turn (the last chunk is
    full, its tail past the table's end); ``raw_chunk`` stored unfiltered, ``drop_chunk`` not written."""
    blocks, masks = [], []
    for k, row in enumerate(range(0, len(events), chunk)):
        part = np.zeros(chunk, CD_DTYPE)
        part[: len(events) - row] = events[row:row + chunk]
        part["t"][len(events) - row:] = part["t"][min(chunk, len(events) - row) - 1]
        raw = np.zeros(chunk, RAW_CD_DTYPE)
        for name in CD_DTYPE.names:
            raw[name] = part[name]
        blocks.append(None if k == drop_chunk else raw.tobytes() if k == raw_chunk
                      else ecf_encode(part, modes[k % len(modes)]))
        masks.append(int(k == raw_chunk))
    return _ecf_hdf5_blocks(path, len(events), chunk, blocks, masks=masks, userblock=userblock, **attrs)


@pytest.mark.parametrize("userblock", [0, 512])
def test_metavision_ecf_file(tmp_path, userblock):
    ev = _events(2500, seed=3)
    ev["x"] %= 1280
    ev["y"] %= 720
    path = _ecf_hdf5(tmp_path / "rec.hdf5", ev, 1000, MODES, raw_chunk=1, userblock=userblock, geometry="1280x720")
    rec = read_recording(path)
    assert rec.sensor_size == (1280, 720) and rec.metadata["format"] == "prophesee-hdf5"
    np.testing.assert_array_equal(rec.events["t"], ev["t"])
    np.testing.assert_array_equal(rec.events["x"], ev["x"])
    np.testing.assert_array_equal(rec.events["y"], ev["y"])
    np.testing.assert_array_equal(rec.events["p"], np.where(ev["p"] > 0, 1, -1))
    lo, hi = int(ev["t"][1200]), int(ev["t"][2300])  # the range reads decode the chunks that hold it
    part = read_recording(path, t_start_us=lo, t_end_us=hi)
    np.testing.assert_array_equal(part.events["t"], ev["t"][(ev["t"] >= lo) & (ev["t"] < hi)])
    relative = read_recording(path, t_start_us=lo - int(ev["t"][0]), t_end_us=hi - int(ev["t"][0]), relative=True)
    np.testing.assert_array_equal(relative.events["t"], part.events["t"])


def test_damaged_ecf_files(tmp_path):
    ev = _events(2500, seed=4)
    ev["x"] %= 640
    ev["y"] %= 480
    missing = _ecf_hdf5(tmp_path / "missing.hdf5", ev, 1000, MODES, drop_chunk=2, geometry="640x480")
    with pytest.raises(CorruptFileError, match="missing.hdf5: 1 of the 3 chunks of /CD/events are not stored"):
        read_recording(missing)
    import h5py

    path = _ecf_hdf5(tmp_path / "bad.hdf5", ev, 1000, MODES, geometry="640x480")
    with h5py.File(path, "a") as f:
        ds = f["CD/events"]
        ds.id.write_direct_chunk((1000,), ecf_encode(ev[1000:2000], "masked")[:200])
    with pytest.raises(CorruptFileError, match="bad.hdf5: ECF chunk 1 of /CD/events is damaged"):
        read_recording(path)
    with h5py.File(path, "a") as f:
        f["CD/events"].id.write_direct_chunk((1000,), ecf_encode(ev[1000:1900], "xp"))
    with pytest.raises(CorruptFileError, match="bad.hdf5: ECF chunk 1 of /CD/events holds 900 events for its 1000 rows"):
        read_recording(path)
    assert len(read_recording(path, t_end_us=int(ev["t"][400])).events) == 400  # a range before the damage reads


def test_damaged_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    ev = _events(3000, seed=5)
    ev["x"] %= 346
    ev["y"] %= 260
    ev["t"] = 1_000_000 + np.sort(np.random.default_rng(1).integers(0, 200_000, 3000))
    data = _ecf_hdf5(tmp_path / "source.hdf5", ev, 1024, MODES, raw_chunk=1, geometry="346x260").read_bytes()
    read_damaged_copies(data, tmp_path / "damaged.hdf5", "ecf")
