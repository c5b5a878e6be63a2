"""``python -m tools.cluster.bench``: what the cluster layer itself costs (no simulation).

    python -m tools.cluster.bench --cluster local --workers 2 --items 400 --json out/cluster.json

Measures the connect (``ray.init`` or joining), the start of ``workers`` actors (first result of
an empty item), the round trip of one empty item on a warm actor (p50 / p99 / max after warm-up),
and the pipelined throughput of empty items through :func:`tools.cluster.dispatch.run_items`
(its per-item cost is the overhead a real item pays on top of its own work).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .connect import ClusterError, connect
from .dispatch import run_items

WARMUP = 20


class _Empty:
    """An item that does nothing and returns a few bytes (the factory of the empty worker)."""

    def __call__(self):
        return lambda item: item


def measure(cluster: str, workers: int, items: int) -> dict[str, float]:
    t0 = time.perf_counter()
    with connect(cluster, num_cpus=workers) as ray:
        t_conn = time.perf_counter() - t0
        t1 = time.perf_counter()
        gen = run_items(ray, _Empty(), list(range(workers)), workers)
        for _ in gen:
            pass
        t_start = time.perf_counter() - t1
        # Round trip on one warm actor, one item at a time.
        from .dispatch import _Worker

        actor = ray.remote(num_cpus=1)(_Worker).remote(_Empty())
        rtt = []
        for k in range(WARMUP + items // 2):
            s = time.perf_counter()
            ray.get(actor.run.remote(k))
            rtt.append(time.perf_counter() - s)
        ray.kill(actor)
        rtt_ms = np.asarray(rtt[WARMUP:]) * 1e3
        t2 = time.perf_counter()
        n = sum(1 for _ in run_items(ray, _Empty(), list(range(items)), workers))
        t_pipe = time.perf_counter() - t2
    return {"connect_s": round(t_conn, 2), "actors_start_s": round(t_start, 2),
            "rtt_p50_ms": round(float(np.percentile(rtt_ms, 50)), 2),
            "rtt_p99_ms": round(float(np.percentile(rtt_ms, 99)), 2), "rtt_max_ms": round(float(rtt_ms.max()), 2),
            "pipelined_items_per_s": round(n / t_pipe, 1),
            "overhead_per_item_ms": round(1e3 * t_pipe * workers / n, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.cluster.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--cluster", default="local")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--items", type=int, default=400)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    try:
        if a.workers < 1 or a.items < 1:
            raise ClusterError("--workers and --items must be >= 1")
        r = measure(a.cluster, a.workers, a.items)
    except ClusterError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{'connect s':>10} {'actors s':>9} {'rtt p50/p99/max ms':>20} {'items/s':>8} {'overhead ms/item':>17}")
    print(f"{r['connect_s']:>10.2f} {r['actors_start_s']:>9.2f} "
          f"{r['rtt_p50_ms']:>6.2f}/{r['rtt_p99_ms']:.2f}/{r['rtt_max_ms']:.2f}".ljust(42)
          + f"{r['pipelined_items_per_s']:>8.1f} {r['overhead_per_item_ms']:>17.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"command": "python -m tools.cluster.bench " + " ".join(
            sys.argv[1:] if argv is None else argv), **r}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
