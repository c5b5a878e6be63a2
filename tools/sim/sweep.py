"""``python -m tools.sim sweep``: success rate against reference speed, per controller, world and
sensing preset, with 95 % Wilson intervals; one table per sensing, a JSON and a plot.

    python -m tools.sim sweep --speeds 1,1.5,2,2.5,3,3.5,4 --sensing ideal,d455 \\
        --scenario corridor,forest --controller nmpc,oracle --episodes 30 --seed 0 \\
        --json out/sweep.json --plot out/sweep.png

Every cell flies the same seeds (episode i: seed + i, world and sensor noise), so cells differ only
by speed, controller and sensing. The per-part sensing flags of ``python -m tools.sim`` apply to
every preset of the sweep. Bad input: one line on stderr, exit code 2.

A full sweep is hours of CPU, so it can be flown in pieces:

* ``--cells-dir DIR``: each cell, once flown, is written there as a batch JSON of its own
  (``<world>_<speed>_<sensing>_<controller>_s<seeds>.json``, the format of ``python -m tools.sim
  --json``);
  a cell whose file is already there is not flown again (resume after Ctrl-C or across days).
* ``--reuse FILE...``: batch JSONs of earlier runs (e.g. the 100-episode benchmark cells) whose
  episodes stand in for the cells they cover. Files cover a cell when they have every seed the
  sweep asks for, one file or several together (the same cell flown for seeds 0-29, then
  30-99); every seed they hold is then used (so a cell may have more than ``--episodes``), each
  from the first file that has it. Only rows flown with the settings the sweep asks for
  (``EpisodeSpec.cell_settings``: NMPC file, preprocessing, engine, guidance) stand in; the
  others are named on stderr and their cells flown.

A reused or resumed cell keeps the code version it was flown with; the JSON lists each cell's
source and code, and the table says which cells were reused.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path
from typing import Any


from .outcome import SUCCESS
from .profile import BANDS, SpeedBand, flight_settings
from .scenarios import SCENARIOS
from .sensing import FLAGS, PRESETS, add_sensing_arguments, sensing_from_args
from .spec import CONTROLLERS, EpisodeSpec


def _floats(text: str, name: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{name} must be a comma list of numbers, got {text!r}") from None
    if not vals or any(not v > 0 for v in vals):
        raise ValueError(f"{name} must be positive numbers, got {text!r}")
    return vals


def _names(text: str, allowed: tuple[str, ...] | list[str], what: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    for n in names:
        if n not in allowed:
            raise ValueError(f"unknown {what} {n!r} (choose {', '.join(allowed)})")
    if not names:
        raise ValueError(f"no {what} given")
    return names


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    from .__main__ import add_episode_arguments

    ap = argparse.ArgumentParser(prog="python -m tools.sim sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", default="1,1.5,2,2.5,3,3.5,4", help="reference speeds (m/s), comma list")
    ap.add_argument("--scenario", default="corridor,forest", help=f"comma list of {', '.join(SCENARIOS)}")
    ap.add_argument("--controller", default="nmpc,oracle", help=f"comma list of {', '.join(CONTROLLERS)}")
    ap.add_argument("--episodes", type=int, default=30, help="episodes per cell")
    add_episode_arguments(ap)
    add_sensing_arguments(ap, presets_list=True)
    ap.add_argument("--json", default=None, help="write cells (aggregates) and episode rows here")
    ap.add_argument("--plot", default=None, help="write the success-vs-speed plot (PNG) here")
    ap.add_argument("--cells-dir", default=None,
                    help="write each flown cell here as its own batch JSON; cells already there are not flown again")
    ap.add_argument("--reuse", nargs="+", default=[], metavar="JSON",
                    help="batch JSONs whose episodes stand in for the cells they cover")
    ap.add_argument("--flight-profile", action="store_true",
                    help="fly each speed as a mission for it would (tools.sim.profile, as make demo): the "
                         "fast NMPC profile from 2.5 m/s, the 4 m/s profile from 4 m/s, with a stereo "
                         "preset the D455 preprocessing; the plot marks where each band starts")
    ap.add_argument("--no-fly", action="store_true",
                    help="fly nothing: tabulate and plot the cells in --cells-dir and --reuse, list the missing")
    return ap.parse_args(argv)


CellKey = tuple[str, str, float, str]  # (scenario, sensing, speed, controller)


def cell_key(row: dict[str, Any]) -> CellKey:
    return (row["scenario"], row.get("sensing", "ideal"), float(row["speed"]), row["controller"])


def cell_file(key: CellKey, seeds: range) -> str:
    """A cell's file name in ``--cells-dir``: another seed range is another file."""
    scen, sensing, speed, ctrl = key
    return f"{scen}_{speed:g}_{sensing}_{ctrl}_s{seeds.start}-{seeds.stop - 1}.json"


def reusable_cells(paths: list[str], seeds: range, wanted: dict[CellKey, dict[str, Any]] | None = None,
                   skipped: dict[CellKey, int] | None = None) -> dict[CellKey, dict[str, Any]]:
    """Cells covered by batch JSON files: {key: {"rows", "source", "code"}}. A cell is covered when
    the files' rows for it have every seed of ``seeds`` together (error rows do not count): one
    file, or several (a cell flown in seed ranges, e.g. 0-29 then 30-99). Every seed the files
    hold is used (so a cell may have more than ``--episodes``), each seed's row from the first
    file that has it. ValueError (one line) for a file that is not a batch JSON.

    ``wanted``: the cell settings (EpisodeSpec.cell_settings) each key must have been flown with;
    a row with others (another NMPC file, hole rule, stereo baseline, near-field guard, engine;
    or none recorded: flown before rows carried them) is not used, and counted in ``skipped``."""
    pieces: dict[CellKey, dict[int, tuple[dict[str, Any], str, str]]] = {}
    for p in paths:
        try:
            data = json.loads(Path(p).read_text())
            rows = [r for r in data["episodes"] if "sensing" in r and r.get("outcome") != "error"]
            code = str(data.get("code", "unknown"))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{p}: not a tools.sim batch JSON ({type(e).__name__}: {e})") from None
        for r in rows:
            key = cell_key(r)
            if wanted is not None and key in wanted and r.get("cell_settings") != wanted[key]:
                if skipped is not None:
                    skipped[key] = skipped.get(key, 0) + 1
                continue
            pieces.setdefault(key, {}).setdefault(int(r["seed"]), (r, str(p), code))
    out: dict[CellKey, dict[str, Any]] = {}
    for key, by_seed in pieces.items():
        if set(seeds) <= set(by_seed):
            used = [by_seed[sd] for sd in sorted(by_seed)]
            out[key] = {"rows": [r for r, _, _ in used],
                        "source": " + ".join(dict.fromkeys(src for _, src, _ in used)),
                        "code": " + ".join(dict.fromkeys(c for _, _, c in used))}
    return out


def sweep_specs(a: argparse.Namespace) -> tuple[list[EpisodeSpec], dict[str, list]]:
    """All episode specs of the sweep (validated), and its axes."""
    from dataclasses import replace

    from colpred_daemon.config.perception import PerceptionConfig

    from .__main__ import build_base_spec, preflight
    from .batch import episode_specs

    if a.flight_profile and (a.nmpc or a.hole_rule != PerceptionConfig().large_hole
                             or a.stereo_baseline is not None):
        raise ValueError("--flight-profile sets the NMPC file, the hole rule and the stereo baseline per "
                         "speed: give it without --nmpc, --hole-rule, --stereo-baseline")

    axes = {"speeds": _floats(a.speeds, "--speeds"),
            "sensing": _names(a.sensing, list(PRESETS), "sensing preset"),
            "scenarios": _names(a.scenario, SCENARIOS, "scenario"),
            "controllers": _names(a.controller, CONTROLLERS, "controller")}
    specs: list[EpisodeSpec] = []
    for scen in axes["scenarios"]:
        for sensing in axes["sensing"]:
            for v in axes["speeds"]:
                ns = copy.copy(a)
                ns.scenario, ns.speed, ns.scene = scen, v, None
                ns.realtime, ns.plots = False, None  # a sweep is lockstep/direct batches only
                base = build_base_spec(ns, sensing)
                if a.flight_profile:
                    base = replace(base, **flight_settings(v, sensing_from_args(a, sensing)))
                    base.validate()
                if sensing == axes["sensing"][0] and v == axes["speeds"][0]:
                    preflight(base, axes["controllers"], a.seed)
                specs += episode_specs(base, axes["controllers"], a.episodes, a.seed)
    return specs, axes


def cells(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Aggregates per (sensing, scenario, controller, speed): batch.aggregate within each sensing."""
    from .batch import aggregate

    out = []
    for sensing in dict.fromkeys(r.get("sensing", "ideal") for r in rows):
        for g in aggregate([r for r in rows if r.get("sensing", "ideal") == sensing]):
            out.append({"sensing": sensing, **g})
    return out


def _series(groups: list[dict[str, Any]], sen: str, scen: str, ctrl: str) -> list[dict[str, Any]]:
    return sorted((g for g in groups if (g["sensing"], g["scenario"], g["controller"]) == (sen, scen, ctrl)),
                  key=lambda g: g["speed"])


def plot(groups: list[dict[str, Any]], path: str | Path,
         profile_bands: tuple[SpeedBand, ...] = ()) -> Path:
    """Per sensing, two rows of panels (one per world): success rate against reference speed with
    the 95 % Wilson interval as error bars, and the successes' flight speed against it (the line
    y = x is the reference: below it the vehicle creeps). One line per controller.
    ``profile_bands``: a vertical line where each band of the flight profile starts (dotted for
    the first, dash-dotted after it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sensings = list(dict.fromkeys(g["sensing"] for g in groups))
    scens = list(dict.fromkeys(g["scenario"] for g in groups))
    ctrls = list(dict.fromkeys(g["controller"] for g in groups))
    lows = [100 * g[SUCCESS]["ci95"][0] for g in groups]
    y0 = max(0.0, 10 * (min(lows, default=0.0) // 10) - 5)  # zoom on the interesting band
    vmin = min((g["speed"] for g in groups), default=0.0) - 0.25
    vmax = max((g["speed"] for g in groups), default=1.0) + 0.25
    fig, axes = plt.subplots(2 * len(sensings), len(scens), figsize=(5.2 * len(scens), 3.3 * 2 * len(sensings)),
                             squeeze=False, sharex=True)
    for i, sen in enumerate(sensings):
        for j, scen in enumerate(scens):
            ax, axv = axes[2 * i][j], axes[2 * i + 1][j]
            for k, c in enumerate(ctrls):
                gs = _series(groups, sen, scen, c)
                if not gs:
                    continue
                v = [g["speed"] + 0.03 * (k - (len(ctrls) - 1) / 2) for g in gs]  # side by side
                rate = [100 * g[SUCCESS]["rate"] for g in gs]
                lo = [r - 100 * g[SUCCESS]["ci95"][0] for r, g in zip(rate, gs)]
                hi = [100 * g[SUCCESS]["ci95"][1] - r for r, g in zip(rate, gs)]
                ns = sorted({g["episodes"] for g in gs})
                n = f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
                ax.errorbar(v, rate, yerr=[lo, hi], marker="o", capsize=3, label=f"{c} (n={n}/cell)")
                fv = [(x, g.get("flight_speed_mps")) for x, g in zip(v, gs) if g.get("flight_speed_mps")]
                if fv:
                    axv.plot([x for x, _ in fv], [y for _, y in fv], marker="o", label=c)
            for b, band in enumerate(profile_bands):  # just left of the band's first markers
                for a_ in (ax, axv):
                    a_.axvline(band.from_speed - 0.12, color="0.4", ls=":" if b == 0 else "-.", lw=1,
                               label=f"{band.nmpc_file.name} from {band.from_speed:g} m/s"
                               if a_ is ax else None)
            ax.set_title(f"{scen}, sensing {sen}: success")
            ax.set_ylim(y0, 102)
            axv.plot([vmin, vmax], [vmin, vmax], color="0.6", ls="--", lw=1, label="reference")
            axv.set_xlim(vmin, vmax)
            axv.set_title(f"{scen}, sensing {sen}: flight speed of the successes")
            for a_ in (ax, axv):
                a_.grid(alpha=0.3)
                a_.legend(loc="lower right" if a_ is axv else "lower left", fontsize=8)
            if j == 0:
                ax.set_ylabel("success (%), 95 % Wilson interval")
                axv.set_ylabel("flight speed (m/s)")
    for ax in axes[-1]:
        ax.set_xlabel("reference speed (m/s)")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    try:
        a = parse_args(argv)
        if a.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
        specs, axes = sweep_specs(a)
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    from .__main__ import code_version, dispatch_batch, print_errors, write_batch_json
    from .batch import aggregate, table

    seeds = range(a.seed, a.seed + a.episodes)
    try:
        done_files = sorted(str(p) for p in Path(a.cells_dir).glob("*.json")) if a.cells_dir else []
        wanted = {(sp.scenario, sp.sensing, float(sp.speed), sp.controller): sp.cell_settings() for sp in specs}
        skipped: dict[CellKey, int] = {}
        have = reusable_cells(done_files + list(a.reuse), seeds, wanted, skipped)
    except ValueError as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    if skipped:  # rows of these cells were flown otherwise: not this sweep's cells
        print("sweep: rows not reused (flown with other settings, or without a record of them): "
              + ", ".join(f"{sc}/{se}/{v:g}/{c} {n}" for (sc, se, v, c), n in sorted(skipped.items())),
              file=sys.stderr)
    todo: dict[tuple, list[EpisodeSpec]] = {}  # one batch per (world, sensing, speed): its controllers
    for sp in specs:
        if (sp.scenario, sp.sensing, float(sp.speed), sp.controller) not in have:
            todo.setdefault((sp.scenario, sp.sensing, float(sp.speed)), []).append(sp)
    n_cells = len(specs) // a.episodes
    if a.no_fly and todo:  # a partial grid: what is there, and what is not
        missing = sorted({(sp.scenario, sp.sensing, float(sp.speed), sp.controller)
                          for g in todo.values() for sp in g})
        print(f"sweep: --no-fly: {len(missing)} of {n_cells} cells missing, left out: "
              + ", ".join(f"{sc}/{se}/{v:g}/{c}" for sc, se, v, c in missing), file=sys.stderr)
        todo = {}
    n_fly = sum(len(v) for v in todo.values())
    where = a.cluster or f"{a.workers or 1} worker(s)"
    print(f"sweep: {n_cells} cells x {a.episodes} episodes; {n_cells - n_fly // a.episodes} cells "
          f"reused or already flown, {n_fly} episodes to fly ({len(todo)} batches, {where})",
          file=sys.stderr)
    code = code_version()
    sources = {key: {"source": c["source"], "code": c["code"], "episodes": len(c["rows"])}
               for key, c in have.items()}
    rows: list[dict[str, Any]] = [r for c in have.values() for r in c["rows"]]
    interrupted = False
    for k, (group, group_specs) in enumerate(todo.items()):
        print(f"sweep: batch {k + 1}/{len(todo)}: {group[0]}, {group[1]}, {group[2]:g} m/s", file=sys.stderr)
        done = dispatch_batch(a, group_specs)
        if done is None:
            return 2
        flown, interrupted = done
        if not interrupted:  # rows come back in spec order; error rows lack the label
            for r, s in zip(flown, group_specs):
                r.setdefault("sensing", s.sensing)
        flown = [r for r in flown if "sensing" in r]
        rows += flown
        if interrupted:
            break
        by: dict[CellKey, list[dict[str, Any]]] = {}
        for r in flown:
            by.setdefault(cell_key(r), []).append(r)
        for key, rs in by.items():
            sources[key] = {"source": "flown", "code": code, "episodes": len(rs)}
            if a.cells_dir:
                path = Path(a.cells_dir) / cell_file(key, seeds)
                write_batch_json(str(path), f"python -m tools.sim sweep (cell {path.name})",
                                 aggregate(rs), rs, sensing=key[1])
                sources[key]["file"] = str(path)
    groups = cells(rows)
    reused = [k for k, v in sources.items() if v["source"] != "flown"]
    if reused:
        print(f"\nreused cells ({len(reused)}): " + ", ".join(
            f"{'/'.join(map(str, k))} <- {v['source']} ({v['code']}, {v['episodes']} episodes)"
            for k, v in sources.items() if v["source"] != "flown"))
    for sen in axes["sensing"]:
        sens_groups = [g for g in groups if g["sensing"].split("+")[0] == sen]
        if sens_groups:
            print(f"\nsensing {sens_groups[0]['sensing']}")
            print(table(sens_groups))
    print_errors(rows)
    if a.json:
        cmd = "python -m tools.sim sweep " + " ".join(sys.argv[2:] if argv is None else argv)
        write_batch_json(a.json, cmd, groups, rows, axes=axes,
                         sensing_flags={f: getattr(a, f) for f in FLAGS},
                         cells={"/".join(map(str, k)): v for k, v in sources.items()},
                         **({"interrupted": True} if interrupted else {}))
    if a.plot:
        print(f"plot: {plot(groups, a.plot, BANDS if a.flight_profile else ())}")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
