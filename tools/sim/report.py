"""Benchmark report from batch JSON files: the markdown table of docs/benchmarks.md and the targets.

    python -m tools.sim.report out/bench/*.json            # markdown table + target check
    python -m tools.sim.report out/bench/*.json --json t.json

The targets are issue 6's, at 1.5 m/s over 100 seeded episodes: corridor success >= 95 %,
forest >= 90 %, ``nmpc`` at most 5 points below ``oracle`` on the same seeds, and ``no-avoidance``
well below (here: at least 30 points below ``nmpc``, so the worlds are not trivial). A target
needs a row with at least ``--min-episodes`` episodes (100) for each controller involved;
otherwise it is reported as "not measured", never as met.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .batch import load_groups, markdown_table

SUCCESS_TARGETS = {"corridor": 0.95, "forest": 0.90}
TARGET_SPEED = 1.5
MAX_GAP_TO_ORACLE = 0.05
MIN_MARGIN_OVER_NO_AVOIDANCE = 0.30


@dataclass(frozen=True)
class TargetCheck:
    name: str
    status: str  # met | not met | not measured
    detail: str


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _find(groups, scenario: str, controller: str, speed: float, min_episodes: int):
    rows = [g for g in groups if g["scenario"] == scenario and g["controller"] == controller
            and abs(float(g["speed"]) - speed) < 1e-9 and g["episodes"] >= min_episodes]
    return rows[-1] if rows else None  # the last file given wins (a rerun overrides)


def check_targets(groups: list[dict[str, Any]], min_episodes: int = 100) -> list[TargetCheck]:
    out: list[TargetCheck] = []
    for sc, need in SUCCESS_TARGETS.items():
        nm = _find(groups, sc, "nmpc", TARGET_SPEED, min_episodes)
        orc = _find(groups, sc, "oracle", TARGET_SPEED, min_episodes)
        noa = _find(groups, sc, "no-avoidance", TARGET_SPEED, min_episodes)
        if nm is None:
            out.append(TargetCheck(f"{sc} nmpc success >= {_pct(need)}", "not measured",
                                   f"no nmpc row with >= {min_episodes} episodes at {TARGET_SPEED} m/s"))
            continue
        r = nm["success"]["rate"]
        out.append(TargetCheck(f"{sc} nmpc success >= {_pct(need)}", "met" if r >= need else "not met",
                               f"{_pct(r)} of {nm['episodes']}"))
        if orc is None:
            out.append(TargetCheck(f"{sc} nmpc within 5 points of oracle", "not measured", "no oracle row"))
        else:
            d = orc["success"]["rate"] - r
            out.append(TargetCheck(f"{sc} nmpc within 5 points of oracle",
                                   "met" if d <= MAX_GAP_TO_ORACLE + 1e-12 else "not met",
                                   f"oracle {_pct(orc['success']['rate'])}, nmpc {_pct(r)}"))
        if noa is None:
            out.append(TargetCheck(f"{sc} no-avoidance well below", "not measured", "no no-avoidance row"))
        else:
            d = r - noa["success"]["rate"]
            out.append(TargetCheck(f"{sc} no-avoidance well below (>= 30 points under nmpc)",
                                   "met" if d >= MIN_MARGIN_OVER_NO_AVOIDANCE else "not met",
                                   f"no-avoidance {_pct(noa['success']['rate'])}, nmpc {_pct(r)}"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.sim.report", description=__doc__.split("\n\n")[0])
    ap.add_argument("files", type=Path, nargs="+", help="batch JSON files from python -m tools.sim --json")
    ap.add_argument("--min-episodes", type=int, default=100)
    ap.add_argument("--json", type=Path, default=None, help="write the rows and the target checks here")
    try:
        a = ap.parse_args(argv)
        groups = load_groups(a.files)
    except ValueError as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    checks = check_targets(groups, a.min_episodes)
    print(markdown_table(groups))
    print()
    for c in checks:
        print(f"- {c.name}: **{c.status}** ({c.detail})")
    if a.json is not None:
        a.json.write_text(json.dumps({"groups": groups, "targets": [asdict(c) for c in checks]}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
