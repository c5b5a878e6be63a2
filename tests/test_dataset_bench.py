"""python -m tools.bench: lazy dispatcher and the dataset benchmark (tiny run)."""
import json

from tools.bench.__main__ import main


def test_unknown_benchmark_one_line_exit_2(capsys):
    assert main(["nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "nosuch" in err and "\n" not in err


def test_dataset_benchmark_tiny_run_writes_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["dataset", "--pairs", "2", "--warmup", "1", "--batch", "2", "--points", "500",
                 "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "pairs/s" in table and "M points/s" in table
    r = json.loads(out.read_text())
    assert r["resolution"] == "480x270" and r["pair"]["n"] == 2
    assert r["pair"]["pairs_per_s"] > 0 and r["labeller_numpy"]["mpoints_per_s"] > 0


def test_dataset_benchmark_bad_args(capsys):
    assert main(["dataset", "--pairs", "0"]) == 2
    assert capsys.readouterr().err.strip().startswith("error:")
