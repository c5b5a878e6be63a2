"""Keep C libraries' prints (acados: "QP solver returned error status 3 ...") off stdout.

acados reports a failed QP with ``printf`` from inside the solve, on the process's fd 1, where it
interleaves with the tools' tables and the daemon's own output. The solver's status code already
reaches the controller, so these lines carry nothing new; they go to the structured log as a
count and the last status instead.

How (once per process, :func:`install`): Python's ``sys.stdout`` moves to a duplicate of the
original fd 1, so everything Python prints still reaches the terminal directly and in order; fd 1
itself becomes a pipe that a thread drains. C-level lines matching :data:`SOLVER_LINE` are
counted and logged (the first few, then every ``log_every``-th); any other line (another C
library, a child process that inherited fd 1) is passed on to the real stdout unchanged.
libc's ``stdout`` is made line-buffered, and after a failed solve the backend calls
:meth:`CStdoutCapture.flush` (one ``fflush``), so a line is counted when it is printed. A
successful solve costs nothing: no system call is added to the 100 Hz path.

There is one fd 1 per process, hence one capture (module-level ``_CAPTURE``). It is installed only
when ``sys.stdout`` is still the interpreter's own (``sys.__stdout__``): a caller that redirected
stdout (a test harness, an embedding program) keeps what it set up.
"""
from __future__ import annotations

import atexit
import ctypes
import io
import logging
import os
import re
import sys
import threading
from dataclasses import dataclass

log = logging.getLogger("colpred.control")

SOLVER_LINE = re.compile(rb"QP solver returned error status (\d+)|SQP.*status (\d+)")


@dataclass
class CaptureStats:
    solver_lines: int = 0
    last_status: int | None = None
    last_line: str = ""
    passed_on: int = 0  # other lines, forwarded to stdout


class CStdoutCapture:
    def __init__(self, log_every: int = 100, log_first: int = 3) -> None:
        self.stats = CaptureStats()
        self.log_every, self.log_first = log_every, log_first
        self._lock = threading.Lock()
        self._libc = None
        self._c_stdout = None
        self._real_fd = -1
        self._thread: threading.Thread | None = None
        self._held_blank = b""  # drain thread only

    # -- setup ------------------------------------------------------------------------------
    def start(self) -> None:
        sys.stdout.flush()
        self._libc = ctypes.CDLL(None)
        try:
            self._c_stdout = ctypes.c_void_p.in_dll(self._libc, "stdout")
        except ValueError:
            self._c_stdout = None
        self.flush()
        self._real_fd = os.dup(1)
        r, w = os.pipe()
        os.set_inheritable(self._real_fd, False)
        os.dup2(w, 1)  # fd 1 (C code, children) -> the pipe
        os.close(w)
        old = sys.stdout
        sys.stdout = io.TextIOWrapper(
            os.fdopen(self._real_fd, "wb", buffering=0, closefd=False),
            encoding=getattr(old, "encoding", None) or "utf-8",
            errors=getattr(old, "errors", None) or "strict",
            line_buffering=bool(getattr(old, "line_buffering", False)), write_through=True)
        if self._c_stdout is not None:  # line-buffered: each printf line reaches the pipe
            self._libc.setvbuf(self._c_stdout, None, 1, 0)  # _IOLBF
        self._read_fd = r
        self._thread = threading.Thread(target=self._drain, args=(r,), name="c-stdout",
                                        daemon=True)
        self._thread.start()

    def flush(self) -> None:
        """Push what libc still buffers into the pipe (after a failed solve; cheap)."""
        if self._libc is not None:
            self._libc.fflush(self._c_stdout)

    def settle(self, timeout: float = 0.5) -> None:
        """Flush, then wait (bounded) until the drain thread has read everything written."""
        import fcntl
        import termios
        import time

        self.flush()
        t_end = time.monotonic() + timeout
        buf = ctypes.c_int(0)
        while time.monotonic() < t_end:
            try:
                fcntl.ioctl(self._read_fd, termios.FIONREAD, buf)
            except OSError:
                return
            if buf.value == 0:
                time.sleep(0.005)  # the last chunk read is being handled
                return
            time.sleep(0.002)

    # -- the drain thread -------------------------------------------------------------------
    def _drain(self, fd: int) -> None:
        pending = b""
        while True:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                break
            if not chunk:
                break
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for line in lines:
                self._line(line + b"\n")
        if pending:
            self._line(pending)
        if self._held_blank:
            self._pass_on(self._held_blank)
        os.close(fd)

    def _line(self, line: bytes) -> None:
        # acados starts each message with a newline: hold an empty line until the next one
        # shows whether it belongs to a solver message (dropped) or to someone else's output
        held, self._held_blank = self._held_blank, b""
        if not line.strip() and line:
            if held:
                self._pass_on(held)
            self._held_blank = line
            return
        m = SOLVER_LINE.search(line)
        if m is None:
            if held:
                self._pass_on(held)
            self._pass_on(line)
            return
        status = int(m.group(1) or m.group(2))
        text = line.decode("utf-8", "replace").strip()
        with self._lock:
            s = self.stats
            s.solver_lines += 1
            s.last_status, s.last_line = status, text
            n = s.solver_lines
        if n <= self.log_first or n % self.log_every == 0:
            log.warning("event=solver_c_output count=%d last_status=%d line=%r", n, status, text)

    def _pass_on(self, line: bytes) -> None:
        with self._lock:
            self.stats.passed_on += 1
        try:
            os.write(self._real_fd, line)
        except OSError:
            pass

    def snapshot(self) -> CaptureStats:
        with self._lock:
            return CaptureStats(**vars(self.stats))


_CAPTURE: CStdoutCapture | None = None
_REPORTED = False
_INSTALL_LOCK = threading.Lock()


def install() -> CStdoutCapture | None:
    """Start the process's capture (idempotent); None if stdout was redirected by someone else."""
    global _CAPTURE
    with _INSTALL_LOCK:
        if _CAPTURE is None:
            if sys.stdout is not sys.__stdout__ or sys.__stdout__ is None:
                return None
            try:
                sys.__stdout__.fileno()
            except (AttributeError, OSError, ValueError):
                return None
            cap = CStdoutCapture()
            cap.start()
            _CAPTURE = cap
            atexit.register(report)  # tools end normally; the daemon calls report() itself
        return _CAPTURE


def installed() -> CStdoutCapture | None:
    return _CAPTURE


def report() -> None:
    """Log the totals once (at the end of a run; flushes libc first)."""
    global _REPORTED
    cap = _CAPTURE
    if cap is None or _REPORTED:
        return
    _REPORTED = True
    cap.settle()
    s = cap.snapshot()
    if s.solver_lines:
        log.warning("event=solver_c_output_total count=%d last_status=%s", s.solver_lines,
                    s.last_status)


__all__ = ["CStdoutCapture", "CaptureStats", "SOLVER_LINE", "install", "installed", "report"]
