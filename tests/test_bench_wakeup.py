"""tools.bench wakeup: the daemon's tick wake-up alone, measured like the pipeline's jitter."""
import json

import pytest

from tools.bench import wakeup


def test_measure_counts_every_tick_after_the_warm_up():
    r = wakeup.measure(ticks=300, rate_hz=200.0)  # 1.5 s; the first second is warm-up
    n_after = 300 - int(wakeup.WARMUP_S * 200.0)
    assert r["late_ms"]["n"] == n_after
    assert r["jitter_ms"]["n"] == n_after - 1
    # a wake-up is never early (the grid is absolute) and the period averages 1/rate
    assert r["late_ms"]["p50"] >= 0.0
    assert r["jitter_ms"]["p50"] < 5.0
    assert 0 <= r["late_over_1ms"] <= n_after


def test_cli_writes_json_and_rejects_bad_arguments(tmp_path, capsys):
    out = tmp_path / "w.json"
    assert wakeup.main(["--ticks", "400", "--rate-hz", "250", "--repeat", "1",
                        "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["benchmark"] == "wakeup" and d["rate_hz"] == 250.0 and len(d["runs"]) == 1
    assert "wake-up floor" in capsys.readouterr().out
    assert wakeup.main(["--ticks", "10"]) == 2
    assert "--ticks" in capsys.readouterr().err
    assert wakeup.main(["--rate-hz", "5000"]) == 2
    with pytest.raises(SystemExit):
        wakeup.main(["--no-such-flag"])
