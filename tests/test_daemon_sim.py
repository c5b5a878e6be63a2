"""The daemon's task graph and every failsafe, on simulated time (SimClock + in-process autopilot
rules), each test run against both fakes: PX4 (OFFBOARD / Hold / COM_OF_LOSS_T) and ArduPilot
Copter (GUIDED / LOITER, BRAKE / GUID_TIMEOUT).

Deterministic and fast: the fake cores (tools.sim.fake_px4.CoreLink over FakePX4Core or
FakeArduCopterCore) stand in for the links + UDP (that path is covered by test_daemon_mavlink.py).
Encoder and controller are the test-only doubles of runtime_doubles.py.
"""
from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.config.loader import merge_mappings, to_plain
from colpred_daemon.geometry import CameraModel, Pose, quat_to_euler
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.runtime.clock import SimClock
from colpred_daemon.runtime.daemon import DISENGAGED, ENGAGED, FAILSAFE, IDLE, Daemon, DaemonParts
from colpred_daemon.sources.mock import Cylinder, MockDepthSource
from runtime_doubles import Cmd, GoalSeeker, MeanEncoder
from tools.sim.fake_ardupilot import FakeArduCopterCore
from tools.sim.fake_px4 import (MAV_CMD_COMPONENT_ARM_DISARM, CoreLink, FakePX4Core,
                                KinematicVehicle)

# Every test takes `autopilot`; the ArduPilot fake's GUID_TIMEOUT is set like PX4's COM_OF_LOSS_T.
pytestmark = pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])

BASE = {
    "vehicle": {"auto_start": True},
    "control": {"enabled": False},
    "recording": {"enabled": False},
    "goal": {"position": [30.0, 0.0, 0.0], "speed": 1.5},
    "failsafe": {"stream_before_offboard_s": 0.2, "solver_failures_to_hold": 5},
}
MOCK_CAM = CameraModel(120, 68, 0.785, 0.442, 5.0)  # small and != model camera: resampled


class RecordingLink(CoreLink):
    """CoreLink that logs every setpoint with its (simulated) send time."""

    def __init__(self, core):
        super().__init__(core)
        self.log: list[tuple[float, Any]] = []

    async def send_velocity(self, sp):
        self.log.append((self._clock.now(), sp))
        await super().send_velocity(sp)


@dataclass
class H:
    daemon: Daemon
    clock: SimClock
    core: FakePX4Core
    link: RecordingLink
    ctrl: GoalSeeker
    src: MockDepthSource
    enc: MeanEncoder
    task: Any = None

    async def until(self, t_end: float, cond=None) -> float:
        while self.clock.now() < t_end:
            await self.clock.advance(0.01)
            if self.task.done():
                self.task.result()
                break
            if cond is not None and cond():
                break
        return self.clock.now()

    def sent_between(self, t0, t1=1e9):
        return [sp for t, sp in self.link.log if t0 <= t < t1]


_merge = merge_mappings  # a test's overrides over BASE, all the way down


def make(autopilot="px4", overrides=None, armed=True, ctrl=None, **src_kw) -> H:
    cfg = mission_from_mapping(_merge(BASE, overrides or {}))
    clock = SimClock()
    vehicle = KinematicVehicle(position=(0.0, 0.0, 1.5))
    core = (FakePX4Core(vehicle, armed=armed) if autopilot == "px4" else
            FakeArduCopterCore(vehicle, armed=armed, guid_timeout=1.0))
    link = RecordingLink(core)
    ctrl = ctrl or GoalSeeker()
    holder: dict[str, Daemon] = {}

    def body_pose():
        s = holder["d"].history.latest()
        return None if s is None else s.pose

    src = MockDepthSource(camera=MOCK_CAM, rate_hz=30.0, cylinders=(Cylinder(40.0, 5.0, 0.5),),
                          body_pose_fn=body_pose, **src_kw)
    enc = MeanEncoder()
    d = Daemon(cfg, DaemonParts(clock, src, link, enc, lambda: ctrl,
                                DepthPreprocessor(cfg.camera.model())))
    holder["d"] = d
    return H(d, clock, core, link, ctrl, src, enc)


def run(h: H, body):
    async def main():
        h.task = asyncio.create_task(h.daemon.run())
        try:
            await body(h)
        finally:  # (a return in here would swallow the body's failed assertions)
            if not h.task.done():
                h.daemon.request_shutdown("test end")
                await h.until(h.clock.now() + 3.0)
            assert h.task.done()
        return h.task.result()

    return asyncio.run(main())


def test_engages_streams_first_and_moves_toward_goal(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(5.0)
        assert h.daemon.state == ENGAGED and h.core.mode == h.core.OFFBOARD_MODE
        # PX4 rule honoured: zero setpoints streamed before the OFFBOARD request was accepted
        t_off = next(t for t, m, why in h.core.mode_log if m == h.core.OFFBOARD_MODE)
        before = h.sent_between(0.0, t_off)
        assert len(before) >= 15 and all(sp.is_zero for sp in before)
        assert h.core.state.p[0] > 3.0  # ~1.5 m/s for ~3.5 s along +x (start heading)
        assert abs(h.core.state.p[1]) < 0.2
        assert h.daemon.goal_world == pytest.approx([30.0, 0.0, 1.5])
        assert not any(c.command == MAV_CMD_COMPONENT_ARM_DISARM for c in h.core.commands)

    assert run(h, body) == 0
    assert h.core.mode == h.core.HOLD_MODE  # left offboard on shutdown (Hold / LOITER)
    assert h.link.log[-1][1].is_zero


def test_no_motion_until_depth_fresh_then_recovers(autopilot):
    h = make(autopilot, {"vehicle": {"auto_start": False}}, paused=True)

    async def body(h):
        await h.until(1.0)
        assert h.daemon.request_start() == "engaging"
        await h.until(3.0)
        assert h.daemon.state == ENGAGED  # engaged (zero stream) but no depth yet
        assert h.link.log and all(sp.is_zero for _, sp in h.link.log)
        assert h.ctrl.steps == 0 and h.daemon.stats.zero_reasons.get("no_depth", 0) > 100
        h.src.paused = False
        t_on = h.clock.now()
        await h.until(5.0)
        first_motion = next(t for t, sp in h.link.log if not sp.is_zero)
        # first frame 1/30 s later, fill+encode inline, next tick: well under 0.1 s
        assert first_motion - t_on < 0.1

    run(h, body)


def test_stale_depth_zeroes_within_max_age_and_recovers(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        assert h.daemon.state == ENGAGED
        h.src.paused = True
        t_stop = h.clock.now()
        last_frame = h.daemon.depth_slot.latest().stamp
        await h.until(4.0)
        first_zero = next(t for t, sp in h.link.log if t > t_stop and sp.is_zero)
        max_age = h.daemon.cfg.failsafe.depth_max_age_s
        assert first_zero - last_frame <= max_age + 0.011  # reaction: max age + one tick
        assert all(sp.is_zero for sp in h.sent_between(first_zero))
        assert h.daemon.state == ENGAGED  # stale data is not a disengage: it recovers
        h.src.paused = False
        t_on = h.clock.now()
        await h.until(5.0)
        assert any(not sp.is_zero for sp in h.sent_between(t_on, t_on + 0.1))

    run(h, body)


def test_stale_pose_zeroes_then_link_timeout_disengages_until_command(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        h.link.telemetry_paused = True
        t0 = h.clock.now()
        await h.until(t0 + 0.3)  # < link_timeout_s (0.5): zeros, still engaged
        first_zero = next(t for t, sp in h.link.log if t > t0 and sp.is_zero)
        assert first_zero - t0 <= h.daemon.cfg.failsafe.pose_max_age_s + 0.03
        assert h.daemon.state == ENGAGED
        h.link.telemetry_paused = False
        await h.until(t0 + 0.6)
        assert any(not sp.is_zero for sp in h.sent_between(t0 + 0.35))  # recovered
        h.link.telemetry_paused = True
        t1 = h.clock.now()
        await h.until(t1 + 1.0)
        assert h.daemon.state == DISENGAGED
        n = len(h.link.log)
        h.link.telemetry_paused = False
        await h.until(t1 + 2.5)
        assert h.daemon.state == DISENGAGED and len(h.link.log) == n  # nothing sent, no re-engage
        h.daemon.request_start()
        await h.until(t1 + 4.0)
        assert h.daemon.state == ENGAGED and any(not sp.is_zero for sp in h.sent_between(t1 + 2.5))

    run(h, body)


def test_link_lost_disengages_and_sends_nothing(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        h.link.link_lost = True
        t0 = h.clock.now()
        await h.until(t0 + 1.0)
        assert h.daemon.state == DISENGAGED
        ev = [e for e in h.daemon.stats.events if e["kind"] == "state" and "link lost" in e["detail"]]
        assert ev and ev[0]["t"] - t0 <= h.daemon.cfg.failsafe.link_timeout_s + 0.06
        before = h.core.setpoints_received
        h.link.link_lost = False
        await h.until(t0 + 3.0)
        assert h.core.setpoints_received == before  # re-engage only on command
        assert h.link.releases == 1  # the stream was ended, once
        # the autopilot's own rule stopped it: PX4 COM_OF_LOSS_T -> Hold, ArduPilot GUID_TIMEOUT
        # -> stop in GUIDED
        assert np.linalg.norm(h.core.state.v) < 1e-9
        why = "offboard_loss" if autopilot == "px4" else "guid_timeout_stop"
        assert any(w == why for _, _, w in h.core.mode_log)

    run(h, body)


def test_solver_failure_zero_then_hold_after_k(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        h.ctrl.fail = True
        t0 = h.clock.now()
        await h.until(t0 + 0.5)
        assert h.daemon.state == FAILSAFE and h.core.mode == h.core.BRAKE_MODE  # Hold / BRAKE
        after = h.sent_between(t0)
        assert after and all(sp.is_zero for sp in after)
        hold_t = next(t for t, m, why in h.core.mode_log if m == h.core.BRAKE_MODE)
        k = h.daemon.cfg.failsafe.solver_failures_to_hold
        assert hold_t - t0 <= (k + 1) * 0.01 + 1e-6
        h.ctrl.fail = False
        await h.until(t0 + 1.5)
        assert h.daemon.state == FAILSAFE  # no automatic re-engage
        h.daemon.request_start()
        await h.until(t0 + 3.0)
        assert h.daemon.state == ENGAGED

    run(h, body)


def test_non_finite_command_never_sent(autopilot):
    h = make(autopilot, {"failsafe": {"solver_failures_to_hold": 1000}})

    async def body(h):
        await h.until(2.5)
        h.ctrl.nan = True
        t0 = h.clock.now()
        await h.until(t0 + 0.5)
        assert all(sp.is_zero and sp.is_finite() for sp in h.sent_between(t0))
        assert h.daemon.stats.zero_reasons.get("non_finite_command", 0) >= 40

    run(h, body)


def test_setpoints_clamped_to_limits(autopilot):
    lim = {"forward_max": 1.0, "lateral_max": 0.3, "vertical_max": 0.2, "yaw_rate_max": 0.4}
    h = make(autopilot, {"limits": lim, "goal": {"speed": 1.0, "position": [5.0, 5.0, 3.0]}},
             ctrl=GoalSeeker(overspeed=10.0))

    async def body(h):
        await h.until(4.0)
        sps = [sp for _, sp in h.link.log]
        assert any(not sp.is_zero for sp in sps)
        assert max(sp.forward for sp in sps) <= 1.0 and max(abs(sp.down) for sp in sps) <= 0.2
        assert max(abs(sp.yaw_rate) for sp in sps) <= 0.4
        assert max(abs(sp.yaw_rate) for sp in sps) == pytest.approx(0.4)  # clamp was active

    run(h, body)


def test_pilot_leaving_offboard_stops_commands_until_start(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        h.core.pilot_set_mode(h.core.PILOT_MODE)
        t0 = h.clock.now()
        await h.until(t0 + 1.5)
        assert h.daemon.state == DISENGAGED
        ev = next(e for e in h.daemon.stats.events if e["kind"] == "state" and "pilot" in e["detail"])
        assert ev["t"] - t0 <= 1.0 + 0.06  # heartbeat period (1 Hz) + supervisor period
        assert h.core.mode == h.core.PILOT_MODE  # the daemon does not fight the pilot
        moving_after = [sp for sp in h.sent_between(ev["t"]) if not sp.is_zero]
        assert not moving_after
        n = len(h.link.log)
        await h.until(t0 + 3.0)
        assert len(h.link.log) == n
        assert h.link.releases == 1  # the stream was ended, no mode requested
        assert [c for c in h.core.commands if c.t > t0] == []

    run(h, body)


def test_never_arms_unless_allowed(autopilot):
    h = make(autopilot, armed=False)

    async def body(h):
        await h.until(3.0)
        assert h.daemon.state == IDLE
        assert not [c for c in h.core.commands if c.command == MAV_CMD_COMPONENT_ARM_DISARM]
        assert any(e["kind"] == "engage_failed" and "allow_arm" in e["detail"]
                   for e in h.daemon.stats.events)
        assert h.core.setpoints_received == 0  # auto start too: armed checked before streaming

    run(h, body)
    h2 = make(autopilot, {"vehicle": {"allow_arm": True}}, armed=False)

    async def body2(h):
        await h.until(3.0)
        assert h.daemon.state == ENGAGED and h.core.armed
        assert len([c for c in h.core.commands if c.command == MAV_CMD_COMPONENT_ARM_DISARM]) == 1

    run(h2, body2)


def test_bad_frames_rejected_and_counted(autopilot):
    h = make(autopilot, bad_every=3)

    async def body(h):
        await h.until(3.0)
        st = h.daemon.stats
        assert st.frames_rejected >= 25 and st.latents >= 50
        assert h.enc.calls == st.latents  # NaN frames never reached the encoder
        assert h.daemon.state == ENGAGED

    run(h, body)


def test_latent_paired_with_pose_at_capture_time(autopilot):
    h = make(autopilot)

    async def body(h):
        await h.until(4.02)  # between frames (30 Hz: the last at 4.0), not on one
        d = h.daemon
        # the controller double keeps (z, camera pose) of every set_image; check the last ones
        # against the true camera pose at the frame's capture stamp (vehicle at 1.5 m/s)
        lat = d.latent_slot.latest()
        z, cam_pose = h.ctrl.images[-1]
        truth = d.history.at(lat.stamp)
        assert np.allclose(cam_pose.p, d.mount.camera_pose(truth.pose).p, atol=1e-6)
        now = d.history.latest()
        assert np.linalg.norm(now.p - truth.p) > 0.005  # pairing with "now" would be wrong

    run(h, body)


def test_goal_reached_zero_velocity(autopilot):
    h = make(autopilot, {"goal": {"position": [2.0, 0.0, 0.0]}})

    async def body(h):
        await h.until(5.0)
        assert h.daemon.goal_reached
        assert np.linalg.norm(h.core.state.p - np.array([2.0, 0, 1.5])) < 0.6
        tail = h.sent_between(4.5)
        assert tail and all(sp.is_zero for sp in tail)

    run(h, body)


def test_inside_the_tolerance_it_flies_on_to_the_goal_then_holds(autopilot):
    # Slow (0.3 m/s: little coasting): stopped at the tolerance's edge it stayed 0.5 m out; now
    # it flies on to within half the tolerance and holds there.
    goal = np.array([1.5, 0.0, 1.5])
    h = make(autopilot, {"goal": {"position": [1.5, 0.0, 0.0], "speed": 0.3}})

    async def body(h):
        await h.until(14.0)
        d = h.daemon
        assert np.linalg.norm(h.core.state.p - goal) < 0.26
        assert d.goal_reached and d.status()["goal_reached"] and d.status()["goal_hold"]
        kinds = [e["kind"] for e in d.stats.events]
        assert kinds.index("goal_reached") < kinds.index("goal_hold")
        tail = h.sent_between(13.0)
        assert tail and all(sp.is_zero for sp in tail)  # held: no turn back toward the goal
        h.core.model.p = h.core.model.p - np.array([1.0, 0.0, 0.0])  # a gust: 1 m back
        await h.until(15.0)
        assert not d.status()["goal_hold"] and h.sent_between(14.5)[-1].forward > 0.1
        await h.until(26.0)
        assert np.linalg.norm(h.core.state.p - goal) < 0.26 and d.status()["goal_hold"]
        assert [e["kind"] for e in d.stats.events].count("goal_hold") == 2

    run(h, body)


def test_same_inputs_same_setpoints(autopilot):
    def once():
        h = make(autopilot)

        async def body(h):
            await h.until(3.0)

        run(h, body)
        return [(round(t, 6), sp) for t, sp in h.link.log]

    assert once() == once()


def test_shutdown_during_slow_controller_build_or_connect(autopilot):
    import threading

    gate = threading.Event()

    class SlowLink(RecordingLink):
        async def connect(self, clock):
            await asyncio.sleep(30)  # an autopilot that never answers

    async def main(h, build_blocks: bool):
        task = asyncio.create_task(h.daemon.run())
        await asyncio.sleep(0.2)
        h.daemon.request_shutdown("SIGTERM")
        return await asyncio.wait_for(task, 2.0)

    # 1) during connect (real event loop time: the link sleeps on asyncio directly)
    h = make(autopilot)
    h.daemon.link = SlowLink(h.core)
    h.daemon.parts.link = h.daemon.link
    assert asyncio.run(main(h, False)) == 0
    assert h.daemon.state == "stopped" and not h.link.log
    # 2) during the solver build (runs in a worker thread on a wall clock)
    from colpred_daemon.runtime.clock import WallClock
    h2 = make(autopilot)
    h2.daemon.clock = h2.daemon.parts.clock = WallClock()
    h2.daemon.parts.controller_factory = lambda: (gate.wait(5), GoalSeeker())[1]
    assert asyncio.run(main(h2, True)) == 0
    assert not h2.daemon.ready
    gate.set()


class WalledInSeeker(GoalSeeker):
    """A controller whose collision field is blocked everywhere in view (a wall right ahead),
    and which therefore holds, as the NMPC does there."""

    def step(self):
        super().step()
        return Cmd()

    def collision_field(self, cfg):
        seeker = self

        class Blocked:
            half_fov = 0.785

            def view(self):
                return seeker.images[-1][1] if seeker.images else None

            def free(self, pts):
                return np.zeros(len(pts), bool)

        return Blocked()


def test_guidance_scans_in_place_when_nothing_is_free_and_reports_it(autopilot):
    """Nothing free in view: the guidance layer turns in place (zero translation, a yaw rate),
    `ctl status` shows the mode and the recording's events the scan. The ray-only layer (planner
    off): with the map planner on, a walled-in view is first an `align` toward the path."""
    h = make(autopilot, {"guidance": {"enabled": True, "planner": False}}, ctrl=WalledInSeeker())

    async def body(h):
        await h.until(5.0)
        assert h.daemon.state == ENGAGED
        st = h.daemon.status()["guidance"]
        assert st["enabled"] and st["mode"] == "scan" and st["scans"] >= 1
        events = h.daemon.stats.events
        assert any(e["kind"] == "guidance_scan" for e in events)
        # the NMPC first gets start_grace_s (2 s) to get going: the scan begins after it
        t_engaged = next(t for t, m, why in h.core.mode_log if m == h.core.OFFBOARD_MODE)
        assert not h.sent_between(0.0, t_engaged + 1.9) or all(
            abs(sp.yaw_rate) < 0.5 for sp in h.sent_between(0.0, t_engaged + 1.9))
        sent = h.sent_between(4.0, 5.0)
        assert sent and all(sp.forward == 0 and sp.right == 0 and sp.down == 0 for sp in sent)
        assert all(abs(sp.yaw_rate) > 0.5 for sp in sent)

    assert run(h, body) == 0


class ProfiledSeeker(GoalSeeker):
    """A controller that keeps each image's horizon profile (guidance field: depth) as
    NeuralNMPC does, in the image field the layer's depth field reads."""

    def __init__(self) -> None:
        super().__init__()
        self.profiles: list = []

    def set_image(self, z, camera_pose, profile=None) -> None:
        super().set_image(z, camera_pose)
        self.profiles.append(profile)

    @property
    def image_pose(self):
        return self.images[-1][1] if self.images else None

    def image_field(self):
        if not self.images:
            return None
        return SimpleNamespace(c0=self.images[-1][1], profile=self.profiles[-1])


def test_guidance_depth_field_gets_each_frames_measured_profile(autopilot):
    """``guidance.field: depth``: the layer looks at the depth field, and every image reaches
    the controller with its frame's profile (the mock camera's pillar, 40 m off, is beyond
    range: every column far)."""
    from colpred_daemon.control.guidance import DepthField

    ctrl = ProfiledSeeker()
    h = make(autopilot, {"guidance": {"enabled": True, "field": "depth"}}, ctrl=ctrl)

    async def body(h):
        await h.until(2.0)
        assert isinstance(h.daemon.guidance.field, DepthField)
        assert h.daemon.status()["guidance"]["enabled"]

    assert run(h, body) == 0
    assert ctrl.profiles and all(p is not None for p in ctrl.profiles)
    width = h.daemon.parts.preprocessor.camera.width  # on the model camera (resampled)
    assert all(p.z.shape == (width,) and p.far.all() for p in ctrl.profiles)
    plain = ProfiledSeeker()
    run(make(autopilot, {"guidance": {"enabled": True}}, ctrl=plain), lambda h: h.until(1.0))
    assert plain.images and not any(plain.profiles)  # the network's field: no profile made


def test_guidance_off_by_default_and_without_a_field(autopilot):
    assert make(autopilot).daemon.guidance is None
    h = make(autopilot, {"guidance": {"enabled": True}})

    async def body(h):
        await h.until(1.0)
        assert h.daemon.status()["guidance"] == {"enabled": False}
        assert any(e["kind"] == "guidance_unavailable" for e in h.daemon.stats.events)

    assert run(h, body) == 0


@dataclass
class PreparingSeeker(GoalSeeker):
    """GoalSeeker with a split-RTI preparation hook: counts the calls and when they ran."""

    prepared: list = field(default_factory=list)
    clock: Any = None

    def prepare(self) -> bool:
        self.prepared.append(self.clock.now())
        return True


def _grid(h: H, t: float) -> bool:
    """Whether ``t`` is a 100 Hz grid tick of this run's control loop."""
    k = (t - h.daemon.stats.first_tick) / h.daemon.period
    return abs(k - round(k)) < 1e-6


def test_new_latent_is_solved_on_arrival_not_at_the_next_tick(autopilot):
    """The mock camera's 30 Hz frames land between the 100 Hz ticks; a latent that lands more
    than the guard (3 ms) before the next tick gets its own solve at once, the others wait for
    that tick. On simulated time compute is instant: the frame -> setpoint latency is 0 for the
    former and at most the guard for the latter (it was up to a period before)."""
    from colpred_daemon.runtime.daemon import LATENT_SOLVE_GUARD_S

    h = make(autopilot)

    async def body(h):
        await h.until(4.0)
        st = h.daemon.stats
        assert h.daemon.state == ENGAGED and st.latent_solves > 30
        lat = st.frame_latency_ms.values()[1:]  # the first: an image held before engaging
        assert lat.size > 60 and lat.max() <= LATENT_SOLVE_GUARD_S * 1e3 + 1e-6
        assert np.count_nonzero(lat < 1e-6) >= st.latent_solves - 1
        off_grid = [t for t, sp in h.link.log if not _grid(h, t)]
        assert len(off_grid) > 30 and all(not sp.is_zero for t, sp in h.link.log if t in off_grid)
        assert all(abs(t * 30 - round(t * 30)) < 1e-6 for t in off_grid)  # at frame arrivals
        # the grid is unchanged: 100 Hz, on schedule
        assert st.overruns == 0 and abs(st.ticks / (st.last_tick - st.first_tick) - 100) < 1

    run(h, body)


def test_solve_on_arrival_never_sends_from_stale_inputs(autopilot):
    """With the pose stale, a latent's arrival sends nothing: only the grid ticks send, zeros."""
    h = make(autopilot)

    async def body(h):
        await h.until(3.0)
        h.link.telemetry_paused = True
        t0 = h.clock.now()
        solves = h.daemon.stats.latent_solves
        await h.until(t0 + 0.4)  # < link_timeout_s (0.5): still engaged, pose stale
        t_stale = t0 + h.daemon.cfg.failsafe.pose_max_age_s + 0.011
        after = [(t, sp) for t, sp in h.link.log if t > t_stale]
        assert after and all(sp.is_zero and _grid(h, t) for t, sp in after)
        assert h.daemon.stats.latent_solves - solves <= 2  # at most those before the age ran out
        assert h.daemon.state == ENGAGED

    run(h, body)


def test_split_rti_prepares_after_each_command_and_runs_deterministically(autopilot):
    """prepare() follows every command, except a solve on arrival too close to the next tick;
    two runs give the same setpoint stream (times and values)."""
    from colpred_daemon.runtime.daemon import PREPARE_GUARD_S

    logs = []
    for _ in range(2):
        ctrl = PreparingSeeker()
        h = make(autopilot, ctrl=ctrl)
        ctrl.clock = h.clock

        async def body(h):
            await h.until(3.0)

        run(h, body)
        assert ctrl.steps > 200
        skipped = ctrl.steps - len(ctrl.prepared)
        assert 0 <= skipped <= h.daemon.stats.latent_solves
        # a preparation never runs within the guard before a tick after a solve on arrival
        late = [t for t in ctrl.prepared if not _grid(h, t)
                and h.daemon.period - ((t - h.daemon.stats.first_tick) % h.daemon.period)
                <= PREPARE_GUARD_S - 1e-9]
        assert not late
        logs.append([(round(t, 9), sp) for t, sp in h.link.log])
    assert logs[0] == logs[1]


def test_the_gil_switch_interval_comes_from_the_config(autopilot):
    import sys

    before = sys.getswitchinterval()
    h = make(autopilot, overrides={"runtime": {"gil_switch_interval_s": 0.0002}})
    seen = {}

    async def body(h):
        await h.until(0.5)
        seen["interval"] = sys.getswitchinterval()

    try:
        run(h, body)
    finally:
        sys.setswitchinterval(before)
    assert seen["interval"] == pytest.approx(0.0002)
    with pytest.raises(ValueError, match="gil_switch_interval_s"):
        mission_from_mapping(_merge(BASE, {"runtime": {"gil_switch_interval_s": 0.05}}))


def test_status_counts_the_frames_the_near_field_guard_acted_on(autopilot):
    import numpy as np

    h = make(autopilot)

    async def body(h):
        await h.until(1.0)
        assert h.daemon.status()["frames_near_guarded"] is None  # no minimum range: no guard
        guarded = DepthPreprocessor(h.daemon.parts.preprocessor.camera, min_range_m=0.4)
        wall = np.full(guarded.camera.shape, 0.42, np.float32)
        wall[75:195, 160:320] = 0.0  # a surface continuing into the minimum range
        guarded.process_array(wall)
        h.daemon.parts.preprocessor = guarded
        assert h.daemon.status()["frames_near_guarded"] == 1

    run(h, body)


class ScriptedDepth:
    """A depth source that delivers the given (capture time, image) frames, then ends."""

    def __init__(self, camera: CameraModel, items: list[tuple[float, np.ndarray]]) -> None:
        from colpred_daemon.sources.base import Intrinsics

        self.intr = Intrinsics.from_camera(camera)
        self.items = items

    def frames(self, clock):
        return self._gen(clock)

    async def _gen(self, clock):
        from colpred_daemon.sources.base import DepthFrame

        for seq, (t, depth) in enumerate(self.items, 1):
            await clock.sleep_until(t)
            yield DepthFrame(depth, t, seq, self.intr)


class MinEncoder(MeanEncoder):
    """MeanEncoder that keeps the nearest (smallest) normalized depth of every image it encodes."""

    def __init__(self) -> None:
        super().__init__()
        self.mins: list[float] = []

    def encode(self, depth):
        self.mins.append(float(depth.min()))
        return super().encode(depth)


def test_a_gap_in_the_depth_stream_clears_the_near_field_guards_memory(autopilot):
    """A blind frame right after a near one reads the minimum range (near_field.py), also after a
    gap within the depth freshness limit (0.2 s); after a longer gap (a camera that stopped, a
    reconnect) the near frame before it is the old stream's, and the blind frame reads free."""
    h = make(autopilot, overrides={"vehicle": {"auto_start": False}})
    cam = h.daemon.cfg.camera.model()
    pre = DepthPreprocessor(cam, min_range_m=0.4)
    near = np.full(cam.shape, 3.0, np.float32)
    near[:, 100:380] = 0.5  # a wall half a metre ahead over most of the view: within the band
    blind = np.zeros(cam.shape, np.float32)
    f = 1.0 / 30.0
    script = [(0.1, near), (0.1 + f, blind),            # the next frame: guarded
              (0.2, near), (0.2 + 0.15, blind),         # 0.15 s later (< 0.2 s): guarded
              (0.5, near), (0.5 + 0.5, blind),          # 0.5 s later: a new stream, not guarded
              (1.0 + f, blind)]                         # and nothing near before it since
    h.daemon.parts.depth_source = ScriptedDepth(cam, script)
    h.daemon.parts.preprocessor = pre
    h.daemon.parts.encoder = enc = MinEncoder()

    async def body(h):
        await h.until(1.3, lambda: len(enc.mins) == len(script))
        assert len(enc.mins) == len(script) == h.daemon.stats.latents
        blind_mins = [m for m, (_, d) in zip(enc.mins, script) if d is blind]
        guarded = 0.4 / cam.d_max
        assert blind_mins == [pytest.approx(guarded, abs=1e-3)] * 2 + [1.0, 1.0]
        assert pre.near_guard.guarded_frames == 2

    run(h, body)


@dataclass
class RestsWithTheGoalBehind(GoalSeeker):
    """The NMPC's KKT point at rest: slower than 0.1 m/s with the goal more than pi/2 off the
    heading, the zero command (tests/test_guidance.py measures it on the real solver)."""

    def step(self):
        cmd = super().step()
        d = self.goal - self.x[:3]
        _, _, yaw = quat_to_euler(self.x[3:7])
        if self.x[7] < 0.1 and abs(math.remainder(math.atan2(d[1], d[0]) - yaw, math.tau)) > math.pi / 2:
            return Cmd()
        return cmd


@pytest.mark.parametrize("face_goal", [True, False])
def test_a_goal_behind_at_rest_is_turned_to_then_flown_to_without_the_layer(autopilot, face_goal):
    # The soak's route: after a 90-degree corner reached slightly yawed, the next leg's goal lay
    # behind the vehicle at rest, and the NMPC alone hovered until the leg timed out.
    h = make(autopilot, {"goal": {"position": [-4.0, 0.5, 0.0]},
                         "guidance": {"enabled": False, "face_goal": face_goal}},
             ctrl=RestsWithTheGoalBehind())

    async def body(h):
        await h.until(12.0)
        d = h.daemon
        if not face_goal:  # the failure this rule mends: at rest, zero setpoints, forever
            assert np.linalg.norm(h.core.state.p[:2]) < 0.1 and not d.goal_reached
            return
        assert d.goal_reached
        assert np.linalg.norm(h.core.state.p[:2] - np.array([-4.0, 0.5])) < 0.6
        moving = [sp for sp in h.sent_between(0.0) if not sp.is_zero]
        turn = moving[:next(i for i, sp in enumerate(moving) if sp.forward > 0.0)]
        # first a turn in place (zero translation) at the layer's rate, to the left (FRD:
        # negative), the goal being behind on the left; 170 deg at 1.8 rad/s: about 1.6 s
        assert len(turn) >= 100 and all(sp.right == 0.0 and sp.down == 0.0 for sp in turn)
        assert turn[0].yaw_rate == pytest.approx(-1.8)
        assert all(sp.yaw_rate < 0 for sp in turn)

    run(h, body)
