"""tools.sim.report: markdown rows from batch JSONs and the issue-6 target checks."""
import json

from tools.sim.report import check_targets, main


def _group(scenario, controller, success, episodes=100, speed=1.5):
    def share(n):
        return {"count": n, "rate": n / episodes, "ci95": [max(0.0, n / episodes - 0.05), min(1.0, n / episodes + 0.05)]}
    zero = share(0)
    return {"scenario": scenario, "controller": controller, "speed": speed, "episodes": episodes,
            "success": share(success), "collision": share(episodes - success), "timeout": zero,
            "solver_failure": zero, "failsafe_stop": zero, "error": zero,
            "time_to_goal_s": {"mean": 15.0}, "path_length_m": 19.0, "mean_speed_mps": 1.2,
            "min_clearance_m": {"min": -0.001, "mean": 0.2}, "nmpc_step_ms": {"p50": 1.0, "p99": 3.0},
            "horizon_violations": {"fraction": 0.1}}


def _status(checks, prefix):
    return [c.status for c in checks if c.name.startswith(prefix)]


def test_targets_met_not_met_and_not_measured():
    groups = [_group("corridor", "nmpc", 96), _group("corridor", "oracle", 99), _group("corridor", "no-avoidance", 0),
              _group("forest", "nmpc", 85), _group("forest", "oracle", 95), _group("forest", "no-avoidance", 12)]
    checks = check_targets(groups)
    assert _status(checks, "corridor nmpc success") == ["met"]
    assert _status(checks, "corridor nmpc within") == ["met"]  # 3 points below the oracle
    assert _status(checks, "forest nmpc success") == ["not met"]
    assert _status(checks, "forest nmpc within") == ["not met"]  # 10 points below
    assert _status(checks, "forest no-avoidance") == ["met"]
    # 25 episodes are not the benchmark: never reported as met
    short = check_targets([_group("corridor", "nmpc", 25, episodes=25)])
    assert _status(short, "corridor nmpc success") == ["not measured"]


def test_cli_prints_rows_and_rejects_bad_files(tmp_path, capsys):
    f = tmp_path / "b.json"
    f.write_text(json.dumps({"code": "abc", "aggregates": [_group("corridor", "nmpc", 97), _group("corridor", "oracle", 98)]}))
    assert main([str(f), "--json", str(tmp_path / "t.json")]) == 0
    out = capsys.readouterr().out
    assert "| corridor | nmpc | 1.5 | 100 | 97 % [92, 100] |" in out
    assert "corridor nmpc success >= 95 %: **met**" in out
    assert json.loads((tmp_path / "t.json").read_text())["targets"][0]["status"] == "met"
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main([str(bad)]) == 2
    assert "not a tools.sim batch JSON" in capsys.readouterr().err
