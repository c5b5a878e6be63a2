"""Encoder latency benchmark: one 480x270 depth image -> z, onnxruntime CPU vs torch eager.

``python -m tools.bench encoder [--model models/default] [--samples 300] [--warmup 30] [--threads 1 2] [--json F]``

Times ``Encoder.encode`` (the daemon's call, input checks included) with ``time.perf_counter``
after warm-up; reports p50/p99/max in ms. Without a model directory a randomly initialized network
of the default architecture is used (latency does not depend on the weight values).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _model(path: str | None, tmp: Path):
    from colpred_daemon.geometry import CameraModel
    from colpred_daemon.perception.model_file import load_model, save_model
    from colpred_daemon.perception.network import CollisionNet, NetworkConfig

    if path and Path(path).is_dir():
        return load_model(path), path
    import torch

    torch.manual_seed(0)
    net = CollisionNet(NetworkConfig())
    save_model(net, tmp / "random", CameraModel(), 0.0, 0.0)
    return load_model(tmp / "random"), "random-init default architecture"


def time_encoder(enc, depth: np.ndarray, samples: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        enc.encode(depth)
    t = np.empty(samples)
    for k in range(samples):
        t0 = time.perf_counter()
        enc.encode(depth)
        t[k] = time.perf_counter() - t0
    ms = t * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "mean_ms": float(ms.mean()),
        "samples": samples,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench encoder", description=__doc__.splitlines()[0])
    p.add_argument("--model", default="models/default")
    p.add_argument("--samples", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--backends", nargs="+", default=["onnxruntime", "torch-cpu"])
    p.add_argument("--json", dest="json_path", default=None)
    args = p.parse_args(argv)
    if args.samples < 200:
        print("error: --samples must be >= 200 for a p99", file=sys.stderr)
        return 2
    import torch

    from colpred_daemon.perception.encoder import Encoder

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            model, source = _model(args.model, Path(tmp))
            rng = np.random.default_rng(0)
            depth = rng.uniform(0.1, 1.0, model.camera.shape).astype(np.float32)
            for backend in args.backends:
                for th in args.threads:
                    enc = Encoder.from_model(model, device=backend, threads=th)
                    r = time_encoder(enc, depth, args.samples, args.warmup)
                    rows.append({"backend": enc.backend, "threads": th, **r})
        except (ValueError, OSError) as e:
            print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
            return 2
    load = os.getloadavg()
    print(f"encoder latency, one {model.camera.width}x{model.camera.height} image, model: {source}")
    print(f"{'backend':18s} {'threads':>7s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    for r in rows:
        print(f"{r['backend']:18s} {r['threads']:7d} {r['p50_ms']:8.2f} {r['p99_ms']:8.2f} {r['max_ms']:8.2f}")
    print(f"target p50 <= 7 ms (aim 2 ms); 1-min load average at the end: {load[0]:.2f}")
    out = {
        "benchmark": "encoder",
        "model": source,
        "image": [model.camera.height, model.camera.width],
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, no GPU" if not torch.cuda.is_available() else torch.cuda.get_device_name(0),
        "loadavg_1min": load[0],
        "warmup": args.warmup,
        "rows": rows,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
