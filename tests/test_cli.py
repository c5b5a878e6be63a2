"""CLI: check-config, startup errors (exit 2, one line, no MAVLink traffic), ctl over the socket."""
from __future__ import annotations

import asyncio
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from colpred_daemon.cli import main
from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.runtime import control_socket
from colpred_daemon.runtime.clock import WallClock
from colpred_daemon.runtime.daemon import ENGAGED, Daemon, DaemonParts
from colpred_daemon.sources.mock import MockDepthSource
from runtime_doubles import GoalSeeker, MeanEncoder
from tools.sim.fake_px4 import CoreLink, FakePX4, FakePX4Core, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _mission(tmp_path, **sections):
    raw = {"connection": {"url": f"udpin://127.0.0.1:{free_udp_port()}",
                          "connect_timeout_s": 2.0},
           "recording": {"path": str(tmp_path / "rec.mcap")},
           "control": {"enabled": False},
           "runtime": {"lock_dir": str(tmp_path / "locks")}}
    raw.update(sections)
    p = tmp_path / "mission.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def _run(*args, timeout=60):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return subprocess.run([PY, "-m", "colpred_daemon.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=env)


def test_shipped_configs_validate(monkeypatch):
    monkeypatch.chdir(ROOT)  # check-config changes into --workdir
    assert main(["check-config", str(ROOT / "config/mission.yaml"), "--no-model",
                 "--workdir", str(ROOT)]) == 0
    assert main(["check-config", str(ROOT / "config/mission_dryrun.yaml"),
                 "--workdir", str(ROOT)]) == 0  # models/default and the sample, as shipped


def test_check_config_with_model(tmp_path, tiny_model, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = _mission(tmp_path, model={"path": str(tiny_model)})
    assert main(["check-config", str(p), "--workdir", str(tmp_path)]) == 0
    assert "OK" in capsys.readouterr().out


@pytest.mark.parametrize("section, match", [
    ({"goal": {"speed": -1.0}}, "goal.speed: must be > 0"),
    ({"limits": {"forwrd_max": 1.0}}, "limits.forwrd_max: unknown key"),
    ({"connection": {"url": "http://x"}}, "connection.url: scheme 'http' is not one of"),
    ({"nmpc": {"backend": "magic"}}, "nmpc.backend: must be one of"),
    ({"goal": {"speed": 2.5}}, "goal.speed: 2.5 exceeds nmpc.v_max"),
    ({"guidance": {"enabled": True, "scan_yaw_rate": 2.5}},
     "guidance.scan_yaw_rate: 2.5 exceeds limits.yaw_rate_max = 2.0"),
    ({"connection": {"system_id": 300}}, "connection.system_id: must be in 0..255"),
    ({"connection": {"signing_key_file": "/etc/colpred/key"}},
     "connection: signing_key_file: MAVLink 2 signing is not supported by the MAVSDK 4 link"),
    ({"runtime": {"lock_dir": 3}}, "runtime.lock_dir: expected a string"),
])
def test_check_config_errors_one_line_exit_2(tmp_path, capsys, section, match, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = _mission(tmp_path, **section)
    assert main(["check-config", str(p), "--no-model", "--workdir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1 and str(p) in err


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
@pytest.mark.parametrize("kind", ["bad_config", "missing_model", "bad_recording",
                                  "truncated_recording"])
def test_startup_errors_exit_2_before_any_mavlink(tmp_path, tiny_model, kind, autopilot):
    from tools.sim.fake_ardupilot import FakeArduCopter

    port = free_udp_port()
    sections = {"connection": {"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 2.0},
                "model": {"path": str(tiny_model)}}
    extra: list[str] = []
    if kind == "bad_config":
        sections["failsafe"] = {"pose_max_age_s": "fast"}
    elif kind == "missing_model":
        sections["model"] = {"path": str(tmp_path / "nope")}
    elif kind == "bad_recording":
        (tmp_path / "r.mcap").write_bytes(b"garbage")
        extra = ["--dry-run", str(tmp_path / "r.mcap")]
    else:
        from colpred_daemon.recording import Recorder
        from colpred_daemon.sources.base import Intrinsics
        import numpy as np
        r = Recorder(tmp_path / "ok.mcap")
        head = (tmp_path / "ok.mcap").stat().st_size  # header, schemas, metadata: on disk
        r.depth(np.ones((270, 480), np.float32), 1.0, 1, Intrinsics.from_camera(CameraModel()))
        r.close()
        data = (tmp_path / "ok.mcap").read_bytes()
        # torn inside the only data chunk: nothing complete to recover (a file cut after a
        # complete chunk is read up to there: test_recording.py)
        (tmp_path / "r.mcap").write_bytes(data[:head + 40])
        extra = ["--dry-run", str(tmp_path / "r.mcap")]
    cfg = _mission(tmp_path, **sections)
    listening = FakePX4(port) if autopilot == "px4" else FakeArduCopter(port)
    with listening as fake:  # an autopilot is listening: nothing may reach it
        res = _run("--config", str(cfg), *extra)
        time.sleep(0.3)
        assert fake.messages_in == {}
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("colpred-daemon: error:"), res.stderr
    assert "Traceback" not in res.stderr


def test_ctl_usage_errors_and_no_daemon(tmp_path, capsys):
    assert main(["ctl", "--socket", str(tmp_path / "s"), "fly"]) == 2
    assert "unknown command" in capsys.readouterr().err
    assert main(["ctl", "--socket", str(tmp_path / "s"), "goto", "1", "x", "3"]) == 2
    assert main(["ctl", "--socket", str(tmp_path / "nosock"), "status"]) == 1
    assert "cannot reach the daemon" in capsys.readouterr().err


def test_ctl_commands_against_running_daemon(tmp_path):
    sock = tmp_path / "run" / "ctl.sock"
    cfg = mission_from_mapping({
        "control": {"enabled": True, "socket_path": str(sock)},
        "recording": {"enabled": False},
        "failsafe": {"stream_before_offboard_s": 0.2},
        "goal": {"position": [10.0, 0.0, 0.0]}})
    clock = WallClock()
    core = FakePX4Core()
    holder = {}
    src = MockDepthSource(camera=CameraModel(64, 36, 0.785, 0.442, 5.0),
                          body_pose_fn=lambda: (s := holder["d"].history.latest()) and s.pose)
    d = Daemon(cfg, DaemonParts(clock, src, CoreLink(core), MeanEncoder(), GoalSeeker,
                                DepthPreprocessor(cfg.camera.model())))
    holder["d"] = d

    async def main_():
        task = asyncio.create_task(d.run())
        loop = asyncio.get_running_loop()

        async def ctl(*words):
            return await loop.run_in_executor(None, control_socket.request, sock, list(words))

        for _ in range(100):
            if sock.exists():
                break
            await asyncio.sleep(0.02)
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
        st = await ctl("status")
        assert st["ok"] and st["state"] == "idle"  # auto_start is off: waits for a command
        assert "p99" in st["recent"]["jitter_ms"] and st["vehicle"]["mode"] == "POSCTL"
        assert (await ctl("start"))["result"] == "engaging"
        for _ in range(150):
            if d.state == ENGAGED:
                break
            await asyncio.sleep(0.02)
        assert d.state == ENGAGED and core.mode == "OFFBOARD"
        g = await ctl("goto", "5", "1", "0")
        assert g["ok"] and g["goal_world"][0] == pytest.approx(core.state.p[0] + 5.0, abs=0.5)
        a = await ctl("avoidance", "off")
        assert a["avoidance"] is False and d.controller.avoidance is False
        bad = await ctl("goto", "1")
        assert not bad["ok"] and "usage" in bad["error"]
        assert (await ctl("stop"))["result"] == "stopped"
        assert core.mode == "HOLD" and d.state == "idle"
        d.request_shutdown("test")
        return await task

    assert asyncio.run(main_()) == 0
    assert not sock.exists()  # removed on exit
