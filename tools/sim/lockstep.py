"""The real daemon in a simulated world, on simulated time (the batch engine).

What runs is :class:`colpred_daemon.runtime.daemon.Daemon` itself, with every task of flight
(capture, pose, perception with the daemon's hole filling and the shipped encoder, the 100 Hz
control loop with its freshness gates, clamps and solver failsafe, the offboard state machine,
the supervisor). Only the outside is simulated:

* clock: :class:`SimClock`, advanced by this driver in 10 ms steps (compute takes zero simulated
  time; wall time is measured);
* autopilot: :class:`tools.sim.fake_px4.CoreLink`, PX4's mode/offboard rules in process (the UDP
  transport is the one thing bypassed), with :class:`tools.sim.vehicle.Quadrotor` as its vehicle
  and odometry from :class:`tools.sim.vehicle.Odometry` (rate, optional noise);
* camera: :class:`SimDepthSource`, the rigidly mounted :class:`SimDepthCamera` as a
  ``DepthSource`` (frames in metres, 0 = no data, like a RealSense, through the camera's sensing
  parts), rendered from the *true* vehicle pose at the capture instant and handed to the daemon
  at capture + latency with the capture stamp.

The controller handed to the daemon is the episode's NeuralNMPC inside :class:`ProbedController`,
which records every step (scores, solve time) and, for ``oracle``, replaces the latent by the
world's nearest obstacles (:class:`ObstacleSetHead`). For ``oracle`` / ``no-avoidance`` the image
cannot change the command (oracle: the head ignores it; no-avoidance: avoidance off multiplies the
head by 0), so the camera delivers empty frames without rendering (the daemon still gates on them).
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from colpred_daemon.geometry import Pose, PoseSample, quat_to_euler

from .camera import SimDepthCamera, SimDepthSource
from .controllers import (ORACLE_SLOTS, episode_solver, exact_field_clearance, guidance_config,
                          oracle_obstacles)
from .spec import EpisodeLog, EpisodeResult, EpisodeSpec, guarded_frames, score_bound, spec_dict
from .outcome import COLLISION, FAILSAFE_STOP, SOLVER_FAILURE, SUCCESS, TIMEOUT, OutcomeMonitor, Verdict
from .vehicle import Odometry, Quadrotor

DRIVER_STEP = 0.01  # s: the driver's lockstep (vehicle judged at 100 Hz)


@dataclass
class ProbedController:
    """Pass-through around NeuralNMPC that records each step; oracle mode feeds world obstacles."""

    ctrl: Any
    clock: Any
    mode: str
    mount: Any
    obstacles: list | None = None
    prims: Any = None
    score_bound: float = 0.5  # sigmoid-score bound of the NMPC's constraint (episode.score_bound)
    steps: list[tuple[float, str, float, float, float, bool]] = field(default_factory=list)
    solve_times: list[float] = field(default_factory=list)
    max_score: float = -math.inf
    camera_model: Any = None  # for the oracle's exact field
    clearance_m: float = 0.0
    _pos: np.ndarray | None = None
    _cam: Any = None
    _exact: Any = None

    def set_image(self, z: np.ndarray, camera_pose: Pose, profile: Any = None) -> Any:
        if self._exact is not None:  # the guidance field looks through this image's camera
            self._exact.set_view(camera_pose)
        if self.mode == "oracle":
            self._cam = camera_pose  # the latent is replaced by the obstacles at each step
            return True
        return self.ctrl.set_image(z, camera_pose, profile=profile)

    def set_odometry(self, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> Any:
        self._pos = np.asarray(p, float)
        return self.ctrl.set_odometry(p, q, v)

    def set_goal(self, p_goal: np.ndarray, speed: float) -> Any:
        return self.ctrl.set_goal(p_goal, speed)

    def set_avoidance(self, on: bool) -> None:
        self.ctrl.set_avoidance(on)

    def collision_field(self, cfg: Any) -> Any:
        """The field of a guidance layer with settings ``cfg`` (GuidanceConfig): the network's
        or the depth image's (nmpc, ``cfg.field``), or the exact geometry (oracle)."""
        from .controllers import ExactField, exact_field_clearance
        from colpred_daemon.control.guidance import DepthField, NetworkField

        if self.mode == "oracle":
            self._exact = ExactField(self.prims, self.camera_model, self.clearance_m)
            return self._exact
        if cfg.field == "depth":
            return DepthField(self.ctrl, cfg.depth_clearance_m)
        return NetworkField(self.ctrl, cfg.free_margin_logit)

    def prepare(self) -> bool:
        """Split RTI as the daemon runs it; not for the oracle, whose obstacles replace the
        image (set_image) before every step, which discards a preparation."""
        if self.mode == "oracle":
            return False
        prep = getattr(self.ctrl, "prepare", None)
        return bool(prep()) if prep is not None else False

    def step(self) -> Any:
        if self.mode == "oracle" and self._cam is not None and self._pos is not None:
            from colpred_daemon.control.heads import obstacle_params
            from tools.worlds.clearance import primitive_distances

            obs = self.obstacles
            if len(obs) > ORACLE_SLOTS:
                d = primitive_distances(self.prims, self._pos[None])[0]
                obs = [obs[i] for i in np.argsort(d, kind="stable")[:ORACLE_SLOTS]]
            self.ctrl.set_image(obstacle_params(obs, ORACLE_SLOTS), self._cam)
        cmd = self.ctrl.step()
        scores = np.asarray(getattr(cmd, "scores", []), float)
        s0 = float(scores[0]) if scores.size else math.nan
        sn = float(scores[-1]) if scores.size else math.nan
        viol = bool(scores.size and np.nanmax(scores) > self.score_bound)
        if scores.size:
            self.max_score = max(self.max_score, float(np.nanmax(scores)))
        self.solve_times.append(float(getattr(cmd, "solve_time_s", 0.0)))
        self.steps.append((self.clock.now(), str(cmd.status), s0, sn, viol, bool(cmd.ok)))
        return cmd


class OdometryCoreLink:
    """CoreLink whose telemetry goes through :class:`Odometry` (rate + optional noise)."""

    def __new__(cls, core: Any, odometry: Odometry):
        from .fake_px4 import CoreLink

        class _Link(CoreLink):
            async def run(self, clock: Any, on_pose: Any) -> None:
                t = clock.now()
                next_hb = t
                while True:
                    t += odometry.period
                    await clock.sleep_until(t)
                    now = clock.now()
                    st = self.core.step(now)
                    if self.link_lost:
                        continue
                    if now >= next_hb:
                        next_hb = now + 1.0 / self.heartbeat_hz
                        self._report_mode()
                    if on_pose is not None:
                        s = odometry.sample(st)
                        on_pose(PoseSample(now, s.p, s.q, s.v))

        return _Link(core, telemetry_hz=odometry.params.rate_hz)


def mission_for(spec: EpisodeSpec, goal: np.ndarray, nmpc: Any, url: str | None = None) -> Any:
    """The mission a user would write for this episode (goal in world coordinates)."""
    from colpred_daemon.config.camera import CameraConfig
    from colpred_daemon.config.mission import (ConnectionConfig, ControlSocketConfig, GoalConfig,
                                               LimitsConfig, MissionConfig, ModelConfig,
                                               RecordingConfig, VehicleConfig)

    cam = spec.camera_model
    return MissionConfig(
        connection=ConnectionConfig(url=url) if url else ConnectionConfig(),
        camera=CameraConfig(cam.width, cam.height, cam.alpha_h, cam.alpha_v, cam.d_max,
                            tuple(spec.mount.position), spec.mount.pitch),
        model=ModelConfig(path=spec.model_dir, device="cpu"),
        goal=GoalConfig(position=tuple(float(x) for x in goal), frame="world", speed=spec.speed,
                        tolerance_m=spec.goal_radius),
        # The clamps must not cut what the NMPC plans (its turn lead is sideways, see controller.py).
        limits=LimitsConfig(forward_max=max(3.0, 1.25 * spec.speed),
                            lateral_max=max(LimitsConfig.lateral_max, 0.7 * spec.speed),
                            yaw_rate_max=max(LimitsConfig.yaw_rate_max, nmpc.yaw_rate_max)),
        vehicle=VehicleConfig(allow_arm=False, auto_start=True),
        recording=RecordingConfig(enabled=False),
        control=ControlSocketConfig(enabled=False),
        guidance=guidance_config(spec),
        nmpc=nmpc,
        log_level="warning",
    )


def episode_controller(spec: EpisodeSpec) -> tuple[Any, Any, Any]:
    """(NeuralNMPC (cached per process), encoder, nmpc config) for the spec; oracle and
    no-avoidance get a null encoder (the daemon's perception still runs its gates)."""
    ctrl, cfg, encoder = episode_solver(spec)
    return ctrl, encoder if encoder is not None else _NullEncoder(ORACLE_SLOTS * 10), cfg


class _NullEncoder:
    """For oracle/no-avoidance: the daemon's perception still runs its gates, the code is unused."""

    def __init__(self, n: int) -> None:
        from colpred_daemon.control.heads import obstacle_params

        self.z = obstacle_params([], n // 10).astype(np.float32)

    def encode(self, depth: np.ndarray) -> np.ndarray:
        return self.z


def run_daemon_episode(spec: EpisodeSpec, scene: Any | None = None) -> EpisodeResult:
    """One episode with the real daemon on simulated time; see the module docstring."""
    from .scenarios import build_scene, check_scene_task

    spec.validate()
    if scene is None:
        scene = build_scene(spec.scenario, spec.seed, scene_file=spec.scene_file)
    check_scene_task(scene, spec.drone_radius, spec.goal_radius)
    logging.getLogger("colpred").setLevel(logging.ERROR)
    return asyncio.run(_run(spec, scene))


async def _run(spec: EpisodeSpec, scene: Any) -> EpisodeResult:
    from colpred_daemon.runtime.clock import SimClock
    from colpred_daemon.runtime.daemon import FAILSAFE, DISENGAGED, Daemon, DaemonParts

    from .fake_px4 import FakePX4Core

    wall0 = time.perf_counter()
    start, goal = scene.start, np.asarray(scene.goal, float)
    _, _, yaw0 = quat_to_euler(start.q)
    clock = SimClock()
    quad = Quadrotor(spec.vehicle, start.p, yaw0)
    core = FakePX4Core(model=quad, armed=True, mode="POSCTL")  # hovering, pilot in POSCTL
    link = OdometryCoreLink(core, Odometry(spec.odometry))
    render = spec.controller == "nmpc"
    cam = SimDepthCamera(scene, spec.camera_model, spec.mount, spec.camera)
    source = SimDepthSource(cam, core.step, render=render)
    ctrl, encoder, cfg = episode_controller(spec)
    probe = ProbedController(ctrl, clock, spec.controller, spec.mount,
                             oracle_obstacles(scene), scene.primitives(), score_bound(cfg),
                             camera_model=spec.camera_model, clearance_m=exact_field_clearance(spec))
    mission = mission_for(spec, goal, cfg)
    parts = DaemonParts(clock=clock, depth_source=source, link=link, encoder=encoder,
                        controller_factory=lambda: probe,
                        preprocessor=spec.preprocessor())
    daemon = Daemon(mission, parts, spec.mount)
    daemon.avoidance = spec.controller != "no-avoidance"
    monitor = OutcomeMonitor(scene, goal, spec.drone_radius, spec.goal_radius)
    max_time = spec.max_time or (2.5 * float(np.linalg.norm(goal - start.p)) / spec.speed + 10.0)
    task = asyncio.get_running_loop().create_task(daemon.run())
    log_t: list[float] = []
    log_p: list[np.ndarray] = []
    log_v: list[np.ndarray] = []
    log_state: list[tuple] = []
    verdict: Verdict | None = None
    t_engaged: float | None = None
    k = 0
    try:
        while verdict is None:
            k += 1
            t = k * DRIVER_STEP
            await clock.advance_to(t)
            if task.done():
                task.result()  # re-raise a daemon crash
                verdict = Verdict(FAILSAFE_STOP, t, len(log_t), "daemon exited")
                break
            st = core.step(t)
            if t_engaged is None and core.mode == core.OFFBOARD_MODE:
                t_engaged = t
            log_t.append(t)
            log_p.append(np.array(st.p, float))
            log_v.append(np.array(st.v, float))
            log_state.append((st.yaw, st.tilt))
            verdict = monitor.add(t, st.p)
            if verdict is not None:
                break
            if daemon.state == FAILSAFE:
                verdict = monitor.flush() or Verdict(SOLVER_FAILURE, t, len(log_t) - 1,
                                                     f"daemon requested Hold after {daemon.gate.consecutive_failures} solver failures")
            elif daemon.state == DISENGAGED:
                last = daemon.stats.events[-1]["detail"] if daemon.stats.events else ""
                verdict = monitor.flush() or Verdict(FAILSAFE_STOP, t, len(log_t) - 1, f"daemon disengaged: {last}")
            elif t > max_time:
                verdict = monitor.flush() or Verdict(TIMEOUT, t, len(log_t) - 1, f"{max_time:.1f} s elapsed")
    finally:
        daemon.request_shutdown("episode end")
        for _ in range(200):
            if task.done():
                break
            await clock.advance(DRIVER_STEP)
        if not task.done():
            task.cancel()
        try:
            await task
        except BaseException:  # the episode's verdict is already decided
            pass

    n = verdict.index + 1 if verdict.outcome in (COLLISION, SUCCESS) else len(log_t)
    log = EpisodeLog()
    steps = probe.steps
    j = 0
    for i in range(min(n, len(log_t))):
        t = log_t[i]
        while j + 1 < len(steps) and steps[j + 1][0] <= t + 1e-9:
            j += 1
        s = steps[j] if steps and steps[j][0] <= t + 1e-9 else (t, "waiting", math.nan, math.nan, False, False)
        log.t.append(t)
        log.p.append(log_p[i])
        log.v.append(log_v[i])
        log.yaw.append(log_state[i][0])
        log.tilt.append(log_state[i][1])
        from colpred_daemon.control.ocp import velocity_reference

        log.v_ref.append(velocity_reference(log_p[i], goal, spec.speed, cfg.arrival_radius))
        log.cmd.append((math.nan,) * 4)
        log.status.append(s[1])
        log.score_first.append(s[2])
        log.score_last.append(s[3])
        log.horizon_violation.append(s[4])
    p_arr = np.asarray(log.p).reshape(-1, 3)
    path = float(np.linalg.norm(np.diff(np.vstack([start.p[None], p_arr]), axis=0), axis=1).sum())
    t_end = verdict.t
    used = [s for s in steps if s[0] <= t_end + 1e-9]
    st_used = probe.solve_times[: len(used)]
    return EpisodeResult(
        spec=spec_dict(spec), scene_name=getattr(scene, "name", "") or spec.scenario,
        outcome=verdict.outcome, detail=verdict.detail, t_end=t_end,
        time_to_goal=t_end if verdict.outcome == SUCCESS else None, path_length=path,
        min_clearance=monitor.min_clearance, mean_speed=path / t_end if t_end > 0 else 0.0,
        solve_times_s=st_used, n_steps=len(used), violation_steps=sum(s[4] for s in used),
        max_score=probe.max_score if math.isfinite(probe.max_score) else math.nan,
        frames=source.delivered, wall_s=time.perf_counter() - wall0, start=start.p.tolist(),
        goal=goal.tolist(), log=log if spec.log else None, obstacles=scene,
        score_bound=probe.score_bound, events=guidance_events(daemon.stats.events, log_t, log_p, t_end),
        t_engaged=t_engaged if t_engaged is not None else 0.0,
        guarded_frames=guarded_frames(parts.preprocessor),
    )


def guidance_events(events: list[dict], log_t: list[float], log_p: list[np.ndarray],
                    t_end: float) -> list[dict]:
    """The daemon's guidance events (``guidance_<kind>``) with the true position at their time."""
    out = []
    for e in events:
        if not str(e["kind"]).startswith("guidance_") or e["t"] > t_end + 1e-9 or not log_t:
            continue
        i = min(int(np.searchsorted(log_t, e["t"])), len(log_t) - 1)
        out.append({"t": round(float(e["t"]), 3), "kind": e["kind"][len("guidance_"):],
                    "detail": e["detail"], "p": [round(float(c), 3) for c in log_p[i]]})
    return out
