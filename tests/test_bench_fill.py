"""tools.bench pipeline's filling alone: back to back and paced at the recording's frame rate."""
from __future__ import annotations

from pathlib import Path

from colpred_daemon.geometry import CameraModel
from tools.bench.pipeline import bench_fill, main

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "flight_sample.mcap"


def test_fill_back_to_back_and_paced():
    r = bench_fill(SAMPLE, CameraModel(), 12, pace_ms=2.0)
    assert r["fill_ms"]["n"] == 12 and r["fill_paced_ms"]["n"] == 12
    assert r["fill_paced_cpu_ms"]["n"] == 12 and r["fill_pace_ms"] == 2.0
    assert 0.0 < r["fill_paced_ms"]["p50"] < 50.0 and r["shape"] == [270, 480]


def test_default_pace_is_the_recordings_frame_interval():
    r = bench_fill(SAMPLE, CameraModel(), 4)  # the sample: 30 Hz
    assert abs(r["fill_pace_ms"] - 1e3 / 30) < 1.0 and r["fill_paced_ms"]["n"] == 4
    off = bench_fill(SAMPLE, CameraModel(), 4, pace_ms=0.0)
    assert "fill_paced_ms" not in off and off["fill_ms"]["n"] == 4


def test_bad_pace_is_refused(capsys):
    assert main(["--fill-pace-ms", "-3"]) == 2
    assert "--fill-pace-ms must be in [0, 1000]" in capsys.readouterr().err
