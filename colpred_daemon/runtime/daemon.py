"""The daemon: one asyncio program, tasks coupled only through latest-value slots.

Composition (every part injectable; see docs/architecture.md "Daemon composition")::

    Daemon(mission, DaemonParts(clock, depth_source, link, encoder, controller_factory,
                                preprocessor, pose_source=None, recorder=None, notifier=None))

Tasks (one ``asyncio.TaskGroup``; any task failing cancels the others, then shutdown runs):

* ``capture``    depth source -> ``depth`` slot (+ recorder)
* ``pose``       pose source, or the link's telemetry -> pose history + ``pose`` slot
* ``perception`` newest depth frame -> hole filling + encoder, off the loop -> ``latent`` slot
                 (stamp = the frame's capture time)
* ``control``    100 Hz on the clock: pair the newest latent with the pose interpolated at its
                 capture time, gate on freshness, NMPC step off the loop, check + clamp ->
                 ``setpoint`` slot; pets the systemd watchdog
* ``offboard``   sends each new setpoint while engaged (zero while engaging), nothing otherwise
* ``supervisor`` 20 Hz: flight mode / link watch, auto start, status
* ``socket``     local control (optional)

Offboard state machine: IDLE -start-> ENGAGING (armed checked first, arm only if allowed, then
stream zeros, request OFFBOARD) -> ENGAGED; pilot leaves offboard / link lost -> DISENGAGED;
K solver failures -> FAILSAFE (Hold requested); DISENGAGED/FAILSAFE/IDLE re-engage only on a start
command. Leaving ENGAGED or ENGAGING always ends our setpoint stream (one zero, then
``link.release()``), so the autopilot is never held by a stream we no longer control.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from ..config.mission import MissionConfig
from ..control.guidance import DepthField, Guidance, NetworkField, Reference
from ..control.guidance.step import guided_step
from ..geometry import CameraMount, Pose, quat_to_euler
from ..perception.filling import DepthPreprocessor
from ..perception.profile import DepthProfile, depth_profile
from ..sources.base import DepthFrame, DepthSource, PoseSource
from ..vehicle.base import ZERO, LinkError, VehicleLink, VelocitySetpoint
from . import control_socket
from ..timebase import Clock
from .failsafe import SolverGate, Verdict, stale_reason
from .notify import Notifier
from .pose_history import PoseHistory, PoseSample
from .slots import Slot
from .stats import RunStats
from .threads import promote_library_threads

log = logging.getLogger("colpred.daemon")

IDLE, ENGAGING, ENGAGED, DISENGAGED, FAILSAFE, STOPPED = (
    "idle", "engaging", "engaged", "disengaged", "failsafe", "stopped")
# A latent landing within this of the next grid tick waits for that tick (a full step started
# then, 1-2 ms, would delay the tick); earlier ones are solved with at once.
LATENT_SOLVE_GUARD_S = 0.003
# Split RTI: no preparation after a latent's solve this close to the next tick (1-2 ms of work,
# seen from the loop, that the tick would wait for); that tick then runs a full iteration.
PREPARE_GUARD_S = 0.004
# Arrival (Daemon._arrival): inside goal.tolerance_m the NMPC flies on toward the goal; the
# daemon holds (zero setpoints) once within ARRIVAL_SETTLE_M of it, or once it has passed its
# closest approach (by ARRIVAL_PASSED_M, above the odometry's centimetre noise) after coming
# within ARRIVAL_THROUGH_SHARE of the tolerance; after a pass farther out the NMPC goes on.
ARRIVAL_SETTLE_M = 0.05
ARRIVAL_PASSED_M = 0.05
ARRIVAL_THROUGH_SHARE = 0.5


class EncoderLike(Protocol):
    def encode(self, depth: np.ndarray) -> np.ndarray: ...


class ControllerLike(Protocol):
    def set_image(self, z: np.ndarray, camera_pose: Pose) -> None: ...
    # (NeuralNMPC also takes ``profile=``: the image's depth profile, for the guidance layer)

    def set_state(self, x: np.ndarray) -> None: ...

    def set_goal(self, p_goal: np.ndarray, speed: float) -> None: ...

    def set_avoidance(self, on: bool) -> None: ...

    def step(self) -> Any: ...


@dataclass
class DaemonParts:
    """What a daemon is made of. Production: WallClock, RealSense/replay source, MavsdkLink;
    lockstep simulation: SimClock, a simulated camera, an in-process link."""

    clock: Clock
    depth_source: DepthSource
    link: VehicleLink
    encoder: EncoderLike
    controller_factory: Callable[[], ControllerLike]
    preprocessor: DepthPreprocessor
    pose_source: PoseSource | None = None  # None: poses come from the link's telemetry
    recorder: Any = None  # colpred_daemon.recording.Recorder or None
    notifier: Notifier | None = None
    exit_when_source_ends: bool = False  # dry-run: the replay ending ends the run


@dataclass(frozen=True)
class Latent:
    z: np.ndarray
    frame_seq: int
    fill_ms: float
    encode_ms: float
    profile: DepthProfile | None = None  # the frame's horizon profile (guidance.field: depth)


@dataclass(frozen=True)
class SetpointOut:
    setpoint: VelocitySetpoint
    motion: bool
    reason: str


class _StopRequested(Exception):
    pass


class Daemon:
    def __init__(self, mission: MissionConfig, parts: DaemonParts,
                 mount: CameraMount | None = None) -> None:
        self.cfg = mission
        self.parts = parts
        self.clock = parts.clock
        self.link = parts.link
        self.mount = mount or mission.camera.mount()
        self.period = 1.0 / mission.rate_hz
        self.depth_slot: Slot[DepthFrame] = Slot("depth")
        self.latent_slot: Slot[Latent] = Slot("latent")
        self.pose_slot: Slot[PoseSample] = Slot("pose")
        self.setpoint_slot: Slot[SetpointOut] = Slot("setpoint")
        self.history = PoseHistory()
        self.gate = SolverGate(mission.failsafe, mission.limits)
        self.stats = RunStats(nominal_period=self.period)
        self.state = IDLE
        self.controller: ControllerLike | None = None
        self.goal_rel = np.array(mission.goal.position, float)
        self.goal_world: np.ndarray | None = None
        self.start_pose: PoseSample | None = None
        self._reset_arrival()
        self.avoidance = True
        self.guidance: Guidance | None = None  # built with the controller (guidance.enabled)
        self._image_stamp: float | None = None  # capture time of the image the NMPC holds
        self._latent_seq_used = 0
        self._pending_latency: float | None = None
        self._latent_landed: float | None = None  # when the latent the NMPC holds was put
        self._landed: tuple[int, float] = (0, 0.0)  # (latent slot seq, time it was put)
        self._prepare: Callable[[], Any] | None = None  # the controller's split-RTI preparation
        self._engaged_at = -math.inf
        self._auto_started = False
        self._stop = asyncio.Event()
        self._engage_task: asyncio.Task | None = None
        self._streaming = False  # the offboard task may send (set once engaging checks passed)
        self._exit_reason = ""
        self.ready = False

    # -- events / logging -----------------------------------------------------------------------
    def event(self, kind: str, detail: str = "", level: int = logging.WARNING) -> None:
        t = self.clock.now()
        self.stats.events.append({"t": t, "kind": kind, "detail": detail})
        if len(self.stats.events) > 10_000:
            del self.stats.events[:1000]
        log.log(level, "event=%s state=%s %s", kind, self.state, detail)
        if self.parts.recorder is not None:
            self.parts.recorder.event(t, kind, detail)

    def _set_state(self, new: str, why: str) -> None:
        if new != self.state:
            old, self.state = self.state, new
            self.event("state", f"{old}->{new} ({why})", logging.INFO)

    # -- public API (control socket, simulator, tests) ------------------------------------------
    def request_shutdown(self, why: str = "signal") -> None:
        self._exit_reason = why
        self._stop.set()

    def request_start(self) -> str:
        """Begin engaging; ValueError (the `ctl` reply) if the vehicle refuses it already."""
        if self.state in (ENGAGED, ENGAGING):
            return f"already {self.state}"
        refusal = self._arm_refusal()
        if refusal is not None:
            self.event("engage_failed", refusal)
            raise ValueError(refusal)
        self._engage_task = asyncio.get_running_loop().create_task(self._engage("command"))
        return "engaging"

    def _arm_refusal(self) -> str | None:
        """Why engaging must not even start: a disarmed vehicle we may not arm."""
        vs = self.link.status()
        if vs.armed_stamp is not None and not vs.armed and not self.cfg.vehicle.allow_arm:
            return "vehicle is disarmed and vehicle.allow_arm is false"
        return None

    async def request_stop(self) -> str:
        if self.state not in (ENGAGED, ENGAGING):
            return f"not engaged ({self.state})"
        await self._leave(IDLE, "stop command", stop=True)
        return "stopped"

    def set_goal_relative(self, xyz: Any) -> None:
        self.goal_rel = np.array(xyz, float)
        self._reset_arrival()
        if self.start_pose is not None:
            self._apply_goal()

    def set_avoidance(self, on: bool) -> None:
        self.avoidance = bool(on)
        if self.controller is not None:
            self.controller.set_avoidance(self.avoidance)
        self.event("avoidance", "on" if on else "off", logging.INFO)

    def status(self) -> dict[str, Any]:
        now = self.clock.now()

        def age(slot: Slot) -> float | None:
            it = slot.latest()
            return None if it is None else round(now - it.stamp, 4)

        vs = self.link.status()
        s = self.stats
        return {
            "state": self.state, "ready": self.ready,
            "vehicle": {"connected": vs.connected, "armed": vs.armed, "mode": vs.flight_mode,
                        "sends_to_vehicle": self.link.sends_to_vehicle},
            "age_s": {"pose": age(self.pose_slot), "depth": age(self.depth_slot),
                      "latent": age(self.latent_slot)},
            "goal_world": None if self.goal_world is None else self.goal_world.tolist(),
            "goal_relative": self.goal_rel.tolist(), "goal_reached": self.goal_reached,
            "goal_hold": self._holding_goal,
            "avoidance": self.avoidance,
            "guidance": ({"enabled": True, **self.guidance.status.as_dict()}
                         if self.guidance is not None else {"enabled": False}),
            "ticks": s.ticks, "frames": s.frames,
            "frames_rejected": s.frames_rejected, "solver_failures": self.gate.total_failures,
            # frames whose no-return region the near-field guard read as the minimum range
            "frames_near_guarded": (None if self.parts.preprocessor.near_guard is None
                                    else self.parts.preprocessor.near_guard.guarded_frames),
            "overruns": s.overruns, "zero_setpoint_reasons": dict(s.zero_reasons),
            "recorder": None if self.parts.recorder is None else {
                "written": self.parts.recorder.written, "dropped": self.parts.recorder.dropped},
            "events": s.events[-5:],
            "recent": self._recent_stats(),
        }

    def _recent_stats(self, n: int = 1000) -> dict[str, Any]:
        """p50/p99 over the last ``n`` samples (about 10 s of ticks) for `ctl status`."""
        from .stats import pct

        s = self.stats
        out = {}
        for name, buf in (("jitter_ms", s.jitter_ms), ("late_ms", s.late_ms),
                          ("solve_ms", s.solve_ms), ("frame_to_setpoint_ms", s.frame_latency_ms),
                          ("plan_ms", s.plan_ms), ("field_ms", s.field_ms)):
            d = pct(buf.tail(n))
            out[name] = {k: (round(v, 3) if isinstance(v, float) else v)
                         for k, v in d.items() if k in ("n", "p50", "p99")}
        return out

    # -- lifecycle ------------------------------------------------------------------------------
    async def run(self) -> int:
        """Build the controller (READY), connect, run all tasks until shutdown. Returns 0 on a
        requested shutdown; raises on a task failure (after the safe shutdown)."""
        try:
            # the control loop must get the GIL back quickly
            sys.setswitchinterval(self.cfg.runtime.gil_switch_interval_s)
        except (AttributeError, ValueError):
            pass
        t0 = time.perf_counter()
        try:  # a signal during the (possibly minutes long) build or the connect ends the run
            self.controller = await self._unless_stopped(
                self.clock.run_blocking(self.parts.controller_factory))
            self.controller.set_avoidance(self.avoidance)
            self._prepare = getattr(self.controller, "prepare", None)
            self.guidance = self._build_guidance(self.controller)
            self.event("controller_built", f"{time.perf_counter() - t0:.2f} s wall",
                       logging.INFO)
            self.ready = True
            if self.parts.notifier is not None:
                self.parts.notifier.ready("controller built; connecting")
            pet = asyncio.get_running_loop().create_task(self._pet_watchdog())
            try:  # connecting may take up to connect_timeout_s: keep the watchdog fed meanwhile
                await self._unless_stopped(self.link.connect(self.clock))
            finally:
                pet.cancel()
        except _StopRequested:
            await self._shutdown()
            return 0
        except BaseException:  # failed start (no autopilot, controller build error)
            await self._close_recorder()
            raise
        self.event("link_connected", "sends_to_vehicle=%s" % self.link.sends_to_vehicle,
                   logging.INFO)
        promote_library_threads()  # MAVSDK's I/O threads exist now
        # Everything allocated so far (torch, casadi, the solver: ~10^6 objects) is long-lived:
        # freeze it out of the cyclic GC, whose full passes over it would stall ticks by ~10 ms.
        gc.collect()
        gc.freeze()
        failure: BaseException | None = None
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._capture_task(), name="capture")
                if self.parts.pose_source is not None:
                    tg.create_task(self._pose_task(), name="pose")
                tg.create_task(self.link.run(self.clock, self._on_pose), name="link")
                tg.create_task(self._perception_task(), name="perception")
                tg.create_task(self._control_task(), name="control")
                if self.guidance is not None:
                    tg.create_task(self._field_task(self.guidance), name="field")
                if self.guidance is not None and self.cfg.guidance.planner:
                    tg.create_task(self._planner_task(self.guidance), name="planner")
                tg.create_task(self._offboard_task(), name="offboard")
                tg.create_task(self._supervisor_task(), name="supervisor")
                if self.cfg.control.enabled and self.cfg.control.socket_path:
                    tg.create_task(control_socket.serve(self.cfg.control.socket_path,
                                                        self._handle_command), name="socket")
                tg.create_task(self._wait_stop(), name="stop")
        except* _StopRequested:
            pass
        except* BaseException as eg:  # a task crashed: still leave the vehicle safe
            failure = eg
        finally:
            await self._shutdown()
        if failure is not None:
            raise failure
        return 0

    async def _unless_stopped(self, aw: Any) -> Any:
        """Await ``aw`` unless a shutdown is requested first (then cancel it, _StopRequested)."""
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if task.done():
            return task.result()
        task.cancel()
        raise _StopRequested()

    async def _pet_watchdog(self) -> None:
        while self.parts.notifier is not None:
            self.parts.notifier.watchdog(self.clock.now())
            await asyncio.sleep(0.2)

    async def _wait_stop(self) -> None:
        await self._stop.wait()
        raise _StopRequested()

    async def _shutdown(self) -> None:
        """Zero setpoints, leave offboard (if engaged), close the recorder; bounded in time."""
        if self.parts.notifier is not None:
            self.parts.notifier.stopping()
        was, streaming = self.state, self._streaming
        self.state, self._streaming = STOPPED, False
        if self._engage_task is not None and not self._engage_task.done():
            self._engage_task.cancel()
        # One budget for everything (SIGTERM -> exit within 2 s): zero + leave offboard first,
        # then closing the link gets what is left (at least 0.1 s).
        t_end = time.monotonic() + self.cfg.failsafe.shutdown_timeout_s
        try:
            async with asyncio.timeout(max(0.1, t_end - time.monotonic() - 0.25)):
                if was == ENGAGED or (was == ENGAGING and streaming):
                    for _ in range(3):
                        await self.link.send_velocity(ZERO)
                    await self.link.stop_offboard()  # ends the stream, then Hold
        except (TimeoutError, LinkError, Exception) as e:  # best effort: exit in time regardless
            log.warning("event=shutdown_incomplete detail=%r", e)
        self.event("shutdown", f"from {was} ({self._exit_reason or 'end'})", logging.INFO)
        try:
            async with asyncio.timeout(max(0.1, t_end - time.monotonic())):
                await self.link.close()
        except Exception as e:
            log.warning("event=link_close_failed detail=%r", e)
        await self._close_recorder()

    async def _close_recorder(self) -> None:
        """Close the recording (a recording with no data is removed, see Recorder.close)."""
        rec = self.parts.recorder
        if rec is not None:
            await asyncio.get_running_loop().run_in_executor(None, rec.close)
            if getattr(rec, "removed", False):
                log.info("event=recording_removed path=%s detail=\"no data recorded\"", rec.path)

    # -- tasks ----------------------------------------------------------------------------------
    async def _capture_task(self) -> None:
        rec = self.parts.recorder
        async for frame in self.parts.depth_source.frames(self.clock):
            self.stats.frames += 1
            self.depth_slot.put(frame, frame.stamp)
            self.stats.capture_to_slot_ms.append((self.clock.now() - frame.stamp) * 1e3)
            if rec is not None and self.cfg.recording.record_depth:
                rec.depth(frame.depth_m, frame.stamp, frame.seq, frame.intrinsics)
        self.event("depth_source_ended", "", logging.INFO)
        if self.parts.exit_when_source_ends:
            # Let the last frame travel through perception and control before stopping.
            await self.clock.sleep(self.cfg.failsafe.latent_max_age_s)
            self.request_shutdown("source ended")

    def _on_pose(self, s: PoseSample) -> None:
        if not (np.all(np.isfinite(s.p)) and np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.v))
                and abs(float(np.linalg.norm(s.q)) - 1.0) < 1e-2):
            self.stats.poses_rejected += 1
            return
        if not self.history.add(s):
            self.stats.poses_rejected += 1
            return
        self.stats.poses += 1
        self.pose_slot.put(s, s.stamp)
        if self.parts.recorder is not None:
            self.parts.recorder.pose(s.stamp, s.p, s.q, s.v)

    async def _pose_task(self) -> None:
        assert self.parts.pose_source is not None
        async for s in self.parts.pose_source.poses(self.clock):
            self._on_pose(s)

    def _perceive(self, frame: DepthFrame) -> Latent:
        self.stats.perception_start_ms.append((self.clock.now() - frame.stamp) * 1e3)
        t0 = time.perf_counter()
        # after a gap longer than the depth freshness limit the guard forgets the frame before
        g, pre = self.cfg.guidance, self.parts.preprocessor
        img, measured = pre.process_stamped_measured(  # measured: the depth field's profile
            frame.depth_m, frame.stamp, self.cfg.failsafe.depth_max_age_s, frame.intrinsics,
            measured=g.enabled and g.field == "depth")
        t1 = time.perf_counter()
        z = np.asarray(self.parts.encoder.encode(img), np.float32)
        t2 = time.perf_counter()
        if z.ndim != 1 or not np.all(np.isfinite(z)):
            raise ValueError(f"encoder returned an invalid latent (shape {z.shape})")
        profile = (None if measured is None
                   else depth_profile(measured, pre.camera, g.depth_clearance_m))
        return Latent(z, frame.seq, (t1 - t0) * 1e3, (t2 - t1) * 1e3, profile)

    async def _perception_task(self) -> None:
        seq = 0
        rec = self.parts.recorder
        while True:
            item = await self.depth_slot.wait_newer(seq)
            seq = item.seq
            try:
                lat = await self.clock.run_blocking(self._perceive, item.value,
                                                    lane="background")
            except ValueError as e:  # bad frame: counted, logged, never reaches the NMPC
                self.stats.frames_rejected += 1
                if self.stats.frames_rejected <= 10 or self.stats.frames_rejected % 100 == 0:
                    self.event("frame_rejected", f"seq={item.value.seq} {e} "
                               f"(total {self.stats.frames_rejected})")
                continue
            self.stats.latents += 1
            self.stats.fill_ms.append(lat.fill_ms)
            self.stats.encode_ms.append(lat.encode_ms)
            put = self.latent_slot.put(lat, item.stamp)
            now = self.clock.now()
            self._landed = (put.seq, now)
            self.stats.latent_ready_ms.append((now - item.stamp) * 1e3)
            if rec is not None:
                rec.latent(item.stamp, lat.frame_seq, lat.z, lat.fill_ms, lat.encode_ms)

    async def _control_task(self) -> None:
        """The 100 Hz grid (watchdog, setpoint stream, state updates) plus a solve as soon as a
        new latent lands: a latent arriving more than ``latent_guard`` before the next tick is
        solved with at once (``trigger=latent``) instead of waiting up to a period for the grid;
        one arriving later is taken by that tick. After each command is out, the solver's
        preparation phase runs (split RTI), so the next step is only the feedback phase."""
        clock = self.clock
        t0 = clock.now()
        k = 0
        prev: float | None = None
        notifier = self.parts.notifier
        guard = min(0.5 * self.period, LATENT_SOLVE_GUARD_S)
        wake: asyncio.Future[None] | None = None
        while True:
            k += 1
            t_sched = t0 + k * self.period
            now = clock.now()
            if now > t_sched + self.period:  # overran: skip the missed ticks, keep the grid
                missed = int((now - t_sched) / self.period)
                k += missed
                t_sched += missed * self.period
                self.stats.overruns += missed
            while self.state == ENGAGED and clock.now() < t_sched - guard:
                if wake is None or wake.done():
                    wake = self.latent_slot.newer(self._latent_seq_used)
                if not await clock.sleep_until_or(t_sched - guard, wake):
                    break
                if clock.now() >= t_sched - guard or self.state != ENGAGED:
                    break  # reached the guard meanwhile: the tick takes it
                await self._tick(clock.now(), None, t_sched)
            await clock.tick_until(t_sched)
            t = clock.now()
            self.stats.tick(t, t_sched, prev)
            prev = t
            await self._tick(t, t_sched)
            if notifier is not None:
                notifier.watchdog(t)

    async def _tick(self, t: float, t_sched: float | None, t_next: float | None = None) -> None:
        """One control evaluation: a grid tick (``t_sched`` its scheduled time) or, with
        ``t_sched`` None, the solve on a new latent's arrival (``t_next``: the next tick). The
        latter publishes only what the solver made of fresh inputs; a gate that says no is left
        to the grid tick (< 1 period later), which sends the zero and counts it, so the ticks'
        accounting is unchanged."""
        ctrl = self.controller
        assert ctrl is not None
        pose = self.history.latest()
        depth = self.depth_slot.latest()
        latent = self.latent_slot.latest()
        if latent is not None and latent.seq != self._latent_seq_used:
            self._latent_seq_used = latent.seq
            at_capture = self.history.at(latent.stamp)
            if at_capture is None:
                self.stats.latents_without_pose += 1
            else:
                cam = self.mount.camera_pose(at_capture.pose)
                if latent.value.profile is None:
                    ctrl.set_image(latent.value.z, cam)
                else:
                    ctrl.set_image(latent.value.z, cam, profile=latent.value.profile)
                self._image_stamp = latent.stamp
                self._pending_latency = latent.stamp
                self._latent_landed = self._landed[1] if self._landed[0] == latent.seq else None
        reason = stale_reason(t, None if pose is None else pose.stamp,
                              None if depth is None else depth.stamp, self._image_stamp,
                              self.cfg.failsafe)
        on_latent = t_sched is None
        if on_latent and (reason is not None or self.state != ENGAGED or self.goal_world is None
                          or self._pending_latency is None):
            return
        status, solve_ms, verdict = "idle", 0.0, None
        if self.state != ENGAGED:
            reason = reason or self.state
        elif reason is None and self.goal_world is not None:
            assert pose is not None
            now_pose = self.history.at(t) or pose
            arrived = self._arrival(now_pose.p, on_latent)
            if arrived is None:
                return  # the tick decides
            if arrived:
                reason = "goal_reached"
            else:
                ctrl.set_odometry(now_pose.p, now_pose.q, now_pose.v)
                t_s = time.perf_counter()
                # On the loop's own thread: the step is mostly C with the GIL released, and the
                # executor hop (a worker to wake, the GIL to get back twice) cost 0.5 ms p50
                # of a 1-2 ms step (docs/benchmarks.md "Photon to setpoint").
                cmd, ref, cpu_ms = await self.clock.run_blocking(self._guided_step, t, now_pose,
                                                                 lane="loop")
                solve_ms = (time.perf_counter() - t_s) * 1e3
                if ref is not None:
                    for ev in ref.events:
                        self.event(f"guidance_{ev.kind}",
                                   f"{ev.detail} p={np.round(now_pose.p, 2).tolist()}",
                                   logging.WARNING if ev.kind == "stall" else logging.INFO)
                self.stats.solve_ms.append(solve_ms)
                self.stats.solve_cpu_ms.append(cpu_ms)
                if on_latent:
                    self.stats.latent_solves += 1
                    self.stats.latent_solve_ms.append(solve_ms)
                verdict = self.gate.check(cmd)
                status = str(getattr(cmd, "status", "?"))
                if verdict.reason != "ok":
                    reason = verdict.reason
        elif reason is None:
            reason = "no_goal"
        if verdict is None:
            verdict = Verdict(ZERO, False, reason or "idle")
        out = SetpointOut(verdict.setpoint, verdict.motion and reason is None,
                          "ok" if reason is None else reason)
        if not out.motion:
            out = SetpointOut(ZERO, False, out.reason)
            self.stats.zero(out.reason)
        t_out = self.clock.now()
        self.setpoint_slot.put(out, t_out)
        latency_ms = None
        if verdict.reason == "ok" and self._pending_latency is not None and status != "idle":
            latency_ms = (t_out - self._pending_latency) * 1e3
            self.stats.frame_latency_ms.append(latency_ms)
            if self._latent_landed is not None:
                self.stats.latent_to_setpoint_ms.append((t_out - self._latent_landed) * 1e3)
            self._pending_latency = None
        rec = self.parts.recorder
        if rec is not None:
            sp = out.setpoint
            rec.setpoint(t_out, sp.forward, sp.right, sp.down, sp.yaw_rate, out.motion, out.reason)
            rec.status(t_out, status=status, ok=verdict.reason == "ok", solve_ms=solve_ms,
                       period_ms=(self.stats.period_ms[-1] if self.stats.period_ms else 0.0),
                       late_ms=0.0 if t_sched is None else (t - t_sched) * 1e3,
                       latent_seq=self._latent_seq_used, frame_latency_ms=latency_ms,
                       state=self.state, trigger="latent" if on_latent else "tick")
        if verdict.hold and self.state == ENGAGED:
            self.event("solver_failsafe", f"{self.gate.consecutive_failures} consecutive "
                       f"failures ({verdict.reason}); requesting Hold")
            asyncio.get_running_loop().create_task(self._leave(FAILSAFE, "solver failures",
                                                               hold=True))
        if status != "idle" and self._prepare is not None and (
                t_next is None or t_next - self.clock.now() > PREPARE_GUARD_S):
            # Split RTI: linearise for the next step now that the command is out (off the
            # latency path); a new image before that step discards it (NeuralNMPC.set_image).
            t_p = time.perf_counter()
            await self._prepare_off_loop()
            self.stats.prepare_ms.append((time.perf_counter() - t_p) * 1e3)

    async def _prepare_off_loop(self) -> None:
        """The split-RTI preparation on the control lane (the loop stays free to send the
        command just published and to land the next latent). A cancelled control task (the
        shutdown) still waits for it: the solver must never be left mid-call to a next user
        (a simulator reuses the controller) or to the interpreter's exit."""
        assert self._prepare is not None
        task = asyncio.ensure_future(self.clock.run_blocking(self._timed_prepare))
        try:
            await asyncio.shield(task)
        except asyncio.CancelledError:
            await asyncio.wait((task,))
            raise

    def _timed_prepare(self) -> None:
        assert self._prepare is not None
        c0 = time.thread_time()
        self._prepare()
        self.stats.prepare_cpu_ms.append((time.thread_time() - c0) * 1e3)

    def _build_guidance(self, ctrl: ControllerLike) -> Guidance | None:
        """The guidance layer over the controller's collision field (guidance.enabled)."""
        cfg = self.cfg.guidance
        if not cfg.enabled:
            return None
        # a controller may bring its own field (the simulator: exact geometry for the oracle)
        make_field = getattr(ctrl, "collision_field", None)
        if make_field is not None:
            fld = make_field(cfg)
        elif cfg.field == "depth" and hasattr(ctrl, "image_field"):
            fld = DepthField(ctrl, cfg.depth_clearance_m)
        elif hasattr(ctrl, "collision_logits"):
            fld = NetworkField(ctrl, cfg.free_margin_logit)
        else:
            self.event("guidance_unavailable", "the controller has no collision field query")
            return None
        # the control tick only reads the newest plan and field sample: _planner_task plans,
        # _field_task samples the field rays
        return Guidance(cfg, fld, self.mount, run_planner=False, run_field=False)

    async def _planner_task(self, guidance: Guidance) -> None:
        """The guidance layer's planner, off the control tick: the newest plan request (a
        frozen map snapshot the tick put in ``guidance.requests``) on the ``planner`` lane (its
        own thread on wall time, inline on simulated time), the plan into ``guidance.plans``
        no sooner than ``plan_latency_s`` after the request's instant (on simulated time
        exactly then: the same seed, the same flight), then the newest request again. The tick
        never waits for it (control/guidance/planner.py)."""
        from ..control.guidance.planner import make_plan

        cfg = guidance.cfg
        seq = 0
        while True:
            item = await guidance.requests.wait_newer(seq)
            seq = item.seq
            res = await self.clock.run_blocking(make_plan, cfg, item.value, lane="planner")
            await self.clock.sleep_until(item.value.t + cfg.plan_latency_s)
            guidance.plans.put(res, res.t)
            self.stats.plan_ms.append(res.compute_ms)
            self.stats.plan_wait_ms.append((self.clock.now() - res.t) * 1e3)

    async def _field_task(self, guidance: Guidance) -> None:
        """The guidance layer's field rays, off the control tick: the newest query (an image's
        field frozen, the camera position, the goal) on the ``planner`` lane, its sample into
        ``guidance.samples`` at once; the tick marks its map and selects when one lands
        (control/guidance/sampling.py)."""
        from ..control.guidance.sampling import sample_field

        cfg = guidance.cfg
        seq = 0
        while True:
            item = await guidance.queries.wait_newer(seq)
            seq = item.seq
            res = await self.clock.run_blocking(sample_field, cfg, item.value, cfg.planner,
                                                lane="planner")
            guidance.samples.put(res, res.t)
            self.stats.field_ms.append(res.compute_ms)

    def _reset_arrival(self) -> None:
        """A new goal (or none yet): not reached, not holding (see :meth:`_arrival`)."""
        self.goal_reached = False
        self._holding_goal = False
        self._closest_to_goal = math.inf

    def _arrival(self, p: np.ndarray, on_latent: bool) -> bool | None:
        """Whether the vehicle holds at the goal (zero setpoints); None: a solve on a latent's
        arrival leaves the decision to the tick. ``goal_reached`` is reported on entering
        ``goal.tolerance_m``; from there the NMPC flies on toward the goal itself (its reference
        ramps down toward it) until the vehicle is at the goal (``ARRIVAL_SETTLE_M``) or is
        flying away after passing through its inner part (``ARRIVAL_THROUGH_SHARE`` of the
        tolerance); after a pass farther out the NMPC goes on toward it (it turns back while
        moving; come to rest with the goal behind, it stays, as it stopped before: docs/
        benchmarks.md "detour worlds", the KKT point at rest). Aiming at the goal, not at the
        tolerance's edge, keeps the true error to the odometry's own: stopped at the edge, the
        vehicle was left that far from the goal on an estimate off by the drift (simulated d455
        at 1 m/s: 7 of 60 runs hovered 0.5 m short until the time limit). Turning back after a
        pass through the centre would spin the vehicle on the spot. Pushed out of the tolerance
        while holding (a gust), it flies back."""
        d = float(np.linalg.norm(p - self.goal_world))
        tol = self.cfg.goal.tolerance_m
        if not self.goal_reached and d <= tol:
            if on_latent:
                return None
            self.goal_reached = True
            self.event("goal_reached", f"p={np.round(p, 2).tolist()}", logging.INFO)
        if not self.goal_reached:
            return False
        if on_latent and self._holding_goal:
            return None
        if self._holding_goal:
            hold = d <= tol
            self._closest_to_goal = d
        else:
            self._closest_to_goal = min(self._closest_to_goal, d)
            hold = d <= ARRIVAL_SETTLE_M or (
                self._closest_to_goal <= ARRIVAL_THROUGH_SHARE * tol
                and d > self._closest_to_goal + ARRIVAL_PASSED_M)
            if hold:
                if on_latent:
                    return None
                self.event("goal_hold", f"p={np.round(p, 2).tolist()} d={d:.2f} m", logging.INFO)
        self._holding_goal = hold  # pushed out of the tolerance: fly back to the goal
        return hold

    def _guided_step(self, t: float, pose: PoseSample) -> tuple[Any, Reference | None, float]:
        """Off the loop: the guidance reference, then the NMPC toward it (or a turn in place);
        also the step's CPU time in this thread (ms; against the wall time it tells waiting
        for the GIL or a core from a slower computation)."""
        assert self.controller is not None and self.goal_world is not None
        c0 = time.thread_time()
        guidance = self.guidance
        if self.goal_reached and guidance is not None:
            # At the goal there is no detour to find (a hold is no stall): the NMPC alone,
            # toward the goal itself rather than the layer's last sub-goal.
            guidance = None
            self.controller.set_goal(self.goal_world, self.cfg.goal.speed)
        cmd, ref = guided_step(guidance, self.controller, t, pose.p, pose.q, pose.v,
                               self.goal_world, self.cfg.goal.speed, facing=self.cfg.guidance)
        return cmd, ref, (time.thread_time() - c0) * 1e3

    async def _offboard_task(self) -> None:
        seq = 0
        while True:
            item = await self.setpoint_slot.wait_newer(seq)
            seq = item.seq
            if self.state not in (ENGAGED, ENGAGING) or not self._streaming:
                continue  # not our vehicle to command: send nothing
            sp = item.value.setpoint if self.state == ENGAGED and item.value.motion else ZERO
            try:
                await self.link.send_velocity(sp)
            except Exception as e:  # a link error must not end the loop; supervisor reacts
                self.event("send_failed", repr(e))
                continue
            self.stats.setpoints_sent += 1
            if not sp.is_zero:
                self.stats.motion_setpoints += 1

    async def _supervisor_task(self) -> None:
        fs = self.cfg.failsafe
        k = 0
        while True:
            await self.clock.sleep(0.05)
            k += 1
            if k % 100 == 0:  # every 5 s: threads a library started since (cheap: /proc)
                promote_library_threads()
            now = self.clock.now()
            vs = self.link.status()
            if self.state == ENGAGED:
                pose = self.pose_slot.latest()
                # No mode request on either: after a link loss PX4's offboard-loss failsafe
                # (COM_OF_LOSS_T) acts once our stream has ended; after a takeover the pilot owns
                # the mode.
                if not vs.connected:
                    await self._leave(DISENGAGED, "link lost (autopilot disconnected)")
                elif pose is None or now - pose.stamp > fs.link_timeout_s:
                    await self._leave(DISENGAGED, "link lost (no telemetry for "
                                      f"{fs.link_timeout_s:g} s)")
                elif not vs.in_offboard and vs.mode_stamp > self._engaged_at:
                    await self._leave(DISENGAGED, f"pilot left offboard (mode {vs.flight_mode})")
            elif (self.state == IDLE and self.cfg.vehicle.auto_start and not self._auto_started
                  and self._inputs_fresh(now)):
                self._auto_started = True
                self._engage_task = asyncio.get_running_loop().create_task(self._engage("auto"))

    def _inputs_fresh(self, now: float) -> bool:
        p, d = self.pose_slot.latest(), self.depth_slot.latest()
        return stale_reason(now, p and p.stamp, d and d.stamp, self._image_stamp,
                            self.cfg.failsafe) is None

    # -- offboard state changes -----------------------------------------------------------------
    async def _engage(self, why: str) -> None:
        self._set_state(ENGAGING, why)
        try:
            # The autopilot's state (mode, armed) arrives with its heartbeat: wait for one.
            t_end = self.clock.now() + 3.0
            while self.clock.now() < t_end and (self.link.status().flight_mode == "UNKNOWN" or
                                                self.link.status().armed_stamp is None):
                await self.clock.sleep(0.05)
            vs = self.link.status()
            if not vs.connected or vs.flight_mode == "UNKNOWN" or vs.armed_stamp is None:
                raise LinkError("autopilot not connected (no heartbeat)")
            # Armed is checked before anything streams: a refusal sends nothing at all.
            refusal = self._arm_refusal()
            if refusal is not None:
                raise LinkError(refusal)
            if not vs.armed:
                self.event("arming", "vehicle.allow_arm is true", logging.INFO)
                await self.link.arm()
            # PX4 only accepts OFFBOARD while setpoints stream: the offboard task sends zeros.
            self._streaming = True
            await self.clock.sleep(self.cfg.failsafe.stream_before_offboard_s)
            pose = self.history.latest()
            if pose is None or self.clock.now() - pose.stamp > self.cfg.failsafe.pose_max_age_s:
                raise LinkError("no fresh pose to anchor the goal")
            self.start_pose = pose
            self._apply_goal()
            await self.link.start_offboard()
        except LinkError as e:
            self.event("engage_failed", str(e))
            if self.state == ENGAGING:
                self._set_state(IDLE, "engage failed")
                await self._end_stream()  # OFFBOARD was never ours: no mode request
            return
        self.gate.reset()
        self._engaged_at = self.clock.now()
        self._set_state(ENGAGED, why)

    def _apply_goal(self) -> None:
        assert self.start_pose is not None
        if self.cfg.goal.frame == "world":
            g = self.goal_rel.copy()
        else:  # x forward / y left / z up at the start heading, from the start position
            _, _, yaw = quat_to_euler(self.start_pose.q)
            c, s = math.cos(yaw), math.sin(yaw)
            r = self.goal_rel
            g = self.start_pose.p + np.array([c * r[0] - s * r[1], s * r[0] + c * r[1], r[2]])
        self.goal_world = g
        self._reset_arrival()
        if self.guidance is not None:
            self.guidance.reset()
        assert self.controller is not None
        self.controller.set_goal(g, self.cfg.goal.speed)
        self.event("goal", f"world={np.round(g, 2).tolist()}", logging.INFO)

    async def _leave(self, new_state: str, why: str, hold: bool = False,
                     stop: bool = False) -> None:
        """Stop commanding motion: one zero setpoint, end the stream, then request Hold
        (``hold``, the solver failsafe) or leave offboard into Hold (``stop``, `ctl stop`); with
        neither, no mode is requested (pilot takeover, link loss: see the supervisor)."""
        if self.state not in (ENGAGED, ENGAGING):
            return
        self._set_state(new_state, why)
        task = self._engage_task
        if task is not None and not task.done() and task is not asyncio.current_task():
            task.cancel()  # stopped while engaging: it must not request OFFBOARD afterwards
        await self._end_stream()
        try:
            async with asyncio.timeout(2.0):
                if hold:
                    await self.link.hold()
                elif stop:
                    await self.link.stop_offboard()
        except Exception as e:  # link may be gone: the stream has ended regardless
            self.event("leave_incomplete", repr(e))

    async def _end_stream(self) -> None:
        """One zero setpoint (what the autopilot keeps flying on until it notices the stream has
        ended), then release the stream. Both are queued at once, in that order, and never
        cancelled: waiting is bounded at 0.1 s, the release itself always happens."""
        was_streaming, self._streaming = self._streaming, False
        ops = ([self.link.send_velocity(ZERO)] if was_streaming else []) + [self.link.release()]
        tasks = [asyncio.ensure_future(op) for op in ops]
        done, pending = await asyncio.wait(tasks, timeout=0.1)
        errors = [repr(t.exception()) for t in done if t.exception() is not None]
        for t in pending:
            t.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieved
        if pending or errors:
            self.event("release_incomplete", "; ".join(errors) or "still running after 0.1 s")

    # -- control socket -------------------------------------------------------------------------
    async def _handle_command(self, words: list[str]) -> dict[str, Any]:
        cmd, arg = control_socket.parse_command(words)
        if cmd == "status":
            return {"ok": True, **self.status()}
        if cmd == "start":
            return {"ok": True, "result": self.request_start()}
        if cmd == "stop":
            return {"ok": True, "result": await self.request_stop()}
        if cmd == "goto":
            self.set_goal_relative(arg)
            return {"ok": True, "goal_relative": list(arg),
                    "goal_world": None if self.goal_world is None else self.goal_world.tolist()}
        if cmd == "avoidance":
            self.set_avoidance(arg)
            return {"ok": True, "avoidance": self.avoidance}
        raise ValueError(f"unknown command {cmd!r}")
