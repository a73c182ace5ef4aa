"""`fedetr convert`: a recording read in one format and written in another, whole or a range."""

import numpy as np

from fedetr.cli import main
from fedetr.io import read_recording
from test_io_aedat2 import _davis_file


def _same(a, b):
    np.testing.assert_array_equal(a.events, b.events)
    np.testing.assert_array_equal(a.frames.images, b.frames.images)
    np.testing.assert_array_equal(a.frames.exposure_start_us, b.frames.exposure_start_us)
    np.testing.assert_array_equal(a.frames.exposure_end_us, b.frames.exposure_end_us)
    np.testing.assert_array_equal(a.imu, b.imu)
    assert a.sensor_size == b.sensor_size


def test_convert_a_jaer_file_to_hdf5_and_aedat4(tmp_path, capsys):
    source = tmp_path / "davis.aedat"
    _davis_file(source)
    want = read_recording(source)
    for name in ("out.h5", "out.aedat4"):
        assert main(["convert", str(source), "-o", str(tmp_path / name)]) == 0
        assert capsys.readouterr().out.startswith(f"{tmp_path / name}: 4,000 events, 2 frames, 2 IMU samples")
        _same(read_recording(tmp_path / name), want)


def test_convert_a_range(tmp_path):
    source = tmp_path / "davis.aedat"
    _davis_file(source)
    assert main(["convert", str(source), "-o", str(tmp_path / "part.h5"), "--start", "0.05", "--duration", "0.1"]) == 0
    _same(read_recording(tmp_path / "part.h5"), read_recording(source, t_start_us=50_000, t_end_us=150_000,
                                                               relative=True))


def test_bad_conversions_are_one_line_exit_2(tmp_path, capsys):
    source = tmp_path / "davis.aedat"
    _davis_file(source, n=100)
    for argv, needle in ((["-o", str(source)], "the output is the input file"),
                         (["-o", str(tmp_path / "out.raw")], "cannot write recordings as '.raw'"),
                         (["-o", str(tmp_path / "out.h5"), "--duration", "0"], "--duration must be positive")):
        assert main(["convert", str(source), *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.raw").exists() and not (tmp_path / "out.h5").exists()
