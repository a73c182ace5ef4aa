"""Track files: CSV (with/without header), EC text, HDF5; round trips and clear errors."""

import numpy as np
import pytest

from conftest import DATA
from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.io.tracks import read_tracks, write_tracks
from fedetr.track import Tracks


@pytest.fixture
def tracks():
    rng = np.random.default_rng(0)
    n = 50
    return Tracks.from_columns(rng.uniform(0, 300, n).round(3), rng.uniform(0, 200, n).round(3),
                               np.sort(rng.integers(0, 3_000_000, n)), rng.integers(0, 7, n),
                               sensor_size=(346, 260), metadata={"method": "test"})


@pytest.mark.parametrize("ext", [".csv", ".txt", ".h5"])
def test_round_trip(tracks, tmp_path, ext):
    path = write_tracks(tracks, tmp_path / f"t{ext}")
    back = read_tracks(path)
    np.testing.assert_array_equal(back.rows["id"], tracks.rows["id"])
    np.testing.assert_array_equal(back.rows["t"], tracks.rows["t"])
    np.testing.assert_allclose(back.rows["x"], tracks.rows["x"], atol=1e-9)
    if ext == ".h5":
        assert back.sensor_size == (346, 260) and back.metadata["method"] == "test"
    assert not list(tmp_path.glob(".*partial*"))


def test_csv_without_header_like_the_release(tracks, tmp_path):
    p = tmp_path / "release.csv"
    write_tracks(tracks, p, header=False)
    assert p.read_text().splitlines()[0][0].isdigit()
    back = read_tracks(p)
    assert len(back) == len(tracks)
    write_tracks(tracks, tmp_path / "h.csv")
    assert (tmp_path / "h.csv").read_text().startswith("x,y,t,id\n")


def test_ec_text_is_seconds_and_integer_option(tracks, tmp_path):
    p = write_tracks(tracks, tmp_path / "p.txt", integer_coords=True)
    first = p.read_text().splitlines()[0].split()
    r0 = tracks.rows[0]
    assert first == [str(r0["id"]), f"{r0['t'] / 1e6:.6f}", str(int(r0["x"])), str(int(r0["y"]))]


def test_reads_the_ec_ground_truth():
    gt = read_tracks(DATA / "ec_gt_tracks" / "shapes_rotation_165_245.gt.txt")
    assert gt.n_tracks == 13
    span = (gt.rows["t"].max() - gt.rows["t"].min()) * 1e-6
    assert span == pytest.approx(3.53, abs=0.02)


@pytest.mark.parametrize("content, needle", [
    ("1,2,3\n", "4 columns"),
    ("x,y,t,id\n1,2,3,4\n1,2,abc,4\n", "line 3"),
    ("1,2,3,4\n1,2,3\n", "line 2"),
    ("1,2,3,4.5\n", "integers"),
])
def test_malformed_csv_names_file_and_problem(tmp_path, content, needle):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(CorruptFileError) as e:
        read_tracks(p)
    assert "bad.csv" in str(e.value) and needle in str(e.value)


def test_unknown_extension_and_foreign_hdf5(tmp_path, tracks):
    with pytest.raises(UnknownFormatError):
        write_tracks(tracks, tmp_path / "t.json")
    import h5py
    with h5py.File(tmp_path / "rec.h5", "w") as f:
        f.attrs["format"] = "fedetr-recording"
    with pytest.raises(CorruptFileError, match="not a fedetr track file"):
        read_tracks(tmp_path / "rec.h5")
    with pytest.raises(CorruptFileError, match="no such"):
        read_tracks(tmp_path / "missing.csv")


@pytest.mark.parametrize("name", ["t.csv", "t.txt", "t.h5"])
def test_no_tracks_round_trip(tmp_path, name):
    # e.g. a recording where nothing was detected: the file is valid and reads back empty
    path = write_tracks(Tracks.from_columns([], [], [], []), tmp_path / name)
    back = read_tracks(path)
    assert len(back) == 0 and back.n_tracks == 0
    if name == "t.csv":
        assert path.read_text().strip() == "x,y,t,id"


def test_a_first_line_of_nan_is_a_bad_row_not_a_header(tmp_path):
    """``nan`` parses as a number: a first line holding one is data, refused as non-finite (it was
    taken for a header, and the file read as empty)."""
    from fedetr.errors import CorruptFileError

    path = tmp_path / "t.txt"
    path.write_text("0 0.3 nan 5\n1 0.4 2 3\n")
    with pytest.raises(CorruptFileError, match="line 1: non-finite value"):
        read_tracks(path)
    path.write_text("id t x y\n0 0.3 1 5\n")
    assert len(read_tracks(path)) == 1


def test_hdf5_strings_are_stored_inline_and_earlier_files_still_read(tracks, tmp_path):
    """Fixed-length UTF-8 attributes (libhdf5 spins on a damaged global-heap string) in the 1.8 object
    format; a file of earlier fedetr versions, with variable-length strings, reads the same."""
    import h5py

    tracks = Tracks.from_columns(tracks.rows["x"], tracks.rows["y"], tracks.rows["t"], tracks.rows["id"],
                                 sensor_size=(64, 48), metadata={"method": "fedetr", "note": "ünïcode"})
    path = write_tracks(tracks, tmp_path / "t.h5")
    with h5py.File(path) as f:
        for name in ("format", "metadata"):
            assert not f.attrs.get_id(name).get_type().is_variable_str()
        assert f.id.get_create_plist().get_version()[0] == 2
    back = read_tracks(path)
    assert back.metadata["note"] == "ünïcode"
    with h5py.File(path, "r+") as f:  # as fedetr wrote them before: variable-length strings
        for name in ("format", "metadata"):
            f.attrs[name] = f.attrs[name].decode()
        assert f.attrs.get_id("format").get_type().is_variable_str()
    old = read_tracks(path)
    np.testing.assert_array_equal(old.rows, back.rows)
    assert old.metadata == back.metadata
