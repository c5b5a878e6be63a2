"""One daemon per control socket and per MAVLink port: advisory locks taken before anything opens.

A flight (not a dry-run: it opens neither) takes, before the model, the recording, the MAVLink
port or the control socket are touched:

* ``<control.socket_path>.lock``, beside the socket (the directory the socket needs anyway), and
* ``<runtime.lock_dir>/mavlink-<udp|tcp>-<port>.lock`` (``serial`` + device name for a serial
  link); ``runtime.lock_dir`` defaults to the control socket's directory (``/run/colpred``, the
  service's RuntimeDirectory), so a daemon started by hand with the service's config finds the
  service's locks.

Each lock is ``flock(LOCK_EX | LOCK_NB)`` on a file holding the owner's PID; the kernel drops it
when the owner exits, however it exits, so a crash leaves no stale lock. A second instance gets
:class:`AlreadyRunning` (one line naming the running PID and what it holds) and exits 2 before it
has opened, and so before it could remove, anything the first owns. Lock files are never
removed (removing a lock file while another process waits on it would let two owners in).
"""
from __future__ import annotations

import errno
import fcntl
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..config.mission import MissionConfig


class AlreadyRunning(ValueError):
    """Another daemon holds the control socket or the MAVLink port (one line, exit code 2)."""


@dataclass(frozen=True)
class LockSpec:
    path: Path
    what: str  # "control socket /run/colpred/control.sock", "MAVLink udp port 14540"


def mavlink_endpoint(url: str) -> str:
    """``udpin://0.0.0.0:14540`` -> ``udp-14540``; ``serial:///dev/ttyACM0:921600`` ->
    ``serial-ttyACM0``: what two links cannot share (any address on one port counts)."""
    scheme, _, rest = url.partition("://")
    if scheme.startswith("serial"):
        device = rest.rsplit(":", 1)[0] if ":" in rest else rest
        return "serial-" + re.sub(r"[^A-Za-z0-9_.-]", "_", Path(device).name or device)
    proto = "tcp" if scheme.startswith("tcp") else "udp"
    port = rest.rsplit(":", 1)[-1] if ":" in rest else "default"
    return f"{proto}-{re.sub(r'[^0-9A-Za-z]', '_', port)}"


def lock_specs(cfg: MissionConfig) -> list[LockSpec]:
    sock = Path(cfg.control.socket_path)
    lock_dir = Path(cfg.runtime.lock_dir) if cfg.runtime.lock_dir else sock.parent
    endpoint = mavlink_endpoint(cfg.connection.url)
    specs = [LockSpec(lock_dir / f"mavlink-{endpoint}.lock",
                      f"MAVLink {endpoint.replace('-', ' port ', 1)} ({cfg.connection.url})")]
    if cfg.control.enabled and cfg.control.socket_path:
        specs.insert(0, LockSpec(sock.with_name(sock.name + ".lock"), f"control socket {sock}"))
    return specs


class InstanceLock:
    """Holds the locks until :meth:`release` or process exit."""

    def __init__(self, specs: list[LockSpec]) -> None:
        self.specs = specs
        self._fds: list[int] = []

    @classmethod
    def acquire(cls, cfg: MissionConfig) -> "InstanceLock":
        lock = cls(lock_specs(cfg))
        try:
            for spec in lock.specs:
                lock._take(spec)
        except BaseException:
            lock.release()
            raise
        return lock

    def _take(self, spec: LockSpec) -> None:
        try:
            spec.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(spec.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as e:
            raise AlreadyRunning(f"cannot take the instance lock {spec.path} "
                                 f"({e.strerror or e}); set runtime.lock_dir") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise AlreadyRunning(f"cannot lock {spec.path} ({e.strerror or e})") from None
            raise AlreadyRunning(
                f"another colpred-daemon (pid {holder or 'unknown'}) is running with {spec.what} "
                f"(lock {spec.path}); not starting") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fds.append(fd)

    def release(self) -> None:
        for fd in self._fds:
            try:
                os.close(fd)  # closing drops the flock; the file stays (see module doc)
            except OSError:
                pass
        self._fds.clear()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


__all__ = ["AlreadyRunning", "InstanceLock", "LockSpec", "lock_specs", "mavlink_endpoint"]
