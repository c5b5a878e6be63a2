"""Integration mode: the real daemon flying the simulated quadrotor over MAVLink/UDP in real time.

Everything of flight is real except the world: the daemon (wall clock, thread-pool compute) talks
MAVSDK 4 over UDP on 127.0.0.1 to :class:`tools.sim.fake_px4.FakePX4` (PX4's offboard rules), or
with ``autopilot="ardupilot"`` its pymavlink link to :class:`tools.sim.fake_ardupilot.FakeArduCopter`
(Copter GUIDED rules, picked through ``vehicle.autopilot: auto``), whose vehicle model is :class:`tools.sim.vehicle.Quadrotor`; the camera task is fed by the simulated
camera rendering from the stub's true vehicle state (rendering runs in a worker thread so the
daemon's event loop keeps its timing). Same worlds, same controllers, same verdict as lockstep.
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

import numpy as np

from colpred_daemon.geometry import Pose, quat_to_euler

from .camera import SimDepthCamera, SimSourceBase
from .controllers import exact_field_clearance, oracle_obstacles
from .spec import EpisodeLog, EpisodeResult, EpisodeSpec, score_bound, spec_dict
from .lockstep import ProbedController, episode_controller, mission_for
from .outcome import COLLISION, FAILSAFE_STOP, SOLVER_FAILURE, SUCCESS, TIMEOUT, OutcomeMonitor, Verdict
from .vehicle import Odometry, Quadrotor

MONITOR_PERIOD = 0.01


class WallDepthSource(SimSourceBase):
    """The simulated camera on the wall clock, posed from the stub's vehicle; each poll (render
    and sensing parts) runs in a worker thread so the daemon's event loop keeps its timing."""

    def __init__(self, camera: SimDepthCamera, fake: Any, render: bool = True) -> None:
        super().__init__(camera, render)
        self.fake = fake

    def _body_pose(self, t: float) -> Pose:
        st = self.fake.state  # the vehicle now (the poll runs at the capture instant)
        return Pose(np.asarray(st.p, float), np.asarray(st.q, float))

    async def _poll(self, t: float) -> list:
        return await asyncio.get_running_loop().run_in_executor(None, self.camera.poll, t, self._body_pose)

    def frames(self, clock: Any):
        self.camera.start_at(clock.now())
        return self._gen(clock)


def run_realtime_episode(spec: EpisodeSpec, scene: Any | None = None,
                         autopilot: str = "px4") -> EpisodeResult:
    from .scenarios import build_scene, check_scene_task

    spec.validate()
    if scene is None:
        scene = build_scene(spec.scenario, spec.seed, scene_file=spec.scene_file)
    check_scene_task(scene, spec.drone_radius, spec.goal_radius)
    logging.getLogger("colpred").setLevel(logging.ERROR)
    return asyncio.run(_run(spec, scene, autopilot))


async def _run(spec: EpisodeSpec, scene: Any, autopilot: str) -> EpisodeResult:
    from colpred_daemon.runtime.clock import WallClock
    from colpred_daemon.runtime.daemon import DISENGAGED, FAILSAFE, Daemon, DaemonParts
    from colpred_daemon.vehicle.autopilot import make_link

    from .fake_ardupilot import FakeArduCopter
    from .fake_px4 import FakePX4, free_udp_port

    start, goal = scene.start, np.asarray(scene.goal, float)
    _, _, yaw0 = quat_to_euler(start.q)
    ctrl, encoder, cfg = episode_controller(spec)  # built before the clock starts (READY)
    port = free_udp_port()
    quad = Quadrotor(spec.vehicle, start.p, yaw0)
    odometry = Odometry(spec.odometry)  # the estimate the autopilot reports
    if autopilot == "ardupilot":  # hovering in LOITER, the pilot's hand-over to GUIDED
        fake: Any = FakeArduCopter(port, model=quad, armed=True, mode="LOITER",
                                   telemetry_hz=spec.odometry.rate_hz, odometry=odometry).start()
    else:
        fake = FakePX4(port, model=quad, armed=True, mode="POSCTL",
                       telemetry_hz=spec.odometry.rate_hz, odometry=odometry).start()
    from colpred_daemon.runtime.threads import limit_compute_threads

    limit_compute_threads(1)  # as the daemon's process (runtime.compute_threads)
    clock = WallClock()
    try:
        render = spec.controller == "nmpc"
        cam = SimDepthCamera(scene, spec.camera_model, spec.mount, spec.camera)
        source = WallDepthSource(cam, fake, render=render)
        probe = ProbedController(ctrl, clock, spec.controller, spec.mount, oracle_obstacles(scene),
                                 scene.primitives(), score_bound(cfg),
                                 camera_model=spec.camera_model,
                                 clearance_m=exact_field_clearance(spec))
        mission = mission_for(spec, goal, cfg, url=f"udpin://127.0.0.1:{port}")
        link = make_link("px4" if autopilot == "px4" else "auto", mission.connection.url, 10.0,
                         spec.odometry.rate_hz)
        daemon = Daemon(mission, DaemonParts(clock, source, link, encoder, lambda: probe,
                                             spec.preprocessor()), spec.mount)
        daemon.avoidance = spec.controller != "no-avoidance"
        monitor = OutcomeMonitor(scene, goal, spec.drone_radius, spec.goal_radius, batch=1)
        max_time = spec.max_time or (2.5 * float(np.linalg.norm(goal - start.p)) / spec.speed + 10.0)
        wall0 = time.perf_counter()
        task = asyncio.get_running_loop().create_task(daemon.run())
        log = EpisodeLog()
        verdict: Verdict | None = None
        t_engaged: float | None = None
        t_start = clock.now()
        while verdict is None:
            await asyncio.sleep(MONITOR_PERIOD)
            t = clock.now() - t_start
            if task.done():
                task.result()
                verdict = Verdict(FAILSAFE_STOP, t, len(log.t), "daemon exited")
                break
            st = fake.state
            if t_engaged is None and fake.core.mode == fake.core.OFFBOARD_MODE:
                t_engaged = t
            log.t.append(t)
            log.p.append(np.array(st.p, float))
            log.v.append(np.array(st.v, float))
            log.yaw.append(float(getattr(st, "yaw", 0.0)))
            log.tilt.append(float(getattr(st, "tilt", 0.0)))
            from colpred_daemon.control.ocp import velocity_reference

            log.v_ref.append(velocity_reference(log.p[-1], goal, spec.speed, cfg.arrival_radius))
            log.cmd.append((math.nan,) * 4)
            last = probe.steps[-1] if probe.steps else (t, "waiting", math.nan, math.nan, False, False)
            log.status.append(last[1])
            log.score_first.append(last[2])
            log.score_last.append(last[3])
            log.horizon_violation.append(last[4])
            verdict = monitor.add(t, st.p)
            if verdict is None and daemon.state == FAILSAFE:
                verdict = Verdict(SOLVER_FAILURE, t, len(log.t) - 1, "daemon requested Hold after solver failures")
            elif verdict is None and daemon.state == DISENGAGED:
                verdict = Verdict(FAILSAFE_STOP, t, len(log.t) - 1, "daemon disengaged")
            elif verdict is None and t > max_time:
                verdict = Verdict(TIMEOUT, t, len(log.t) - 1, f"{max_time:.1f} s elapsed")
        daemon.request_shutdown("episode end")
        try:
            await asyncio.wait_for(task, 5.0)
        except BaseException:
            pass
    finally:
        fake.stop()
    p_arr = np.asarray(log.p).reshape(-1, 3)
    path = float(np.linalg.norm(np.diff(np.vstack([start.p[None], p_arr]), axis=0), axis=1).sum())
    steps = probe.steps
    return EpisodeResult(
        spec=spec_dict(spec), scene_name=getattr(scene, "name", "") or spec.scenario,
        outcome=verdict.outcome, detail=verdict.detail, t_end=verdict.t,
        time_to_goal=verdict.t if verdict.outcome == SUCCESS else None, path_length=path,
        min_clearance=monitor.min_clearance, mean_speed=path / verdict.t if verdict.t > 0 else 0.0,
        solve_times_s=probe.solve_times, n_steps=len(steps), violation_steps=sum(s[4] for s in steps),
        max_score=probe.max_score if math.isfinite(probe.max_score) else math.nan,
        frames=source.delivered, wall_s=time.perf_counter() - wall0, start=start.p.tolist(),
        t_engaged=t_engaged if t_engaged is not None else 0.0,
        goal=goal.tolist(), log=log, obstacles=scene, score_bound=probe.score_bound,
    )
