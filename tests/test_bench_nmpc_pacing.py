"""tools.bench nmpc --period-ms: steps paced at the daemon's rate (issue 17's reference)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from colpred_daemon.control import NeuralNMPC, NMPCConfig, SphereHead
from colpred_daemon.geometry import CameraMount
from tools.bench import nmpc


def test_paced_loop_keeps_the_period_and_bad_period_is_refused(capsys):
    ctrl = NeuralNMPC.from_config(NMPCConfig(backend="casadi"), SphereHead(), CameraMount())
    t0 = time.perf_counter()
    r = nmpc.closed_loop(ctrl, np.zeros(4), steps=4, warmup=2, sphere=True, period_s=0.05)
    wall = time.perf_counter() - t0
    assert r["steps"] == 4 and sum(r["statuses"].values()) == 6
    assert wall >= 6 * 0.05 - 0.01   # six steps, each on its own 50 ms grid instant
    assert nmpc.main(["--period-ms", "-1", "--backends", "casadi"]) == 2
    assert "--period-ms must be in [0, 1000]" in capsys.readouterr().err


def test_an_nmpc_file_and_speed_are_read_validated_and_applied(tmp_path):
    from pathlib import Path

    from colpred_daemon.control import NMPCConfig
    from tools.bench.nmpc import _base_config, main

    root = Path(__file__).resolve().parents[1]
    fast = _base_config(NMPCConfig, str(root / "config" / "nmpc_fast.yaml"), 3.0)
    assert fast.accel_max == 3.5 and fast.speed == 3.0 and fast.v_max == pytest.approx(3.6)
    assert _base_config(NMPCConfig, None, None) == NMPCConfig()
    bad = tmp_path / "bad.yaml"
    bad.write_text("nmpc:\n  accel_max: -1\n")
    assert main(["--nmpc", str(bad), "--backends", "casadi"]) == 2
    assert main(["--speed", "0", "--backends", "casadi"]) == 2
