"""Batches of seeded episodes on parallel workers, aggregated into rates with 95 % intervals.

Episode ``i`` of a batch with base seed ``s`` uses seed ``s + i`` for its world *and* its sensor
noise, so every controller of a batch flies the same worlds. Workers are ``spawn``ed processes
(one thread each for numpy/torch/onnxruntime: the machine has 2 cores) that keep their solvers and
renderer between episodes. With ``cluster`` (a Ray address, :mod:`tools.cluster`) the same
episodes run on one actor per cluster worker instead; rows are the same either way.
"""
from __future__ import annotations

import csv
import functools
import math
import multiprocessing as mp
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from .episode import EpisodeSpec
from .outcome import COLLISION, FAILSAFE_STOP, OUTCOMES, SOLVER_FAILURE, SUCCESS, TIMEOUT, wilson_interval


def episode_specs(base: EpisodeSpec, controllers: Iterable[str], episodes: int, seed: int) -> list[EpisodeSpec]:
    specs = []
    for i in range(episodes):
        s = seed + i
        for c in controllers:
            specs.append(replace(base, controller=c, seed=s,
                                 odometry=replace(base.odometry, seed=s),
                                 camera=replace(base.camera, seed=s)))
    return specs


def _init_worker() -> None:
    from colpred_daemon.runtime.threads import limit_compute_threads

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # numpy's OpenBLAS is loaded by now, so the variable alone came too late: it ran 2 threads
    # and spin-waited on the other core for each small call (the guidance layer's field rays
    # through the head: 4x the CPU per call on the shared 2-core machine)
    limit_compute_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _run_one(args: tuple[EpisodeSpec, str | None]) -> dict[str, Any]:
    spec, plots_dir = args
    from .episode import simulate

    try:
        res = simulate(spec)
    except Exception as e:  # reported per episode (outcome "error"); the batch goes on
        msg = str(e).splitlines()[0] if str(e) else ""
        return {"scenario": spec.scenario, "seed": spec.seed, "controller": spec.controller,
                "speed": spec.speed, "outcome": "error", "detail": f"{type(e).__name__}: {msg}"}
    row = res.summary()
    row["solve_times_ms"] = [round(t * 1e3, 4) for t in res.solve_times_s]
    if plots_dir:
        from .plots import episode_figures

        stem = f"{spec.scenario}_{spec.controller}_s{spec.seed}"
        row["figures"] = [str(p) for p in episode_figures(res, Path(plots_dir), stem)]
    return row


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a batch; ``rows`` are the episodes finished by then, in spec order."""

    def __init__(self, rows: list[dict[str, Any]]) -> None:
        super().__init__(f"{len(rows)} episodes finished")
        self.rows = rows


def run_batch(specs: list[EpisodeSpec], workers: int | None = 1, plots_dir: str | Path | None = None,
              progress: bool = True, cluster: str | None = None) -> list[dict[str, Any]]:
    """Run every spec; rows come back in spec order. ``cluster``: a Ray address (``local``,
    ``auto``, ``ray://HOST:PORT``), ``workers`` then counts actors (None: one per cluster CPU).
    Ctrl-C raises :class:`Interrupted` with the rows finished so far."""
    from tqdm import tqdm

    jobs = [(s, str(plots_dir) if plots_dir else None) for s in specs]
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        for i, row in _results(jobs, workers, cluster):
            rows[i] = row
            bar.set_postfix_str(_postfix(rows))
            bar.update()
    except KeyboardInterrupt:
        raise Interrupted([r for r in rows if r is not None]) from None
    finally:
        bar.close()
    return [r for r in rows if r is not None]


def _results(jobs: list[tuple[EpisodeSpec, str | None]], workers: int | None,
             cluster: str | None) -> Iterator[tuple[int, dict[str, Any]]]:
    """(spec index, row) as episodes finish, on one of the three back ends."""
    if cluster is not None:
        yield from _cluster_results(jobs, workers, cluster)
    elif (workers or 1) <= 1:
        _init_worker()
        for i, job in enumerate(jobs):
            yield i, _run_one(job)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker) as pool:
            yield from pool.imap_unordered(_indexed, list(enumerate(jobs)))


def _indexed(item: tuple[int, tuple[EpisodeSpec, str | None]]) -> tuple[int, dict[str, Any]]:
    i, job = item
    return i, _run_one(job)


# -- cluster ---------------------------------------------------------------------------------------
# Spec fields that name input files: their bytes travel to each node once (tools.cluster.files).
FILE_FIELDS = ("model_dir", "scene_file", "nmpc_file")


def input_files(specs: list[EpisodeSpec]) -> list[str]:
    """The files the episodes read: the model only where a spec flies the network."""
    paths = []
    for s in specs:
        if s.controller == "nmpc":
            paths.append(s.model_dir)
        paths += [p for p in (s.scene_file, s.nmpc_file) if p]
    return list(dict.fromkeys(paths))


def flat_nmpc_files(specs: list[EpisodeSpec]) -> dict[str, bytes]:
    """The NMPC files that ``extends:`` others, merged: a node gets each input file alone, in a
    directory of its own, where a relative ``extends:`` would name nothing."""
    from .controllers import flat_nmpc_file

    flat = {p: flat_nmpc_file(p) for p in dict.fromkeys(s.nmpc_file for s in specs if s.nmpc_file)}
    return {p: text for p, text in flat.items() if text is not None}


class EpisodeTask:
    """A cluster worker's callable: the input files unpacked on its node, then one episode per
    spec on this process's warm solver and renderer (as a pool worker)."""

    def __init__(self, bundle: Any, plots_dir: str | None) -> None:
        _init_worker()
        self.paths = bundle.local_paths()
        self.plots_dir = plots_dir

    def __call__(self, spec: EpisodeSpec) -> dict[str, Any]:
        local = {f: self.paths.get(getattr(spec, f), getattr(spec, f)) for f in FILE_FIELDS
                 if getattr(spec, f) is not None}
        return _run_one((replace(spec, **local), self.plots_dir))


def _cluster_results(jobs: list[tuple[EpisodeSpec, str | None]], workers: int | None,
                     cluster: str) -> Iterator[tuple[int, dict[str, Any]]]:
    from tools.cluster.connect import cluster_cpus, connect
    from tools.cluster.dispatch import run_items
    from tools.cluster.files import FileBundle

    specs = [s for s, _ in jobs]
    bundle = FileBundle.of(input_files(specs), contents=flat_nmpc_files(specs))
    factory = functools.partial(EpisodeTask, bundle, jobs[0][1] if jobs else None)
    with connect(cluster, num_cpus=workers) as ray:
        yield from run_items(ray, factory, specs, workers or cluster_cpus(ray))


def _postfix(rows: list) -> str:
    done = [r for r in rows if r is not None]
    ok = sum(r["outcome"] == SUCCESS for r in done)
    return f"success {ok}/{len(done)}"


# -- aggregation -----------------------------------------------------------------------------------
def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(xs)) if xs else None


def aggregate(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary per (scenario, controller, speed)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["controller"], r["speed"]), []).append(r)
    out = []
    for (scen, ctrl, speed), rs in groups.items():
        n = len(rs)
        g: dict[str, Any] = {"scenario": scen, "controller": ctrl, "speed": speed, "episodes": n,
                             "seeds": [min(r["seed"] for r in rs), max(r["seed"] for r in rs)]}
        for oc in (*OUTCOMES, "error"):
            k = sum(r["outcome"] == oc for r in rs)
            lo, hi = wilson_interval(k, n)
            g[oc] = {"count": k, "rate": k / n if n else 0.0, "ci95": [lo, hi]}
        ok = [r for r in rs if r["outcome"] == SUCCESS]
        valid = [r for r in rs if r["outcome"] != "error"]
        g["time_to_goal_s"] = {"mean": _mean([r["time_to_goal"] for r in ok]),
                               "median": float(np.median([r["time_to_goal"] for r in ok])) if ok else None}
        g["path_length_m"] = _mean([r["path_length"] for r in ok])
        g["mean_speed_mps"] = _mean([r["mean_speed"] for r in ok])
        # Result files written before flight_speed existed give None (their lead-in is unknown).
        g["flight_speed_mps"] = _mean([r.get("flight_speed") for r in ok])
        gaps = [r["min_clearance"] for r in valid]
        g["min_clearance_m"] = {"mean": _mean(gaps), "min": float(min(gaps)) if gaps else None}
        st = np.concatenate([np.asarray(r.get("solve_times_ms", []), float) for r in valid]) if valid else np.zeros(0)
        g["nmpc_step_ms"] = {"p50": float(np.percentile(st, 50)) if st.size else None,
                             "p99": float(np.percentile(st, 99)) if st.size else None,
                             "max": float(st.max()) if st.size else None, "steps": int(st.size)}
        steps = sum(r["n_steps"] for r in valid)
        viol = sum(r["violation_steps"] for r in valid)
        g["horizon_violations"] = {"steps": viol, "fraction": viol / steps if steps else 0.0,
                                   "max_score": _mean([]) if not valid else float(np.nanmax(
                                       [r["max_score"] if r["max_score"] is not None else np.nan
                                        for r in valid] + [-np.inf]))}
        g["wall_s_per_episode"] = _mean([r.get("wall_s") for r in valid])
        out.append(g)
    return out


def _fmt(x: Any, spec: str = ".2f") -> str:
    width = spec.split(".")[0]
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-".rjust(int(width)) if width.isdigit() else "-"
    return format(x, spec)


def table(groups: list[dict[str, Any]]) -> str:
    head = (f"{'scenario':<9} {'controller':<13} {'v':>4} {'n':>4} {'success [95% CI]':>22} "
            f"{'collision':>10} {'timeout':>8} {'other':>6} {'t_goal':>7} {'path':>6} {'gap_min':>8} "
            f"{'speed':>6} {'flight':>6} {'step p50/p99 ms':>16} {'viol%':>6}")
    lines = [head, "-" * len(head)]
    for g in groups:
        s = g[SUCCESS]
        other = g[SOLVER_FAILURE]["count"] + g[FAILSAFE_STOP]["count"] + g["error"]["count"]
        st = g["nmpc_step_ms"]
        lines.append(
            f"{g['scenario']:<9} {g['controller']:<13} {g['speed']:>4.1f} {g['episodes']:>4d} "
            f"{100 * s['rate']:>6.1f}% [{100 * s['ci95'][0]:>5.1f},{100 * s['ci95'][1]:>5.1f}] "
            f"{100 * g[COLLISION]['rate']:>9.1f}% {100 * g[TIMEOUT]['rate']:>7.1f}% {other:>6d} "
            f"{_fmt(g['time_to_goal_s']['mean'], '7.1f')} {_fmt(g['path_length_m'], '6.1f')} "
            f"{_fmt(g['min_clearance_m']['min'], '8.3f')} {_fmt(g['mean_speed_mps'], '6.2f')} "
            f"{_fmt(g.get('flight_speed_mps'), '6.2f')} {_fmt(st['p50'], '.2f'):>7}/{_fmt(st['p99'], '.2f'):<8} "
            f"{_fmt(100 * g['horizon_violations']['fraction'], '6.1f')}")
    return "\n".join(lines)


CSV_FIELDS = ("scenario", "seed", "controller", "speed", "outcome", "detail", "t_end", "time_to_goal",
              "path_length", "min_clearance", "mean_speed", "t_engaged", "flight_speed", "n_steps", "nmpc_p50_ms", "nmpc_p99_ms",
              "violation_steps", "violation_frac", "max_score", "frames", "wall_s")


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def markdown_table(groups: list[dict[str, Any]]) -> str:
    """The aggregates as a Markdown table (docs/benchmarks.md)."""
    lines = ["| scenario | controller | speed m/s | episodes | success [95 % CI] | collision | timeout | "
             "other | time to goal s | path m | min gap m (min / mean) | mean speed m/s | "
             "flight speed m/s | NMPC step p50 / p99 ms | horizon above bound |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in groups:
        s, st = g[SUCCESS], g["nmpc_step_ms"]
        other = g[SOLVER_FAILURE]["count"] + g[FAILSAFE_STOP]["count"] + g["error"]["count"]
        gap = g["min_clearance_m"]
        lines.append(
            f"| {g['scenario']} | {g['controller']} | {g['speed']:.1f} | {g['episodes']} | "
            f"{100 * s['rate']:.0f} % [{100 * s['ci95'][0]:.0f}, {100 * s['ci95'][1]:.0f}] | "
            f"{100 * g[COLLISION]['rate']:.0f} % | {100 * g[TIMEOUT]['rate']:.0f} % | {other} | "
            f"{_fmt(g['time_to_goal_s']['mean'], '.1f')} | {_fmt(g['path_length_m'], '.1f')} | "
            f"{_fmt(gap['min'], '.3f')} / {_fmt(gap['mean'], '.3f')} | {_fmt(g['mean_speed_mps'], '.2f')} | "
            f"{_fmt(g.get('flight_speed_mps'), '.2f')} | "
            f"{_fmt(st['p50'], '.2f')} / {_fmt(st['p99'], '.2f')} | "
            f"{_fmt(100 * g['horizon_violations']['fraction'], '.1f')} % of steps |")
    return "\n".join(lines)


def load_groups(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """The aggregate rows of batch JSON files (``python -m tools.sim --json``), in file order;
    ValueError (one line) for a file that is not one."""
    import json

    out: list[dict[str, Any]] = []
    for p in paths:
        try:
            rows = json.loads(Path(p).read_text())["aggregates"]
            out.extend(dict(g) for g in rows)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{p}: not a tools.sim batch JSON ({type(e).__name__}: {e})") from None
    return out
