"""Local control over a Unix socket (mode 0600, owned by the service user; no network listener).

Protocol: one command per line, one JSON object per reply line::

    status | start | stop | goto X Y Z | avoidance on|off
"""
from __future__ import annotations

import asyncio
import json
import os
import socket
from pathlib import Path
from typing import Any, Awaitable, Callable

Handler = Callable[[list[str]], Awaitable[dict[str, Any]]]
COMMANDS = ("status", "start", "stop", "goto", "avoidance")


async def serve(path: str | Path, handler: Handler) -> None:
    """Serve until cancelled; removes the socket file on exit (if it is still ours). Only one
    daemon gets here per path (runtime/instance_lock.py), so a socket found is a stale one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() or path.is_symlink():
        path.unlink()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)  # the socket is created 0600: no window where others could connect
    try:
        sock.bind(str(path))
    finally:
        os.umask(old)
    os.chmod(path, 0o600)
    ours = os.stat(path).st_ino
    sock.listen(4)
    sock.setblocking(False)

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                words = line.decode("utf-8", "replace").split()
                try:
                    reply = await handler(words) if words else {"ok": False, "error": "empty"}
                except ValueError as e:
                    reply = {"ok": False, "error": str(e)}
                writer.write((json.dumps(reply) + "\n").encode())
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_unix_server(on_client, sock=sock)
    try:
        async with server:
            await server.serve_forever()
    finally:
        try:  # only the socket we bound: never one that another process put there since
            if os.stat(path).st_ino == ours:
                path.unlink()
        except OSError:
            pass


def parse_command(words: list[str]) -> tuple[str, Any]:
    """Validate a command; ValueError with a one-line message otherwise."""
    if not words:
        raise ValueError("empty command")
    cmd, args = words[0], words[1:]
    if cmd in ("status", "start", "stop"):
        if args:
            raise ValueError(f"{cmd} takes no arguments")
        return cmd, None
    if cmd == "goto":
        if len(args) != 3:
            raise ValueError("usage: goto X Y Z (metres, in the mission's goal frame)")
        try:
            xyz = tuple(float(a) for a in args)
        except ValueError:
            raise ValueError(f"goto: not numbers: {' '.join(args)}") from None
        if not all(abs(v) < 1e4 for v in xyz):
            raise ValueError("goto: coordinates must be finite and < 10 km")
        return cmd, xyz
    if cmd == "avoidance":
        if len(args) != 1 or args[0] not in ("on", "off"):
            raise ValueError("usage: avoidance on|off")
        return cmd, args[0] == "on"
    raise ValueError(f"unknown command {cmd!r} (expected one of {', '.join(COMMANDS)})")


def request(path: str | Path, words: list[str], timeout: float = 5.0) -> dict[str, Any]:
    """Client side (``colpred-daemon ctl ...``): one command, one reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        s.sendall((" ".join(words) + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf.decode())
