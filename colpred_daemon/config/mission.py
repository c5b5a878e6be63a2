"""The mission YAML: everything one daemon run needs, validated before anything starts.

Sections (all optional, defaults below and in ``config/mission.yaml``)::

    connection: url, connect_timeout_s, telemetry_hz, system_id, signing_key_file
    source:     camera (realsense | replay | mock), pose (mavlink | t265 | replay), sizes, paths
    camera:     the model camera and the body->camera mount (CameraConfig, config/camera.yaml)
    model:      path of the model directory, encoder device
    perception: depth preprocessing: hole rule, stereo-shadow fill (PerceptionConfig, perception.py)
    nmpc:       NMPCConfig (colpred_daemon.control.config)
    goal:       position relative to the pose at start (x forward / y left / z up at the start
                heading, as in the paper's experiment), or in world coordinates; speed
    limits:     clamps on every setpoint sent
    failsafe:   freshness limits and reaction parameters
    vehicle:    arm policy, auto start
    recording:  where every flight is written
    control:    local control socket
    guidance:   the sub-goal layer above the NMPC (GuidanceConfig, control/guidance/config.py)

Relative paths are resolved against the working directory (systemd: WorkingDirectory=).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .camera import CameraConfig
from .perception import PerceptionConfig
from .loader import ConfigError, load_section, merge_mappings, read_yaml
from .url import parse_url

from ..control.guidance.config import GuidanceConfig

try:  # owned by the NMPC engineer; the mission loader must not break without it
    from ..control.config import NMPCConfig
except ImportError:  # pragma: no cover - only while the control package is incomplete
    NMPCConfig = None  # type: ignore[assignment,misc]

# MAVSDK 4 (the Python binding and the C++ core it wraps) has no MAVLink 2 signing API: a key
# cannot be applied, so a configured one is refused rather than silently ignored.
SIGNING_UNSUPPORTED = ("MAVLink 2 signing is not supported by the MAVSDK 4 link (its API has no "
                       "signing calls); remove the key, or sign on a MAVLink router between the "
                       "daemon and the autopilot")


@dataclass(frozen=True)
class ConnectionConfig:
    url: str = "udpin://0.0.0.0:14540"
    connect_timeout_s: float = 30.0
    telemetry_hz: float = 50.0
    # The autopilot to follow (MAVLink system id 1..255); 0 = the first autopilot seen. Every
    # other system is ignored, and nothing is addressed to it.
    system_id: int = 0
    signing_key_file: str = ""  # see SIGNING_UNSUPPORTED

    def validate(self) -> None:
        try:
            parse_url(self.url)
        except ValueError as e:
            raise ValueError(f"url {e}") from None
        if not self.connect_timeout_s > 0:
            raise ValueError(f"connect_timeout_s must be > 0, got {self.connect_timeout_s}")
        if not 1.0 <= self.telemetry_hz <= 400.0:
            raise ValueError(f"telemetry_hz must be in [1, 400] Hz, got {self.telemetry_hz}")
        if not 0 <= self.system_id <= 255:
            raise ValueError(f"system_id must be in 0..255 (0 = first autopilot seen), "
                             f"got {self.system_id}")
        if self.signing_key_file:
            raise ValueError(f"signing_key_file: {SIGNING_UNSUPPORTED}")


@dataclass(frozen=True)
class SourceConfig:
    camera: Literal["realsense", "replay", "mock"] = "realsense"
    pose: Literal["mavlink", "t265", "replay"] = "mavlink"
    width: int = 480
    height: int = 270
    fps: int = 30
    serial: str = ""
    replay_path: str = ""
    replay_speed: float = 1.0
    mock_seed: int = 0

    def validate(self) -> None:
        if (self.camera == "replay" or self.pose == "replay") and not self.replay_path:
            raise ValueError("replay_path is needed by the replay sources")
        for name in ("width", "height"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 1 <= self.fps <= 300:
            raise ValueError(f"fps must be in 1..300, got {self.fps}")
        if not (math.isfinite(self.replay_speed) and self.replay_speed > 0):
            raise ValueError(f"replay_speed must be > 0 (1 = recorded pace), got {self.replay_speed}")


@dataclass(frozen=True)
class ModelConfig:
    path: str = "models/default"
    # onnxruntime execution provider: auto (CUDA when onnxruntime-gpu offers it, else CPU) | cpu |
    # cuda | tensorrt; a missing provider stops the start-up unless device_fallback (then CPU).
    device: Literal["auto", "cpu", "cuda", "tensorrt"] = "auto"
    device_fallback: bool = False
    # CPU encoder threads (onnxruntime intra-op / torch); 1 runs it in the calling background
    # worker, so it never competes with the control loop at the loop's priority. 0 = library default.
    threads: int = 1

    def validate(self) -> None:
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")


@dataclass(frozen=True)
class GoalConfig:
    position: tuple[float, float, float] = (15.0, 0.0, 0.0)
    frame: Literal["start", "world"] = "start"
    speed: float = 1.5
    tolerance_m: float = 0.5

    def validate(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0 m/s, got {self.speed}")
        if not self.tolerance_m > 0:
            raise ValueError("tolerance_m must be > 0")


@dataclass(frozen=True)
class LimitsConfig:
    """|setpoint| clamps (m/s, rad/s); forward may be limited separately backwards."""

    forward_max: float = 3.0
    backward_max: float = 0.5
    # lateral: the NMPC's turn lead (setpoint_lateral_lead) commands about speed * yaw_rate * tau
    # sideways in fast turns; yaw rate: at least nmpc.yaw_rate_max, or the clamp cuts the turns.
    lateral_max: float = 2.0
    vertical_max: float = 1.0
    yaw_rate_max: float = 2.0

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name} must be >= 0, got {v}")


@dataclass(frozen=True)
class FailsafeConfig:
    depth_max_age_s: float = 0.2  # ~6 frames at 30 fps
    pose_max_age_s: float = 0.1  # ~5 samples at 50 Hz
    latent_max_age_s: float = 0.25  # capture -> now, includes fill + encode
    solver_failures_to_hold: int = 10  # K consecutive failed steps -> Hold, leave offboard
    link_timeout_s: float = 0.5  # no telemetry this long while engaged = link lost (disengage)
    stream_before_offboard_s: float = 1.0  # PX4 needs a setpoint stream before OFFBOARD
    shutdown_timeout_s: float = 1.5  # SIGTERM -> exit budget for zero + leave offboard

    def validate(self) -> None:
        for name in ("depth_max_age_s", "pose_max_age_s", "latent_max_age_s", "link_timeout_s",
                     "stream_before_offboard_s", "shutdown_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.solver_failures_to_hold < 1:
            raise ValueError("solver_failures_to_hold must be >= 1")


@dataclass(frozen=True)
class VehicleConfig:
    # Which autopilot rules the link speaks: px4 (MAVSDK offboard: OFFBOARD to engage, Hold to
    # leave), ardupilot (Copter GUIDED to engage, LOITER / BRAKE to leave, GUID_TIMEOUT), or auto:
    # the first HEARTBEAT's autopilot field decides.
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    # The daemon arms the vehicle only if this is explicitly true (and only on start).
    allow_arm: bool = False
    # Engage offboard by itself once inputs are fresh (otherwise wait for `ctl start`).
    auto_start: bool = False


@dataclass(frozen=True)
class RecordingConfig:
    enabled: bool = True
    # strftime pattern; a dry-run writes next to its input unless --out is given.
    path: str = "data/flights/flight-%Y%m%d-%H%M%S.mcap"
    record_depth: bool = True
    # Where the file is written on wall time: "process", a child process (nothing of it holds
    # the daemon's GIL; recording/process.py), or "thread", a thread of the daemon (measured:
    # it disturbed the hole filling and the loop, docs/benchmarks.md). Simulated time (lockstep,
    # --fast) always writes on a thread, losslessly.
    writer: Literal["process", "thread"] = "process"


@dataclass(frozen=True)
class ControlSocketConfig:
    socket_path: str = "/run/colpred/control.sock"
    enabled: bool = True


@dataclass(frozen=True)
class RuntimeConfig:
    """Scheduling knobs of the wall clock (see runtime/clock.py)."""

    # Only where no timerfd exists (not Linux; runtime/timerfd.py wakes every sleeper precisely
    # without blocking the loop): wake spin_s before each control tick and sleep the rest with a
    # high-resolution blocking sleep (selector timeouts are rounded up to 1 ms, so > 1 ms); the
    # event loop is blocked for at most spin_s per tick. No CPU cost.
    spin_s: float = 0.002
    # Nice value of the background workers (decoding, hole filling, encoding) relative to the
    # event loop and the NMPC step.
    background_nice: int = 5
    workers: int = 2
    # Where the MAVLink-port instance lock lives ("" = the control socket's directory, the
    # service's RuntimeDirectory); see runtime/instance_lock.py.
    lock_dir: str = ""
    # Threads of the numeric libraries' own pools (OpenBLAS, OpenCV) per call. 1: a small
    # multi-threaded BLAS/OpenCV call waits for a thread on the other core, so with that core
    # busy a 1 ms call takes 100+ ms (issue 15: stale depth under load).
    compute_threads: int = 1
    # Hold a Linux PM QoS request (/dev/cpu_dma_latency) of cpu_latency_us while flying or
    # replaying, so idle cores do not sleep deeply between ticks (runtime/pm_qos.py: on the test
    # VM it halved the control period's jitter p99 and cut depth -> setpoint p99 by 3-15 ms).
    # Costs power; needs root or the udev rule in systemd/; without it: a warning, no request.
    cpu_latency_qos: bool = True
    cpu_latency_us: int = 0
    # Python's GIL switch interval: how long a worker's Python code may keep the GIL while the
    # event loop waits for it (CPython's default is 5 ms). A late tick was the loop waiting for
    # the GIL, not for a core, once per return from the selector (docs/benchmarks.md, "GIL").
    gil_switch_interval_s: float = 0.0001

    def validate(self) -> None:
        if not 1e-5 <= self.gil_switch_interval_s <= 0.005:
            raise ValueError(f"gil_switch_interval_s must be in [1e-05, 0.005] s, got "
                             f"{self.gil_switch_interval_s}")
        if not 0 <= self.cpu_latency_us <= 100_000:
            raise ValueError(f"cpu_latency_us must be in 0..100000 us, got {self.cpu_latency_us}")
        if not 0.0 <= self.spin_s <= 0.005:
            raise ValueError(f"spin_s must be in [0, 0.005] s, got {self.spin_s}")
        if not 0 <= self.background_nice <= 19:
            raise ValueError("background_nice must be in 0..19")
        if self.workers < 1:
            raise ValueError("workers must be >= 1")
        if self.compute_threads < 1:
            raise ValueError("compute_threads must be >= 1")


@dataclass(frozen=True)
class MissionConfig:
    connection: ConnectionConfig = field(default_factory=ConnectionConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    control: ControlSocketConfig = field(default_factory=ControlSocketConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    nmpc: Any = None  # NMPCConfig, loaded separately (see load_mission)
    log_level: Literal["debug", "info", "warning", "error"] = "info"

    @property
    def rate_hz(self) -> float:
        return float(getattr(self.nmpc, "rate_hz", 100.0))


def load_mission(path: str | Path, overrides: dict[str, Any] | None = None) -> MissionConfig:
    """Read and validate a mission file; ConfigError("file: key: problem") on the first issue."""
    data = read_yaml(path)
    if overrides:
        data = merge_mappings(data, overrides)
    return mission_from_mapping(data, path)


def mission_from_mapping(data: dict[str, Any], file: Any = "<mission>") -> MissionConfig:
    data = dict(data)
    nmpc_raw = data.pop("nmpc", None) or {}
    if not isinstance(nmpc_raw, dict):
        raise ConfigError(file, "nmpc", f"expected a mapping, got {nmpc_raw!r}")
    cfg = load_section(MissionConfig, data, file=file)
    if NMPCConfig is not None:
        nmpc = load_section(NMPCConfig, nmpc_raw, file=file, prefix="nmpc")
    else:
        nmpc = dict(nmpc_raw)
    cfg = dataclasses.replace(cfg, nmpc=nmpc)
    speed_cap = getattr(nmpc, "v_max", None)
    if speed_cap is not None and cfg.goal.speed > speed_cap:
        raise ConfigError(file, "goal.speed", f"{cfg.goal.speed} exceeds nmpc.v_max = {speed_cap}")
    if cfg.goal.speed > cfg.limits.forward_max:
        raise ConfigError(file, "goal.speed",
                          f"{cfg.goal.speed} exceeds limits.forward_max = {cfg.limits.forward_max}")
    if cfg.guidance.enabled and cfg.guidance.scan_yaw_rate > cfg.limits.yaw_rate_max:
        # the setpoint clamp would cut every turn in place, and the layer's turns would
        # end late against its deadlines (face_goal's turn alone has none: clamped, it is slower)
        raise ConfigError(file, "guidance.scan_yaw_rate",
                          f"{cfg.guidance.scan_yaw_rate} exceeds limits.yaw_rate_max = "
                          f"{cfg.limits.yaw_rate_max}")
    return cfg


