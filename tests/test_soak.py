"""The soak benchmark, 1 minute: the real daemon process against the fake PX4, engaged on a
looping route, with the same leak/stall checks as the 60-minute run (docs/benchmarks.md)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _may_use_fifo(prio: int) -> bool:
    """Whether a child process may be started SCHED_FIFO ``prio`` here (tried, not guessed)."""
    try:
        subprocess.run(["true"], preexec_fn=lambda: os.sched_setscheduler(
            0, os.SCHED_FIFO, os.sched_param(prio)), check=True, timeout=10)
        return True
    except (OSError, subprocess.SubprocessError):
        return False


@pytest.mark.slow
def test_soak_one_minute_no_leak_no_missed_watchdog(tmp_path):
    out = tmp_path / "soak.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    # As the service runs (SCHED_FIFO 10, systemd unit) where this machine allows it: on a
    # shared, loaded CI box a normal-priority daemon can miss the watchdog for the machine's sake
    rt = ["--rt-priority", "10"] if _may_use_fifo(10) else []
    res = subprocess.run([sys.executable, "-m", "tools.bench", "soak", "--minutes", "1",
                          "--period-s", "10", "--warmup-s", "20", "--workdir", str(tmp_path / "w"),
                          "--json", str(out), *rt], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.exists(), res.stderr[-3000:]
    r = json.loads(out.read_text())
    failed = {k: c for k, c in r["checks"].items() if not c["ok"]}
    assert res.returncode == 0 and not failed, (failed, r["notes"], res.stdout[-2000:])
    assert len(r["rows"]) >= 5
    assert all(row["pets"] >= 8 for row in r["rows"])  # WATCHDOG=1 every second (2 s / 2)
    # it flew the route, goal after goal (a leg that timed out says why in the notes)
    assert sum(row["legs"] for row in r["rows"]) >= 2, (r["notes"], res.stdout[-2000:])
    assert r["rows"][-1]["recording_mb"] > 0.1  # the recording grows while flying
    assert "| min | RSS MB |" in res.stdout and "PASS  no missed watchdog" in res.stdout
