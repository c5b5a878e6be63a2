"""NMPC step latency in closed loop: acados SQP-RTI vs CasADi (ipopt), plus compile / cached start.

``python -m tools.bench nmpc [--model models/default] [--steps 2000] [--backends acados casadi]
[--casadi-steps N] [--head network|sphere] [--cache-dir D] [--period-ms 10] [--json out.json]``

The loop: the paper's model is integrated (RK4, 10 ms) with the first input of each solution,
flying toward a goal 15 m ahead at 1.5 m/s; every 3rd step (a 33 Hz camera) ``set_image`` is
called again with a fixed latent z and the current camera pose (a new image changes parameters
only). The timed quantity is ``NeuralNMPC.step()``: set parameters + one SQP-RTI iteration (or one
ipopt solve) + read the horizon + per-node scores + setpoint mapping. p50/p99/max are over the
steps after ``--warmup``. The steps run back to back unless ``--period-ms`` paces them (acados
only) at the daemon's rate; paced, a step costs more (cold caches, a core woken from idle), and
that is the figure to hold the daemon's in-loop step against (docs/benchmarks.md "pacing").

z: with a model directory, the encoder's latent of a synthetic depth image (a pillar 3 m ahead);
without one, a randomly initialised head of the planned size (n_z 128, lift 32, hidden 64x3) and
z ~ N(0, 1) (latency does not depend on the weight values). Compile time is measured in a fresh
temporary cache unless ``--cache-dir`` is given; the cached start is a second construction
that finds the compiled solver.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .pacing import Grid

STEP_DT = 0.01
GOAL_DIST = 15.0


def _network_head(model_dir: str | None):
    from colpred_daemon.control import NetworkHead
    from colpred_daemon.geometry import CameraModel

    if model_dir not in ("", "none", "random") and Path(model_dir).is_dir():
        from colpred_daemon.perception.model_file import load_model

        model = load_model(model_dir)
        z = _latent(model)
        return model, z, f"{model_dir} (n_z {model.n_z})"
    import torch

    from colpred_daemon.perception.network import CoordinateHead, NetworkConfig

    torch.manual_seed(0)
    cfg = NetworkConfig(n_z=128, n_lift=32, hidden=(64, 64, 64))
    head = NetworkHead(CoordinateHead(cfg).head_weights(), CameraModel())
    z = np.random.default_rng(0).normal(size=cfg.n_z)
    return head, z, "random-init head (n_z 128, lift 32, hidden 64x3), not the shipped model"


def _latent(model) -> np.ndarray:
    """Encoder latent of a synthetic image: free space with a pillar 3 m ahead, right of centre."""
    cam = model.camera
    depth = np.ones(cam.shape, dtype=np.float32)
    c0, c1 = int(cam.width * 0.55), int(cam.width * 0.70)
    depth[:, c0:c1] = 3.0 / cam.d_max
    try:
        from colpred_daemon.perception.encoder import Encoder

        return Encoder.from_model(model, device="auto").encode(depth)
    except (ImportError, ValueError, OSError) as e:  # no onnx runtime / encoder: still benchmark
        print(f"note: encoder unavailable ({e}); using z ~ N(0, 1)", file=sys.stderr)
        return np.random.default_rng(0).normal(size=model.n_z)


def _base_config(cls: type, file: str | None, speed: float | None) -> Any:
    """The controller's defaults, or the nmpc section of ``file`` read and validated as the
    simulator reads it; at ``speed`` as the simulator flies it. ValueError/OSError on bad input."""
    from tools.sim.controllers import load_nmpc_config, at_speed

    cfg = load_nmpc_config(cls, file) if file else cls()
    if speed is None:
        return cfg
    if not 0.0 < speed <= 20.0:
        raise ValueError(f"--speed must be in (0, 20] m/s, got {speed}")
    return at_speed(cfg, speed)


def _build(cfg, head_or_model, mount, cache: str):
    from colpred_daemon.control import NeuralNMPC

    t0 = time.perf_counter()
    ctrl = NeuralNMPC.from_config(cfg, head_or_model, mount, cache_root=cache)
    return ctrl, time.perf_counter() - t0


def closed_loop(ctrl, z: np.ndarray, steps: int, warmup: int, sphere: bool,
                split: bool = False, period_s: float = 0.0) -> dict[str, Any]:
    from colpred_daemon.control.dynamics import rk4
    from colpred_daemon.geometry import Pose

    x = np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0, 0.0, 0.0])
    goal = np.array([GOAL_DIST, 0.0, 1.5])
    ctrl.set_state(x)
    ctrl.set_goal(goal)
    statuses: dict[str, int] = {}
    times = np.empty(steps + warmup)
    cpu = np.empty(steps + warmup)  # process CPU time: what a free core does (no preemption)
    prep = np.zeros(steps + warmup)
    worst_score = 0.0
    grid = Grid(period_s)  # paced: each step starts on the next instant of the control grid
    for k in range(steps + warmup):
        grid.wait()
        if k % 3 == 0:
            if sphere:  # the analytic scene: a ball 5 m ahead of the start, world-fixed
                ctrl.set_image(np.array([5.0, 0.3, 1.5, 1.0]), Pose.identity())
            else:
                ctrl.set_image(z, ctrl.mount.camera_pose(Pose(x[:3], x[3:7])))
        ctrl.set_state(x)
        c0, t0 = time.process_time(), time.perf_counter()
        cmd = ctrl.step()
        times[k] = time.perf_counter() - t0
        cpu[k] = time.process_time() - c0
        statuses[cmd.status] = statuses.get(cmd.status, 0) + 1
        if split:  # split RTI: preparation after the command is out (not on the latency path)
            t1 = time.perf_counter()
            ctrl.prepare()
            prep[k] = time.perf_counter() - t1
        if cmd.ok:
            if k >= warmup:
                worst_score = max(worst_score, float(cmd.scores[1:].max()))
            x = rk4(x, cmd.u_horizon[0], STEP_DT)
            x[3:7] /= np.linalg.norm(x[3:7])
        if np.linalg.norm(x[:2] - goal[:2]) < 1.0:  # arrived: fly the leg again
            x = np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0, 0.0, x[7]])
            ctrl.reset()
    ms = times[warmup:] * 1e3
    cms = cpu[warmup:] * 1e3
    extra = {"prepare_p50_ms": float(np.percentile(prep[warmup:] * 1e3, 50))} if split else {}
    return {**extra, "steps": steps, "warmup": warmup, "cpu_p50_ms": float(np.percentile(cms, 50)),
            "cpu_p99_ms": float(np.percentile(cms, 99)), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean()), "statuses": statuses, "max_planned_score": worst_score}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench nmpc", description=__doc__.splitlines()[0])
    p.add_argument("--model", default="models/default",
                   help="model directory; 'random' (or a missing directory) = random-init head")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--casadi-steps", type=int, default=None,
                   help="steps for casadi (default --steps; it solves to convergence, ~100x slower)")
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--backends", nargs="+", default=["acados", "casadi"], choices=["acados", "casadi"])
    p.add_argument("--head", choices=["network", "sphere"], default="network")
    p.add_argument("--symbolics", nargs="+", default=["SX"], choices=["SX", "MX"],
                   help="acados code flavour(s) to compare (casadi always runs once, SX)")
    p.add_argument("--no-split", action="store_true",
                   help="skip the split-RTI row (step = feedback phase, prepare() after it)")
    p.add_argument("--cache-dir", default=None, help="acados code cache (default: a fresh temp dir)")
    p.add_argument("--period-ms", type=float, default=0.0,
                   help="pace the steps at this period (the daemon's is 10 ms), sleeping between; "
                   "0 = back to back (default). Paced, a step meets the caches and the core as a "
                   "100 Hz loop leaves them")
    p.add_argument("--nmpc", default=None, metavar="FILE",
                   help="an nmpc section (YAML, e.g. config/nmpc_fast.yaml) instead of the "
                   "controller's defaults")
    p.add_argument("--speed", type=float, default=None,
                   help="reference speed (m/s; v_max raised to 1.2x if below, as in tools.sim)")
    p.add_argument("--json", dest="json_path", default=None)
    args = p.parse_args(argv)
    if args.steps < 200 or args.warmup < 1 or (args.casadi_steps is not None and args.casadi_steps < 100):
        print("error: --steps must be >= 200, --casadi-steps >= 100 and --warmup >= 1", file=sys.stderr)
        return 2
    if not 0.0 <= args.period_ms <= 1000.0:
        print(f"error: --period-ms must be in [0, 1000], got {args.period_ms}", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from colpred_daemon.config.mission import RuntimeConfig
    from colpred_daemon.control import NMPCConfig, SphereHead
    from colpred_daemon.runtime.pm_qos import hold_cpu_latency
    from colpred_daemon.geometry import CameraMount

    mount = CameraMount()
    try:
        base = _base_config(NMPCConfig, args.nmpc, args.speed)
        if args.head == "sphere":
            head, z, source = SphereHead(), np.zeros(4), "analytic sphere head"
        else:
            head, z, source = _network_head(args.model)
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    rows: list[dict[str, Any]] = []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.cache_dir or tmp
        variants = [(b, sy, False) for b in args.backends
                    for sy in (args.symbolics if b == "acados" else ["SX"])]
        if "acados" in args.backends and not args.no_split:
            variants.insert(1, ("acados", args.symbolics[0], True))
        for backend, symbolics, split in variants:
            cfg = replace(base, backend=backend, symbolics=symbolics)
            try:
                ctrl, first_s = _build(cfg, head, mount, cache)
                _, second_s = _build(cfg, head, mount, cache)
            except (ValueError, OSError, RuntimeError) as e:
                print(f"error: {backend}: {str(e).splitlines()[0]}", file=sys.stderr)
                return 2
            be = ctrl.backend
            steps = args.steps if backend == "acados" else (args.casadi_steps or args.steps)
            warmup = args.warmup if backend == "acados" else min(args.warmup, 10)
            print(f"{backend} ({symbolics}): built in {first_s:.1f} s, running {steps} steps ...",
                  file=sys.stderr)
            paced = args.period_ms > 0 and backend == "acados"
            # Paced, as the daemon runs it: under its CPU latency request (no deep idle states
            # between ticks; the mission's default, 0 us), held only while these steps run.
            with hold_cpu_latency(paced, RuntimeConfig().cpu_latency_us) as qos:
                r = closed_loop(ctrl, z, steps, warmup, args.head == "sphere", split,
                                args.period_ms / 1e3 if paced else 0.0)
                r["cpu_latency_request_us"] = qos.latency_us if qos.held else None
            row = {"backend": backend, "symbolics": symbolics, "split": split,
                   "solver": (f"split RTI feedback, {symbolics}" if split else
                              f"SQP-RTI+HPIPM GN, {symbolics}") if backend == "acados"
                   else f"{cfg.casadi_solver} to convergence",
                   "first_start_s": first_s, "cached_start_s": second_s,
                   "compiled": bool(backend == "acados" and not be.cached),
                   "period_ms": args.period_ms if backend == "acados" else 0.0, **r}
            if backend == "acados":
                row["compile_s"] = be.compile_s
                row["hash"] = be.hash
            rows.append(row)
    load_after = os.getloadavg()[0]
    paced = f"steps paced at {args.period_ms:g} ms" if args.period_ms else "steps back to back"
    print(f"NMPC step latency (closed loop, {STEP_DT * 1e3:.0f} ms model steps, {paced}), head: {source}")
    print(f"{'backend':8s} {'solver':26s} {'steps':>6s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}"
          f" {'cpu p50':>8s} {'cpu p99':>8s} {'1st start s':>11s} {'cached s':>9s}")
    for r in rows:
        print(f"{r['backend']:8s} {r['solver']:26s} {r['steps']:6d} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f}"
              f" {r['max_ms']:8.2f} {r['cpu_p50_ms']:8.3f} {r['cpu_p99_ms']:8.3f}"
              f" {r['first_start_s']:11.2f} {r['cached_start_s']:9.3f}")
    for r in rows:
        print(f"  {r['solver']}: statuses {r['statuses']}, max planned score (nodes 1..N) "
              f"{r['max_planned_score']:.3f}" + (" (fresh compile)" if r.get("compiled") else "")
              + (f", prepare() p50 {r['prepare_p50_ms']:.3f} ms off the latency path"
                 if r.get("split") else ""))
    print(f"targets (acados): p50 <= 1 ms (aim 0.5), p99 <= 2 ms; load average {load_before:.2f} "
          f"before, {load_after:.2f} after")
    out = {"benchmark": "nmpc", "nmpc_file": args.nmpc, "speed": base.speed, "head": source,
           "machine": f"{platform.machine()}, "
           f"{os.cpu_count()} cores, no GPU", "loadavg_before": load_before,
           "loadavg_after": load_after, "rows": rows,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
