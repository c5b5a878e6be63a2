"""Dataset benchmark: image pairs (raw + inflated) per second and labeller points per second.

``python -m tools.bench dataset [--pairs 60] [--warmup 5] [--batch 64] [--points 10000] [--json F]``

* pair: one clutter sample exactly as ``generate`` makes image i (scene draw, free camera pose,
  one warp launch for the raw depth and the collision image, uint16 conversion), single process;
* render only: the warp launch for the pair (scene already drawn);
* labeller: :func:`tools.dataset.labels.label_points` on (batch, points) normalized training points,
  numpy and torch (CPU, 1 thread).

Timings with ``time.perf_counter`` after warm-up; p50/p99/max per call; the CPU time of the process
(``time.process_time``) is reported too, since on a shared machine wall-clock rates understate what
one free core does. Targets (issue 2): >= 10
pairs/s (aim 20) at 480x270 on a 2-core CPU, labeller >= 20 M points/s.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np


def _stats(times: list[tuple[float, float]]) -> dict[str, float]:
    """Wall-clock p50/p99/max/mean (ms) and mean CPU time (ms) of (wall, cpu) samples."""
    t = np.asarray([w for w, _ in times])
    c = np.asarray([c for _, c in times])
    return {"p50_ms": float(np.percentile(t, 50) * 1e3), "p99_ms": float(np.percentile(t, 99) * 1e3),
            "max_ms": float(t.max() * 1e3), "mean_ms": float(t.mean() * 1e3),
            "cpu_mean_ms": float(c.mean() * 1e3), "n": int(t.size)}


def _time(fn: Callable[[int], Any], n: int, warmup: int) -> list[tuple[float, float]]:
    for k in range(warmup):
        fn(k)
    out = []
    for k in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(warmup + k)
        out.append((time.perf_counter() - t0, time.process_time() - c0))
    return out


def _rate(stats: dict[str, float], per_call: float = 1.0) -> tuple[float, float]:
    """(per second of wall clock, per second of CPU time) for per_call items per call."""
    return per_call / (stats["mean_ms"] / 1e3), per_call / (stats["cpu_mean_ms"] / 1e3)


def run(pairs: int, warmup: int, batch: int, points: int, seed: int = 0) -> dict[str, Any]:
    from colpred_daemon.geometry import CameraModel
    from tools.dataset.config import load_dataset_config
    from tools.dataset.generate import PairMaker, PairSpec
    from tools.dataset.labels import label_points, sample_training_points
    from tools.worlds.generators import clutter_sample

    cam = CameraModel()
    cfg = load_dataset_config()
    maker = PairMaker(PairSpec(cam, cfg, seed))
    pair_t = _time(maker.make, pairs, warmup)

    scenes = [clutter_sample(np.random.default_rng([seed, 10_000 + k]), cfg.clutter, cfg.drone_radius)
              for k in range(pairs + warmup)]
    render_t = _time(lambda k: maker.renderer.render_pair(scenes[k][0], scenes[k][1], cfg.drone_radius),
                     pairs, warmup)

    rng = np.random.default_rng(seed)
    imgs = np.stack([maker.renderer.render_pair(*scenes[k % len(scenes)], cfg.drone_radius)[1]
                     for k in range(batch)]).astype(np.float32)
    pts = sample_training_points(rng, batch, points, cam, cfg.safe_radius)
    reps = 10
    np_t = _time(lambda k: label_points(imgs, pts, cam, cfg.safe_radius), reps, 2)
    import torch

    torch.set_num_threads(1)
    ti, tp = torch.from_numpy(imgs), torch.from_numpy(pts)
    torch_t = _time(lambda k: label_points(ti, tp, cam, cfg.safe_radius), reps, 2)
    n_pts = batch * points
    pair, render = _stats(pair_t), _stats(render_t)
    lab_np, lab_t = _stats(np_t), _stats(torch_t)
    for st, k in ((pair, 1.0), (render, 1.0)):
        st["pairs_per_s"], st["pairs_per_cpu_s"] = _rate(st, k)
    for st in (lab_np, lab_t):
        w, c = _rate(st, n_pts / 1e6)
        st["mpoints_per_s"], st["mpoints_per_cpu_s"] = w, c
    return {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, no GPU",
        "resolution": f"{cam.width}x{cam.height}",
        "objects_per_scene": len(scenes[0][0].obstacles),
        "pair": pair,
        "render_pair": render,
        "labeller_numpy": lab_np,
        "labeller_torch_cpu_1thread": lab_t,
        "batch": batch, "points": points,
        "load_average_1min": os.getloadavg()[0],
    }


def table(r: dict[str, Any]) -> str:
    rows = [("pair (draw + render + uint16)", r["pair"], "pairs/s", "pairs_per_s", "pairs_per_cpu_s"),
            ("render_pair (one warp launch)", r["render_pair"], "pairs/s", "pairs_per_s", "pairs_per_cpu_s"),
            (f"labeller numpy {r['batch']}x{r['points']}", r["labeller_numpy"], "M points/s",
             "mpoints_per_s", "mpoints_per_cpu_s"),
            (f"labeller torch {r['batch']}x{r['points']}", r["labeller_torch_cpu_1thread"], "M points/s",
             "mpoints_per_s", "mpoints_per_cpu_s")]
    lines = [f"dataset benchmark, {r['resolution']}, {r['objects_per_scene']} obstacles/scene, "
             f"load avg {r['load_average_1min']:.1f} ({r['machine']}); single process",
             f"{'what':34s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'cpu ms':>8s}  "
             f"throughput (wall clock | per CPU second)"]
    for name, s, unit, kw, kc in rows:
        lines.append(f"{name:34s} {s['p50_ms']:8.2f} {s['p99_ms']:8.2f} {s['max_ms']:8.2f} "
                     f"{s['cpu_mean_ms']:8.2f}  {s[kw]:.1f} | {s[kc]:.1f} {unit}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench dataset", description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=60)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--points", type=int, default=10000)
    p.add_argument("--json", dest="json_path", default=None, help="write the figures to this JSON file")
    a = p.parse_args(argv)
    if min(a.pairs, a.batch, a.points) < 1 or a.warmup < 0:
        print("error: --pairs, --batch and --points must be >= 1, --warmup >= 0", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = run(a.pairs, a.warmup, a.batch, a.points)
    print(table(r))
    if a.json_path:
        try:
            Path(a.json_path).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json_path).write_text(json.dumps(r, indent=2) + "\n")
        except OSError as e:
            print(f"error: {a.json_path}: {e.strerror or e}", file=sys.stderr)
            return 2
    return 0
