"""Production assembly: a validated MissionConfig -> the daemon's parts.

Everything that can fail on bad input (model directory, recording, camera driver, connection URL)
fails here, before the link is opened, with a one-line ValueError subclass; the CLI turns that
into exit code 2 with nothing sent to any vehicle.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..config.loader import to_plain
from ..config.mission import MissionConfig
from ..perception.filling import DepthPreprocessor
from ..recording.outputs import check_outputs
from ..recording.schemas import TOPIC_POSE
from ..recording.process import RecorderProcess
from ..recording.writer import Recorder
from ..sources.base import SourceError
from ..vehicle.base import LinkError, NullLink
from .clock import SimClock, WallClock
from .daemon import Daemon, DaemonParts
from .notify import Notifier


class StartupError(ValueError):
    """Any startup problem: one line, exit code 2."""


@dataclass
class Assembled:
    daemon: Daemon
    clock: Any
    recording_path: Path | None
    fast: bool
    input_note: str | None = None  # e.g. "REC: unfinished recording, truncated at t = ..."


def _load_model(cfg: MissionConfig) -> Any:
    from ..perception.model_file import load_model

    return load_model(cfg.model.path, expected_camera=cfg.camera.model())


@dataclass
class Core:
    """The model-dependent parts shared by flight, dry-run and simulation."""

    model: Any
    encoder: Any
    controller_factory: Any
    preprocessor: DepthPreprocessor


def build_core(cfg: MissionConfig) -> Core:
    """Model, encoder, NMPC factory (built later by the daemon, off the loop), preprocessing."""
    from ..control.controller import NeuralNMPC
    from ..perception.encoder import Encoder

    model = _load_model(cfg)  # ModelError (ValueError) on a missing/broken model
    encoder = Encoder.from_model(model, cfg.model.device, threads=cfg.model.threads or None,
                                 fallback=cfg.model.device_fallback)
    mount = cfg.camera.mount()
    # The mission's speed is the NMPC's nominal one (the speed-aware horizon is built for it).
    nmpc_cfg = replace(cfg.nmpc, speed=cfg.goal.speed)

    def controller_factory() -> Any:
        return NeuralNMPC.from_config(nmpc_cfg, model, mount)

    return Core(model, encoder, controller_factory, cfg.perception.preprocessor(model.camera))


def _wall_clock(cfg: MissionConfig) -> WallClock:
    """The wall clock, with the numeric libraries' pools capped for it (process-wide, as the
    CLI does; the pipeline benchmark and other embedders come through here too: uncapped, a
    2-thread OpenCV call in the hole filling waited for the core the NMPC step was on)."""
    from .threads import limit_compute_threads

    rt = cfg.runtime
    limit_compute_threads(rt.compute_threads)
    return WallClock(rt.workers, rt.spin_s, rt.background_nice)


def default_dry_run_output(recording: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("out") / "dry-run" / f"{recording.stem}-dryrun-{stamp}.mcap"


def assemble(cfg: MissionConfig, dry_run: str | Path | None = None, fast: bool = False,
             out: str | Path | None = None, notifier: Notifier | None = None) -> Assembled:
    from ..sources.replay import Replay

    dry_out = None
    if dry_run is not None:  # before anything is built or written
        dry_out = Path(out) if out else default_dry_run_output(Path(dry_run))
        check_outputs({"--out": dry_out}, {"input recording": Path(dry_run)})
    core = build_core(cfg)
    model, encoder, controller_factory, pre = (core.model, core.encoder, core.controller_factory,
                                               core.preprocessor)
    mount = cfg.camera.mount()
    pose_source = None
    input_note = None
    rt = cfg.runtime
    if dry_run is not None:
        replay = Replay(dry_run)  # RecordingError (ValueError) if unreadable
        input_note = replay.truncation_note
        if replay.counts.get(TOPIC_POSE, 0) == 0:
            # Without poses every setpoint would be a stale-pose zero: nothing to dry-run.
            raise StartupError(f"{dry_run}: recording has no {TOPIC_POSE} messages; the dry-run "
                               "needs poses (import the bag with its odometry)")
        clock: Any = SimClock() if fast else _wall_clock(cfg)
        depth_source: Any = replay.depth_source()
        pose_source = replay.pose_source()
        link: Any = NullLink()
        rec_path = dry_out
        import dataclasses

        cfg = dataclasses.replace(
            cfg, vehicle=dataclasses.replace(cfg.vehicle, auto_start=True, allow_arm=False),
            control=dataclasses.replace(cfg.control, enabled=False))
    else:
        clock = _wall_clock(cfg)
        src = cfg.source
        if src.camera == "realsense":
            from ..sources.realsense import RealSenseDepthSource

            depth_source = RealSenseDepthSource(src.width, src.height, src.fps, src.serial or None)
        elif src.camera == "replay":
            depth_source = Replay(src.replay_path, src.replay_speed).depth_source()
        else:
            from ..sources.mock import MockDepthSource

            depth_source = MockDepthSource(camera=cfg.camera.model(), mount=mount,
                                           rate_hz=float(src.fps), seed=src.mock_seed)
        if src.pose == "t265":
            from ..sources.realsense import T265PoseSource

            pose_source = T265PoseSource()
        elif src.pose == "replay":
            pose_source = Replay(src.replay_path, src.replay_speed).pose_source()
        from ..vehicle.autopilot import make_link

        link = make_link(cfg.vehicle.autopilot, cfg.connection.url,
                         cfg.connection.connect_timeout_s, cfg.connection.telemetry_hz,
                         cfg.connection.system_id)
        rec_path = Path(time.strftime(cfg.recording.path)) if cfg.recording.enabled else None
    recorder = None
    if rec_path is not None:
        meta = {"mission": {"json": json.dumps(to_plain(cfg), default=str)},
                "model": {"path": str(model.path), "encoder": encoder.backend},
                "run": {"mode": "dry-run" if dry_run is not None else "flight",
                        "input": str(dry_run or ""), "fast": fast}}
        try:
            if cfg.recording.writer == "process" and not fast:
                recorder = RecorderProcess(rec_path, metadata=meta)
            else:
                # On simulated time nothing is real-time, so the recording loses nothing.
                recorder = Recorder(rec_path, metadata=meta, lossless=dry_run is not None and fast)
        except OSError as e:
            raise StartupError(f"{rec_path}: cannot write recording ({e.strerror or e})") from None
    parts = DaemonParts(clock=clock, depth_source=depth_source, link=link, encoder=encoder,
                        controller_factory=controller_factory, preprocessor=pre,
                        pose_source=pose_source, recorder=recorder, notifier=notifier,
                        exit_when_source_ends=dry_run is not None)
    daemon = Daemon(cfg, parts, mount)
    if dry_run is None and cfg.source.camera == "mock":
        # Closed loop for bench tests: the mock camera renders from the latest vehicle pose.
        def body_pose() -> Any:
            s = daemon.history.latest()
            return None if s is None else s.pose

        depth_source.body_pose_fn = body_pose
    return Assembled(daemon, clock, rec_path, fast, input_note)


__all__ = ["Assembled", "Core", "LinkError", "build_core", "SourceError", "StartupError", "assemble",
           "default_dry_run_output"]
