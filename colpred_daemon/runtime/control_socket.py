"""Local control over a Unix socket (mode 0600, owned by the service user; no network listener).

Protocol: one command per line, one JSON object per reply line::

    status | start | stop | goto X Y Z | avoidance on|off

A malformed request (unknown command, bad arguments, not UTF-8) gets ``{"ok": false, "error": ...}``
and the connection stays usable; a line longer than :data:`MAX_LINE` bytes gets that error reply,
then the connection is closed (the rest of the line is not read).
"""
from __future__ import annotations

import asyncio
import json
import logging
import os
import socket
from pathlib import Path
from typing import Any, Awaitable, Callable

Handler = Callable[[list[str]], Awaitable[dict[str, Any]]]
COMMANDS = ("status", "start", "stop", "goto", "avoidance")
MAX_LINE = 4096  # bytes per request line; the longest real command is ~60
log = logging.getLogger("colpred.control")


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

    async def reply(writer: asyncio.StreamWriter, obj: dict[str, Any]) -> None:
        writer.write((json.dumps(obj) + "\n").encode())
        await writer.drain()

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError as e:  # EOF: a last line without newline
                    line = e.partial
                except asyncio.LimitOverrunError:
                    log.warning("event=control_line_too_long limit=%d", MAX_LINE)
                    await reply(writer, {"ok": False,
                                         "error": f"request longer than {MAX_LINE} bytes"})
                    return
                if not line:
                    return
                await reply(writer, await _answer(handler, line))
        except ConnectionError:
            pass
        finally:
            writer.close()

    server = await asyncio.start_unix_server(on_client, sock=sock, limit=MAX_LINE)
    try:
        async with server:
            await server.serve_forever()
    finally:
        try:  # only the socket we bound: never one that another process put there since
            if os.stat(path).st_ino == ours:
                path.unlink()
        except OSError:
            pass


async def _answer(handler: Handler, line: bytes) -> dict[str, Any]:
    """One request line -> one reply; never raises (a failing handler is an error reply)."""
    try:
        words = line.decode("utf-8").split()
    except UnicodeDecodeError:
        return {"ok": False, "error": "request is not UTF-8 text"}
    if not words:
        return {"ok": False, "error": "empty request"}
    try:
        return await handler(words)
    except ValueError as e:
        return {"ok": False, "error": str(e).splitlines()[0] if str(e) else "invalid request"}
    except Exception as e:  # a bug must not kill the connection task unseen
        log.exception("event=control_handler_failed words=%r", words[:4])
        return {"ok": False, "error": f"internal error ({type(e).__name__})"}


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
