"""Compare the ``/control/setpoint`` streams of two recordings (e.g. two dry-runs of one input).

``python -m tools.compare_setpoints A.mcap B.mcap [--tol 1e-6] [--json F]``: pairs setpoints by
order, checks the stamps and motion flags agree, prints the largest difference per component.
Exit 0 if every component agrees within ``--tol``, 1 if not, 2 on an unreadable recording.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from colpred_daemon.recording.reader import RecordingError, RecordingReader

KEYS = ("forward", "right", "down", "yaw_rate")


def setpoints(path: str) -> tuple[np.ndarray, np.ndarray, list[bool]]:
    with RecordingReader(path, require_depth=False) as r:
        rows = [m for m in r.messages(["/control/setpoint"])]
    values = np.array([[float(m.data[k]) for k in KEYS] for m in rows]).reshape(-1, len(KEYS))
    return np.array([m.stamp for m in rows]), values, [bool(m.data.get("motion")) for m in rows]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.compare_setpoints",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--json", dest="json_path")
    args = ap.parse_args(argv)
    try:
        (ta, va, ma), (tb, vb, mb) = setpoints(args.a), setpoints(args.b)
    except (RecordingError, OSError, KeyError) as e:
        print(f"compare_setpoints: error: {e}", file=sys.stderr)
        return 2
    n = min(len(va), len(vb))
    diff = np.abs(va[:n] - vb[:n]).max(axis=0) if n else np.zeros(len(KEYS))
    out = {"n_a": len(va), "n_b": len(vb), "compared": n,
           "max_abs_diff": dict(zip(KEYS, map(float, diff))),
           "stamps_equal": bool(np.array_equal(ta[:n], tb[:n])), "motion_equal": ma[:n] == mb[:n],
           "tol": args.tol}
    ok = len(va) == len(vb) and out["stamps_equal"] and out["motion_equal"] and \
        bool(np.all(diff <= args.tol))
    out["ok"] = ok
    print(f"{'component':10s} {'max |a-b|':>12s}   ({n} setpoints; counts {len(va)} / {len(vb)}, "
          f"stamps {'equal' if out['stamps_equal'] else 'DIFFER'}, motion flags "
          f"{'equal' if out['motion_equal'] else 'DIFFER'})")
    for k, d in zip(KEYS, diff):
        print(f"{k:10s} {d:12.3e}")
    print("OK" if ok else f"DIFFERENT (tolerance {args.tol:g})")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
