"""Recordings that survive: kill -9 recovery, no leftovers from a failed start, outputs checked
before a run (--out = input, a --summary that cannot be written), epoch log times, JSON metadata."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from colpred_daemon.geometry import CameraModel, quat_from_euler
from colpred_daemon.recording import Recorder, RecordingError, RecordingReader, decode_depth
from colpred_daemon.recording import schemas as S
from colpred_daemon.sources.base import Intrinsics
from tools.sim.fake_px4 import FakePX4, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
CAM = CameraModel(64, 36, 0.785, 0.442, 5.0)
NMPC = {"backend": "casadi", "rate_hz": 20.0, "casadi_max_iter": 30, "collision_bound": 0.5}


def _env():
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "colpred_daemon.cli", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=_env())


def _frames(r: Recorder, n: int, t0: float = 100.0) -> None:
    intr = Intrinsics.from_camera(CAM)
    for i in range(n):
        t = t0 + i / 30
        r.depth(np.full(CAM.shape, 1.0 + 0.01 * i, np.float32), t, i + 1, intr)
        r.pose(t + 0.001, np.array([0.1 * i, 0.0, 1.5]), quat_from_euler(0, 0, 0), np.zeros(3))


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


# -- crash safety -------------------------------------------------------------------------------
def test_unfinished_recording_is_read_up_to_its_last_flushed_chunk(tmp_path):
    p = tmp_path / "f.mcap"
    r = Recorder(p, flush_interval_s=0.05)
    _frames(r, 10)
    time.sleep(0.5)  # the recorder thread flushes (and fsyncs) the chunk
    snapshot = p.read_bytes()  # what a power cut now would leave on disk
    _frames(r, 10, t0=200.0)
    r.close()
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(snapshot + b"\x06\x40\x00\x00")  # plus a torn record, as after kill -9
    with RecordingReader(crashed) as rec:
        assert rec.counts[S.TOPIC_DEPTH] == 10 and rec.counts[S.TOPIC_POSE] == 10
        assert rec.truncated_at == pytest.approx(100.0 + 9 / 30 + 0.001, abs=1e-6)
        assert "truncated at t = 100.301 s" in rec.truncation_note
        msgs = list(rec.messages([S.TOPIC_DEPTH]))
        assert [m.data["seq"] for m in msgs] == list(range(1, 11))
        assert msgs[0].stamp == pytest.approx(100.0, abs=1e-9)
    with RecordingReader(p) as rec:  # the closed file: through its summary, nothing truncated
        assert rec.truncated_at is None and rec.counts[S.TOPIC_DEPTH] == 20


# What a kill -9 may lose at most: the 1 s flush interval plus the writer's lag under load.
LOSS_BOUND_S = 2.5


@pytest.mark.slow
@pytest.mark.parametrize("killed", ["daemon", "group"])
def test_kill_9_daemon_recording_is_recovered(tmp_path, tiny_model, killed):
    """A real daemon process flying the fake PX4, killed with SIGKILL. The daemon alone: its
    recorder process reads the end of the pipe and finishes the file (a summary, everything
    up to the kill). The whole process group, the recorder process too (as a power cut): the
    recording reads back up to about the last second before the kill."""
    port = free_udp_port()
    rec_path = tmp_path / "flight.mcap"
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({
        "connection": {"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 10.0},
        "source": {"camera": "mock", "pose": "mavlink", "fps": 10},
        "model": {"path": str(tiny_model), "device": "cpu"}, "nmpc": NMPC,
        "vehicle": {"auto_start": True}, "control": {"enabled": False},
        "failsafe": {"stream_before_offboard_s": 0.3},
        "recording": {"path": str(rec_path)}, "log_level": "warning"}))
    with FakePX4(port) as fake:
        proc = subprocess.Popen([sys.executable, "-m", "colpred_daemon.cli", "--config",
                                 str(cfg)], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            t_end = time.monotonic() + 90
            while fake.mode != "OFFBOARD" and time.monotonic() < t_end and proc.poll() is None:
                time.sleep(0.05)
            assert fake.mode == "OFFBOARD", proc.stderr.read() if proc.poll() is not None else ""
            time.sleep(3.0)
            t_kill = time.monotonic()  # the daemon's stamps are this machine's monotonic clock
            if killed == "group":
                os.killpg(proc.pid, signal.SIGKILL)
            else:
                proc.send_signal(signal.SIGKILL)
            assert proc.wait(timeout=5) == -signal.SIGKILL
        finally:
            if proc.poll() is None:
                proc.kill()
        if killed == "daemon":  # the recorder process finishes the file, then exits
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end:
                with RecordingReader(rec_path) as rec:
                    if rec.truncated_at is None:
                        break
                time.sleep(0.2)
    with RecordingReader(rec_path) as rec:
        if killed == "group":
            assert rec.truncated_at is not None  # no summary: it was killed
            # The writer flushes every second; niced (5) on a saturated CPU it can lag more
            # (seen once: past 1.6 s at load 7), so the bound allows the lag on top.
            assert t_kill - LOSS_BOUND_S <= rec.truncated_at <= t_kill
        else:
            assert rec.truncated_at is None  # finished by the recorder process
            assert t_kill - LOSS_BOUND_S <= rec.end <= t_kill
        assert rec.counts[S.TOPIC_DEPTH] >= 20 and rec.counts[S.TOPIC_SETPOINT] >= 20
        depth = list(rec.messages([S.TOPIC_DEPTH]))
        from colpred_daemon.recording import decode_depth

        assert decode_depth(depth[-1].data).shape == (270, 480)
        assert json.loads(rec.metadata["mission"]["json"])["source"]["camera"] == "mock"


@pytest.mark.slow
def test_failed_start_leaves_no_recording(tmp_path, tiny_model):
    rec_dir = tmp_path / "flights"
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({
        "connection": {"url": f"udpin://127.0.0.1:{free_udp_port()}", "connect_timeout_s": 1.0},
        "source": {"camera": "mock"}, "model": {"path": str(tiny_model), "device": "cpu"},
        "nmpc": NMPC, "control": {"enabled": False}, "log_level": "error",
        "recording": {"path": str(rec_dir / "flight-%H%M%S.mcap")}}))
    res = _cli("--config", str(cfg))
    assert res.returncode == 2 and "no autopilot answered" in res.stderr
    assert list(rec_dir.glob("*")) == []  # no empty .mcap nothing could open


def test_recorder_without_data_is_removed_on_close(tmp_path):
    p = tmp_path / "r.mcap"
    r = Recorder(p)
    r.event(1.0, "engage_failed", "no heartbeat")  # events only: the run never flew
    r.close()
    assert r.removed and not p.exists()


# -- outputs checked before the run ------------------------------------------------------------
def _recording(path: Path) -> None:
    r = Recorder(path)
    _frames(r, 5)
    r.close()


@pytest.mark.parametrize("how", ["same", "symlink", "relative"])
def test_dry_run_out_equal_to_input_is_refused_before_writing(tmp_path, how):
    rec = tmp_path / "in.mcap"
    _recording(rec)
    before = _sha(rec)
    if how == "same":
        out = str(rec)
    elif how == "symlink":
        (tmp_path / "link.mcap").symlink_to(rec)
        out = str(tmp_path / "link.mcap")
    else:
        (tmp_path / "sub").mkdir()
        out = os.path.relpath(tmp_path / "sub" / ".." / "in.mcap", ROOT)
    res = _cli("--config", str(ROOT / "config/mission_dryrun.yaml"), "--dry-run", str(rec),
               "--fast", "--out", out, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "is the input recording" in lines[0], res.stderr
    assert _sha(rec) == before  # the input is untouched


@pytest.mark.parametrize("where", ["proc", "under_a_file", "readonly_dir"])
def test_unwritable_summary_is_one_line_exit_2_before_the_run(tmp_path, where):
    rec = tmp_path / "in.mcap"
    _recording(rec)
    if where == "proc":  # a directory no one may create files in, root included
        summary = Path("/proc/colpred-summary.json")
    elif where == "under_a_file":
        (tmp_path / "file").write_text("x")
        summary = tmp_path / "file" / "s.json"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only directories")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        summary = ro / "s.json"
    out = tmp_path / "out.mcap"
    t0 = time.monotonic()
    res = _cli("--config", str(ROOT / "config/mission_dryrun.yaml"), "--dry-run", str(rec),
               "--fast", "--out", str(out), "--summary", str(summary), timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("colpred-daemon: error: --summary"), res.stderr
    assert "Traceback" not in res.stderr and "dry-run summary" not in res.stdout  # no run
    assert not out.exists() and time.monotonic() - t0 < 30


# -- time and metadata --------------------------------------------------------------------------
def test_log_times_are_epoch_ns_and_stamps_read_back_monotonic(tmp_path):
    from mcap.reader import make_reader

    p = tmp_path / "f.mcap"
    mono0 = time.monotonic()
    r = Recorder(p, metadata={"run": {"mode": "test", "fast": False, "seed": 3}})
    _frames(r, 3, t0=mono0)
    r.close()
    now_ns = time.time_ns()
    with open(p, "rb") as f:
        reader = make_reader(f)
        log_times = [m.log_time for _s, _c, m in reader.iter_messages()]
        datas = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=[S.TOPIC_POSE])]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert all(abs(t - now_ns) < 60e9 for t in log_times)  # Unix epoch: today, not 1970
    assert abs(S.time_from_msg(datas[0]["timestamp"]) - now_ns * 1e-9) < 60  # Foxglove stamps
    assert meta["run"] == {"mode": "test", "fast": "false", "seed": "3"}  # JSON, not repr
    assert int(meta["clock"]["epoch_offset_ns"]) == r.epoch_offset_ns
    with RecordingReader(p) as rec:
        msgs = list(rec.messages([S.TOPIC_DEPTH]))
        assert msgs[0].stamp == pytest.approx(mono0, abs=1e-9)  # the pipeline's own clock
        assert rec.start == pytest.approx(mono0, abs=1e-9)
        assert msgs[0].log_time_ns == r.epoch_ns(mono0)


def test_old_recordings_without_clock_metadata_read_as_before():
    # The first 0.25 s of the sample recorded before clock metadata and CDR depth (2026-12-16
    # 04:12): JSON foxglove.RawImage depth (base64), stamps = simulated seconds.
    legacy = ROOT / "tests" / "fixtures" / "legacy_json_depth.mcap"
    with RecordingReader(legacy) as rec:
        assert "clock" not in rec.metadata and rec.epoch_offset_ns == 0
        assert 0.0 <= rec.start < 0.1 and 0.2 < rec.end < 0.3  # simulated seconds, as recorded
        first = next(iter(rec.messages([S.TOPIC_POSE])))
        assert first.stamp == pytest.approx(first.log_time_ns * 1e-9)
        depth = list(rec.messages([S.TOPIC_DEPTH]))
        assert len(depth) == 8 and depth[0].data.get("data_encoding") != "raw"  # base64 JSON
        d = decode_depth(depth[0].data)
        assert d.shape == (270, 480) and 0.01 < float(np.mean(d == 0)) < 0.05  # 2 % holes


def test_flight_metadata_is_json(tmp_path, tiny_model):
    from colpred_daemon.config.mission import mission_from_mapping
    from colpred_daemon.runtime.assemble import assemble

    cfg = mission_from_mapping({"model": {"path": str(tiny_model), "device": "cpu"},
                                "nmpc": NMPC, "control": {"enabled": False}})
    out = tmp_path / "dry.mcap"
    src = tmp_path / "in.mcap"
    _recording(src)
    asm = assemble(cfg, dry_run=src, fast=True, out=out)
    asm.daemon.parts.recorder.pose(1.0, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    asm.daemon.parts.recorder.close()
    with RecordingReader(out, require_depth=False) as rec:
        mission = json.loads(rec.metadata["mission"]["json"])
        assert mission["nmpc"]["backend"] == "casadi"
        assert rec.metadata["run"]["fast"] == "true" and rec.metadata["run"]["mode"] == "dry-run"
