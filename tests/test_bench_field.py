"""tools.bench field: the guidance layer's field sample, as configured and with the map's rays at
the survey's depth, interleaved."""
import json

import numpy as np

from tools.bench import field


def test_the_frame_has_its_wall_opening_and_seeded_holes():
    from colpred_daemon.geometry import CameraModel

    cam = CameraModel()
    a, b = field.wall_frame(cam, 0), field.wall_frame(cam, 0)
    assert np.array_equal(a, b)  # the same seed, the same frame
    assert not np.array_equal(a, field.wall_frame(cam, 1))
    assert np.isclose(np.median(a[a > 0]), field.WALL_M)
    share = float((a == 0).mean())
    assert field.HOLE_SHARE < share < 0.5  # the holes and the opening's columns


def test_main_prints_and_writes_both_rows(tmp_path, capsys):
    out = tmp_path / "f.json"
    assert field.main(["--samples", "10", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {r["map_depth_m"] for r in rows.values()} == {4.5, 3.0}  # the fast profile's, 3 m
    for r in rows.values():
        s = r["sample_ms"]
        assert s["n"] == 10 and 0 < s["p50"] <= s["p99"] <= s["max"]
    assert "map rays at the survey's depth" in capsys.readouterr().out


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert field.main(["--nmpc", str(tmp_path / "missing.yaml")]) == 2
    assert field.main(["--samples", "3"]) == 2
    assert "error:" in capsys.readouterr().err
