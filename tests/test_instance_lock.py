"""Instance locks (runtime/instance_lock.py): one daemon per control socket and MAVLink port."""
from __future__ import annotations

import os

import pytest

from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.runtime.instance_lock import AlreadyRunning, InstanceLock, mavlink_endpoint


def _cfg(tmp_path, sock="c.sock", url="udpin://0.0.0.0:14540", control=True):
    return mission_from_mapping({
        "connection": {"url": url},
        "control": {"enabled": control, "socket_path": str(tmp_path / sock)},
        "runtime": {"lock_dir": str(tmp_path / "locks")}})


@pytest.mark.parametrize("url, key", [
    ("udpin://0.0.0.0:14540", "udp-14540"), ("udp://:14540", "udp-14540"),
    ("udpout://10.0.0.2:14540", "udp-14540"), ("tcpout://127.0.0.1:5760", "tcp-5760"),
    ("serial:///dev/ttyACM0:921600", "serial-ttyACM0")])
def test_mavlink_endpoint_keys(url, key):
    assert mavlink_endpoint(url) == key


def test_second_lock_names_the_holder_and_what_it_holds(tmp_path):
    first = InstanceLock.acquire(_cfg(tmp_path))
    try:
        with pytest.raises(AlreadyRunning, match=rf"pid {os.getpid()}\) is running with control "
                           "socket"):
            InstanceLock.acquire(_cfg(tmp_path))
        # another socket on the same port (any address): still refused, naming the port
        with pytest.raises(AlreadyRunning, match=r"MAVLink udp port 14540"):
            InstanceLock.acquire(_cfg(tmp_path, "other.sock", "udp://127.0.0.1:14540"))
        # another socket and another port: a second daemon may run
        InstanceLock.acquire(_cfg(tmp_path, "other.sock", "udpin://0.0.0.0:14541")).release()
    finally:
        first.release()
    InstanceLock.acquire(_cfg(tmp_path)).release()  # released: free again (files stay)
    assert (tmp_path / "c.sock.lock").exists() and not (tmp_path / "c.sock").exists()


def test_unwritable_lock_dir_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    cfg = mission_from_mapping({"control": {"enabled": False},
                                "runtime": {"lock_dir": str(blocker / "sub")}})
    with pytest.raises(AlreadyRunning, match="cannot take the instance lock .*runtime.lock_dir"):
        InstanceLock.acquire(cfg)
