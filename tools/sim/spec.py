"""What defines and what comes out of a closed-loop episode, shared by both engines.

:class:`EpisodeSpec` (inputs), :class:`EpisodeLog` / :class:`EpisodeResult` (outputs) and the
score bound live here so that the direct engine (:mod:`tools.sim.episode`), the daemon engine
(:mod:`tools.sim.lockstep`) and the realtime mode depend on them, not on each other.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from colpred_daemon.config.perception import PerceptionConfig
from colpred_daemon.geometry import CameraModel, CameraMount

from .camera import SimCameraParams
from .outcome import LMF_RADIUS
from .sensing import Sensing, describe
from .vehicle import OdometryParams, QuadrotorParams

CONTROLLERS = ("nmpc", "no-avoidance", "oracle")
# "daemon": the real daemon on SimClock (tools.sim.lockstep, the default); "direct": the same
# chain (preprocessing, encoder, NMPC, stale-depth rule) driven without the daemon's task graph.
ENGINES = ("daemon", "direct")


def score_bound(cfg: Any) -> float:
    """The NMPC constraint exp(logit)/2 <= collision_bound as a bound on the sigmoid score
    (0.5 for the paper's bound 0.5, eq. 7): the horizon "violates" above it."""
    e = 2.0 * float(cfg.collision_bound)
    return e / (1.0 + e)


_PERCEPTION = PerceptionConfig()  # the daemon's preprocessing defaults (read only)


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
    # The filler's rule for large no-return regions (colpred_daemon.perception.filling: fill, free,
    # near) and the size from which a region of holes counts as large (pixels).
    hole_rule: str = _PERCEPTION.large_hole
    hole_rule_px: int = _PERCEPTION.large_hole_px
    # Rule open's reach into open space (px) and the stereo-shadow fill's baseline (m, 0 = off):
    # the daemon's defaults (colpred_daemon.config.perception).
    open_spread_px: float = _PERCEPTION.open_spread_px
    stereo_baseline_m: float = _PERCEPTION.stereo_baseline_m
    # The near-field guard's band (m above the minimum range; 0 = off). Its minimum range is the
    # camera's (NoReturn.min_m): what the daemon's mission would say for that camera.
    near_band_m: float = _PERCEPTION.near_band_m
    # The sensing preset's name (with its overrides) the camera and odometry parts came from; a label
    # for result rows, see with_sensing().
    sensing: str = "ideal"
    # NMPC settings: a YAML with an ``nmpc:`` section (a mission file or config/nmpc.yaml);
    # None = the daemon's defaults, config/nmpc.yaml.
    nmpc_file: str | None = None
    # The guidance layer above the NMPC (sub-goals, scans, stall escapes); nmpc and oracle.
    guidance: bool = False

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
        from colpred_daemon.perception.filling import HOLE_RULES

        if self.hole_rule not in HOLE_RULES:
            raise ValueError(f"unknown hole rule {self.hole_rule!r} (choose {', '.join(HOLE_RULES)})")
        if self.hole_rule_px < 1:
            raise ValueError(f"hole_rule_px must be >= 1, got {self.hole_rule_px}")
        if not (math.isfinite(self.near_band_m) and 0.0 <= self.near_band_m <= 2.0):
            raise ValueError(f"near_band_m must be in [0, 2] m (0 = off), got {self.near_band_m}")

    def with_sensing(self, sensing: Sensing) -> "EpisodeSpec":
        """This spec with a sensing preset's camera and odometry parts (rates and seeds kept)."""
        return replace(self, sensing=sensing.name,
                       camera=replace(self.camera, effects=tuple(sensing.camera)),
                       odometry=replace(self.odometry, effects=tuple(sensing.odometry)))

    def preprocessor(self) -> Any:
        """The daemon's depth preprocessing for this episode (filling on/off and its hole rule)."""
        from colpred_daemon.perception.filling import DepthPreprocessor

        return DepthPreprocessor(self.camera_model, fill=self.hole_filling, large_hole=self.hole_rule,
                                 large_hole_px=self.hole_rule_px, open_spread_px=self.open_spread_px,
                                 stereo_baseline_m=self.stereo_baseline_m,
                                 min_range_m=self.min_range_m if self.near_band_m > 0 else 0.0,
                                 near_band_m=self.near_band_m)  # band 0: no minimum range, no guard

    def cell_settings(self) -> dict[str, Any]:
        """What a sweep cell flew with beyond its key (world, sensing, speed, controller): two rows
        with different settings are different cells (``tools.sim.sweep`` --reuse checks them)."""
        nmpc = self.nmpc_file
        if nmpc is not None:  # repo-relative: the same file of another checkout is the same file
            root = Path(__file__).resolve().parents[2]
            path = Path(nmpc).resolve()  # outside: resolved, so one file named two ways is one
            nmpc = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
        return {"engine": self.engine, "nmpc_file": nmpc, "guidance": self.guidance,
                "hole_filling": self.hole_filling, "hole_rule": self.hole_rule,
                "hole_rule_px": self.hole_rule_px, "open_spread_px": self.open_spread_px,
                "stereo_baseline_m": self.stereo_baseline_m,
                "near_band_m": self.near_band_m if self.min_range_m > 0 else 0.0}

    @property
    def min_range_m(self) -> float:
        """The simulated camera's minimum range (its NoReturn part's ``min_m``; 0 without one)."""
        from .sensing import NoReturn

        return max((e.min_m for e in self.camera.effects if isinstance(e, NoReturn)), default=0.0)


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
    # guidance events: {"t", "kind" (stall | escape | scan | align | explore), "detail", "p"}
    events: list = field(default_factory=list)
    # When the vehicle began flying the controller's setpoints: the autopilot entered its offboard
    # mode (daemon engine: after the daemon's setpoint lead-in, failsafe.stream_before_offboard_s);
    # 0 for the direct engine, whose first command is flown at once.
    t_engaged: float = 0.0
    # Frames the near-field guard read a no-return region as the camera's minimum range
    # (colpred_daemon.perception.near_field); 0 with the guard off.
    guarded_frames: int = 0

    @property
    def flight_speed(self) -> float:
        """Path length over the time flown under the controller (the offboard lead-in excluded)."""
        flown = self.t_end - self.t_engaged
        return self.path_length / flown if flown > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        st = np.asarray(self.solve_times_s) * 1e3
        return {
            "scenario": self.spec.get("scenario"), "scene": self.scene_name,
            "seed": self.spec.get("seed"), "controller": self.spec.get("controller"),
            "speed": self.spec.get("speed"), "sensing": self.spec.get("sensing", "ideal"),
            "hole_rule": self.spec.get("hole_rule", "fill"), "outcome": self.outcome, "detail": self.detail,
            "t_end": round(self.t_end, 3),
            "time_to_goal": None if self.time_to_goal is None else round(self.time_to_goal, 3),
            "path_length": round(self.path_length, 3),
            "min_clearance": round(self.min_clearance, 4),
            "mean_speed": round(self.mean_speed, 3), "t_engaged": round(self.t_engaged, 3),
            "flight_speed": round(self.flight_speed, 3), "n_steps": self.n_steps,
            "nmpc_p50_ms": float(np.percentile(st, 50)) if st.size else None,
            "nmpc_p99_ms": float(np.percentile(st, 99)) if st.size else None,
            "violation_steps": self.violation_steps,
            "violation_frac": self.violation_steps / self.n_steps if self.n_steps else 0.0,
            "max_score": self.max_score, "frames": self.frames, "guarded_frames": self.guarded_frames,
            "cell_settings": self.spec.get("cell_settings"), "wall_s": round(self.wall_s, 2),
            "stalls": sum(e["kind"] == "stall" for e in self.events),
            "escapes": sum(e["kind"] == "escape" for e in self.events),
            "scans": sum(e["kind"] == "scan" for e in self.events),
        }


def spec_dict(spec: EpisodeSpec) -> dict[str, Any]:
    """The spec as plain data (the result row's ``spec``)."""
    d = asdict(spec)
    d["camera_model"] = spec.camera_model.to_dict()
    d["mount"] = {"position": list(spec.mount.position), "pitch": spec.mount.pitch}
    d["camera"]["effects"] = describe(spec.camera.effects)
    d["odometry"]["effects"] = describe(spec.odometry.effects)
    d["cell_settings"] = spec.cell_settings()
    return d


def guarded_frames(preprocessor: Any) -> int:
    """How many frames a preprocessor's near-field guard acted on (0 without one)."""
    guard = getattr(preprocessor, "near_guard", None)
    return guard.guarded_frames if guard is not None else 0
