"""The control socket's framing: bounded lines, malformed requests answered, never a crash."""
from __future__ import annotations

import asyncio
import json
import socket

from colpred_daemon.runtime import control_socket


def _exchange(path, payload: bytes, timeout=5.0) -> list[dict]:
    """Send raw bytes, half-close, read every reply line until the server closes."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        s.sendall(payload)
        buf = b""
        try:
            s.shutdown(socket.SHUT_WR)
        except OSError:  # the server may already have closed on an oversized line
            pass
        while chunk := s.recv(65536):
            buf += chunk
    return [json.loads(x) for x in buf.decode().splitlines()]


def test_oversized_line_and_malformed_requests_get_error_replies(tmp_path):
    path = tmp_path / "c.sock"
    seen = []

    async def handler(words):
        cmd, arg = control_socket.parse_command(words)
        if cmd == "stop":
            raise RuntimeError("a handler bug")
        seen.append(cmd)
        return {"ok": True, "cmd": cmd}

    async def main():
        loop = asyncio.get_running_loop()
        errors = []
        loop.set_exception_handler(lambda _loop, ctx: errors.append(ctx))
        server = asyncio.create_task(control_socket.serve(path, handler))
        while not path.exists():
            await asyncio.sleep(0.01)
        big = await asyncio.to_thread(_exchange, path, b"status " + b"x" * 200_000 + b"\n")
        bad = await asyncio.to_thread(
            _exchange, path, b"\xff\xfe\n\ngoto 1 2\nfly\nstop\nstatus\navoidance on")
        ok = await asyncio.to_thread(control_socket.request, path, ["status"])
        server.cancel()
        try:
            await server
        except asyncio.CancelledError:
            pass
        return big, bad, ok, errors

    big, bad, ok, errors = asyncio.run(main())
    assert big == [{"ok": False, "error": f"request longer than {control_socket.MAX_LINE} bytes"}]
    assert [r["ok"] for r in bad] == [False, False, False, False, False, True, True]
    assert "UTF-8" in bad[0]["error"] and "empty" in bad[1]["error"]
    assert "usage: goto" in bad[2]["error"] and "unknown command 'fly'" in bad[3]["error"]
    assert bad[4]["error"] == "internal error (RuntimeError)"
    assert ok == {"ok": True, "cmd": "status"}
    assert seen == ["status", "avoidance", "status"]  # the oversized line never reached it
    assert errors == []  # no unhandled exception in the event loop
    assert not path.exists()
