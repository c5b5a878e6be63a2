"""One closed-loop episode on simulated time: world, vehicle, sensors, controller, verdict.

Lockstep, event-driven: the simulated time jumps from event to event (NMPC tick at
``control_rate_hz``, camera capture at its rate, odometry sample at its rate); the vehicle is
integrated exactly up to each event, so the camera captures at its own instants (not rounded to the
control grid) from the true pose, and the controller sees odometry at its own rate. Compute
(encoding, NMPC solving) takes zero simulated time here, like the daemon's ``SimClock``; its wall
time is measured and reported.

The controller side is a :class:`tools.sim.controllers.Brain`; the daemon mode
(:mod:`tools.sim.daemon_link`) replaces it with the real daemon's task graph.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_to_euler

from .camera import SimCameraParams, SimDepthCamera
from .outcome import (COLLISION, FAILSAFE_STOP, LMF_RADIUS, SOLVER_FAILURE, SUCCESS, TIMEOUT,
                      OutcomeMonitor, Verdict)
from .vehicle import Odometry, OdometryParams, Quadrotor, QuadrotorParams, VelocitySetpoint

CONTROLLERS = ("nmpc", "no-avoidance", "oracle")
# "daemon": the real daemon on SimClock (tools.sim.lockstep, the default); "direct": the same
# chain (preprocessing, encoder, NMPC, stale-depth rule) driven without the daemon's task graph.
ENGINES = ("daemon", "direct")


def score_bound(cfg: Any) -> float:
    """The NMPC constraint exp(logit)/2 <= collision_bound as a bound on the sigmoid score
    (0.5 for the paper's bound 0.5, eq. 7): the horizon "violates" above it."""
    e = 2.0 * float(cfg.collision_bound)
    return e / (1.0 + e)


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that defines an episode; same spec, same result (up to wall-time figures)."""

    scenario: str = "corridor"
    seed: int = 0
    controller: str = "nmpc"
    speed: float = 1.5
    scene_file: str | None = None
    model_dir: str = "models/default"
    max_time: float | None = None  # default: 2.5 x straight-line time + 10 s
    goal_radius: float = 0.5
    drone_radius: float = LMF_RADIUS
    control_rate_hz: float = 100.0
    max_consecutive_failures: int = 10  # the daemon's K: then Hold -> solver_failure
    stop_timeout_s: float = 8.0  # commanded ~zero motion this long (not at goal) -> failsafe_stop
    stale_depth_s: float = 0.5  # no usable image for this long -> zero setpoints (daemon rule)
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    odometry: OdometryParams = field(default_factory=OdometryParams)
    camera: SimCameraParams = field(default_factory=SimCameraParams)
    camera_model: CameraModel = field(default_factory=CameraModel)
    mount: CameraMount = field(default_factory=CameraMount)
    log: bool = True
    engine: str = "daemon"
    # The daemon's IP-Basic hole filling of each frame (as in flight). Off: no-return pixels stay
    # no-return (the training images' convention); for diagnosing perception vs control.
    hole_filling: bool = True
    # NMPC settings: a YAML with an ``nmpc:`` section (a mission file or config/nmpc.yaml);
    # None = the daemon's defaults, config/nmpc.yaml.
    nmpc_file: str | None = None

    def validate(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"unknown engine {self.engine!r} (choose {', '.join(ENGINES)})")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r} (choose {', '.join(CONTROLLERS)})")
        for name in ("speed", "goal_radius", "drone_radius", "control_rate_hz", "stop_timeout_s",
                     "stale_depth_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if self.max_time is not None and not (math.isfinite(self.max_time) and self.max_time > 0):
            raise ValueError(f"max_time must be > 0 s, got {self.max_time}")
        self.vehicle.validate()
        self.odometry.validate()
        self.camera.validate()


@dataclass
class EpisodeLog:
    """Per control tick (true state, reference, command, predictions) for metrics and plots."""

    t: list[float] = field(default_factory=list)
    p: list[np.ndarray] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    tilt: list[float] = field(default_factory=list)
    v_ref: list[np.ndarray] = field(default_factory=list)
    cmd: list[tuple[float, float, float, float]] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    score_first: list[float] = field(default_factory=list)
    score_last: list[float] = field(default_factory=list)
    horizon_violation: list[bool] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "t": np.asarray(self.t), "p": np.asarray(self.p).reshape(-1, 3),
            "v": np.asarray(self.v).reshape(-1, 3), "yaw": np.asarray(self.yaw),
            "tilt": np.asarray(self.tilt), "v_ref": np.asarray(self.v_ref).reshape(-1, 3),
            "cmd": np.asarray(self.cmd).reshape(-1, 4),
            "score_first": np.asarray(self.score_first, dtype=float),
            "score_last": np.asarray(self.score_last, dtype=float),
            "horizon_violation": np.asarray(self.horizon_violation, dtype=bool),
        }


@dataclass
class EpisodeResult:
    spec: dict[str, Any]
    scene_name: str
    outcome: str
    detail: str
    t_end: float
    time_to_goal: float | None
    path_length: float
    min_clearance: float
    mean_speed: float
    solve_times_s: list[float]
    n_steps: int
    violation_steps: int  # ticks whose predicted horizon had a node above the bound
    max_score: float
    frames: int
    wall_s: float
    start: list[float]
    goal: list[float]
    log: EpisodeLog | None = None
    obstacles: Any = None  # the Scene, for plots (not serialized)
    score_bound: float = 0.5  # the sigmoid-score bound of the run's NMPC (see score_bound())

    def summary(self) -> dict[str, Any]:
        st = np.asarray(self.solve_times_s) * 1e3
        return {
            "scenario": self.spec.get("scenario"), "scene": self.scene_name,
            "seed": self.spec.get("seed"), "controller": self.spec.get("controller"),
            "speed": self.spec.get("speed"), "outcome": self.outcome, "detail": self.detail,
            "t_end": round(self.t_end, 3),
            "time_to_goal": None if self.time_to_goal is None else round(self.time_to_goal, 3),
            "path_length": round(self.path_length, 3),
            "min_clearance": round(self.min_clearance, 4),
            "mean_speed": round(self.mean_speed, 3), "n_steps": self.n_steps,
            "nmpc_p50_ms": float(np.percentile(st, 50)) if st.size else None,
            "nmpc_p99_ms": float(np.percentile(st, 99)) if st.size else None,
            "violation_steps": self.violation_steps,
            "violation_frac": self.violation_steps / self.n_steps if self.n_steps else 0.0,
            "max_score": self.max_score, "frames": self.frames, "wall_s": round(self.wall_s, 2),
        }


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
    camera = SimDepthCamera(scene, spec.camera_model, spec.mount, spec.camera,
                            renderer=brain.renderer(spec.camera_model) if brain.needs_images else None) \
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
        t_next = min(ctrl_s.next, odom_s.next, camera.next_capture if camera else math.inf)
        if t_next > max_time:
            verdict = monitor.flush() or Verdict(TIMEOUT, state.t, n_steps, f"{max_time:.1f} s elapsed")
            break
        if t_next > state.t:
            state = vehicle.step(t_next - state.t, setpoint)
        if odom_s.next <= t_next + 1e-12:
            odom_s.pop()
            brain.on_odometry(odom.sample(state))
        if camera is not None:  # captures what is due now (exact pose), delivers what is late enough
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
            moving = math.hypot(cmd.forward, cmd.right) > 0.05 or abs(cmd.down) > 0.05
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
        spec=_spec_dict(spec), scene_name=getattr(scene, "name", "") or spec.scenario,
        outcome=verdict.outcome, detail=verdict.detail, t_end=t_end,
        time_to_goal=t_end if verdict.outcome == SUCCESS else None,
        path_length=path, min_clearance=monitor.min_clearance,
        mean_speed=path / t_end if t_end > 0 else 0.0,
        solve_times_s=solve_times, n_steps=n_steps, violation_steps=violations,
        max_score=max_score if math.isfinite(max_score) else math.nan, frames=frames,
        wall_s=time.perf_counter() - wall0, start=start.p.tolist(), goal=goal.tolist(),
        log=log if spec.log else None, obstacles=scene, score_bound=bound,
    )


def simulate(spec: EpisodeSpec, scene: Any | None = None) -> EpisodeResult:
    """One episode with the spec's engine."""
    if spec.engine == "daemon":
        from .lockstep import run_daemon_episode

        return run_daemon_episode(spec, scene)
    return run_episode(spec, scene=scene)


def _spec_dict(spec: EpisodeSpec) -> dict[str, Any]:
    d = asdict(spec)
    d["camera_model"] = spec.camera_model.to_dict()
    d["mount"] = {"position": list(spec.mount.position), "pitch": spec.mount.pitch}
    return d
