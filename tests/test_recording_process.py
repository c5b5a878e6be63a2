"""The recorder's writer process: the same file as the thread recorder's, frames through shared
memory, a failed start or a dead writer as one line and counted drops, never a hang."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, quat_from_euler
from colpred_daemon.recording import Recorder, RecordingReader, decode_depth
from colpred_daemon.recording import schemas as S
from colpred_daemon.recording.process import RING_SLOTS, RecorderProcess
from colpred_daemon.sources.base import Intrinsics

CAM = CameraModel(64, 36, 0.785, 0.442, 5.0)
EPOCH = 1_700_000_000_000_000_000


def _fly(r, n: int, cam: CameraModel = CAM, t0: float = 10.0, seq0: int = 1) -> list[np.ndarray]:
    intr = Intrinsics.from_camera(cam)
    rng = np.random.default_rng(seq0)
    frames = []
    for i in range(n):
        d = rng.uniform(0.2, 4.0, cam.shape).astype(np.float32)
        d[0, i % cam.shape[1]] = np.nan
        frames.append(d)
        r.depth(d, t0 + i / 30, seq0 + i, intr)
        r.pose(t0 + i / 30, np.array([i, 0.0, 1.0]), quat_from_euler(0, 0, 0.1 * i),
               np.array([1.0, 0, 0]))
        r.setpoint(t0 + i / 30 + 0.002, 1.0, 0.0, 0.0, 0.1, True, "ok")
    r.event(t0 + n / 30, "test", "detail")
    return frames


def _read(path):
    with RecordingReader(path) as rec:
        return (dict(rec.counts),
                [(m.stamp, m.data["seq"], m.data["intrinsics"], decode_depth(m.data))
                 for m in rec.messages([S.TOPIC_DEPTH])],
                [(m.topic, m.stamp, m.data) for m in rec.messages()
                 if m.topic != S.TOPIC_DEPTH])


def test_process_writes_the_same_recording_as_the_thread(tmp_path):
    rp = RecorderProcess(tmp_path / "p.mcap", metadata={"run": {"mode": "test"}},
                         epoch_offset_ns=EPOCH)
    frames = _fly(rp, 12)
    rp.close()
    rt = Recorder(tmp_path / "t.mcap", metadata={"run": {"mode": "test"}}, epoch_offset_ns=EPOCH)
    _fly(rt, 12)
    rt.close()
    assert rp.error is None and rp.dropped == 0 and not rp.removed
    assert rp.written == rt.written == 12 * 3 + 1 + 1  # + the camera info, + the event
    cp, dp, op = _read(tmp_path / "p.mcap")
    ct, dt, ot = _read(tmp_path / "t.mcap")
    assert cp == ct and cp[S.TOPIC_DEPTH] == 12
    assert op == ot
    for (sp, qp, ip, fp), (st, qt, it, ft), f in zip(dp, dt, frames):
        assert sp == st and qp == qt and ip == it and np.array_equal(fp, ft)
        assert np.abs(fp - np.nan_to_num(f))[1:].max() <= 0.0005 + 1e-6
    with RecordingReader(tmp_path / "p.mcap") as rec:
        assert rec.metadata["run"]["mode"] == "test" and rec.truncated_at is None


def test_more_frames_than_slots_and_a_larger_frame_all_arrive_in_order(tmp_path):
    """Frames faster than the child converts them wait for a slot (none dropped with room in
    the queue); a frame larger than the first goes through the socket instead."""
    rp = RecorderProcess(tmp_path / "p.mcap", max_queue=4096)
    small = _fly(rp, 4 * RING_SLOTS)
    big_cam = CameraModel(96, 54, 0.785, 0.442, 5.0)
    big = _fly(rp, 2, big_cam, t0=20.0, seq0=100)
    rp.close()
    assert rp.dropped == 0 and rp.error is None
    counts, depth, _ = _read(tmp_path / "p.mcap")
    assert counts[S.TOPIC_DEPTH] == 4 * RING_SLOTS + 2 and counts[S.TOPIC_CAMERA_INFO] == 2
    assert [q for _, q, _, _ in depth] == list(range(1, 4 * RING_SLOTS + 1)) + [100, 101]
    for (_, _, intr, d), f in zip(depth, small + big):
        assert d.shape == f.shape and intr["width"] == f.shape[1]
        assert np.abs(d - np.nan_to_num(f))[1:].max() <= 0.0005 + 1e-6


def test_recording_without_data_is_removed(tmp_path):
    rp = RecorderProcess(tmp_path / "empty.mcap")
    rp.event(1.0, "start_failed", "no autopilot")
    rp.close()
    assert rp.removed and not (tmp_path / "empty.mcap").exists()


def test_unwritable_path_is_one_line_oserror_at_start(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError) as e:
        RecorderProcess(tmp_path / "file" / "sub" / "r.mcap")
    assert "\n" not in str(e.value) and "r.mcap" in str(e.value)


def test_dead_writer_counts_drops_and_leaves_what_it_synced(tmp_path):
    """The writer process killed mid-flight (as by the OOM killer): the daemon's side never
    blocks, says why once, counts what it could not hand over; the file reads back up to the
    writer's last flush."""
    p = tmp_path / "p.mcap"
    rp = RecorderProcess(p, flush_interval_s=0.05)
    _fly(rp, 5)
    time.sleep(0.5)  # batched, written, flushed
    os.kill(rp._proc.pid, signal.SIGKILL)
    rp._proc.wait(timeout=5)
    t0 = time.monotonic()
    _fly(rp, 20, t0=50.0)
    time.sleep(0.2)
    rp.close()
    assert time.monotonic() - t0 < 5
    assert rp.error is not None and "recorder process ended" in rp.error
    assert rp.dropped > 0
    with RecordingReader(p) as rec:
        assert rec.truncated_at is not None and rec.counts[S.TOPIC_DEPTH] == 5
