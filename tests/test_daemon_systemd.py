"""systemd integration: sd_notify (READY after the solver build, watchdog from the control loop,
STOPPING), the unit file (verify, security exposure <= 4.0)."""
from __future__ import annotations

import asyncio
import re
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from colpred_daemon.runtime.notify import Notifier
from test_daemon_sim import make

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "colpred-daemon.service"


def test_notify_ready_after_controller_watchdog_from_loop_and_stopping(tmp_path):
    addr = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(addr)
    srv.setblocking(False)
    h = make()
    built = []

    def factory(orig=h.daemon.parts.controller_factory):
        built.append(len(notifier.sent))  # nothing was announced before the build
        return orig()

    notifier = Notifier(addr, watchdog_usec=200_000)  # pet every 0.1 s
    h.daemon.parts.notifier = notifier
    h.daemon.parts.controller_factory = factory

    msgs = []

    def drain():  # the kernel queues only ~10 datagrams: read as we go, like systemd does
        while True:
            try:
                msgs.append(srv.recv(4096).decode())
            except BlockingIOError:
                return False

    async def main():
        h.task = asyncio.create_task(h.daemon.run())
        await h.until(2.0, drain)
        h.daemon.request_shutdown("test")
        await h.until(4.0, drain)
        drain()
        return h.task.result()

    assert asyncio.run(main()) == 0
    assert built == [0]
    assert msgs[0].startswith("READY=1")
    n_wd = sum(m == "WATCHDOG=1" for m in msgs)
    assert 15 <= n_wd <= 25  # 2 s of control loop at one pet per 0.1 s
    assert msgs[-1] == "STOPPING=1"


def test_notifier_without_socket_is_noop(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier.from_env()
    n.ready()
    n.watchdog(0.0)
    assert n.watchdog_interval is None and n.sent == ["READY=1"]


def _unit_for_this_machine(tmp_path):
    # verify checks that ExecStart exists: point it at this checkout's entry point
    exe = shutil.which("colpred-daemon") or str(ROOT / ".venv/bin/colpred-daemon")
    text = UNIT.read_text().replace("/opt/colpred/.venv/bin/colpred-daemon", exe)
    p = tmp_path / "colpred-daemon.service"
    p.write_text(text)
    return p


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")
def test_unit_verifies_and_exposure_at_most_4(tmp_path):
    unit = _unit_for_this_machine(tmp_path)
    v = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    s = subprocess.run(["systemd-analyze", "security", "--offline=true", str(unit)],
                       capture_output=True, text=True)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", s.stdout + s.stderr)
    assert m, s.stdout[-500:]
    assert float(m.group(1)) <= 4.0


def test_unit_contract():
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "User=colpred",
                 "RuntimeDirectory=colpred", "DevicePolicy=closed", "RestrictAddressFamilies="):
        assert line in text
    assert "--config /etc/colpred/mission.yaml" in text
