"""systemd notification protocol (sd_notify) with the standard library only.

``READY=1`` once the first solver is built, ``WATCHDOG=1`` from the control loop (rate-limited to
half of ``WATCHDOG_USEC``), ``STOPPING=1`` on shutdown, ``STATUS=...`` for ``systemctl status``.
Without ``$NOTIFY_SOCKET`` (not under systemd) every call is a no-op.
"""
from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None, watchdog_usec: int | None = None) -> None:
        self.address = address
        self.watchdog_interval = (watchdog_usec / 1e6) / 2.0 if watchdog_usec else None
        self._last_pet = -1e18
        self.sent: list[str] = []  # for tests and the status command
        self._sock: socket.socket | None = None
        if address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    @staticmethod
    def from_env() -> "Notifier":
        addr = os.environ.get("NOTIFY_SOCKET") or None
        wd = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        usec = int(wd) if wd and wd.isdigit() and (not pid or pid == str(os.getpid())) else None
        return Notifier(addr, usec)

    def _send(self, msg: str) -> None:
        self.sent.append(msg)
        if self._sock is None or not self.address:
            return
        addr = self.address
        if addr.startswith("@"):  # abstract namespace
            addr = "\0" + addr[1:]
        try:
            self._sock.sendto(msg.encode(), addr)
        except OSError:
            pass  # systemd gone or socket full: never let notification break the loop

    def ready(self, status: str = "") -> None:
        self._send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> None:
        self._send(f"STATUS={text}")

    def stopping(self) -> None:
        self._send("STOPPING=1")

    def watchdog(self, now: float) -> None:
        if self.watchdog_interval is None or now - self._last_pet < self.watchdog_interval:
            return
        self._last_pet = now
        self._send("WATCHDOG=1")
