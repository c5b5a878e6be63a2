"""The prepared GPU encoder benchmark runs its code path on CPU: providers as onnxruntime reports
them, a missing one is a one-line exit 2 (or the CPU fallback with --fallback), --json rows."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from colpred_daemon.perception.encoder import PROVIDER, available_providers
from tools.bench.encoder import main

ROOT = Path(__file__).resolve().parents[1]
GPU = PROVIDER["cuda"] in available_providers()


@pytest.mark.skipif(GPU, reason="checks the CPU-only onnxruntime build")
def test_gpu_providers_missing_exit_2_or_fall_back(tmp_path, capsys):
    model = str(ROOT / "models" / "default")
    assert main(["--model", model, "--providers", "cuda,tensorrt", "--samples", "200",
                 "--warmup", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "CUDAExecutionProvider" in err[0] and "onnxruntime-gpu" in err[0]
    out = tmp_path / "enc.json"
    assert main(["--model", model, "--providers", "cpu,tensorrt", "--fallback", "--samples", "200",
                 "--warmup", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["providers_available"] == available_providers()
    rows = {r["requested"]: r for r in data["rows"]}
    assert rows["cpu"]["backend"] == rows["tensorrt"]["backend"] == "onnxruntime-cpu"
    assert rows["tensorrt"]["max_abs_diff_vs_cpu"] == 0.0 and rows["cpu"]["p50_ms"] > 0
    assert main(["--model", model, "--providers", "gpu"]) == 2
