"""``python -m tools.sim``: fly seeded closed-loop episodes and report outcome rates.

    python -m tools.sim --scenario corridor --episodes 100 --seed 0 --workers 2 --json out.json
    python -m tools.sim --scenario forest --controller nmpc,oracle,no-avoidance --episodes 20
    python -m tools.sim --scene my_world.yaml --controller oracle --plots out/plots
    python -m tools.sim --scenario corridor --episodes 1 --realtime   # real daemon over UDP
    python -m tools.sim --scenario forest --episodes 100 --cluster ray://head:10001   # docs/cluster.md
    python -m tools.sim --scenario forest --sensing d455 --latency 0.06 --episodes 10
    python -m tools.sim sweep --speeds 1,2,3 --sensing ideal,d455 --episodes 30 --json s.json --plot s.png

Bad input (unknown scenario or controller, invalid scene file, goal inside an obstacle, start in
collision, missing model, an unreachable or incompatible Ray cluster): one line on stderr, exit
code 2. Ctrl-C stops the batch, reports and writes the episodes finished so far, exit code 130.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from colpred_daemon.config.perception import PerceptionConfig
from colpred_daemon.perception.filling import HOLE_RULES
from tools.cluster.cli import add_cluster_argument, checked_address, workers_help

from .scenarios import SCENARIOS
from .sensing import add_sensing_arguments, sensing_from_args
from .spec import CONTROLLERS, EpisodeSpec


def add_episode_arguments(ap: argparse.ArgumentParser) -> None:
    """The options every batch shares (tools.sim and its sweep): what build_base_spec reads."""
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    ap.add_argument("--workers", type=int, default=None, help=workers_help())
    add_cluster_argument(ap, "the same rows")
    ap.add_argument("--model", default="models/default", help="model directory for nmpc")
    ap.add_argument("--max-time", type=float, default=None, help="episode time limit (s)")
    ap.add_argument("--goal-radius", type=float, default=0.5)
    ap.add_argument("--hole-rule", default=PerceptionConfig().large_hole, choices=HOLE_RULES,
                    help="the filler's rule for large no-return regions (fill = IP-Basic, free, near, "
                         "open; default: the daemon's perception.large_hole)")
    ap.add_argument("--hole-rule-px", type=int, default=PerceptionConfig().large_hole_px,
                    help="a region of holes this large (pixels) is treated by --hole-rule")
    ap.add_argument("--open-spread", type=float, default=None, metavar="PX",
                    help="--hole-rule open: how far a surface grows into open space (pixels)")
    ap.add_argument("--stereo-baseline", type=float, default=None, metavar="M",
                    help="the daemon's stereo-shadow fill for this baseline (m); 0 = off")
    ap.add_argument("--near-band", type=float, default=None, metavar="M",
                    help="the daemon's near-field guard: a no-return region bordered by surfaces within M "
                         "of the camera's minimum range (NoReturn min) reads that range; 0 = off")
    ap.add_argument("--engine", default="daemon", choices=("daemon", "direct"),
                    help="lockstep engine: the real daemon on simulated time (default) or the same "
                         "chain without the daemon's task graph")
    ap.add_argument("--no-hole-filling", action="store_true",
                    help="turn the daemon's hole filling off (no-return pixels stay no-return)")
    ap.add_argument("--nmpc", default=None, metavar="FILE",
                    help="NMPC settings: a YAML with an 'nmpc:' section (e.g. a mission file); "
                         "default config/nmpc.yaml")
    ap.add_argument("--guidance", action="store_true",
                    help="the guidance layer above the NMPC (sub-goals around what blocks the line)")
    ap.add_argument("--no-progress", action="store_true")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m tools.sim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="corridor", help=f"one of {', '.join(SCENARIOS)}")
    ap.add_argument("--scene", default=None, help="a scene YAML file (with start and goal) instead")
    ap.add_argument("--controller", default="nmpc",
                    help=f"{', '.join(CONTROLLERS)}, a comma list, or 'all' (same seeds for each)")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--speed", type=float, default=1.5, help="reference speed (m/s)")
    add_episode_arguments(ap)
    add_sensing_arguments(ap)
    ap.add_argument("--json", default=None, help="write per-episode rows and aggregates here")
    ap.add_argument("--csv", default=None, help="write per-episode rows here")
    ap.add_argument("--plots", default=None, help="directory for Fig. 3/4 per episode + summary chart")
    ap.add_argument("--realtime", action="store_true",
                    help="integration mode: the real daemon over MAVLink/UDP to the fake PX4, wall clock")
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"),
                    help="--realtime: the fake autopilot (PX4 through MAVSDK, or ArduPilot Copter "
                         "GUIDED through the pymavlink link)")
    return ap.parse_args(argv)


def controllers_of(arg: str) -> list[str]:
    names = list(CONTROLLERS) if arg == "all" else [c.strip() for c in arg.split(",") if c.strip()]
    for c in names:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r} (choose {', '.join(CONTROLLERS)} or all)")
    if not names:
        raise ValueError("no controller given")
    return names


def build_base_spec(a: argparse.Namespace, sensing: str | None = None) -> EpisodeSpec:
    if a.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    if a.workers is not None and a.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {a.workers}")
    where = checked_address(a.cluster)
    if where is not None:
        if a.realtime:
            raise ValueError("--realtime runs on this machine's wall clock; it does not take --cluster")
        if a.plots and where.kind != "local":
            raise ValueError("--plots writes figures on the node that flew the episode: use it with "
                             "--cluster local or without --cluster")
    if a.scene is None and a.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {a.scenario!r} (choose {', '.join(SCENARIOS)}, or --scene FILE)")
    base = EpisodeSpec(
        scenario="scene" if a.scene else a.scenario, scene_file=a.scene, speed=a.speed,
        model_dir=a.model, max_time=a.max_time, goal_radius=a.goal_radius,
        engine=a.engine, hole_filling=not a.no_hole_filling, nmpc_file=a.nmpc,
        hole_rule=a.hole_rule, hole_rule_px=a.hole_rule_px, guidance=a.guidance,
        **({} if a.open_spread is None else {"open_spread_px": a.open_spread}),
        **({} if a.stereo_baseline is None else {"stereo_baseline_m": a.stereo_baseline}),
        **({} if a.near_band is None else {"near_band_m": a.near_band}),
    ).with_sensing(sensing_from_args(a, sensing))
    base.validate()
    return base


def preflight(base: EpisodeSpec, controllers: list[str], seed: int) -> None:
    """Fail fast, before any worker starts: the world of the first seed and the model must load."""
    from .scenarios import build_scene, check_scene_task

    scene = build_scene(base.scenario, seed, scene_file=base.scene_file)
    check_scene_task(scene, base.drone_radius, base.goal_radius)
    from .controllers import nmpc_config, oracle_head

    cfg = nmpc_config(base)  # a bad --nmpc file: ConfigError "FILE: key: ..." -> exit 2
    if {"oracle", "no-avoidance"} & set(controllers):
        oracle_head(base, cfg)  # a collision_bound the oracle head cannot place -> exit 2
    if "nmpc" in controllers:
        from colpred_daemon.perception.model_file import load_model

        load_model(base.model_dir, expected_camera=base.camera_model)


def code_version() -> str:
    """git commit of the tree the batch ran on (+ "-dirty"), for the benchmark record."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return (rev or "unknown") + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def print_errors(rows: list[dict], most: int = 5) -> None:
    """The first episodes that raised, one line each on stderr."""
    for r in [r for r in rows if r["outcome"] == "error"][:most]:
        print(f"episode seed {r['seed']} {r['controller']}: error: {r['detail']}", file=sys.stderr)


def write_batch_json(path: str, cmd: str, groups: list[dict], rows: list[dict], **extra) -> None:
    """The batch record: command, code version, ``extra`` fields, aggregates, episode rows."""
    slim = [{k: v for k, v in r.items() if k != "solve_times_ms"} for r in rows]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({"command": cmd, "code": code_version(), **extra,
                                      "aggregates": groups, "episodes": slim}, indent=1))


def dispatch_batch(a: argparse.Namespace, specs: list[EpisodeSpec],
                   plots: Path | None = None) -> tuple[list[dict], bool] | None:
    """Run the specs on the pool or cluster of ``a``: (rows, interrupted), or None after a
    one-line cluster error. Ctrl-C keeps the rows finished so far."""
    from tools.cluster.connect import ClusterError

    from .batch import Interrupted, run_batch

    try:
        rows = run_batch(specs, workers=a.workers if a.cluster else (a.workers or 1), plots_dir=plots,
                         progress=not a.no_progress, cluster=a.cluster)
    except ClusterError as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return None
    except Interrupted as e:
        print(f"interrupted: {len(e.rows)} of {len(specs)} episodes finished", file=sys.stderr)
        return e.rows, True
    return rows, False


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["sweep"]:
        from .sweep import main as sweep_main

        return sweep_main(args[1:])
    try:
        a = parse_args(argv)
        ctrls = controllers_of(a.controller)
        base = build_base_spec(a)
        preflight(base, ctrls, a.seed)
        if a.scene is not None and a.episodes > 1:
            print(f"note: a scene file is one world; its {a.episodes} episodes differ only in sensor noise",
                  file=sys.stderr)
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2

    from .batch import aggregate, episode_specs, table, write_csv

    interrupted = False

    if a.realtime:
        from .realtime import run_realtime_episode

        rows = []
        for spec in episode_specs(base, ctrls, a.episodes, a.seed):
            try:
                res = run_realtime_episode(spec, autopilot=a.autopilot)
            except (ValueError, OSError) as e:
                print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
                return 2
            row = res.summary()
            row["solve_times_ms"] = [t * 1e3 for t in res.solve_times_s]
            rows.append(row)
    else:
        specs = episode_specs(base, ctrls, a.episodes, a.seed)
        done = dispatch_batch(a, specs, Path(a.plots) if a.plots else None)
        if done is None:
            return 2
        rows, interrupted = done
    groups = aggregate(rows)
    print(table(groups))
    print_errors(rows)
    if a.json:
        cmd = "python -m tools.sim " + " ".join(sys.argv[1:] if argv is None else argv)
        write_batch_json(a.json, cmd, groups, rows, **({"interrupted": True} if interrupted else {}))
    if a.csv:
        write_csv(rows, a.csv)
    if a.plots:
        from .plots import batch_chart

        chart = batch_chart(groups, Path(a.plots) / "summary.png")
        print(f"pictures: {a.plots}/ (per-episode Fig. 3/4, summary chart {chart})")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
