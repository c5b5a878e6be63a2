"""``python -m tools.bench field [--nmpc config/nmpc_fast.yaml] [--samples 300] [--seed 0]
[--json out.json]``

The guidance layer's field sample: what the daemon's ``field`` task does with each image it
samples (10 Hz, on the planner lane, off the control tick): the survey's rays and the map's rays
(``sample_field``) through the depth field (``guidance.field: depth``), the frame's horizon
profile made inside it as in the daemon. The frame is synthetic and seeded: a wall 3 m ahead
across the view with a 1.4 m opening 1 m off the axis, and a share of stereo holes. The settings
are the ``guidance:`` section of ``--nmpc`` (the fast profile by default), flown once as they
are and once with the map's rays at the survey's depth (``map_depth_m`` 0), interleaved, so the
two rows share the same minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import types
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .pipeline import percentiles

ROOT = Path(__file__).resolve().parents[2]
WARMUP = 20  # samples dropped before the figures
WALL_M = 3.0  # depth of the wall across the view (m)
OPENING_M = (1.0, 2.4)  # the opening's span, camera x (m) at the wall
HOLE_SHARE = 0.05  # pixels with no data (stereo holes)


def wall_frame(camera: Any, seed: int) -> np.ndarray:
    """A device frame in metres on ``camera`` (0 = no data): the wall, nothing behind the opening
    within range, ``HOLE_SHARE`` of the pixels holes."""
    u = np.arange(camera.width) + 0.5
    x_at_wall = (u - camera.cx) / camera.fx * WALL_M
    frame = np.full(camera.shape, WALL_M, np.float32)
    frame[:, (x_at_wall >= OPENING_M[0]) & (x_at_wall <= OPENING_M[1])] = 0.0
    holes = np.random.default_rng(seed).random(camera.shape) < HOLE_SHARE
    frame[holes] = 0.0
    return frame


def bench(cfgs: dict[str, Any], samples: int, seed: int) -> dict[str, dict[str, Any]]:
    """Per settings, the wall time (ms) of ``sample_field`` on a fresh frozen depth field."""
    from colpred_daemon.control.guidance.field import FrozenDepthField
    from colpred_daemon.control.guidance.sampling import FieldQuery, sample_field
    from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler
    from colpred_daemon.perception.filling import DepthPreprocessor
    from colpred_daemon.perception.profile import depth_profile

    camera = CameraModel()
    view = CameraMount().camera_pose(Pose(np.array([0.0, 0.0, 1.5]),
                                          quat_from_euler(0.0, 0.0, 0.0)))
    measured = DepthPreprocessor(camera).measured(wall_frame(camera, seed))
    goal = np.array([8.0, 0.0, 1.5])
    times: dict[str, list[float]] = {k: [] for k in cfgs}
    for i in range(samples + WARMUP):
        for name, cfg in cfgs.items():
            image = types.SimpleNamespace(c0=view,
                                          profile=depth_profile(measured, camera,
                                                                cfg.depth_clearance_m))
            fld = FrozenDepthField(image, cfg.depth_clearance_m, camera.alpha_h)
            t0 = time.perf_counter()
            sample_field(cfg, FieldQuery(1, 0.0, view.p, goal, fld, view))
            if i >= WARMUP:
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: {"map_depth_m": cfgs[name].map_depth, "sample_ms": percentiles(t)}
            for name, t in times.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench field", description=__doc__)
    ap.add_argument("--nmpc", type=Path, default=ROOT / "config" / "nmpc_fast.yaml",
                    help="a file with a guidance: section (its field is made depth)")
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.samples < 10:
        print("error: --samples must be >= 10", file=sys.stderr)
        return 2
    from colpred_daemon.config import ConfigError, load_layered
    from colpred_daemon.control.guidance import GuidanceConfig
    from tools.sim.controllers import nmpc_file_layers

    try:
        cfg = load_layered(GuidanceConfig, nmpc_file_layers(a.nmpc), "guidance")
    except (ConfigError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = replace(cfg, field="depth")
    cfgs = {"as configured": cfg, "map rays at the survey's depth": replace(cfg, map_depth_m=0.0)}
    rows = bench(cfgs, a.samples, a.seed)
    load = os.getloadavg()[0]
    print(f"field sample (survey + map rays, depth field, profile made inside), {a.samples} "
          f"samples after {WARMUP} warm-up, load {load:.1f}")
    print(f"{'settings':<32} {'map m':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for name, r in rows.items():
        s = r["sample_ms"]
        print(f"{name:<32} {r['map_depth_m']:>6.1f} {s['p50']:>8.2f} {s['p99']:>8.2f} "
              f"{s['max']:>8.2f}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"nmpc": str(a.nmpc), "samples": a.samples,
                                      "seed": a.seed, "load": load, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
