"""One closed-loop episode on simulated time: world, vehicle, sensors, controller, verdict.

Lockstep, event-driven: the simulated time jumps from event to event (NMPC tick at
``control_rate_hz``, camera capture at its rate and each frame's arrival at capture + latency,
odometry sample at its rate); the vehicle is
integrated exactly up to each event, so the camera captures at its own instants (not rounded to the
control grid) from the true pose, and the controller sees odometry at its own rate. Compute
(encoding, NMPC solving) takes zero simulated time here, like the daemon's ``SimClock``; its wall
time is measured and reported.

This is the "direct" engine: the controller side is a :class:`tools.sim.controllers.NMPCBrain`.
The "daemon" engine (:mod:`tools.sim.lockstep`) replaces it with the real daemon's task graph;
:func:`simulate` picks the spec's engine. The spec and result types are in :mod:`tools.sim.spec`
(re-exported here).
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from colpred_daemon.geometry import quat_to_euler

from .camera import SimDepthCamera
from .lockstep import run_daemon_episode
from .outcome import COLLISION, FAILSAFE_STOP, SOLVER_FAILURE, SUCCESS, TIMEOUT, OutcomeMonitor, Verdict
from .spec import (CONTROLLERS, ENGINES, EpisodeLog, EpisodeResult, EpisodeSpec, guarded_frames,
                   score_bound, spec_dict)
from .vehicle import Odometry, Quadrotor, VelocitySetpoint

__all__ = ["CONTROLLERS", "ENGINES", "EpisodeLog", "EpisodeResult", "EpisodeSpec", "reference_velocity",
           "run_episode", "score_bound", "simulate"]


def reference_velocity(p: np.ndarray, goal: np.ndarray, speed: float) -> np.ndarray:
    """The paper's reference: constant-norm velocity toward the goal (what the NMPC tracks)."""
    d = np.asarray(goal, dtype=float) - np.asarray(p, dtype=float)
    n = float(np.linalg.norm(d))
    return d * (speed / n) if n > 1e-9 else np.zeros(3)


class _Schedule:
    """Integer-indexed periodic event times (no floating drift): k / rate."""

    def __init__(self, rate_hz: float) -> None:
        self.rate = rate_hz
        self.k = 0

    @property
    def next(self) -> float:
        return self.k / self.rate

    def pop(self) -> None:
        self.k += 1


def run_episode(spec: EpisodeSpec, brain: Any | None = None, scene: Any | None = None) -> EpisodeResult:
    """Run one episode. ``brain`` defaults to the spec's controller; ``scene`` to the scenario's."""
    from .controllers import make_brain
    from .scenarios import build_scene, check_scene_task

    spec.validate()
    if scene is None:
        scene = build_scene(spec.scenario, spec.seed, scene_file=spec.scene_file)
    check_scene_task(scene, spec.drone_radius, spec.goal_radius)
    wall0 = time.perf_counter()
    start, goal = scene.start, np.asarray(scene.goal, dtype=float)
    _, _, yaw0 = quat_to_euler(start.q)
    if brain is None:
        brain = make_brain(spec, scene)
    vehicle = Quadrotor(spec.vehicle, start.p, yaw0)
    odom = Odometry(spec.odometry)
    camera = SimDepthCamera(scene, spec.camera_model, spec.mount, spec.camera) \
        if brain.needs_images else None
    monitor = OutcomeMonitor(scene, goal, spec.drone_radius, spec.goal_radius)
    max_time = spec.max_time or (2.5 * float(np.linalg.norm(goal - start.p)) / spec.speed + 10.0)
    brain.reset(goal, spec.speed)
    bound = score_bound(brain.ctrl.cfg)

    log = EpisodeLog()
    ctrl_s, odom_s = _Schedule(spec.control_rate_hz), _Schedule(spec.odometry.rate_hz)
    state = vehicle.state()
    setpoint = VelocitySetpoint()
    solve_times: list[float] = []
    n_steps = violations = consecutive_fail = frames = 0
    max_score = -math.inf
    last_motion_t = 0.0
    path = 0.0
    prev_p = state.p.copy()
    verdict: Verdict | None = None

    while verdict is None:
        t_next = min(ctrl_s.next, odom_s.next, camera.next_event if camera else math.inf)
        if t_next > max_time:
            verdict = monitor.flush() or Verdict(TIMEOUT, state.t, n_steps, f"{max_time:.1f} s elapsed")
            break
        if t_next > state.t:
            state = vehicle.step(t_next - state.t, setpoint)
        if odom_s.next <= t_next + 1e-12:
            odom_s.pop()
            brain.on_odometry(odom.sample(state))
        if camera is not None:  # captures what is due now (exact pose), delivers what has arrived
            for frame in camera.poll(state.t, state.pose):
                frames += 1
                brain.on_frame(frame)
        if ctrl_s.next <= t_next + 1e-12:
            ctrl_s.pop()
            cmd = brain.step(state.t)
            n_steps += 1
            setpoint = VelocitySetpoint(cmd.forward, cmd.right, cmd.down, cmd.yaw_rate)
            if cmd.solve_time_s is not None:
                solve_times.append(float(cmd.solve_time_s))
            scores = np.asarray(cmd.scores if cmd.scores is not None else [], dtype=float)
            violated = bool(scores.size and np.nanmax(scores) > bound)
            violations += violated
            if scores.size:
                max_score = max(max_score, float(np.nanmax(scores)))
            failed = cmd.status == "solver_failed" or not cmd.ok and cmd.status not in (
                "no_image_hold", "hold", "stale_hold")
            consecutive_fail = consecutive_fail + 1 if failed else 0
            moving = (math.hypot(cmd.forward, cmd.right) > 0.05 or abs(cmd.down) > 0.05
                      or abs(cmd.yaw_rate) > 0.05)  # a guidance scan turns in place
            if moving or n_steps == 1:
                last_motion_t = state.t
            path += float(np.linalg.norm(state.p - prev_p))
            prev_p = state.p.copy()
            if spec.log:
                log.t.append(state.t)
                log.p.append(state.p.copy())
                log.v.append(state.v.copy())
                log.yaw.append(state.yaw)
                log.tilt.append(state.tilt)
                log.v_ref.append(reference_velocity(state.p, goal, spec.speed))
                log.cmd.append((cmd.forward, cmd.right, cmd.down, cmd.yaw_rate))
                log.status.append(cmd.status)
                log.score_first.append(float(scores[0]) if scores.size else math.nan)
                log.score_last.append(float(scores[-1]) if scores.size else math.nan)
                log.horizon_violation.append(violated)
            verdict = monitor.add(state.t, state.p)
            if verdict is None and consecutive_fail >= spec.max_consecutive_failures:
                verdict = monitor.flush() or Verdict(
                    SOLVER_FAILURE, state.t, n_steps, f"{consecutive_fail} consecutive solver failures")
            if verdict is None and state.t - last_motion_t > spec.stop_timeout_s:
                verdict = monitor.flush() or Verdict(
                    FAILSAFE_STOP, state.t, n_steps,
                    f"no motion commanded for {spec.stop_timeout_s:.0f} s (last status {cmd.status})")

    # Cut the log at the verdict (a collision found in a batch ends the episode there).
    if spec.log and verdict.outcome in (COLLISION, SUCCESS) and verdict.index + 1 < len(log.t):
        for name in log.__dataclass_fields__:
            del getattr(log, name)[verdict.index + 1:]
    p_arr = np.asarray(log.p).reshape(-1, 3) if spec.log else None
    if p_arr is not None and len(p_arr) > 1:
        path = float(np.linalg.norm(np.diff(p_arr, axis=0), axis=1).sum()) + float(
            np.linalg.norm(p_arr[0] - start.p))
    t_end = verdict.t
    return EpisodeResult(
        spec=spec_dict(spec), scene_name=getattr(scene, "name", "") or spec.scenario,
        outcome=verdict.outcome, detail=verdict.detail, t_end=t_end,
        time_to_goal=t_end if verdict.outcome == SUCCESS else None,
        path_length=path, min_clearance=monitor.min_clearance,
        mean_speed=path / t_end if t_end > 0 else 0.0,
        solve_times_s=solve_times, n_steps=n_steps, violation_steps=violations,
        max_score=max_score if math.isfinite(max_score) else math.nan, frames=frames,
        guarded_frames=guarded_frames(getattr(brain, "preprocess", None)),
        wall_s=time.perf_counter() - wall0, start=start.p.tolist(), goal=goal.tolist(),
        log=log if spec.log else None, obstacles=scene, score_bound=bound,
        events=[{"t": round(t, 3), "kind": k, "detail": d, "p": [round(float(c), 3) for c in p]}
                for t, k, d, p in getattr(brain, "events", []) if t <= t_end + 1e-9],
    )


def simulate(spec: EpisodeSpec, scene: Any | None = None) -> EpisodeResult:
    """One episode with the spec's engine."""
    if spec.engine == "daemon":
        return run_daemon_episode(spec, scene)
    return run_episode(spec, scene=scene)
