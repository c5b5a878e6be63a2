"""tools.bench recorder: runs on the shipped sample, and the CDR message is the raw frame plus a
small header."""
from __future__ import annotations

import json

from tools.bench import recorder


def test_recorder_bench_measures_both_formats(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert recorder.main(["--frames", "3", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    sizes = res["message_bytes"]
    assert 2 * 480 * 270 < sizes["cdr"] < 2 * 480 * 270 + 100  # pixels + header
    assert sizes["json"] > 4 / 3 * 2 * 480 * 270  # base64
    stages = res["stages"]
    for name in ("CDR Image message, with to_mm", "JSON RawImage message (base64), with to_mm"):
        assert stages[name]["n"] == 9 and stages[name]["cpu_p50"] > 0
        assert stages[name]["probe_late_p50"] >= 0
    assert "| CRC32 of 4 MB |" in capsys.readouterr().out


def test_recorder_bench_bad_recording_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert recorder.main(["--recording", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.mcap" in err
