"""Make the shipped sample recording: the real daemon flies a mock-camera world in lockstep.

``python -m tools.sim.sample_flight [--model models/default] [--out samples/flight_sample.mcap]
[--duration 12] [--seed 0]``

The daemon under test is the production one (real encoder, real NeuralNMPC, real recorder) on a
:class:`SimClock`, talking to the in-process fake PX4 (:class:`CoreLink`) that flies the
simulator's quadrotor (tilting with acceleration); the mock camera ray-casts vertical pillars and
the ground from the vehicle's true pose at 30 fps with 2 % stereo-like holes; a ray that hits
nothing within d_max reads a far return (the device convention, see
:mod:`colpred_daemon.sources.mock`), so 0 means a hole and nothing else. Same seed, same bytes
(up to wall-time fields). The recording then replays with ``colpred-daemon --dry-run``.
"""
from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from colpred_daemon.config.loader import to_plain
from colpred_daemon.config.mission import load_mission
from colpred_daemon.geometry import Pose
from colpred_daemon.recording import Recorder
from colpred_daemon.runtime.assemble import build_core
from colpred_daemon.runtime.clock import SimClock
from colpred_daemon.runtime.daemon import Daemon, DaemonParts
from colpred_daemon.sources.mock import Cylinder, MockDepthSource

from .fake_px4 import CoreLink, FakePX4Core, KinematicVehicle

ROOT = Path(__file__).resolve().parents[2]
SAMPLE_EPOCH_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: simulated t = 0


def pillars(seed: int, length: float = 15.0) -> tuple[Cylinder, ...]:
    """A few pillars near the straight line to the goal (x axis), seeded."""
    rng = np.random.default_rng(seed)
    out = []
    for x in np.arange(3.0, length - 1.0, 2.5):
        out.append(Cylinder(float(x + rng.uniform(-0.5, 0.5)), float(rng.uniform(-1.5, 1.5)),
                            float(rng.uniform(0.2, 0.4))))
    return tuple(out)


def _vehicle(kind: str) -> Any:
    if kind == "quadrotor":
        from .vehicle import Quadrotor

        return Quadrotor(position=(0.0, 0.0, 1.5))
    return KinematicVehicle(position=(0.0, 0.0, 1.5))


async def _fly(daemon: Daemon, clock: SimClock, duration: float) -> int:
    task = asyncio.create_task(daemon.run())
    while clock.now() < duration and not task.done():
        await clock.advance(0.01)
    daemon.request_shutdown("sample done")
    while not task.done():
        await clock.advance(0.01)
    return task.result()


def make_sample(model: str, out: Path, duration: float, seed: int, config: Path,
                vehicle: str = "quadrotor", ground_z: float | None = None) -> dict[str, Any]:
    cfg = load_mission(config, overrides={
        "model": {"path": model, "device": "cpu"},
        "vehicle": {"auto_start": True, "allow_arm": False},
        "control": {"enabled": False},
        "goal": {"position": [15.0, 0.0, 0.0], "frame": "start", "speed": 1.5},
    })
    core_parts = build_core(cfg)
    clock = SimClock()
    core = FakePX4Core(_vehicle(vehicle), armed=True, mode="POSCTL")
    link = CoreLink(core)

    def true_pose() -> Pose:
        st = core.state
        return Pose(np.array(st.p, float), np.array(st.q, float))

    src = MockDepthSource(camera=core_parts.model.camera, mount=cfg.camera.mount(), rate_hz=30.0,
                          cylinders=pillars(seed), ground_z=ground_z, hole_fraction=0.02, seed=seed,
                          body_pose_fn=true_pose)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Simulated time starts at 0: log times are a fixed date plus it, so the same seed still
    # gives the same bytes (up to wall-time fields) and Foxglove shows a date, not 1970.
    rec = Recorder(out, epoch_offset_ns=SAMPLE_EPOCH_NS, stamp_clock="simulated", metadata={
        "run": {"mode": "sample_flight", "seed": seed, "duration_s": duration, "vehicle": vehicle,
                "tool": "python -m tools.sim.sample_flight"},
        "mission": {"json": json.dumps(to_plain(cfg), default=str)},
        "model": {"path": model, "encoder": core_parts.encoder.backend},
        "world": {"pillars": json.dumps([dataclasses.asdict(c) for c in src.cylinders]),
                  "ground_z": str(ground_z)}})
    daemon = Daemon(cfg, DaemonParts(clock, src, link, core_parts.encoder,
                                     core_parts.controller_factory, core_parts.preprocessor,
                                     recorder=rec))
    t0 = time.perf_counter()
    code = asyncio.run(_fly(daemon, clock, duration))
    s = daemon.stats.summary()
    return {"exit_code": code, "wall_s": time.perf_counter() - t0, "out": str(out),
            "bytes": out.stat().st_size, "final_position": core.state.p.tolist(),
            "frames": s["frames"], "motion_setpoints": s["motion_setpoints"],
            "goal_reached": daemon.goal_reached, "events": [e["kind"] for e in s["events"]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.sim.sample_flight", description=__doc__)
    ap.add_argument("--model", default="models/default")
    ap.add_argument("--out", type=Path, default=ROOT / "samples" / "flight_sample.mcap")
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "mission_dryrun.yaml")
    ap.add_argument("--vehicle", choices=("quadrotor", "kinematic"), default="quadrotor")
    ap.add_argument("--ground", type=float, default=None, help="ground plane height (m); "
                    "default none (the training worlds have no floor in view)")
    a = ap.parse_args(argv)
    try:
        info = make_sample(a.model, a.out, a.duration, a.seed, a.config, a.vehicle, a.ground)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(info, indent=1))
    return 0 if info["exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
