"""C-level solver prints (acados' printf on fd 1) go to the log as a count, never to stdout."""
from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from colpred_daemon.control import c_stdout

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(r"""
    import ctypes, logging, os, sys
    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(message)s")
    from colpred_daemon.control import c_stdout
    cap = c_stdout.install()
    assert cap is not None and c_stdout.install() is cap  # once per process
    libc = ctypes.CDLL(None)
    print("table row 1")
    libc.printf(b"\nQP solver returned error status 3 in SQP iteration 1, QP iteration 12.\n")
    cap.flush()  # what the backend does after a failed solve
    os.write(1, b"\nSQP_RTI: QP solver returned error status 4 QP iteration 7.\n")
    libc.printf(b"some other C library line\n\nand its next line\n")
    print("table row 2")
    c_stdout.report()
    s = cap.snapshot()
    print(f"counted {s.solver_lines} last {s.last_status} passed {s.passed_on}")
""")


def test_c_level_solver_lines_are_counted_not_printed():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         timeout=60, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert res.returncode == 0, res.stderr
    out = res.stdout.splitlines()
    assert "QP solver" not in res.stdout
    assert out[0] == "table row 1" and "table row 2" in out  # Python's prints, in order
    assert "some other C library line" in out  # other C output is passed on, not swallowed
    assert out[-1] == "counted 2 last 4 passed 3"  # the other lines, their blank line too
    assert "and its next line" in out
    assert out.count("") == 1  # acados' leading newlines are dropped with their lines
    assert "event=solver_c_output count=1 last_status=3" in res.stderr
    assert "event=solver_c_output_total count=2 last_status=4" in res.stderr


def test_not_installed_over_someone_elses_stdout(monkeypatch):
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    if c_stdout.installed() is None:
        assert c_stdout.install() is None
        assert c_stdout.installed() is None
