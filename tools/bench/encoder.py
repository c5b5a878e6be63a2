"""Encoder latency benchmark: one depth image -> z through onnxruntime's execution providers.

``python -m tools.bench encoder [--model models/default] [--providers cpu,cuda,tensorrt]
[--threads 1 2] [--samples 300] [--warmup 30] [--fallback] [--torch] [--json F]``

Times ``Encoder.encode`` (the daemon's call, input checks included) with ``time.perf_counter``
after warm-up; reports p50/p99/max in ms, the session start-up time (TensorRT builds its engine
then; cached afterwards) and the largest latent difference to the CPU provider. A provider this
onnxruntime lacks (the CPU wheel has no CUDA/TensorRT: install onnxruntime-gpu) is a one-line
error, exit 2, unless ``--fallback`` (the row then runs on CPU and says so). ``--torch`` adds
torch eager rows (needs the tools extra). Without a model directory a randomly initialized network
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
    from colpred_daemon.perception.model_file import load_model

    if path and Path(path).is_dir():
        return load_model(path), path
    import torch

    from colpred_daemon.geometry import CameraModel
    from colpred_daemon.perception.model_file import save_model
    from colpred_daemon.perception.network import CollisionNet, NetworkConfig

    torch.manual_seed(0)
    save_model(CollisionNet(NetworkConfig()), tmp / "random", CameraModel(), 0.0, 0.0)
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
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "mean_ms": float(ms.mean()), "samples": samples}


class _TorchEncoder:
    """torch eager on the model's weights.pt (comparison rows only; the daemon has no torch)."""

    def __init__(self, model: Any, threads: int) -> None:
        import torch

        self.torch = torch
        self.dev = "cuda" if torch.cuda.is_available() else "cpu"
        torch.set_num_threads(threads)
        self.enc = model.network().encoder.to(self.dev).eval()
        self.backend = f"torch-{self.dev}"

    def encode(self, depth: np.ndarray) -> np.ndarray:
        with self.torch.inference_mode():
            mu, _ = self.enc(self.torch.from_numpy(depth)[None, None].to(self.dev))
        return mu[0].cpu().numpy()


def machine(providers: list[str]) -> str:
    gpu = ""
    try:  # the GPU's name without torch: nvidia-smi where present
        import subprocess

        gpu = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return (f"{platform.machine()}, {os.cpu_count()} cores, {gpu or 'no GPU'}; onnxruntime "
            f"providers: {', '.join(providers)}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench encoder", description=__doc__.splitlines()[0])
    p.add_argument("--model", default="models/default")
    p.add_argument("--samples", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--threads", type=int, nargs="+", default=[1])
    p.add_argument("--providers", default="cpu", help="comma list of cpu, cuda, tensorrt")
    p.add_argument("--fallback", action="store_true", help="run a missing provider on CPU")
    p.add_argument("--torch", action="store_true", help="add torch eager rows")
    p.add_argument("--json", dest="json_path", default=None)
    args = p.parse_args(argv)
    if args.samples < 200:
        print("error: --samples must be >= 200 for a p99", file=sys.stderr)
        return 2
    from colpred_daemon.perception.encoder import DEVICES, Encoder, available_providers

    devices = [d.strip() for d in args.providers.split(",") if d.strip()]
    bad = [d for d in devices if d not in DEVICES]
    if bad or not devices:
        print(f"error: --providers: {bad or 'empty'} not in {', '.join(DEVICES)}", file=sys.stderr)
        return 2
    have = available_providers()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            model, source = _model(args.model, Path(tmp))
            depth = np.random.default_rng(0).uniform(0.1, 1.0, model.camera.shape).astype(np.float32)
            z_cpu = Encoder.from_model(model, "cpu", threads=1).encode(depth)
            for dev in devices:
                for th in args.threads:
                    t0 = time.perf_counter()
                    enc = Encoder.from_model(model, dev, threads=th, fallback=args.fallback)
                    z = enc.encode(depth)  # first run: CUDA/TensorRT finish their set-up here
                    start_s = time.perf_counter() - t0
                    r = time_encoder(enc, depth, args.samples, args.warmup)
                    rows.append({"requested": dev, "backend": enc.backend, "threads": th,
                                 "session_start_s": start_s,
                                 "max_abs_diff_vs_cpu": float(np.abs(z - z_cpu).max()), **r})
            if args.torch:
                for th in args.threads:
                    enc = _TorchEncoder(model, th)
                    z = enc.encode(depth)
                    rows.append({"requested": "torch", "backend": enc.backend, "threads": th,
                                 "session_start_s": 0.0,
                                 "max_abs_diff_vs_cpu": float(np.abs(z - z_cpu).max()),
                                 **time_encoder(enc, depth, args.samples, args.warmup)})
        except (ValueError, OSError) as e:
            print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
            return 2
    load = os.getloadavg()
    print(f"encoder latency, one {model.camera.width}x{model.camera.height} image, model: {source}")
    print(f"machine: {machine(have)}")
    print(f"{'requested':10s} {'backend':20s} {'threads':>7s} {'start s':>8s} {'p50 ms':>8s} "
          f"{'p99 ms':>8s} {'max ms':>8s} {'|z-z_cpu|':>10s}")
    for r in rows:
        print(f"{r['requested']:10s} {r['backend']:20s} {r['threads']:7d} {r['session_start_s']:8.2f} "
              f"{r['p50_ms']:8.2f} {r['p99_ms']:8.2f} {r['max_ms']:8.2f} "
              f"{r['max_abs_diff_vs_cpu']:10.2e}")
    print(f"target p50 <= 7 ms (aim 2 ms); 1-min load average at the end: {load[0]:.2f}")
    out = {"benchmark": "encoder", "model": source, "image": [model.camera.height, model.camera.width],
           "machine": machine(have), "providers_available": have, "loadavg_1min": load[0],
           "warmup": args.warmup, "rows": rows,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
