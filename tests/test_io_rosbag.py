"""ROS 1 and ROS 2 bags: rpg_dvs_ros and Prophesee event messages, images with exposure, IMU; our writer."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import assert_same_recording, make_recording
from test_io_event_packet import evt3_encode, libcaer_cmp_encode, libcaer_encode, mono_encode, random_events
from fedetr.errors import CorruptFileError, FedetrError, UnknownFormatError
from fedetr.io import detect_format, read_recording, write_recording
from fedetr.io.event_packet import EVT3_WRAP_US
from fedetr.io.rosbag import (Rosbag2RangeReader, RosbagRangeReader, _ros1_types, _ros2_types, event_array_bytes,
                               event_array_cdr, read_rosbag, write_rosbag)
from fedetr.recording import make_events

T0_US = 1_468_939_993_000_000  # a 2016 ROS clock, as in the EC dataset's bags


def _bag(path, messages, store=None):
    """A bag of ``messages``: (topic, ROS 2-style msgtype, bag time ns, raw bytes or a message object)."""
    from rosbags.rosbag1 import Writer

    store = store or _types()
    with Writer(path) as writer:
        conns = {}
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                msgdef, md5 = store.generate_msgdef(msgtype, ros_version=1)
                conns[topic] = writer.add_connection(topic, msgtype, msgdef=msgdef, md5sum=md5)
            data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else store.serialize_ros1(msg, msgtype)
            writer.write(conns[topic], t_ns, data)
    return path


def _types():
    """rosbags' ROS 1 type store with dvs_msgs and prophesee_event_msgs (the same layout) registered."""
    from rosbags.typesys import get_types_from_msg

    store = _ros1_types()
    store.register({**get_types_from_msg("uint16 x\nuint16 y\ntime ts\nbool polarity\n", "prophesee_event_msgs/msg/Event"),
                    **get_types_from_msg("std_msgs/Header header\nuint32 height\nuint32 width\n"
                                         "prophesee_event_msgs/Event[] events\n", "prophesee_event_msgs/msg/EventArray")})
    return store


def _time(store, t_us):
    return store.types["builtin_interfaces/msg/Time"](sec=t_us // 1_000_000, nanosec=t_us % 1_000_000 * 1000)


PACKET = "event_camera_msgs/msg/EventPacket"


def _event_packet(store, header, encoding, payload, size=(640, 480), time_base=0, seq=0, big=False, msgtype=PACKET):
    """An ``event_camera_msgs/EventPacket`` (event_camera_msgs' definition; or the same fields as
    ``msgtype``) in ``store``, its type registered there, of ``payload`` (``[n]`` uint8)."""
    from rosbags.typesys import get_types_from_msg

    store.register(get_types_from_msg("std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\n"
                                      "uint64 time_base\nstring encoding\nbool is_bigendian\nuint8[] events\n", msgtype))
    return store.types[msgtype](header=header, height=size[1], width=size[0], seq=seq, time_base=time_base,
                                encoding=encoding, is_bigendian=big, events=np.asarray(payload, np.uint8))


def _header(store, seq, t_us):
    return store.types["std_msgs/msg/Header"](seq=seq, stamp=_time(store, t_us), frame_id="cam")


def _event_array(store, package, seq, events, size):
    """A message object (rosbags' own serialiser writes it) of ``events``."""
    event = store.types[f"{package}/msg/Event"]
    items = [event(x=x, y=y, ts=_time(store, t), polarity=bool(p > 0)) for t, x, y, p in events.tolist()]
    return store.types[f"{package}/msg/EventArray"](header=_header(store, seq, int(events["t"][0])), height=size[1],
                                                   width=size[0], events=items)


def _image(store, seq, t_us, encoding, pixels):
    height, width = pixels.shape[:2]
    data = pixels.astype(pixels.dtype.newbyteorder("<")).tobytes()
    return store.types["sensor_msgs/msg/Image"](header=_header(store, seq, t_us), height=height, width=width,
                                                encoding=encoding, is_bigendian=0, step=len(data) // height,
                                                data=np.frombuffer(data, np.uint8))


def _events(n, t0_us, size, seed):
    rng = np.random.default_rng(seed)
    return make_events(np.sort(rng.integers(t0_us, t0_us + 100_000, n)), rng.integers(0, size[0], n),
                       rng.integers(0, size[1], n), rng.integers(0, 2, n))


def test_round_trip_and_our_bytes_are_what_rosbags_deserialises(tmp_path):
    rec = make_recording(n_events=20_000, width=96, height=72, n_frames=6, exposure_us=3_001, n_imu=120,
                         homographies=False, t0_us=T0_US)
    path = write_recording(rec, tmp_path / "r.bag")
    assert detect_format(path) == "rosbag"
    got = read_recording(path)
    assert_same_recording(got, rec, metadata=False)  # exposure 3001 µs: the odd half survives the stamp
    assert got.metadata["ros_topics"] == {"events": "/dvs/events", "frames": "/dvs/image_raw",
                                          "exposure": "/dvs/exposure", "imu": "/dvs/imu"}
    assert got.metadata["sensor_size_from"] == "events topic"
    from rosbags.rosbag1 import Reader

    store = _types()
    with Reader(path) as bag:  # every message type as rosbags itself decodes it
        seen = {}
        for conn, t_ns, raw in bag.messages():
            seen.setdefault(conn.topic, []).append((t_ns, store.deserialize_ros1(raw, conn.msgtype)))
    arrays = [m for _, m in seen["/dvs/events"]]
    ev = [(e.ts.sec * 1_000_000 + e.ts.nanosec // 1000, e.x, e.y, 1 if e.polarity else -1) for m in arrays for e in m.events]
    np.testing.assert_array_equal(np.array(ev), np.stack([rec.events[k].astype(np.int64) for k in "txyp"], 1))
    assert {(m.width, m.height) for m in arrays} == {(96, 72)}
    images = [m for _, m in seen["/dvs/image_raw"]]
    assert images[2].encoding == "mono8" and (images[2].width, images[2].height) == (96, 72)
    np.testing.assert_array_equal(images[2].data.reshape(72, 96), rec.frames.images[2])
    stamp = images[2].header.stamp
    assert stamp.sec * 1_000_000 + stamp.nanosec // 1000 == rec.frames.exposure_start_us[2] + 1500
    assert [m.data for _, m in seen["/dvs/exposure"]] == [3001] * 6
    imu = seen["/dvs/imu"][7][1]
    assert imu.linear_acceleration.x == pytest.approx(rec.imu["ax"][7] * 9.80665, rel=1e-6)
    assert imu.angular_velocity.z == pytest.approx(np.radians(rec.imu["gz"][7]), rel=1e-6)
    assert imu.orientation_covariance[0] == -1


def _stereo_bag(tmp_path):
    """An MVSEC-like bag written by rosbags' serialiser: left DVS events and RGB frames, right
    Prophesee events and 16-bit frames, no exposure topic. Returns the path and what it holds."""
    store = _types()
    rng = np.random.default_rng(3)
    left, right = _events(3000, T0_US, (346, 260), 1), _events(2000, T0_US + 5, (346, 260), 2)
    rgb = rng.integers(0, 256, (4, 260, 346, 3), dtype=np.uint8)
    grey16 = rng.integers(0, 65536, (4, 260, 346), dtype=np.uint16)
    stamps = T0_US + 20_000 * np.arange(1, 5)
    messages = []
    for k, lo in enumerate(range(0, 3000, 1000)):
        messages.append(("/davis/left/events", "dvs_msgs/msg/EventArray", (int(left["t"][lo]) + 3000) * 1000,
                         _event_array(store, "dvs_msgs", k, left[lo:lo + 1000], (346, 260))))
    messages.append(("/davis/right/events", "prophesee_event_msgs/msg/EventArray", T0_US * 1000 + 9,
                     _event_array(store, "prophesee_event_msgs", 0, right, (346, 260))))
    for k, t in enumerate(stamps.tolist()):
        messages.append(("/davis/left/image_raw", "sensor_msgs/msg/Image", t * 1000 + 1, _image(store, k, t, "rgb8", rgb[k])))
        messages.append(("/davis/right/image_raw", "sensor_msgs/msg/Image", t * 1000 + 2,
                         _image(store, k, t, "mono16", grey16[k])))
    messages.sort(key=lambda m: m[2])
    return _bag(tmp_path / "stereo.bag", messages, store), left, right, rgb, grey16, stamps


def test_two_cameras_prophesee_messages_colour_and_16_bit_images_without_exposure(tmp_path):
    import cv2

    path, left, right, rgb, grey16, stamps = _stereo_bag(tmp_path)

    rec = read_recording(path)
    assert rec.metadata["ros_topics"] == {"events": "/davis/left/events", "frames": "/davis/left/image_raw"}
    np.testing.assert_array_equal(rec.events, left)
    np.testing.assert_array_equal(rec.frames.images, [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in rgb])
    np.testing.assert_array_equal(rec.frames.exposure_start_us, stamps)  # no exposure topic: start = end = stamp
    np.testing.assert_array_equal(rec.frames.exposure_end_us, stamps)
    other = read_rosbag(path, camera="davis/right")
    np.testing.assert_array_equal(other.events, right)
    assert other.metadata["camera"] == "/davis/right" and rec.metadata["camera"] == "/davis/left"
    np.testing.assert_array_equal(other.frames.images, grey16 >> 8)
    with pytest.raises(FedetrError, match=r"no camera '/davis/middle' in the bag \(cameras: /davis/left, /davis/right"):
        read_rosbag(path, camera="/davis/middle")


def test_repeated_and_late_images_are_put_in_order_with_a_warning(tmp_path):
    """Header stamps decide: an image published twice is read once, one stamped earlier than the
    image before it in the bag is sorted into place."""
    from fedetr.errors import RepairedDataWarning

    store = _types()
    events = _events(1000, T0_US, (64, 48), 4)
    grey = np.random.default_rng(5).integers(0, 256, (3, 48, 64), dtype=np.uint8)
    stamps = T0_US + 20_000 * np.arange(1, 4)
    order = [(0, 0), (2, 1), (1, 2), (1, 3)]  # (image, bag slot): image 2 arrives early, image 1 twice
    messages = [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000, _event_array(store, "dvs_msgs", 0, events,
                                                                                      (64, 48)))]
    messages += [("/dvs/image_raw", "sensor_msgs/msg/Image", (T0_US + 10_000 * (slot + 1)) * 1000,
                  _image(store, slot, int(stamps[k]), "mono8", grey[k])) for k, slot in order]
    path = _bag(tmp_path / "repeats.bag", messages, store)
    with pytest.warns(RepairedDataWarning, match=r"repeats.bag: frame times went back at 1 place\(s\) and were sorted; "
                                                 r"1 frame\(s\) ending at the same µs as an earlier one were dropped"):
        rec = read_recording(path)
    assert rec.metadata["frame_repair"] == {"time_breaks": 1, "dropped": 1}
    np.testing.assert_array_equal(rec.frames.images, grey)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, stamps)
    np.testing.assert_array_equal(rec.events, events)


def test_a_range_read_decodes_only_the_messages_that_hold_it(tmp_path, monkeypatch):
    rec = make_recording(n_events=200_000, width=64, height=48, n_frames=40, frame_interval_us=25_000,
                         exposure_us=8_000, n_imu=1000, homographies=False, t0_us=T0_US)
    path = write_recording(rec, tmp_path / "long.bag")  # 100 event messages of 10 ms
    import fedetr.io.rosbag as rosbag

    decoded = []
    block = rosbag.RosbagRangeReader._event_block
    monkeypatch.setattr(rosbag.RosbagRangeReader, "_event_block", lambda self, data: decoded.append(1) or block(self, data))
    lo, hi = T0_US + 400_000, T0_US + 430_000
    part = read_recording(path, t_start_us=lo, t_end_us=hi)
    assert_same_recording(part, rec.slice(lo, hi), metadata=False)
    # the size, the bisections (about log2(100) probes at each end), and 3 + 10 messages of the range and margins
    assert len(decoded) < 40


def test_a_size_no_message_states_comes_from_the_events_and_the_stream_reads_once(tmp_path, monkeypatch):
    from rosbags.rosbag1 import Reader

    from fedetr.io.stream import stream_recording

    ev = _events(5000, T0_US, (200, 100), 4)
    messages = [("/dvs/events", "dvs_msgs/msg/EventArray", int(ev["t"][lo]) * 1000,
                 event_array_bytes(k, ev[lo:lo + 500], (0, 0))) for k, lo in enumerate(range(0, 5000, 500))]
    path = _bag(tmp_path / "nosize.bag", messages)
    whole = read_recording(path)
    assert whole.sensor_size == (int(ev["x"].max()) + 1, int(ev["y"].max()) + 1)
    assert whole.metadata["sensor_size_from"] == "events"
    opens, open_bag = [], Reader.open
    monkeypatch.setattr(Reader, "open", lambda self: opens.append(1) or open_bag(self))
    pieces = list(stream_recording(path, piece_us=20_000).pieces())
    assert len(opens) == 1  # one reader: the start, then one read of the whole range, sliced
    assert len(pieces) >= 4 and {p.sensor_size for p in pieces} == {whole.sensor_size}
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), whole.events)


@pytest.mark.parametrize("relative", [False, True])
def test_stream_of_a_bag_opens_it_once(tmp_path, monkeypatch, relative):
    from rosbags.rosbag1 import Reader

    from fedetr.io.stream import stream_recording

    rec = make_recording(n_events=30_000, n_frames=24, frame_interval_us=12_500, exposure_us=3_000, n_imu=300,
                         homographies=False, t0_us=T0_US)
    path = write_recording(rec, tmp_path / "r.bag")
    opens, open_bag = [], Reader.open
    monkeypatch.setattr(Reader, "open", lambda self: opens.append(1) or open_bag(self))
    stream = stream_recording(path, piece_us=30_000, t_start_us=0 if relative else None, relative=relative)
    pieces = list(stream.pieces())
    assert len(pieces) >= 8 and len(opens) == 1  # the start and every piece from one reader
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), rec.events)
    np.testing.assert_array_equal(np.concatenate([p.frames.exposure_end_us for p in pieces]), rec.frames.exposure_end_us)


def test_bad_bags_give_one_clear_error(tmp_path):
    good = write_recording(make_recording(n_events=5000, homographies=False, t0_us=T0_US), tmp_path / "good.bag")
    raw = good.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(raw[:len(raw) // 2])  # a recording that stopped: no index at the end
    with pytest.raises(CorruptFileError, match=r"cut\.bag: not a readable ROS 1 bag"):
        read_recording(cut)
    other = tmp_path / "v12.bag"
    other.write_bytes(b"#ROSBAG V1.2\n" + raw[13:])
    with pytest.raises(UnknownFormatError, match="not rosbag magic bytes"):
        read_recording(other)
    store = _types()
    chatter = _bag(tmp_path / "chatter.bag", [("/chatter", "std_msgs/msg/String", 10**18,
                                                store.types["std_msgs/msg/String"](data="hi"))], store)
    with pytest.raises(FedetrError, match=r"no event or image topic in the bag .*/chatter \(std_msgs/msg/String\)"):
        read_recording(chatter)
    packets = _types()
    trigger = _bag(tmp_path / "trigger.bag", [("/event_camera/events", PACKET, T0_US * 1000, _event_packet(
        packets, _header(packets, 0, T0_US), "trigger", np.zeros(8, np.uint8)))], packets)
    with pytest.raises(FedetrError, match=r"trigger\.bag: /event_camera/events: EventPacket encoding 'trigger' \(external "
                                          r"trigger pulses, no camera events\) is not read \(read: evt3, libcaer_cmp, "
                                          r"libcaer, mono\)"):
        read_recording(trigger)
    ev = _events(100, T0_US, (64, 48), 5)
    short = _bag(tmp_path / "short.bag", [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000,
                                           event_array_bytes(0, ev, (64, 48))[:-5])])
    with pytest.raises(CorruptFileError, match=r"a message of /dvs/events is \d+ bytes, not an EventArray of 100 events"):
        read_recording(short)
    yuv = _bag(tmp_path / "yuv.bag", [("/dvs/image_raw", "sensor_msgs/msg/Image", T0_US * 1000,
                                       _image(store, 0, T0_US, "yuv422", np.zeros((4, 12), np.uint8)))], store)
    with pytest.raises(FedetrError, match="image encoding 'yuv422' is not supported"):
        read_recording(yuv)
    header_only = _bag(tmp_path / "header.bag", [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000,
                                                  event_array_bytes(0, ev, (64, 48))[:14])])
    with pytest.raises(CorruptFileError, match=r"header\.bag: a message is shorter than its own fields"):
        read_recording(header_only)
    damaged = bytearray(raw)  # bytes of a compressed chunk overwritten
    damaged[len(raw) // 3:len(raw) // 3 + 64] = bytes(64)
    (tmp_path / "damaged.bag").write_bytes(damaged)
    with pytest.raises(FedetrError, match=r"damaged\.bag: "):
        read_recording(tmp_path / "damaged.bag")
    with pytest.raises(FedetrError, match="ROS bags cannot hold negative times"):
        write_recording(make_recording(t0_us=-50_000), tmp_path / "neg.bag")
    assert not (tmp_path / "neg.bag").exists() and not list(tmp_path.glob(".neg*"))


def test_the_range_reader_is_the_whole_reader(tmp_path):
    rec = make_recording(n_events=8000, n_frames=8, n_imu=80, homographies=False, t0_us=T0_US)
    path = write_recording(rec, tmp_path / "r.bag")
    with RosbagRangeReader(path) as reader:
        assert reader.first_time_us() == rec.t_start_us
        assert_same_recording(reader(), read_rosbag(path))


def bag_of_events(path, events, per_message: int = 1000, size=(64, 48)):
    """A bag of ``events`` in file order (disordered ones too), ``per_message`` to a dvs_msgs/EventArray;
    bag times are the recorder's clock, 1 ms apart from 1 s on, not the events'."""
    return _bag(path, [("/dvs/events", "dvs_msgs/msg/EventArray", (1_000 + k) * 1_000_000,
                        event_array_bytes(k, events[lo:lo + per_message], size))
                       for k, lo in enumerate(range(0, len(events), per_message))])


def test_a_real_dvxplorer_recording_survives_a_bag(tmp_path):
    """The DVXplorer AEDAT4 file (events, IMU) written as a bag and read back: the same streams."""
    from conftest import DVXPLORER_AEDAT4

    if not DVXPLORER_AEDAT4.exists():
        pytest.skip("../shared data not available")
    rec = read_recording(DVXPLORER_AEDAT4)
    back = read_recording(write_recording(rec, tmp_path / "dvx.bag"))
    assert back.sensor_size == rec.sensor_size and len(back.events) == len(rec.events) > 0
    np.testing.assert_array_equal(back.events, rec.events)
    np.testing.assert_array_equal(back.imu["t"], rec.imu["t"])
    for axis in ("ax", "ay", "az", "gx", "gy", "gz"):
        np.testing.assert_allclose(back.imu[axis], rec.imu[axis], rtol=1e-6, atol=1e-6)


def test_a_camera_is_chosen_for_streams_and_the_cli(tmp_path, capsys):
    from fedetr.cli import main
    from fedetr.io.stream import stream_recording

    path, left, right, *_ = _stereo_bag(tmp_path)
    pieces = list(stream_recording(path, piece_us=20_000, camera="/davis/right").pieces())
    assert len(pieces) >= 4 and {p.metadata["camera"] for p in pieces} == {"/davis/right"}
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), right)
    assert main(["info", str(path), "--camera", "/davis/right", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["camera"] == "/davis/right" and info["events"] == len(right) and info["frames"] == 4
    other = write_recording(make_recording(n_events=500), tmp_path / "mono.h5")
    with pytest.raises(FedetrError, match=r"a camera \('left'\) was chosen, but only AEDAT4, M3ED and MVSEC files and ROS bags"):
        stream_recording(other, camera="left")
    assert main(["info", str(other), "--camera", "left"]) == 2
    assert "only AEDAT4, M3ED and MVSEC files and ROS bags hold several" in capsys.readouterr().err


def _compressed(store, header, image, ext):
    import cv2

    ok, data = cv2.imencode(ext, image)
    assert ok
    kind = ("mono8" if image.ndim == 2 else "bgr8") + f"; {ext[1:]} compressed "
    return store.types["sensor_msgs/msg/CompressedImage"](header=header, format=kind, data=data.ravel())


def test_compressed_images_are_read_where_a_camera_has_no_raw_ones(tmp_path):
    """image_transport's <topic>/compressed: PNG frames read exactly, JPEG colour ones to grey; a
    raw image topic of the same camera is preferred."""
    import cv2

    store = _types()
    events = _events(1000, T0_US, (64, 48), 6)
    rng = np.random.default_rng(7)
    grey = rng.integers(0, 256, (3, 48, 64), dtype=np.uint8)
    stamps = T0_US + 20_000 * np.arange(1, 4)
    base = [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000, _event_array(store, "dvs_msgs", 0, events,
                                                                                  (64, 48)))]
    png = [("/dvs/image_raw/compressed", "sensor_msgs/msg/CompressedImage", int(t) * 1000 + 1,
            _compressed(store, _header(store, k, int(t)), grey[k], ".png")) for k, t in enumerate(stamps)]
    rec = read_recording(_bag(tmp_path / "png.bag", base + png, store))
    assert rec.metadata["ros_topics"]["frames"] == "/dvs/image_raw/compressed"
    np.testing.assert_array_equal(rec.frames.images, grey)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, stamps)
    np.testing.assert_array_equal(rec.events, events)
    raw = [("/dvs/image_raw", "sensor_msgs/msg/Image", int(t) * 1000 + 2,
            _image(store, k, int(t), "mono8", 255 - grey[k])) for k, t in enumerate(stamps)]
    both = read_recording(_bag(tmp_path / "both.bag", sorted(base + png + raw, key=lambda m: m[2]), store))
    assert both.metadata["ros_topics"]["frames"] == "/dvs/image_raw"
    np.testing.assert_array_equal(both.frames.images, 255 - grey)
    colour = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    jpeg = [("/dvs/image_raw/compressed", "sensor_msgs/msg/CompressedImage", int(t) * 1000 + 1,
             _compressed(store, _header(store, k, int(t)), colour[k], ".jpg")) for k, t in enumerate(stamps)]
    back = read_recording(_bag(tmp_path / "jpeg.bag", base + jpeg, store))
    for k in range(3):
        decoded = cv2.imdecode(cv2.imencode(".jpg", colour[k])[1], cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(back.frames.images[k], cv2.cvtColor(decoded, cv2.COLOR_BGR2GRAY))
    broken = [(topic, kind, t, store.types[kind](header=m.header, format=m.format, data=m.data[:40]))
              for topic, kind, t, m in png]
    with pytest.raises(CorruptFileError, match="compressed image 0 .* OpenCV can decode"):
        read_recording(_bag(tmp_path / "broken.bag", base + broken, store))


# ----------------------------------------------------------------------------- ROS 2
def _bag2(folder, messages, store, storage="sqlite3"):
    """A ROS 2 bag folder of ``messages``: (topic, msgtype, bag time ns, a message object rosbags
    serialises, or raw CDR bytes)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(folder, version=9, storage_plugin=StoragePlugin[storage.upper()]) as writer:
        conns = {}
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = msg if isinstance(msg, bytes) else bytes(store.serialize_cdr(msg, msgtype))
            writer.write(conns[topic], t_ns, data)
    return folder


def _types2():
    """rosbags' ROS 2 type store with dvs_msgs and prophesee_event_msgs registered."""
    from rosbags.typesys import get_types_from_msg

    store = _ros2_types()
    store.register({**get_types_from_msg("uint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n",
                                         "prophesee_event_msgs/msg/Event"),
                    **get_types_from_msg("std_msgs/Header header\nuint32 height\nuint32 width\n"
                                         "prophesee_event_msgs/Event[] events\n", "prophesee_event_msgs/msg/EventArray")})
    return store


def _header2(store, t_us, frame_id="cam"):
    return store.types["std_msgs/msg/Header"](stamp=_time(store, t_us), frame_id=frame_id)


def _event_array2(store, package, events, size, frame_id):
    """A ROS 2 message object of ``events`` (the frame_id's length moves the events' CDR alignment)."""
    event = store.types[f"{package}/msg/Event"]
    items = [event(x=x, y=y, ts=_time(store, t), polarity=bool(p > 0)) for t, x, y, p in events.tolist()]
    t0 = int(events["t"][0]) if len(events) else T0_US
    return store.types[f"{package}/msg/EventArray"](header=_header2(store, t0, frame_id), height=size[1],
                                                   width=size[0], events=items)


def _image2(store, t_us, encoding, pixels):
    height, width = pixels.shape[:2]
    data = pixels.astype(pixels.dtype.newbyteorder("<")).tobytes()
    return store.types["sensor_msgs/msg/Image"](header=_header2(store, t_us), height=height, width=width,
                                                encoding=encoding, is_bigendian=0, step=len(data) // height,
                                                data=np.frombuffer(data, np.uint8))


def test_ros2_round_trip_equals_the_source_and_the_ros1_bag(tmp_path):
    rec = make_recording(n_events=20_000, width=96, height=72, n_frames=6, exposure_us=3_001, n_imu=120,
                         homographies=False, t0_us=T0_US)
    ros1 = read_recording(write_recording(rec, tmp_path / "r.bag"))
    folder = write_rosbag(rec, tmp_path / "r2")
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "r2.db3"]
    assert detect_format(folder) == detect_format(folder / "r2.db3") == "rosbag2"
    got = read_recording(folder)
    assert_same_recording(got, rec, metadata=False)
    assert_same_recording(got, ros1, metadata=False)
    assert {k: v for k, v in got.metadata.items() if k not in ("source", "format")} == \
        {k: v for k, v in ros1.metadata.items() if k not in ("source", "format")}
    assert got.metadata["format"] == "rosbag2" and ros1.metadata["format"] == "rosbag"
    from rosbags.rosbag2 import Reader

    store = _ros2_types()
    with Reader(folder) as bag:  # every message as rosbags itself decodes it
        seen = {}
        for conn, t_ns, raw in bag.messages():
            seen.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
    ev = [(e.ts.sec * 1_000_000 + e.ts.nanosec // 1000, e.x, e.y, 1 if e.polarity else -1)
          for m in seen["/dvs/events"] for e in m.events]
    np.testing.assert_array_equal(np.array(ev), np.stack([rec.events[k].astype(np.int64) for k in "txyp"], 1))
    assert {(m.width, m.height) for m in seen["/dvs/events"]} == {(96, 72)}
    np.testing.assert_array_equal(seen["/dvs/image_raw"][2].data.reshape(72, 96), rec.frames.images[2])
    assert [m.data for m in seen["/dvs/exposure"]] == [3001] * 6
    imu = seen["/dvs/imu"][7]
    assert imu.linear_acceleration.x == pytest.approx(rec.imu["ax"][7] * 9.80665, rel=1e-6)
    assert imu.angular_velocity.z == pytest.approx(np.radians(rec.imu["gz"][7]), rel=1e-6)
    assert imu.orientation_covariance[0] == -1
    with pytest.raises(FedetrError, match="already exists; ROS 2 bag folders are not overwritten"):
        write_rosbag(rec, folder)


@pytest.mark.parametrize("frame_id", ["cam", "camera_left"])  # two alignments of the CDR fields after the header
def test_ros2_compressed_images(tmp_path, frame_id):
    store = _types2()
    events = _events(800, T0_US, (64, 48), 8)
    grey = np.random.default_rng(9).integers(0, 256, (2, 48, 64), dtype=np.uint8)
    stamps = T0_US + 20_000 * np.arange(1, 3)
    messages = [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000,
                 _event_array2(store, "dvs_msgs", events, (64, 48), frame_id))]
    messages += [("/dvs/image_raw/compressed", "sensor_msgs/msg/CompressedImage", int(t) * 1000 + 1,
                  _compressed(store, _header2(store, int(t), frame_id), grey[k], ".png")) for k, t in enumerate(stamps)]
    rec = read_recording(_bag2(tmp_path / "bag2", messages, store, storage="mcap"))
    np.testing.assert_array_equal(rec.frames.images, grey)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, stamps)


def test_ros2_db3_file_and_folder_give_the_same_recording_and_mcap_too(tmp_path):
    rec = make_recording(n_events=8000, n_frames=5, n_imu=60, homographies=False, t0_us=T0_US)
    folder = write_rosbag(rec, tmp_path / "sq")
    whole = read_recording(folder)
    assert_same_recording(read_recording(folder / "sq.db3"), whole)  # metadata too, but the source
    mcap = write_rosbag(rec, tmp_path / "mc", storage="mcap")
    assert sorted(p.name for p in mcap.iterdir()) == ["mc.mcap", "metadata.yaml"]
    assert_same_recording(read_recording(mcap), whole)
    assert_same_recording(read_recording(mcap / "mc.mcap"), whole)
    for name in ("one.db3", "one.mcap"):  # one storage file alone, by write_recording's suffix
        single = write_recording(rec, tmp_path / name)
        assert single.is_file() and detect_format(single) == "rosbag2"
        assert_same_recording(read_recording(single), whole)
    assert not list(tmp_path.glob(".*partial*"))


def test_ros2_numpy_event_decoder_equals_rosbags_deserialiser(tmp_path):
    """Messages serialised by rosbags itself (frame_ids of 0 to 3 characters, 0 to 5 events, two
    packages, colour and 16-bit images): our decoder reads what ``deserialize_cdr`` reads, and our
    writer's event bytes are rosbags' own."""
    import cv2

    store = _types2()
    rng = np.random.default_rng(7)
    left, right = _events(15, T0_US, (34, 26), 1), _events(700, T0_US + 5, (34, 26), 2)
    rgb = rng.integers(0, 256, (2, 26, 34, 3), dtype=np.uint8)
    grey16 = rng.integers(0, 65536, (2, 26, 34), dtype=np.uint16)
    messages, lo = [], 0
    for k, n in enumerate([0, 1, 2, 3, 4, 5]):  # 15 events, message k with a frame_id of k % 4 characters
        msg = _event_array2(store, "dvs_msgs", left[lo:lo + n], (34, 26), "abc"[:k % 4])
        messages.append(("/davis/left/events", "dvs_msgs/msg/EventArray", T0_US * 1000 + k, msg))
        lo += n
    messages.append(("/davis/right/events", "prophesee_event_msgs/msg/EventArray", T0_US * 1000 + 9,
                     _event_array2(store, "prophesee_event_msgs", right, (34, 26), "")))
    for k in range(2):
        t = T0_US + 10_000 * (k + 1)
        messages.append(("/davis/left/image_raw", "sensor_msgs/msg/Image", t * 1000, _image2(store, t, "rgb8", rgb[k])))
        messages.append(("/davis/right/image_raw", "sensor_msgs/msg/Image", t * 1000 + 1,
                         _image2(store, t, "mono16", grey16[k])))
    folder = _bag2(tmp_path / "stereo", messages, store)
    from rosbags.rosbag2 import Reader

    with Reader(folder) as bag:
        decoded = {}
        for conn, _, raw in bag.messages():
            if conn.msgtype.endswith("EventArray"):
                m = store.deserialize_cdr(raw, conn.msgtype)
                decoded.setdefault(conn.topic, []).extend(
                    (e.ts.sec * 1_000_000 + e.ts.nanosec // 1000, e.x, e.y, 1 if e.polarity else -1) for e in m.events)
    rec = read_recording(folder)
    assert rec.metadata["camera"] == "/davis/left" and rec.sensor_size == (34, 26)
    np.testing.assert_array_equal(np.stack([rec.events[k].astype(np.int64) for k in "txyp"], 1),
                                  np.array(decoded["/davis/left/events"]))
    np.testing.assert_array_equal(rec.events, left)
    np.testing.assert_array_equal(rec.frames.images, [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in rgb])
    other = read_recording(folder, camera="/davis/right")
    np.testing.assert_array_equal(np.stack([other.events[k].astype(np.int64) for k in "txyp"], 1),
                                  np.array(decoded["/davis/right/events"]))
    np.testing.assert_array_equal(other.frames.images, grey16 >> 8)
    for n in (1, 2, 3, 15):
        ours = event_array_cdr(left[:n], (34, 26))
        assert ours == bytes(store.serialize_cdr(_event_array2(store, "dvs_msgs", left[:n], (34, 26), ""),
                                                 "dvs_msgs/msg/EventArray"))


def test_ros2_range_reads_are_slices_of_the_whole_and_stream_from_one_reader(tmp_path, monkeypatch):
    from fedetr.io.stream import stream_recording

    rec = make_recording(n_events=200_000, width=64, height=48, n_frames=40, frame_interval_us=25_000,
                         exposure_us=8_000, n_imu=1000, homographies=False, t0_us=T0_US)
    for storage in ("sqlite3", "mcap"):
        folder = write_rosbag(rec, tmp_path / storage, storage=storage)  # 100 event messages of 10 ms
        decoded = []
        block = Rosbag2RangeReader._event_block
        monkeypatch.setattr(Rosbag2RangeReader, "_event_block", lambda self, data: decoded.append(1) or block(self, data))
        lo, hi = T0_US + 400_000, T0_US + 430_000
        assert_same_recording(read_recording(folder, t_start_us=lo, t_end_us=hi), rec.slice(lo, hi), metadata=False)
        assert len(decoded) < 40  # as ROS 1: the size, the bisections, the messages of the range
        assert_same_recording(read_recording(folder, t_start_us=10_000, t_end_us=60_000, relative=True),
                              rec.slice(T0_US + 10_000, T0_US + 60_000), metadata=False)
        monkeypatch.undo()
    opens, init = [], Rosbag2RangeReader.__init__
    monkeypatch.setattr(Rosbag2RangeReader, "__init__", lambda self, *a: opens.append(1) or init(self, *a))
    pieces = list(stream_recording(tmp_path / "mcap", piece_us=100_000).pieces())
    assert len(pieces) >= 10 and len(opens) == 1
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), rec.events)
    np.testing.assert_array_equal(np.concatenate([p.imu for p in pieces]), rec.imu)


def test_bad_ros2_bags_give_one_clear_error(tmp_path):
    import shutil

    good = write_rosbag(make_recording(n_events=5000, homographies=False, t0_us=T0_US), tmp_path / "good")
    raw = (good / "good.db3").read_bytes()
    cut = shutil.copytree(good, tmp_path / "cut")
    (cut / "good.db3").write_bytes(raw[:len(raw) // 2])  # a recording that stopped
    with pytest.raises(CorruptFileError, match=r"cut: not a readable ROS 2 bag: .*malformed"):
        read_recording(cut)
    (tmp_path / "cut.db3").write_bytes(raw[:len(raw) // 2])
    with pytest.raises(CorruptFileError, match=r"cut\.db3: not a readable ROS 2 bag"):
        read_recording(tmp_path / "cut.db3")
    bare = shutil.copytree(good, tmp_path / "bare")
    (bare / "metadata.yaml").unlink()
    with pytest.raises(CorruptFileError, match=r"bare: a ROS 2 bag folder without metadata\.yaml"):
        read_recording(bare)
    mcap = write_rosbag(make_recording(n_events=500, homographies=False, t0_us=T0_US), tmp_path / "m.mcap")
    (tmp_path / "cut.mcap").write_bytes(mcap.read_bytes()[:-100])
    with pytest.raises(CorruptFileError, match=r"cut\.mcap: not a readable ROS 2 bag"):
        read_recording(tmp_path / "cut.mcap")
    (tmp_path / "text.mcap").write_text("not a bag\n")
    with pytest.raises(UnknownFormatError, match=r"not rosbag2 magic bytes"):
        read_recording(tmp_path / "text.mcap")
    packets, words = _ros2_types(), np.array([0x8000, 0x6000, 0x0001, 0xB000], "<u2").view(np.uint8)
    refused = {"big_packets": (True, FedetrError, r"big-endian EventPacket messages \(evt3\) are not read"),
               "bad_word": (False, CorruptFileError, r"a damaged evt3 packet: word 3 \(0xb000\) is no EVT 3.0 word")}
    for name, (big, error, match) in refused.items():
        bag = _bag2(tmp_path / name, [("/event_camera/events", PACKET, T0_US * 1000, _event_packet(
            packets, _header2(packets, T0_US), "evt3", words, big=big))], packets)
        with pytest.raises(error, match=rf"{name}: /event_camera/events: {match}"):
            read_recording(bag)
    ev = _events(100, T0_US, (64, 48), 5)
    short = _bag2(tmp_path / "short", [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000,
                                        event_array_cdr(ev, (64, 48))[:-5])], _ros2_types())
    with pytest.raises(CorruptFileError, match=r"a message of /dvs/events is \d+ bytes, not an EventArray of 100 events"):
        read_recording(short)
    big = _bag2(tmp_path / "big", [("/dvs/events", "dvs_msgs/msg/EventArray", T0_US * 1000,
                                    b"\x00\x00" + event_array_cdr(ev, (64, 48))[2:])], _ros2_types())
    with pytest.raises(CorruptFileError, match=r"big: a message is not little-endian CDR"):
        read_recording(big)
    with pytest.raises(FedetrError, match="ROS bags cannot hold negative times"):
        write_rosbag(make_recording(t0_us=-50_000), tmp_path / "neg")
    assert not (tmp_path / "neg").exists() and not list(tmp_path.glob(".neg*"))


# ----------------------------------------------------------------------------- event_camera_msgs/EventPacket
def _evt3_bag(folder, ros2: bool):
    """A metavision_driver bag: evt3 packets cut anywhere (mid-row, mid-vector) from a stream that starts
    mid-group, its 24-bit time wrapping, then 20 s lost (messages dropped); each message stamped at the
    host time its first word arrived, its event's time plus 0.5 to 3 ms, in order (the host clock: the
    sensor's + T0_US), ``time_base`` 0; frame_ids of 0 to 3 characters move the events' alignment.
    Returns the bag and its events as fedetr reads them: sensor time + (first stamp - first sensor time)."""
    first = random_events(3000, EVT3_WRAP_US - 60_000, 150_000, (640, 480), 11)
    later = random_events(1500, EVT3_WRAP_US + 20_150_000, 50_000, (640, 480), 12)
    t, x, y, p = (np.concatenate(pair) for pair in zip(first, later))
    words, owner = evt3_encode(t, x, y, p)
    words, owner = np.concatenate([[0x2005, 0x0003, 0x4FFF], words]), np.concatenate([[0, 0, 0], owner])
    rng = np.random.default_rng(13)
    cuts = np.cumsum(rng.integers(20, 60, len(words) // 20))
    cuts = np.union1d(cuts[cuts < len(words)], np.searchsorted(owner, len(first[0])))  # the gap between messages
    store, messages, stamp = _ros2_types() if ros2 else _types(), [], 0
    for k, (lo, part) in enumerate(zip([0, *cuts.tolist()], np.split(words, cuts))):
        stamp = max(stamp + 1, T0_US - int(t[0]) + int(t[owner[lo]]) + int(rng.integers(500, 3000)))
        header = (_header2(store, stamp, "abc"[:k % 4]) if ros2 else
                  store.types["std_msgs/msg/Header"](seq=k, stamp=_time(store, stamp), frame_id="abc"[:k % 4]))
        messages.append(("/event_camera/events", PACKET, stamp * 1000,
                         _event_packet(store, header, "evt3", part.astype("<u2").view(np.uint8), seq=k)))
    path = (_bag2 if ros2 else _bag)(folder, messages, store)
    return path, make_events(t - t[0] + messages[0][2] // 1000, x, y, p)


@pytest.mark.parametrize("ros2", [False, True])
def test_evt3_packets_read_as_events_on_the_ros_clock_and_range_reads_are_slices(tmp_path, ros2):
    from fedetr.io.stream import stream_recording

    path, expect = _evt3_bag(tmp_path / ("evt3" if ros2 else "evt3.bag"), ros2)
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.events, expect)
    assert rec.sensor_size == (640, 480) and rec.metadata["sensor_size_from"] == "events topic"
    assert rec.metadata["ros_topics"] == {"events": "/event_camera/events"} and "event_repair" not in rec.metadata
    start = int(expect["t"][0])
    for lo, hi in [(50_000, 80_000), (20_220_000, 20_240_000), (100_000, 20_230_000)]:  # the wrap, after the gap
        part = read_rosbag(path, t_start_us=lo, t_end_us=hi, relative=True)
        np.testing.assert_array_equal(part.events, rec.slice(start + lo, start + hi).events)
        assert len(part.events) > 100
    pieces = list(stream_recording(path, t_end_us=200_000, relative=True, piece_us=20_000).pieces())
    assert len(pieces) >= 8
    np.testing.assert_array_equal(np.concatenate([piece.events for piece in pieces]),
                                  rec.slice(None, start + 200_000).events)


@pytest.mark.parametrize("ros2", [False, True])
@pytest.mark.parametrize("msgtype", [PACKET, "event_array_msgs/msg/EventArray"])
def test_mono_packets_are_on_the_ros_clock_of_their_stamps(tmp_path, ros2, msgtype):
    """The drivers' earlier ``mono`` packets, also under the type's earlier name: each stamped with the
    ROS time of its first event, whose sensor time is ``time_base`` (ns, another clock); events ``dt``
    ns after the stamp, sub-µs parts included."""
    store, messages = _ros2_types() if ros2 else _types(), []
    header = (lambda k, t_us: _header2(store, t_us)) if ros2 else (lambda k, t_us: _header(store, k, t_us))
    t, x, y, p = random_events(3000, 0, 40_000, (640, 480), 23)
    bounds = np.searchsorted(t, np.arange(0, int(t[-1]) + 2000, 2000))
    for k, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
        if lo == hi:
            continue
        stamp_us = T0_US + int(t[lo])
        dt_ns = (t[lo:hi] - t[lo]) * 1000 + 400
        msg = _event_packet(store, header(k, stamp_us), "mono", mono_encode(dt_ns, x[lo:hi], y[lo:hi], p[lo:hi]),
                            time_base=(9_000_000 + int(t[lo])) * 1000, seq=k, msgtype=msgtype)
        messages.append(("/prophesee/events", msgtype, stamp_us * 1000, msg))
    path = (_bag2 if ros2 else _bag)(tmp_path / ("mono" if ros2 else "mono.bag"), messages, store)
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.events, make_events(T0_US + t, x, y, p))
    assert rec.sensor_size == (640, 480) and rec.metadata["ros_topics"] == {"events": "/prophesee/events"}
    lo, hi = T0_US + 12_345, T0_US + 23_456
    np.testing.assert_array_equal(read_rosbag(path, t_start_us=lo, t_end_us=hi).events, rec.slice(lo, hi).events)


@pytest.mark.parametrize("ros2", [False, True])
def test_libcaer_packets_are_on_the_sensor_clock_of_the_drivers_imu(tmp_path, ros2):
    """libcaer_driver: libcaer_cmp (default) and libcaer packets of ~1 ms, ``time_base`` the sensor
    time (ns, the driver's ROS base time + the camera clock) of their first event (libcaer_cmp) or of
    their stamps' high bits (libcaer, whose 31-bit camera clock wraps here); the header stamps are host
    times 7 s off, which the events do not follow; IMU messages are stamped on the sensor clock."""
    base_us = T0_US  # the driver's ROS base time, on whole µs
    store, messages = _ros2_types() if ros2 else _types(), []
    header = (lambda k, t_us: _header2(store, t_us)) if ros2 else (lambda k, t_us: _header(store, k, t_us))
    cmp = random_events(4000, 5_000_000, 40_000, (640, 480), 21, order="txpy")
    caer = random_events(3000, (1 << 31) - 20_000, 40_000, (346, 260), 22, order="txpy")
    expect = {}
    for camera, (t, x, y, p) in [("/dvxplorer", cmp), ("/davis", caer)]:
        bounds = np.searchsorted(t, np.arange(int(t[0]), int(t[-1]) + 1000, 1000))
        for k, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            if lo == hi:
                continue
            ev = (t[lo:hi], x[lo:hi], y[lo:hi], p[lo:hi])
            if camera == "/dvxplorer":
                msg = _event_packet(store, header(k, base_us + int(t[lo]) + 7_000_000), "libcaer_cmp",
                                    libcaer_cmp_encode(*ev), time_base=(base_us + int(t[lo])) * 1000, seq=k)
            else:
                msg = _event_packet(store, header(k, base_us + int(t[lo]) + 7_000_000), "libcaer", libcaer_encode(*ev),
                                    (346, 260), (base_us + (int(t[lo]) >> 31 << 31)) * 1000, seq=k)
            messages.append((f"{camera}/events", PACKET, (base_us + int(t[lo]) + 7_000_000) * 1000, msg))
        expect[camera] = make_events(base_us + t, x, y, p)
    imu_t = base_us + 5_000_000 + np.arange(0, 40_000, 5000)
    vector = store.types["geometry_msgs/msg/Vector3"]
    for k, t_us in enumerate(imu_t.tolist()):
        msg = store.types["sensor_msgs/msg/Imu"](
            header=header(k, t_us), orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9), angular_velocity=vector(0.0, 0.0, 0.0),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=vector(0.0, 0.0, 9.80665),
            linear_acceleration_covariance=np.zeros(9))
        messages.append(("/dvxplorer/imu", "sensor_msgs/msg/Imu", t_us * 1000, msg))
    messages.sort(key=lambda m: m[2])
    path = (_bag2 if ros2 else _bag)(tmp_path / ("caer" if ros2 else "caer.bag"), messages, store)
    rec = read_recording(path)
    assert rec.metadata["camera"] == "/davis" and rec.sensor_size == (346, 260)
    np.testing.assert_array_equal(rec.events, expect["/davis"])
    dvx = read_rosbag(path, camera="/dvxplorer")
    np.testing.assert_array_equal(dvx.events, expect["/dvxplorer"])
    np.testing.assert_array_equal(dvx.imu["t"], imu_t)
    assert dvx.sensor_size == (640, 480) and dvx.metadata["ros_topics"] == {"events": "/dvxplorer/events",
                                                                            "imu": "/dvxplorer/imu"}
    lo, hi = base_us + 5_012_345, base_us + 5_023_456
    part = read_rosbag(path, t_start_us=lo, t_end_us=hi, camera="/dvxplorer")
    np.testing.assert_array_equal(part.events, dvx.slice(lo, hi).events)
    np.testing.assert_array_equal(part.imu["t"], imu_t[(imu_t >= lo) & (imu_t < hi)])


def test_bayer_mosaics_are_demosaiced_to_grey(tmp_path):
    """``bayer_rggb8`` and ``bayer_grbg16`` images (a colour camera's raw mosaic; GRBG is RGGB one
    column on) come out as the scene's grey levels, not as the mosaic's pixel-to-pixel checker."""
    from test_io_aedat3 import _mosaic_scene

    store = _types()
    mosaic, demosaiced, _ = _mosaic_scene((65, 48))
    events = _events(500, T0_US, (64, 48), 1)
    images = [("bayer_rggb8", mosaic[:, :64] / 256, demosaiced[:, :64] / 256),
              ("bayer_grbg16", mosaic[:, 1:], demosaiced[:, 1:] / 256)]
    messages = [("/cam/events", "dvs_msgs/msg/EventArray", T0_US * 1000, _event_array(store, "dvs_msgs", 0, events,
                                                                                     (64, 48)))]
    for k, (encoding, raw, _) in enumerate(images):
        pixels = np.clip(np.rint(raw), 0, 65535).astype(np.uint8 if encoding.endswith("8") else np.uint16)
        t = T0_US + 20_000 * (k + 1)
        messages.append(("/cam/image_raw", "sensor_msgs/msg/Image", t * 1000, _image(store, k, t, encoding, pixels)))
    rec = read_recording(_bag(tmp_path / "bayer.bag", messages, store))
    assert rec.frames.images.shape == (2, 48, 64)
    for got, (encoding, raw, want) in zip(rec.frames.images, images):
        inner = np.s_[2:-2, 2:-2]
        error = np.abs(got[inner].astype(float) - want[inner]).mean()
        as_stored = np.rint(raw / (256 if encoding.endswith("16") else 1))[inner]
        assert error < 1.5 and np.abs(as_stored - want[inner]).mean() > 10  # the mosaic itself is far off
