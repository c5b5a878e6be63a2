"""MCAP flight recordings: round trip, schemas (CDR depth, JSON the rest), old JSON-depth files,
truncated/foreign/corrupt files, replay pacing."""
from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, quat_from_euler
from colpred_daemon.recording import Recorder, RecordingError, RecordingReader, decode_depth
from colpred_daemon.recording import schemas as S
from colpred_daemon.runtime.clock import SimClock
from colpred_daemon.sources.base import Intrinsics
from colpred_daemon.sources.replay import Replay

CAM = CameraModel(64, 36, 0.785, 0.442, 5.0)


def _write(path, n=10):
    r = Recorder(path, metadata={"run": {"mode": "test"}})
    intr = Intrinsics.from_camera(CAM)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        d = rng.uniform(0.2, 4.0, CAM.shape).astype(np.float32)
        d[0, 0] = np.nan  # recorded as 0 = no data
        frames.append(d)
        r.depth(d, 10.0 + i / 30, i + 1, intr)
        r.pose(10.0 + i / 30 + 0.001, np.array([i, 0.0, 1.0]), quat_from_euler(0, 0, 0.1 * i),
               np.array([1.0, 0, 0]))
        r.setpoint(10.0 + i / 30 + 0.002, 1.0, 0.0, 0.0, 0.1, True, "ok")
    r.event(11.0, "test", "detail")
    r.close()
    return frames


def test_round_trip_depth_mm_poses_and_metadata(tmp_path):
    p = tmp_path / "f.mcap"
    frames = _write(p)
    with RecordingReader(p) as rec:
        assert rec.counts[S.TOPIC_DEPTH] == 10 and rec.counts[S.TOPIC_POSE] == 10
        assert rec.counts[S.TOPIC_CAMERA_INFO] == 1
        assert rec.metadata["run"]["mode"] == "test"
        msgs = list(rec.messages([S.TOPIC_DEPTH]))
        d0 = decode_depth(msgs[3].data)
        assert msgs[3].data["encoding"] == "16UC1" and msgs[3].data["seq"] == 4
        assert np.abs(d0 - frames[3])[1:].max() <= 0.0005 + 1e-6  # 1 mm quantization
        assert d0[0, 0] == 0.0
        assert msgs[3].stamp == pytest.approx(10.1, abs=1e-9)
        ev = [m for m in rec.messages([S.TOPIC_EVENT])]
        assert ev[0].data["kind"] == "test"


def test_schemas_are_json_schema_with_foxglove_names(tmp_path):
    from mcap.reader import make_reader

    p = tmp_path / "f.mcap"
    _write(p, 2)
    with open(p, "rb") as f:
        summ = make_reader(f).get_summary()
    names = {s.name: s for s in summ.schemas.values()}
    assert {"sensor_msgs/msg/Image", "foxglove.PoseInFrame", "colpred.Setpoint"} <= set(names)
    assert "foxglove.RawImage" not in names  # depth is CDR now
    assert names["sensor_msgs/msg/Image"].encoding == "ros2msg"
    assert all(s.encoding == "jsonschema" for n, s in names.items() if n != "sensor_msgs/msg/Image")
    json.loads(names["foxglove.PoseInFrame"].data)
    enc = {c.topic: c.message_encoding for c in summ.channels.values()}
    assert enc.pop(S.TOPIC_DEPTH) == "cdr" and set(enc.values()) == {"json"}


def test_cdr_depth_decodes_with_an_independent_ros2_reader(tmp_path):
    """The depth channel is a standard ROS 2 Image: rosbags decodes it from the file's own
    schema to the same pixels, header and encoding."""
    from mcap.reader import make_reader

    rosbags = pytest.importorskip("rosbags.typesys")
    p = tmp_path / "f.mcap"
    frames = _write(p, 3)
    ts = rosbags.get_typestore(rosbags.Stores.EMPTY)
    with open(p, "rb") as f:
        rd = make_reader(f)
        schema = next(s for s in rd.get_summary().schemas.values()
                      if s.name == "sensor_msgs/msg/Image")
        ts.register(rosbags.get_types_from_msg(schema.data.decode(), "sensor_msgs/msg/Image"))
        msgs = [(m, ch) for _, ch, m in rd.iter_messages(topics=[S.TOPIC_DEPTH])]
    m, ch = msgs[2]
    img = ts.deserialize_cdr(m.data, "sensor_msgs/msg/Image")
    assert ch.message_encoding == "cdr" and m.sequence == 3  # the frame's seq
    assert (img.height, img.width, img.encoding, img.step, img.is_bigendian) == \
        (CAM.shape[0], CAM.shape[1], "16UC1", 2 * CAM.shape[1], 0)
    assert img.header.frame_id == "camera_optical"
    mm = np.frombuffer(bytes(img.data), "<u2").reshape(CAM.shape)
    assert mm[0, 0] == 0 and np.abs(mm[1:] * 1e-3 - frames[2][1:]).max() <= 0.0005 + 1e-6
    assert img.header.stamp.sec * 1_000_000_000 + img.header.stamp.nanosec == m.log_time


def test_json_and_cdr_recordings_read_back_the_same(tmp_path):
    """An old-format (JSON depth) file and a new one of the same frames give the same frames,
    stamps, seq numbers and intrinsics through the reader and the replay."""
    def write(path, fmt):
        r = Recorder(path, epoch_offset_ns=1_700_000_000_000_000_000, depth_format=fmt)
        intr = Intrinsics.from_camera(CAM)
        rng = np.random.default_rng(3)
        for i in range(6):
            d = rng.uniform(0.2, 4.0, CAM.shape).astype(np.float32)
            d[i, :3] = 0.0
            r.depth(d, 5.0 + i / 30, 2 * i + 7, intr)
            r.pose(5.0 + i / 30, np.zeros(3), quat_from_euler(0, 0, 0), np.zeros(3))
        r.close()

    write(tmp_path / "j.mcap", "json")
    write(tmp_path / "c.mcap", "cdr")
    out = {}
    for name in ("j", "c"):
        with RecordingReader(tmp_path / f"{name}.mcap") as rec:
            out[name] = [(m.stamp, m.data["seq"], m.data["intrinsics"], decode_depth(m.data))
                         for m in rec.messages([S.TOPIC_DEPTH])]
    assert len(out["j"]) == len(out["c"]) == 6
    for (sj, qj, ij, dj), (sc, qc, ic, dc) in zip(out["j"], out["c"]):
        assert sj == sc and qj == qc and np.array_equal(dj, dc)
        assert ij == pytest.approx(ic)
    assert [q for _, q, _, _ in out["c"]] == [7, 9, 11, 13, 15, 17]
    assert (tmp_path / "c.mcap").stat().st_size < (tmp_path / "j.mcap").stat().st_size


def test_corrupt_cdr_depth_is_a_one_line_error(tmp_path):
    """A CDR depth message whose header lies about its size reads as one line naming the file."""
    from mcap.writer import Writer

    from colpred_daemon.recording import cdr_image

    p = tmp_path / "bad.mcap"
    mm = np.ones(CAM.shape, "<u2")
    good = cdr_image.encode(mm, 1, 0)
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(cdr_image.SCHEMA_NAME, "ros2msg", cdr_image.MSGDEF)
        ch = w.register_channel(S.TOPIC_DEPTH, "cdr", sid)
        w.add_message(ch, log_time=1, data=good[:-10], publish_time=1)  # pixels cut off
        w.add_message(ch, log_time=2, data=good[:20], publish_time=2)  # inside the header
        w.finish()
    with RecordingReader(p) as rec:
        with pytest.raises(RecordingError, match="bad.mcap: corrupt recording") as e:
            list(rec.messages([S.TOPIC_DEPTH]))
    assert "\n" not in str(e.value) and "data bytes" in str(e.value)
    for cut in (good[:20], b"\x01\x00\x00\x00" + good[4:], b""):
        with pytest.raises(cdr_image.CdrError):
            cdr_image.decode(cut)


def test_truncated_and_foreign_files_are_one_line_errors(tmp_path):
    p = tmp_path / "f.mcap"
    _write(p, 5)
    data = p.read_bytes()
    trunc = tmp_path / "t.mcap"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="t.mcap") as e:
        RecordingReader(trunc)
    assert "\n" not in str(e.value)
    junk = tmp_path / "j.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not a valid MCAP"):
        RecordingReader(junk)
    with pytest.raises(RecordingError, match="cannot read"):
        RecordingReader(tmp_path / "missing.mcap")


def test_recorder_never_blocks_and_counts_drops(tmp_path):
    r = Recorder(tmp_path / "d.mcap", max_queue=4)
    import threading
    gate = threading.Event()
    r._write_orig, r._write = r._write, lambda *a: (gate.wait(), r._write_orig(*a))
    for i in range(50):
        r.event(float(i), "e")
    assert r.dropped >= 40
    gate.set()
    r.close()


def test_lossless_recorder_waits_for_the_disk_and_keeps_every_message(tmp_path):
    """A --fast dry-run (simulated time) records losslessly: a slow writer makes it wait."""
    import threading
    import time as _time

    path = tmp_path / "l.mcap"
    r = Recorder(path, max_queue=4, lossless=True)
    r.depth(np.ones(CAM.shape, np.float32), 0.0, 1, Intrinsics.from_camera(CAM))  # readers want one
    r._write_orig = r._write
    r._write = lambda *a: (_time.sleep(0.001), r._write_orig(*a))
    done = threading.Event()

    def produce() -> None:
        for i in range(200):
            r.setpoint(float(i) * 0.01, 1.0, 0.0, 0.0, 0.0, True, "ok")
        done.set()

    threading.Thread(target=produce, daemon=True).start()
    assert done.wait(30)
    r.close()
    assert r.dropped == 0
    with RecordingReader(path) as rd:
        assert rd.counts[S.TOPIC_SETPOINT] == 200


def test_replay_paces_on_the_clock(tmp_path):
    p = tmp_path / "f.mcap"
    _write(p, 10)

    async def main():
        clock = SimClock(start=100.0)
        rp = Replay(p)
        stamps = []

        async def consume():
            async for fr in rp.depth_source().frames(clock):
                stamps.append((fr.stamp, clock.now(), fr.seq, fr.depth_m.shape))

        t = asyncio.create_task(consume())
        await clock.advance_to(101.0)
        await t
        return stamps

    st = asyncio.run(main())
    assert len(st) == 10 and st[0][2] == 1 and st[0][3] == CAM.shape
    assert np.allclose(np.diff([s[0] for s in st]), 1 / 30)  # recorded pace kept
    assert st[0][0] == pytest.approx(100.0)  # re-based onto the daemon clock


def test_depth_message_is_plain_json_and_fast_path_matches(tmp_path):
    from mcap.reader import make_reader

    from colpred_daemon.recording.reader import loads

    p = tmp_path / "f.mcap"
    r = Recorder(p, depth_format="json")  # the format before CDR depth, still read
    r.depth(np.ones(CAM.shape, np.float32), 1.0, 1, Intrinsics.from_camera(CAM))
    r.close()
    with open(p, "rb") as f:
        raw = [m.data for _, ch, m in make_reader(f).iter_messages(topics=[S.TOPIC_DEPTH])]
    slow = json.loads(raw[0])  # any JSON reader (Foxglove) sees a normal RawImage
    assert slow["encoding"] == "16UC1" and isinstance(slow["data"], str)
    big = CameraModel(480, 270, 0.785, 0.442, 5.0)
    r = Recorder(tmp_path / "big.mcap", depth_format="json")
    d = np.random.default_rng(1).uniform(0.3, 4.5, big.shape).astype(np.float32)
    r.depth(d, 1.0, 1, Intrinsics.from_camera(big))
    r.close()
    with open(tmp_path / "big.mcap", "rb") as f:
        (msg,) = [m.data for _, _, m in make_reader(f).iter_messages()
                  if len(m.data) > 65536]
    fast = loads(msg)
    assert isinstance(fast["data"], bytes)  # fast path taken
    assert np.array_equal(decode_depth(fast), decode_depth(json.loads(msg)))
    assert np.abs(decode_depth(fast) - d).max() <= 0.0005 + 1e-6
