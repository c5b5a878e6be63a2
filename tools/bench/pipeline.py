"""Pipeline benchmark: dry-run of a recording through the whole daemon, on the CPU.

``python -m tools.bench pipeline [--recording samples/flight_sample.mcap]
[--config config/mission_dryrun.yaml] [--model DIR] [--backend acados|casadi] [--fill-samples 300]
[--fill-pace-ms MS] [--repeat 1] [--json out.json]``

Measures, after warm-up:

* hole filling (+ clipping/normalization) per 480x270 frame of the recording, alone: back to
  back and paced at the recording's frame interval (``--fill-pace-ms``), which is what the
  daemon's perception thread sees (cold caches: 1.5-2x the back-to-back figure);
* a dry-run at the recorded pace (wall clock, the production task graph: capture, pose, perception
  off the loop, 100 Hz control with the NMPC step off the loop, recorder thread): control-loop
  period jitter |dT - T|, tick lateness, depth frame -> first setpoint computed with its latent,
  encoder and NMPC step times.

Targets (issue 17): idle, depth -> setpoint p99 <= 12 ms and jitter p99 <= 0.5 ms; with a busy
loop on the other core, p99 <= 20 ms and jitter p99 <= 1 ms, no overruns; hole filling <= 1.5 ms
p99 in the pipeline. The 1 s after the first tick (solver warm-up, engagement) is excluded.

Per stage (the daemon's RunStats): capture -> depth slot -> filling starts -> fill -> encoder ->
latent in its slot -> setpoint (a solve on arrival, or the next tick), the NMPC step seen from
the loop and its CPU time in its thread (their difference: waiting for the GIL or a core), the
split-RTI preparation, and the solves on latent arrival.

The NMPC step against the same steps alone (``tools/bench/step_replay.py``): the dry-run's
controller logs its inputs, and after the run a fresh controller solves the same problems in
this process with nothing else running; the p50 ratio, per kind of step (split-RTI feedback,
full iteration), is what the loop's surroundings cost the step (issue 17: <= 1.3). The replay runs
twice: back to back, as `tools.bench nmpc` times the step, and paced at the control period, each
step on the next instant of a 10 ms grid as the loop's ticks are (`step_vs_paced`).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .pacing import Grid

ROOT = Path(__file__).resolve().parents[2]
WARMUP_S = 1.0


def percentiles(x: Any) -> dict[str, float | int | None]:
    """n, p50, p99 and max of ``x`` (None for an empty sample): every benchmark row's figures."""
    a = np.asarray(list(x), float)
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def bench_fill(recording: Path, camera: Any, samples: int, perception: Any = None,
               pace_ms: float | None = None) -> dict[str, Any]:
    """The daemon's preprocessing (``perception``: the mission's PerceptionConfig) per frame,
    back to back (``fill_ms``) and paced (``fill_paced_ms``): one frame per ``pace_ms`` (default:
    the recording's median frame interval), as the camera gives them. Paced, each frame finds
    the caches cold (other threads and processes ran in between), as it does in the daemon;
    back to back, the frame and the buffers of the last one are still in them. ``pace_ms`` 0:
    no paced figures."""
    from colpred_daemon.config.perception import PerceptionConfig
    from colpred_daemon.recording import RecordingReader, decode_depth
    from colpred_daemon.recording import schemas as S
    from colpred_daemon.sources.base import Intrinsics

    frames = []
    stamps = []
    with RecordingReader(recording) as rec:
        for m in rec.messages([S.TOPIC_DEPTH]):
            frames.append((decode_depth(m.data), Intrinsics.from_dict(m.data["intrinsics"])))
            stamps.append(m.stamp)
            if len(frames) >= samples:
                break
    if pace_ms is None:
        pace_ms = float(np.median(np.diff(stamps))) * 1e3 if len(stamps) > 1 else 0.0
    pre = (perception or PerceptionConfig()).preprocessor(camera)
    holes = float(np.mean([np.mean(d == 0) for d, _ in frames]))
    for d, i in frames[:10]:
        pre.process_array(d, i)

    def timed(period_s: float) -> tuple[list[float], list[float]]:
        wall, cpu = [], []
        grid = Grid(period_s)  # one frame per period, as the camera gives them (0: back to back)
        for k in range(samples):
            d, i = frames[k % len(frames)]
            grid.wait()
            c0, t0 = time.thread_time(), time.perf_counter()
            pre.process_array(d, i)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
        return wall, cpu

    ts, _ = timed(0.0)
    res = {"fill_ms": percentiles(ts), "frames": len(frames), "hole_fraction": holes,
           "shape": list(frames[0][0].shape), "fill_pace_ms": pace_ms}
    if pace_ms > 0:
        wall, cpu = timed(pace_ms * 1e-3)
        res["fill_paced_ms"], res["fill_paced_cpu_ms"] = percentiles(wall), percentiles(cpu)
    return res


async def _dry_run(asm: Any) -> int:
    return await asm.daemon.run()


def bench_dry_run(cfg: Any, recording: Path, out: Path) -> dict[str, Any]:
    from colpred_daemon.runtime.assemble import assemble

    from colpred_daemon.runtime.pm_qos import hold_cpu_latency

    from .step_replay import StepLog, compare, replay_alone

    asm = assemble(cfg, dry_run=recording, fast=False, out=out)
    factory = asm.daemon.parts.controller_factory
    logs: list[StepLog] = []

    def logged_factory() -> StepLog:
        logs.append(StepLog(factory()))
        return logs[-1]

    asm.daemon.parts.controller_factory = logged_factory
    with hold_cpu_latency(cfg.runtime.cpu_latency_qos, cfg.runtime.cpu_latency_us) as qos:
        t0 = time.perf_counter()
        code = asyncio.run(_dry_run(asm))
        wall = time.perf_counter() - t0
        qos_us = qos.latency_us if qos.held else None
        # The same steps again, alone in this process: what the loop's surroundings cost the
        # step. Twice: back to back (what `tools.bench nmpc` times) and paced at the control
        # period (the caches and the core as a 100 Hz loop leaves them, under the same CPU
        # latency request): their difference is the rate's own cost.
        step_vs_alone = compare(logs[0].steps, replay_alone(factory, logs[0])) if logs else {}
        step_vs_paced = (compare(logs[0].steps, replay_alone(
            factory, logs[0], period_s=asm.daemon.stats.nominal_period)) if logs else {})
    st = asm.daemon.stats
    s = st.summary()
    # Exclude the warm-up second: first ticks carry solver warm-up and engagement.
    n_skip = int(WARMUP_S / st.nominal_period)
    jit = list(st.jitter_ms)[n_skip:]
    late = list(st.late_ms)[n_skip:]
    lat = list(st.frame_latency_ms)[3:]
    solve = list(st.solve_ms)[20:]
    return {
        "exit_code": code, "wall_s": wall, "ticks": s["ticks"], "loop_rate_hz": s["loop_rate_hz"],
        "overruns": s["overruns"], "jitter_ms": percentiles(jit), "late_ms": percentiles(late),
        "frame_to_setpoint_ms": percentiles(lat), "encode_ms": percentiles(list(st.encode_ms)[3:]),
        "fill_in_pipeline_ms": percentiles(list(st.fill_ms)[3:]), "solve_ms": percentiles(solve),
        "solve_cpu_ms": percentiles(list(st.solve_cpu_ms)[20:]),
        "latent_solve_ms": percentiles(list(st.latent_solve_ms)[3:]),
        "prepare_ms": percentiles(list(st.prepare_ms)[20:]),
        "prepare_cpu_ms": percentiles(list(st.prepare_cpu_ms)[20:]),
        "capture_to_slot_ms": percentiles(list(st.capture_to_slot_ms)[3:]),
        "latent_to_setpoint_ms": percentiles(list(st.latent_to_setpoint_ms)[3:]),
        "latent_solves": s["latent_solves"],
        "perception_start_ms": percentiles(list(st.perception_start_ms)[3:]),
        "latent_ready_ms": percentiles(list(st.latent_ready_ms)[3:]),
        "frames": s["frames"], "frames_rejected": s["frames_rejected"],
        "motion_setpoints": s["motion_setpoints"], "setpoints": s["setpoints_sent"],
        "zero_setpoint_reasons": s["zero_setpoint_reasons"],
        "encoder_backend": asm.daemon.parts.encoder.backend,
        "nmpc_backend": getattr(cfg.nmpc, "backend", "?"),
        "cpu_latency_request_us": qos_us,
        "step_vs_alone": step_vs_alone,
        "step_vs_paced": step_vs_paced,
    }


def sched_policy() -> str:
    """This thread's scheduling policy and priority, as a benchmark header names it."""
    pol = os.sched_getscheduler(0)
    name = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
            os.SCHED_RR: "SCHED_RR"}.get(pol, str(pol))
    return f"{name} {os.sched_getparam(0).sched_priority}" if name != "SCHED_OTHER" else name


def _row(name: str, d: dict[str, Any], target: str = "") -> str:
    if not d.get("n"):
        return f"| {name} | - | - | - | 0 | {target} |"
    return (f"| {name} | {d['p50']:.3f} | {d['p99']:.3f} | {d['max']:.3f} | {d['n']} | "
            f"{target} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench pipeline", description=__doc__)
    ap.add_argument("--recording", type=Path, default=ROOT / "samples" / "flight_sample.mcap")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "mission_dryrun.yaml")
    ap.add_argument("--model", help="model directory (default: the config's)")
    ap.add_argument("--backend", choices=("acados", "casadi"), help="override nmpc.backend")
    ap.add_argument("--spin-ms", type=float, help="override runtime.spin_s (ms)")
    ap.add_argument("--fill-samples", type=int, default=300)
    ap.add_argument("--fill-pace-ms", type=float, metavar="MS",
                    help="also time the filling alone one frame per MS (default: the "
                    "recording's frame interval; 0: back to back only)")
    ap.add_argument("--repeat", type=int, default=1, help="dry-runs (the worst p99 is reported)")
    ap.add_argument("--busy-core", type=int, metavar="CPU",
                    help="run a busy loop (an ordinary process) pinned to this CPU during the "
                    "dry-runs (issue 17's 'busy loop on the other core')")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    from colpred_daemon.config.mission import load_mission

    over: dict[str, Any] = {"log_level": "warning", "control": {"enabled": False}}
    if a.model:
        over["model"] = {"path": a.model}
    if a.backend:
        over["nmpc"] = {"backend": a.backend}
    if a.spin_ms is not None:
        over["runtime"] = {"spin_s": a.spin_ms / 1e3}
    try:
        cfg = load_mission(a.config, overrides=over)
        from colpred_daemon.perception.model_file import load_model
        from colpred_daemon.sources.replay import Replay

        cam = load_model(cfg.model.path).camera
        Replay(a.recording)  # validates the recording
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from colpred_daemon.cli import setup_logging

    setup_logging("warning")
    load0 = os.getloadavg()
    if a.fill_pace_ms is not None and not 0.0 <= a.fill_pace_ms <= 1000.0:
        print(f"error: --fill-pace-ms must be in [0, 1000], got {a.fill_pace_ms}", file=sys.stderr)
        return 2
    from colpred_daemon.runtime.pm_qos import hold_cpu_latency

    # the daemon's wake-up latency request, as in the dry-runs: paced, the filling starts from
    # an idle core as it does in the daemon
    with hold_cpu_latency(cfg.runtime.cpu_latency_qos, cfg.runtime.cpu_latency_us):
        fill = bench_fill(a.recording, cam, a.fill_samples, cfg.perception, a.fill_pace_ms)
    runs = []
    from .busy import busy_core

    with tempfile.TemporaryDirectory() as tmp, busy_core(a.busy_core):
        for k in range(a.repeat):
            runs.append(bench_dry_run(cfg, a.recording, Path(tmp) / f"dry{k}.mcap"))
    load1 = os.getloadavg()
    worst = max(runs, key=lambda r: r["jitter_ms"]["p99"] or 0.0)
    res = {
        "benchmark": "pipeline", "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": {"cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
                    "sched_policy": sched_policy(), "spin_s": cfg.runtime.spin_s,
                    "cpu_latency_request_us": runs[0]["cpu_latency_request_us"],
                    "recording_writer": cfg.recording.writer,
                    "busy_core": a.busy_core,
                    "platform": platform.platform(), "python": platform.python_version(),
                    "loadavg_before": load0, "loadavg_after": load1},
        "recording": str(a.recording), "model": cfg.model.path, "fill": fill, "dry_run": worst,
        "runs": runs,
        "targets": {"idle": {"jitter_p99_ms": 0.5, "frame_to_setpoint_p99_ms": 12.0},
                    "busy_core": {"jitter_p99_ms": 1.0, "frame_to_setpoint_p99_ms": 20.0,
                                  "overruns": 0},
                    "fill_in_pipeline_p99_ms": 1.5},
    }
    d = worst
    print(f"pipeline benchmark: {a.recording.name}, {d['ticks']} ticks at "
          f"{d['loop_rate_hz'] or 0:.2f} Hz, encoder {d['encoder_backend']}, NMPC "
          f"{d['nmpc_backend']}, {res['machine']['affinity']} CPUs, {sched_policy()}, spin "
          f"{cfg.runtime.spin_s * 1e3:g} ms, cpu latency request "
          f"{'none' if res['machine']['cpu_latency_request_us'] is None else str(res['machine']['cpu_latency_request_us']) + ' us'}, "
          f"busy core {a.busy_core}, load "
          f"{load0[0]:.1f} -> {load1[0]:.1f}")
    print("| metric (ms) | p50 | p99 | max | n | target |")
    print("|---|---|---|---|---|---|")
    print(_row("hole filling (alone, back to back)", fill["fill_ms"]))
    if "fill_paced_ms" in fill:
        print(_row(f"hole filling (alone, one frame per {fill['fill_pace_ms']:.1f} ms)",
                   fill["fill_paced_ms"]))
        print(_row("hole filling paced, CPU (its thread)", fill["fill_paced_cpu_ms"]))
    print(_row("control period jitter", d["jitter_ms"], "p99 <= 0.5 idle, 1 busy"))
    print(_row("control tick lateness", d["late_ms"]))
    print(_row("depth -> first setpoint", d["frame_to_setpoint_ms"], "p99 <= 12 idle, 20 busy"))
    print(_row("capture -> depth slot", d["capture_to_slot_ms"]))
    print(_row("capture -> filling starts", d["perception_start_ms"]))
    print(_row("fill in pipeline", d["fill_in_pipeline_ms"], "p99 <= 1.5"))
    print(_row("encoder", d["encode_ms"]))
    print(_row("capture -> latent ready", d["latent_ready_ms"]))
    print(_row("latent in slot -> setpoint", d["latent_to_setpoint_ms"]))
    print(_row("NMPC step (from the loop)", d["solve_ms"]))
    print(_row("NMPC step CPU (its thread)", d["solve_cpu_ms"]))
    print(_row("NMPC step on latent arrival", d["latent_solve_ms"]))
    print(_row("split-RTI preparation (from the loop)", d["prepare_ms"]))
    print(_row("split-RTI preparation CPU", d["prepare_cpu_ms"]))
    for key, how in (("step_vs_alone", "alone, back to back"), ("step_vs_paced", "alone, paced")):
        for kind, sv in d.get(key, {}).items():
            if sv.get("n"):
                print(f"| NMPC {kind} step: in the loop / the same steps {how} | {sv['loop_p50_ms']:.3f} / "
                      f"{sv['alone_p50_ms']:.3f} | {sv['loop_p99_ms']:.3f} / {sv['alone_p99_ms']:.3f} | "
                      f"p50 ratio {sv['ratio_p50']:.2f} | {sv['n']} | ratio <= 1.3 |")
    print(f"overruns {d['overruns']}, solves on latent arrival {d['latent_solves']}, "
          f"frames {d['frames']} (rejected {d['frames_rejected']}), "
          f"motion setpoints {d['motion_setpoints']}/{d['setpoints']}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return 0 if all(r["exit_code"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
