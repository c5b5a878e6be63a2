"""``python -m tools.bench wakeup [--ticks 1000] [--rate-hz 100] [--busy-core CPU] [--repeat 3]
[--config config/mission_dryrun.yaml] [--json out.json]``

The machine's own floor under the control loop's jitter: the daemon's tick wake-up
(``WallClock.tick_until`` on an asyncio loop: the timerfd path, the mission's CPU latency
request) with nothing else in the process, on the same 100 Hz grid and measured with the same
statistics as ``tools.bench pipeline`` (period jitter ``|period - 1/rate|`` and lateness behind
the grid, after one second of warm-up). Run it beside the pipeline benchmark, in the same
minutes and scheduling class (``chrt -f 10``): a late wake-up here is the kernel's or the
hypervisor's, not the daemon's, so the pipeline's jitter can only be judged against it.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .pipeline import WARMUP_S, percentiles, sched_policy  # the pipeline's warm-up and statistics

ROOT = Path(__file__).resolve().parents[2]
LATE_MS = 1.0  # a wake-up this late counts as a stall


async def _ticks(clock: Any, period: float, n: int) -> np.ndarray:
    t0 = clock.now()
    woke = np.empty(n)
    for k in range(n):
        await clock.tick_until(t0 + (k + 1) * period)
        woke[k] = clock.now()
    return woke - t0


def measure(ticks: int, rate_hz: float, spin_s: float = 0.0) -> dict[str, Any]:
    """One run: ``ticks`` wake-ups on a ``rate_hz`` grid; jitter and lateness in ms."""
    from colpred_daemon.runtime.clock import WallClock

    period = 1.0 / rate_hz
    clock = WallClock(workers=1, spin_s=spin_s)
    try:
        woke = asyncio.run(_ticks(clock, period, ticks))
    finally:
        clock.close()
    skip = int(WARMUP_S / period)
    sched = (np.arange(ticks) + 1) * period
    late = (woke - sched)[skip:] * 1e3
    jitter = np.abs(np.diff(woke[skip:]) * 1e3 - period * 1e3)
    return {"jitter_ms": percentiles(jitter), "late_ms": percentiles(late),
            "late_over_1ms": int((late > LATE_MS).sum()), "ticks": ticks}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench wakeup", description=__doc__)
    ap.add_argument("--ticks", type=int, default=1026, help="per run (the pipeline's dry-run: ~1026)")
    ap.add_argument("--rate-hz", type=float, default=None, help="default: the config's nmpc.rate_hz")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "mission_dryrun.yaml")
    ap.add_argument("--busy-core", type=int, metavar="CPU",
                    help="a busy loop (an ordinary process) pinned to this CPU during the runs")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.repeat < 1:
        print("error: --repeat must be >= 1", file=sys.stderr)
        return 2
    from colpred_daemon.config.mission import load_mission

    try:
        cfg = load_mission(a.config, overrides={"log_level": "warning"})
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rate = a.rate_hz or cfg.nmpc.rate_hz
    if not 1.0 <= rate <= 1000.0:
        print(f"error: --rate-hz must be in [1, 1000], got {rate}", file=sys.stderr)
        return 2
    min_ticks = int(WARMUP_S * rate) + 100  # the warm-up, then enough for a p99
    if a.ticks < min_ticks:
        print(f"error: --ticks must be >= {min_ticks} at {rate:g} Hz (one second of warm-up "
              f"+ 100), got {a.ticks}", file=sys.stderr)
        return 2
    from colpred_daemon.runtime.pm_qos import hold_cpu_latency

    from .busy import busy_core

    load0 = os.getloadavg()
    runs = []
    with busy_core(a.busy_core), hold_cpu_latency(cfg.runtime.cpu_latency_qos,
                                                  cfg.runtime.cpu_latency_us):
        for _ in range(a.repeat):
            runs.append(measure(a.ticks, rate, cfg.runtime.spin_s))
    load1 = os.getloadavg()
    print(f"wake-up floor: {a.repeat} x {a.ticks} ticks at {rate:g} Hz, {sched_policy()}, busy core "
          f"{a.busy_core}, load {load0[0]:.1f} -> {load1[0]:.1f}")
    print("| run | jitter p50 / p99 / max ms | late p50 / p99 / max ms | wake-ups > 1 ms late |")
    print("|---|---|---|---|")
    for k, r in enumerate(runs, 1):
        j, lt = r["jitter_ms"], r["late_ms"]
        print(f"| {k} | {j['p50']:.3f} / {j['p99']:.3f} / {j['max']:.2f} | "
              f"{lt['p50']:.3f} / {lt['p99']:.3f} / {lt['max']:.2f} | {r['late_over_1ms']} |")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({
            "benchmark": "wakeup", "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
            "machine": {"cpus": os.cpu_count(), "sched_policy": sched_policy(),
                        "busy_core": a.busy_core, "loadavg_before": load0,
                        "loadavg_after": load1},
            "rate_hz": rate, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
