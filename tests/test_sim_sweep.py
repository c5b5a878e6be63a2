"""The speed sweep (python -m tools.sim sweep): cells per sensing, world, controller and speed,
Wilson intervals, JSON and plot, on a tiny sweep (2 speeds x 1 episode)."""
from __future__ import annotations

import json
import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


def test_tiny_sweep_json_and_plot(tmp_path, capsys):
    from tools.sim.__main__ import main

    out, png = tmp_path / "sweep.json", tmp_path / "sweep.png"
    assert main(["sweep", "--speeds", "1,1.5", "--sensing", "ideal,d455", "--scenario", "corridor",
                 "--controller", "oracle", "--episodes", "1", "--seed", "1000", "--max-time", "1.5",
                 "--engine", "direct", "--json", str(out), "--plot", str(png), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "sensing ideal" in text and "sensing d455" in text
    data = json.loads(out.read_text())
    cells = {(g["sensing"], g["scenario"], g["controller"], g["speed"]): g for g in data["aggregates"]}
    assert set(cells) == {(s, "corridor", "oracle", v) for s in ("ideal", "d455") for v in (1.0, 1.5)}
    for g in cells.values():
        assert g["episodes"] == 1 and g["seeds"] == [1000, 1000]
        k = g["success"]["count"]
        # 95 % Wilson interval of k/1: [0, 0.793] or [0.207, 1]
        assert g["success"]["ci95"] == pytest.approx([0.0, 0.7935] if k == 0 else [0.2065, 1.0], abs=1e-3)
    rows = data["episodes"]
    assert len(rows) == 4 and {r["sensing"] for r in rows} == {"ideal", "d455"}
    assert all(r["outcome"] == "timeout" for r in rows)  # 1.5 s is too short to arrive
    # d455 flies on drifting, noisy odometry: the same seed, a different path than ideal
    by = {(r["sensing"], r["speed"]): r for r in rows}
    assert by[("ideal", 1.5)]["path_length"] != by[("d455", 1.5)]["path_length"]
    assert by[("ideal", 1.5)]["path_length"] > by[("ideal", 1.0)]["path_length"]
    assert png.stat().st_size > 10_000


def test_sweep_bad_input_one_line_exit_2(capsys):
    from tools.sim.__main__ import main

    for argv, msg in ((["--speeds", "1,x"], "--speeds must be a comma list of numbers"),
                      (["--sensing", "ideal,fog"], "unknown sensing preset 'fog'"),
                      (["--speeds", "0"], "--speeds must be positive")):
        assert main(["sweep", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1


def test_sweep_resumes_from_its_cells_and_reuses_other_batches(tmp_path, capsys):
    from tools.sim.__main__ import main

    common = ["--scenario", "corridor", "--controller", "oracle", "--seed", "1000", "--max-time", "1.0",
              "--engine", "direct", "--no-progress"]
    # an earlier batch of 2 episodes at 1.5 m/s (like a benchmark cell with more episodes)
    earlier = tmp_path / "earlier.json"
    assert main(["--episodes", "2", "--speed", "1.5", "--json", str(earlier), *common]) == 0
    cells_dir, out = tmp_path / "cells", tmp_path / "sweep.json"
    argv = ["sweep", "--speeds", "1,1.5", "--sensing", "ideal", "--episodes", "1", "--cells-dir",
            str(cells_dir), "--reuse", str(earlier), "--json", str(out), *common]
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "1 cells reused or already flown, 1 episodes to fly" in err
    files = sorted(p.name for p in cells_dir.glob("*.json"))
    assert files == ["corridor_1_ideal_oracle_s1000-1000.json"]  # only the flown cell is written
    first = json.loads(out.read_text())
    by = {g["speed"]: g for g in first["aggregates"]}
    assert by[1.0]["episodes"] == 1 and by[1.5]["episodes"] == 2  # the reused cell keeps its rows
    assert first["cells"]["corridor/ideal/1.5/oracle"]["source"] == str(earlier)
    assert first["cells"]["corridor/ideal/1.0/oracle"]["source"] == "flown"
    # again: everything is there, nothing is flown, the same cells come out
    assert main(argv) == 0
    assert "2 cells reused or already flown, 0 episodes to fly" in capsys.readouterr().err
    again = json.loads(out.read_text())
    key = lambda d: sorted((g["speed"], g["episodes"], g["success"]["count"]) for g in d["aggregates"])
    assert key(again) == key(first)
    # seed 1001: the earlier batch has it, the cell flown at seed 1000 does not
    assert main([a if a != "1000" else "1001" for a in argv]) == 0
    assert "1 cells reused or already flown, 1 episodes to fly" in capsys.readouterr().err
    # seed 1002: neither covers it
    assert main([a if a != "1000" else "1002" for a in argv]) == 0
    assert "0 cells reused or already flown, 2 episodes to fly" in capsys.readouterr().err
    assert len(list(cells_dir.glob("*.json"))) == 4  # one file per cell and seed range
    # --no-fly on a grid with a cell nobody flew: the others tabulated and plotted, it is named
    plot = tmp_path / "partial.png"
    grid = ["--speeds" if a == "--speeds" else ("1,1.5,2" if a == "1,1.5" else a) for a in argv]
    assert main([*grid, "--no-fly", "--plot", str(plot)]) == 0
    err = capsys.readouterr().err
    assert "1 of 3 cells missing, left out: corridor/ideal/2/oracle" in err and "0 episodes to fly" in err
    assert plot.stat().st_size > 0 and len(list(cells_dir.glob("*.json"))) == 4
    assert sorted(g["speed"] for g in json.loads(out.read_text())["aggregates"]) == [1.0, 1.5]
    # seeds 1000-1001 at 1 m/s: no one file has both, the cells of seed 1000 and of 1001 together
    # do; every seed the files hold is used (1002's cell too), one row each
    pair = ["--episodes" if a == "--episodes" else ("2" if a == "1" else a) for a in argv]
    assert main([*pair, "--no-fly", "--speeds", "1"]) == 0
    assert "1 cells reused or already flown, 0 episodes to fly" in capsys.readouterr().err
    joined = json.loads(out.read_text())
    assert joined["aggregates"][0]["episodes"] == 3 and joined["aggregates"][0]["seeds"] == [1000, 1002]
    assert joined["cells"]["corridor/ideal/1.0/oracle"]["source"].count(" + ") == 2


def test_reuse_uses_only_rows_flown_with_the_cells_settings(tmp_path):
    from tools.sim.__main__ import build_base_spec, parse_args
    from tools.sim.sweep import reusable_cells

    spec = build_base_spec(parse_args(["--sensing", "d455"]))
    key = ("corridor", "d455", 1.5, "nmpc")
    row = {"scenario": "corridor", "sensing": "d455", "speed": 1.5, "controller": "nmpc", "seed": 0,
           "outcome": "success", "cell_settings": spec.cell_settings()}
    other = {**row, "cell_settings": {**spec.cell_settings(), "nmpc_file": "config/nmpc_fast4.yaml"}}
    unrecorded = {k: v for k, v in row.items() if k != "cell_settings"}
    files = []
    for i, r in enumerate((other, unrecorded, row)):  # the mismatched files come first
        files.append(tmp_path / f"b{i}.json")
        files[-1].write_text(json.dumps({"episodes": [r], "code": f"c{i}"}))
    skipped: dict = {}
    have = reusable_cells([str(f) for f in files], range(0, 1), {key: spec.cell_settings()}, skipped)
    assert have[key]["source"] == str(files[2]) and skipped == {key: 2}
    assert reusable_cells([str(f) for f in files[:2]], range(0, 1), {key: spec.cell_settings()}) == {}
    # the same NMPC file named from another checkout is the same setting
    import tools.sim.spec as spec_module
    from dataclasses import replace
    from pathlib import Path
    root = Path(spec_module.__file__).resolve().parents[2]
    here = replace(spec, nmpc_file=str(root / "config" / "nmpc_fast4.yaml")).cell_settings()
    assert here["nmpc_file"] == "config/nmpc_fast4.yaml"
    # ... and outside the repository, the same file named two ways (relative, via ..) too
    (tmp_path / "sub").mkdir()
    (tmp_path / "mine.yaml").write_text("nmpc: {}\n")
    names = [str(tmp_path / "sub" / ".." / "mine.yaml"), str(tmp_path / "mine.yaml")]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path / "sub")
        names.append("../mine.yaml")
        outside = {replace(spec, nmpc_file=n).cell_settings()["nmpc_file"] for n in names}
    assert outside == {str((tmp_path / "mine.yaml").resolve())}
    assert spec.cell_settings()["near_band_m"] == 0.2  # d455 has a minimum range: the guard is on
    assert build_base_spec(parse_args([])).cell_settings()["near_band_m"] == 0.0


def test_sweep_reuse_of_a_bad_file_is_one_line_exit_2(tmp_path, capsys):
    from tools.sim.__main__ import main

    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["sweep", "--speeds", "1", "--reuse", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a tools.sim batch JSON" in err and len(err.splitlines()) == 1


def test_flight_profile_flies_each_speed_as_its_mission_would(capsys):
    """--flight-profile: below 2.5 m/s the defaults; from it, under d455, the same specs as the
    explicit flags the 3 m/s benchmark cells were flown with; under ideal, the profile alone."""
    from dataclasses import replace

    from tools.sim.sweep import main, parse_args, sweep_specs

    common = ["--scenario", "corridor", "--controller", "oracle", "--episodes", "1", "--seed", "1000"]
    specs, _ = sweep_specs(parse_args(["--speeds", "1.5,3", "--sensing", "d455,ideal",
                                       "--flight-profile", *common]))
    by = {(s.sensing, s.speed): s for s in specs}
    explicit, _ = sweep_specs(parse_args(["--speeds", "3", "--sensing", "d455", "--hole-rule", "open",
                                          "--stereo-baseline", "0.095", "--nmpc",
                                          "config/nmpc_fast.yaml", *common]))
    fast_d455 = by[("d455", 3.0)]
    assert fast_d455.hole_rule == "open" and fast_d455.stereo_baseline_m == pytest.approx(0.095)
    assert fast_d455.nmpc_file.endswith("config/nmpc_fast.yaml")
    assert fast_d455 == replace(explicit[0], nmpc_file=fast_d455.nmpc_file)  # the path spelled apart
    plain, _ = sweep_specs(parse_args(["--speeds", "1.5", "--sensing", "d455", *common]))
    assert by[("d455", 1.5)] == plain[0]  # the defaults below 2.5 m/s
    fast_ideal = by[("ideal", 3.0)]
    assert fast_ideal.nmpc_file == fast_d455.nmpc_file and fast_ideal.stereo_baseline_m == 0.0
    # it sets what those flags set, so it does not take them
    assert main(["--speeds", "3", "--flight-profile", "--nmpc", "config/nmpc_fast.yaml", *common]) == 2
    err = capsys.readouterr().err.strip()
    assert "--flight-profile" in err and len(err.splitlines()) == 1

