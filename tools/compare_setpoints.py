"""Compare the ``/control/setpoint`` streams of two recordings (e.g. two dry-runs of one input).

``python -m tools.compare_setpoints A.mcap B.mcap [--tol 1e-6] [--json F]``: pairs setpoints by
stamp (a ``--fast`` dry-run's stamps are simulated time, the same in both), checks the motion flags
agree, prints the largest difference per component and how many setpoints only one side has (a
recorder that dropped messages under load). Exit 0 if every paired setpoint agrees within
``--tol`` and nothing is unpaired, 1 if not, 2 on an unreadable recording.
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
    ia = {round(float(t), 9): i for i, t in enumerate(ta)}
    ib = {round(float(t), 9): i for i, t in enumerate(tb)}
    common = sorted(set(ia) & set(ib))
    n = len(common)
    pa, pb = [ia[t] for t in common], [ib[t] for t in common]
    diff = np.abs(va[pa] - vb[pb]).max(axis=0) if n else np.zeros(len(KEYS))
    motion_equal = all(ma[i] == mb[j] for i, j in zip(pa, pb))
    out = {"n_a": len(va), "n_b": len(vb), "paired": n, "only_a": len(ia) - n,
           "only_b": len(ib) - n, "max_abs_diff": dict(zip(KEYS, map(float, diff))),
           "motion_equal": motion_equal, "tol": args.tol}
    ok = n > 0 and out["only_a"] == out["only_b"] == 0 and motion_equal and \
        bool(np.all(diff <= args.tol))
    out["ok"] = ok
    print(f"{'component':10s} {'max |a-b|':>12s}   ({n} setpoints paired by stamp; only in A "
          f"{out['only_a']}, only in B {out['only_b']}; motion flags "
          f"{'equal' if motion_equal else 'DIFFER'})")
    for k, d in zip(KEYS, diff):
        print(f"{k:10s} {d:12.3e}")
    print("OK" if ok else f"DIFFERENT (tolerance {args.tol:g})")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
