"""Clock, slots, pose history, failsafe gate: unit tests (no I/O)."""
from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from colpred_daemon.config.mission import FailsafeConfig, LimitsConfig
from colpred_daemon.geometry import quat_from_euler
from colpred_daemon.runtime.clock import SimClock, WallClock
from colpred_daemon.runtime.failsafe import SolverGate, clamp, stale_reason
from colpred_daemon.runtime.pose_history import PoseHistory, PoseSample, slerp
from colpred_daemon.runtime.slots import Slot
from colpred_daemon.vehicle.base import VelocitySetpoint
from runtime_doubles import Cmd


def test_slot_latest_value_seq_and_never_blocks():
    s: Slot[int] = Slot("x")
    assert s.latest() is None
    for i in range(1000):  # a writer far faster than any reader: no queue grows
        s.put(i, stamp=i * 0.1)
    it = s.latest()
    assert (it.value, it.seq) == (999, 1000) and it.stamp == pytest.approx(99.9)
    assert len(s._waiters) == 0


def test_slot_wait_newer_wakes_reader_with_newest():
    async def main():
        s: Slot[str] = Slot()
        got = []

        async def reader():
            got.append(await s.wait_newer(0))

        t = asyncio.create_task(reader())
        await asyncio.sleep(0)
        s.put("a", 1.0)
        s.put("b", 2.0)  # reader has not run yet: it must see the newest
        await t
        return got[0]

    it = asyncio.run(main())
    assert it.value == "b" and it.seq == 2


def test_simclock_wakes_in_deadline_order_and_is_deterministic():
    async def main():
        clock = SimClock()
        log = []

        async def sleeper(name, t):
            await clock.sleep_until(t)
            log.append((name, clock.now()))

        tasks = [asyncio.create_task(sleeper(n, t)) for n, t in
                 (("c", 0.3), ("a", 0.1), ("b", 0.2), ("a2", 0.1))]
        await clock.advance_to(0.25)
        assert [n for n, _ in log] == ["a", "a2", "b"]
        assert clock.now() == pytest.approx(0.25)
        await clock.advance_to(1.0)
        await asyncio.gather(*tasks)
        return log

    log = asyncio.run(main())
    assert log == [("a", 0.1), ("a2", 0.1), ("b", 0.2), ("c", 0.3)]


def test_simclock_run_blocking_inline_and_run_free():
    async def main():
        clock = SimClock()
        ticks = []

        async def loop():
            for _ in range(100):
                await clock.sleep(0.01)
                ticks.append(await clock.run_blocking(lambda: clock.now()))

        stop = asyncio.Event()
        drv = asyncio.create_task(clock.run_free(stop))
        await loop()
        stop.set()
        drv.cancel()
        return ticks

    ticks = asyncio.run(main())
    assert len(ticks) == 100 and ticks[-1] == pytest.approx(1.0)
    assert np.allclose(np.diff(ticks), 0.01)


def test_wallclock_sleep_until_precision():
    async def main():
        c = WallClock()
        lates = []
        t = c.now()
        for _ in range(50):
            t += 0.005
            await c.sleep_until(t)
            lates.append(c.now() - t)
        c.close()
        return lates

    lates = asyncio.run(main())
    assert min(lates) >= 0.0  # never early
    assert np.percentile(lates, 50) < 0.002


def _sample(t, x, yaw=0.0, vx=1.0):
    return PoseSample(t, np.array([x, 0.0, 1.0]), quat_from_euler(0, 0, yaw), np.array([vx, 0, 0]))


def test_pose_history_interpolates_and_bounds_extrapolation():
    h = PoseHistory(maxlen=8, max_extrapolation=0.05)
    for i in range(10):
        h.add(_sample(i * 0.02, i * 0.02, yaw=i * 0.1))
    assert len(h) == 8  # bounded
    s = h.at(0.15)
    assert s.p[0] == pytest.approx(0.15)
    from colpred_daemon.geometry import quat_to_euler
    assert quat_to_euler(s.q)[2] == pytest.approx(0.75, abs=1e-6)
    assert h.at(0.0) is None  # older than kept
    assert h.at(0.18 + 0.04).p[0] == pytest.approx(0.22)  # extrapolated with velocity
    assert h.at(0.18 + 0.06) is None
    assert not h.add(_sample(0.1, 0.0)) and h.dropped_out_of_order == 1


def test_slerp_shortest_path_and_unit():
    q0, q1 = quat_from_euler(0, 0, 0.1), -quat_from_euler(0, 0, 0.3)
    q = slerp(q0, q1, 0.5)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    from colpred_daemon.geometry import quat_to_euler
    assert quat_to_euler(q)[2] == pytest.approx(0.2, abs=1e-9)


def test_stale_reason_orders_and_ages():
    cfg = FailsafeConfig(depth_max_age_s=0.2, pose_max_age_s=0.1, latent_max_age_s=0.25)
    assert stale_reason(1.0, None, 1.0, 1.0, cfg) == "no_pose"
    assert stale_reason(1.0, 0.95, None, 1.0, cfg) == "no_depth"
    assert stale_reason(1.0, 0.95, 0.9, None, cfg) == "no_latent"
    assert stale_reason(1.0, 0.85, 0.9, 0.9, cfg) == "stale_pose"
    assert stale_reason(1.0, 0.95, 0.75, 0.9, cfg) == "stale_depth"
    assert stale_reason(1.0, 0.95, 0.9, 0.7, cfg) == "stale_latent"
    assert stale_reason(1.0, 0.95, 0.9, 0.8, cfg) is None


def test_clamp_to_limits():
    lim = LimitsConfig(forward_max=2.0, backward_max=0.5, lateral_max=1.0, vertical_max=0.7,
                       yaw_rate_max=0.8)
    c = clamp(VelocitySetpoint(9.0, -5.0, 3.0, -4.0), lim)
    assert (c.forward, c.right, c.down, c.yaw_rate) == (2.0, -1.0, 0.7, -0.8)
    assert clamp(VelocitySetpoint(-3.0, 0, 0, 0), lim).forward == -0.5


def test_solver_gate_zero_on_failure_and_hold_after_k():
    gate = SolverGate(FailsafeConfig(solver_failures_to_hold=3), LimitsConfig())
    v = gate.check(Cmd(forward=1.0))
    assert v.motion and v.reason == "ok"
    for i in range(2):
        v = gate.check(Cmd(status="solver_failed", ok=False, forward=1.0))
        assert not v.motion and v.setpoint.is_zero and not v.hold
    v = gate.check(Cmd(forward=math.nan))
    assert v.reason == "non_finite_command" and v.hold  # third consecutive failure
    v = gate.check(Cmd(forward=0.5))
    assert v.motion and gate.consecutive_failures == 0 and gate.total_failures == 3


_POLICY_PROBE = """
import asyncio, os
from colpred_daemon.runtime.clock import WallClock
flag = os.SCHED_RESET_ON_FORK
def me():
    return os.sched_getscheduler(0) & ~flag, os.sched_getparam(0).sched_priority
async def main():
    c = WallClock(workers=1, background_nice=5)
    ctl = await c.run_blocking(me)
    bg = await c.run_blocking(me, lane="background")
    print(ctl[0], ctl[1], bg[0], bg[1])
asyncio.run(main())
import threading
from colpred_daemon.runtime.threads import promote_library_threads
got, go = [], threading.Event()
t = threading.Thread(target=lambda: (go.wait(), got.append(me())))  # like MAVSDK's I/O thread
t.start()
n = promote_library_threads()
go.set(); t.join()
print(n >= 1, got[0][0], got[0][1])
"""


def test_workers_of_a_realtime_daemon_are_realtime_like_under_systemd():
    """systemd starts the daemon SCHED_FIFO 10 with reset-on-fork, which new threads inherit
    as SCHED_OTHER: the NMPC-step worker must be raised to the loop's priority, background
    workers to a lower real-time one (issue 15: stale depth while another core is busy)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    def fifo_reset_on_fork():
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(10))

    try:
        res = subprocess.run([sys.executable, "-c", _POLICY_PROBE], capture_output=True,
                             text=True, timeout=60, preexec_fn=fifo_reset_on_fork,
                             env=dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1])))
    except subprocess.SubprocessError as e:
        pytest.skip(f"cannot start a SCHED_FIFO process here ({e})")
    assert res.returncode == 0, res.stderr
    workers, library = res.stdout.splitlines()
    ctl_pol, ctl_prio, bg_pol, bg_prio = map(int, workers.split())
    assert (ctl_pol, ctl_prio) == (os.SCHED_FIFO, 10)  # the NMPC step: the loop's priority
    assert (bg_pol, bg_prio) == (os.SCHED_FIFO, 7)  # background: real-time, 1 + 5 // 2 lower
    assert library.split() == ["True", str(os.SCHED_FIFO), "9"]  # a library's thread: loop - 1


def test_slot_newer_future_done_on_put_or_at_once():
    async def main():
        s: Slot[int] = Slot()
        f = s.newer(0)
        assert not f.done()
        s.put(1, 0.0)
        assert f.done()
        assert s.newer(0).done() and not s.newer(1).done()

    asyncio.run(main())


def test_wallclock_wakes_precisely_without_blocking_the_loop():
    """Sleepers wake at their deadline (timerfd) while the loop keeps turning: a task doing
    asyncio.sleep(0) in a loop progresses during the whole wait (the old tick wake-up blocked
    the loop in time.sleep for its last spin_s: a wait shorter than spin_s gave <= 3 turns)."""
    async def main():
        c = WallClock(spin_s=0.002)
        turns, stop = [0], [False]

        async def spinner():
            while not stop[0]:
                turns[0] += 1
                await asyncio.sleep(0)

        task = asyncio.ensure_future(spinner())
        lates, gaps = [], []
        for _ in range(30):
            t = c.now() + 0.0015
            n0 = turns[0]
            await c.tick_until(t)
            lates.append(c.now() - t)
            gaps.append(turns[0] - n0)
        stop[0] = True
        await task
        c.close()
        return lates, gaps

    lates, gaps = asyncio.run(main())
    assert min(lates) >= 0.0  # never early (how late depends on the machine's load)
    assert np.median(gaps) > 10  # the loop ran other work during the waits


def test_sleep_until_or_ends_on_the_future_or_the_deadline():
    async def wall():
        c = WallClock()
        loop = asyncio.get_running_loop()
        f = loop.create_future()
        loop.call_later(0.005, f.set_result, None)
        t0 = c.now()
        woke = await c.sleep_until_or(t0 + 1.0, f)
        early = c.now() - t0
        t1 = c.now()
        timed_out = await c.sleep_until_or(t1 + 0.01, loop.create_future())
        c.close()
        return woke, early, timed_out, c.now() - t1

    woke, early, timed_out, waited = asyncio.run(wall())
    assert woke and early < 0.5
    assert not timed_out and waited >= 0.01

    async def sim():
        c = SimClock()
        loop = asyncio.get_running_loop()
        f = loop.create_future()
        out = []

        async def sleeper():
            out.append((await c.sleep_until_or(1.0, f), c.now()))
            out.append((await c.sleep_until_or(2.0, loop.create_future()), c.now()))

        task = asyncio.ensure_future(sleeper())
        await c.advance_to(0.5)
        f.set_result(None)
        await c.settle()
        assert c.next_deadline() == 2.0  # the first deadline was dropped with its sleep
        await c.advance_to(3.0)
        await task
        return out

    assert asyncio.run(sim()) == [(True, 0.5), (False, 2.0)]
