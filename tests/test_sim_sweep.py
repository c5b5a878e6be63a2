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
