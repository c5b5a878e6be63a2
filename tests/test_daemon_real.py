"""The daemon with the real encoder and the real NeuralNMPC (CasADi backend: no code generation,
so a clean clone needs no acados build), a small random-weight model (plumbing, not skill):
lockstep flight, ``--dry-run --fast`` through the CLI, and SIGTERM of the real process."""
from __future__ import annotations

import asyncio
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

from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.geometry import CameraModel, Pose, quat_from_euler
from colpred_daemon.recording import Recorder, RecordingReader
from colpred_daemon.recording import schemas as S
from colpred_daemon.runtime.assemble import build_core
from colpred_daemon.runtime.clock import SimClock
from colpred_daemon.runtime.daemon import ENGAGED, Daemon, DaemonParts
from colpred_daemon.sources.base import Intrinsics
from colpred_daemon.sources.mock import Cylinder, MockDepthSource, render_depth
from tools.sim.fake_px4 import CoreLink, FakePX4, FakePX4Core, KinematicVehicle, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
# The tiny random head's logit is ~0 everywhere: the paper's bound 0.5 leaves it free to fly (with
# the shipped default 0.1 every node would be "in collision"); this test is about the wiring.
NMPC = {"backend": "casadi", "rate_hz": 20.0, "casadi_max_iter": 30, "collision_bound": 0.5}


@pytest.mark.slow
def test_lockstep_flight_with_real_encoder_and_nmpc(tiny_model):
    cfg = mission_from_mapping({
        "model": {"path": str(tiny_model), "device": "cpu"}, "nmpc": NMPC,
        "vehicle": {"auto_start": True}, "control": {"enabled": False},
        "recording": {"enabled": False}, "failsafe": {"stream_before_offboard_s": 0.2},
        "goal": {"position": [10.0, 0.0, 0.0], "speed": 1.0}})
    core_parts = build_core(cfg)
    clock = SimClock()
    core = FakePX4Core(KinematicVehicle(position=(0.0, 0.0, 1.5), tau=0.3))
    link = CoreLink(core)
    src = MockDepthSource(camera=CameraModel(), rate_hz=15.0,
                          cylinders=(Cylinder(6.0, 2.0, 0.3),), ground_z=0.0,
                          body_pose_fn=lambda: Pose(core.state.p, core.state.q))
    d = Daemon(cfg, DaemonParts(clock, src, link, core_parts.encoder,
                                core_parts.controller_factory, core_parts.preprocessor))

    async def main():
        task = asyncio.create_task(d.run())
        while clock.now() < 3.0:
            await clock.advance(0.05)
        assert d.state == ENGAGED
        d.request_shutdown("test")
        while not task.done():
            await clock.advance(0.05)
        return task.result()

    assert asyncio.run(main()) == 0
    s = d.stats.summary()
    assert s["latents"] >= 30 and s["frames_rejected"] == 0
    assert s["solve_ms"]["n"] >= 30 and s["motion_setpoints"] > 10
    assert d.gate.total_failures < s["solve_ms"]["n"] / 2
    assert core.state.p[0] > 0.3  # the NMPC flew it forward (random head: no skill claimed)
    assert core.mode == "HOLD"


def _short_recording(path: Path, seconds: float = 2.0) -> None:
    cam = CameraModel()
    r = Recorder(path)
    intr = Intrinsics.from_camera(cam)
    from colpred_daemon.geometry import CameraMount
    for k in range(int(seconds * 50)):
        t = 100.0 + k / 50
        p = np.array([0.5 * (t - 100.0), 0.0, 1.5])
        r.pose(t, p, quat_from_euler(0, 0, 0), np.array([0.5, 0.0, 0.0]))
        if k % 3 == 0:  # ~16.7 fps
            d = render_depth(cam, CameraMount().camera_pose(Pose(p, quat_from_euler(0, 0, 0))),
                             [Cylinder(5.0, 0.5, 0.4)], ground_z=0.0)
            r.depth(d, t + 0.005, k // 3 + 1, intr)
    r.close()


def _env():
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))


@pytest.mark.slow
def test_cli_dry_run_fast_replays_sends_nothing_and_summarises(tmp_path, tiny_model):
    rec = tmp_path / "flight.mcap"
    _short_recording(rec)
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({"model": {"path": str(tiny_model), "device": "cpu"},
                                   "nmpc": NMPC, "log_level": "warning"}))
    out = tmp_path / "new.mcap"
    res = subprocess.run([sys.executable, "-m", "colpred_daemon.cli", "--config", str(cfg),
                          "--dry-run", str(rec), "--fast", "--out", str(out)],
                         capture_output=True, text=True, timeout=240, cwd=ROOT, env=_env())
    assert res.returncode == 0, res.stderr[-2000:]
    assert "dry-run summary" in res.stdout and "loop rate" in res.stdout
    summ = json.loads(out.with_suffix(".summary.json").read_text())
    assert summ["ticks"] >= 30 and summ["latents"] >= 25
    assert summ["loop_rate_hz"] == pytest.approx(20.0, rel=0.05)  # simulated time: exact grid
    assert summ["frame_to_setpoint_ms"]["n"] > 5
    with RecordingReader(out) as r:
        assert r.counts[S.TOPIC_DEPTH] == 34 and r.counts[S.TOPIC_SETPOINT] >= 30
        assert r.counts[S.TOPIC_LATENT] >= 25 and r.counts.get(S.TOPIC_STATUS, 0) >= 30
        assert r.metadata["run"]["mode"] == "dry-run"
    assert summ["recording_dropped"] == 0  # simulated time: the recording loses nothing


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_sigterm_zero_leave_offboard_exit_0_within_2s(tmp_path, tiny_model, autopilot):
    """The real process (vehicle.autopilot: auto picks the link from the HEARTBEAT)."""
    from tools.sim.fake_ardupilot import FakeArduCopter

    port = free_udp_port()
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({
        "connection": {"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 10.0},
        "source": {"camera": "mock", "pose": "mavlink", "fps": 10},
        "model": {"path": str(tiny_model), "device": "cpu"}, "nmpc": NMPC,
        "vehicle": {"auto_start": True}, "control": {"enabled": True,
                                                     "socket_path": str(tmp_path / "c.sock")},
        "failsafe": {"stream_before_offboard_s": 0.3},
        "recording": {"path": str(tmp_path / "flight.mcap")}, "log_level": "info"}))
    with (FakePX4(port) if autopilot == "px4" else FakeArduCopter(port)) as fake:
        engage = fake.core.OFFBOARD_MODE
        proc = subprocess.Popen([sys.executable, "-m", "colpred_daemon.cli", "--config",
                                 str(cfg)], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            t_end = time.monotonic() + 60
            while fake.mode != engage and time.monotonic() < t_end and proc.poll() is None:
                time.sleep(0.05)
            assert fake.mode == engage, proc.stderr.read() if proc.poll() is not None else ""
            time.sleep(1.0)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=5)
            dt = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
        err = proc.stderr.read()
        assert code == 0, err[-2000:]
        assert dt < 2.0
        assert fake.mode == fake.core.HOLD_MODE and fake.core.last_setpoint.forward == 0.0
        assert not fake.commands(400)  # never armed
    with RecordingReader(tmp_path / "flight.mcap") as r:  # the flight was recorded and closed
        assert r.counts[S.TOPIC_DEPTH] > 5 and r.counts[S.TOPIC_POSE] > 50
    assert "event=shutdown" in err


@pytest.mark.slow
def test_url_that_never_answers_is_one_line_exit_2(tmp_path, tiny_model):
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({
        "connection": {"url": f"udpin://127.0.0.1:{free_udp_port()}", "connect_timeout_s": 1.0},
        "source": {"camera": "mock"}, "model": {"path": str(tiny_model), "device": "cpu"},
        "nmpc": NMPC, "control": {"enabled": False}, "recording": {"enabled": False},
        "runtime": {"lock_dir": str(tmp_path / "locks")}, "log_level": "error"}))
    res = subprocess.run([sys.executable, "-m", "colpred_daemon.cli", "--config", str(cfg)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT, env=_env())
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.startswith("colpred-daemon:")]
    assert lines == [lines[0]] and "no autopilot answered" in lines[0]
    assert "Traceback" not in res.stderr


@pytest.mark.slow
def test_second_instance_exits_2_naming_pid_and_leaves_the_first_alone(tmp_path, tiny_model):
    from colpred_daemon.runtime import control_socket

    port = free_udp_port()
    sock = tmp_path / "c.sock"

    def config(name, socket_path):
        p = tmp_path / name
        p.write_text(yaml.safe_dump({
            "connection": {"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 10.0},
            "source": {"camera": "mock", "pose": "mavlink", "fps": 10},
            "model": {"path": str(tiny_model), "device": "cpu"}, "nmpc": NMPC,
            "control": {"enabled": True, "socket_path": str(socket_path)},
            "runtime": {"lock_dir": str(tmp_path / "locks")},
            "recording": {"path": str(tmp_path / f"{name}.mcap")}, "log_level": "info"}))
        return p

    def daemon(cfg, **kw):
        return subprocess.Popen([sys.executable, "-m", "colpred_daemon.cli", "--config", str(cfg)],
                                cwd=ROOT, env=_env(), stderr=subprocess.PIPE, text=True, **kw)

    same, other_socket = config("m.yaml", sock), config("m2.yaml", tmp_path / "other.sock")
    with FakePX4(port) as fake:
        first = daemon(same, stdout=subprocess.DEVNULL)
        try:
            t_end = time.monotonic() + 60
            while first.poll() is None and time.monotonic() < t_end:
                try:
                    if control_socket.request(sock, ["status"], timeout=1.0)["vehicle"]["connected"]:
                        break
                except OSError:
                    pass
                time.sleep(0.1)
            assert first.poll() is None and sock.exists()
            inode = os.stat(sock).st_ino
            rec_inode = os.stat(tmp_path / "m.yaml.mcap").st_ino
            for cfg in (same, other_socket):  # the same socket; another socket, same port
                second = daemon(cfg, stdout=subprocess.PIPE)
                try:
                    out, err = second.communicate(timeout=30)
                finally:
                    if second.poll() is None:
                        second.kill()
                        second.wait()
                lines = [ln for ln in err.strip().splitlines() if ln]
                assert second.returncode == 2, err[-2000:]
                assert len(lines) == 1 and f"pid {first.pid}" in lines[0], lines
                assert ("control socket" if cfg == same else "MAVLink udp port") in lines[0]
                assert "Traceback" not in err and out == ""
                # it opened nothing: no recording of its own, the first's one untouched
                assert not (tmp_path / "m2.yaml.mcap").exists()
                assert os.stat(tmp_path / "m.yaml.mcap").st_ino == rec_inode
            # the first still owns its socket and answers on it
            assert os.stat(sock).st_ino == inode
            assert control_socket.request(sock, ["status"])["ok"]
            assert fake.messages_in.get("HEARTBEAT", 0) > 0
            first.send_signal(signal.SIGTERM)
            assert first.wait(timeout=5) == 0
        finally:
            if first.poll() is None:
                first.kill()
    assert not sock.exists()  # removed by its owner on exit
