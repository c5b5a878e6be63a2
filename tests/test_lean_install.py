"""The drone install has no torch: the daemon's import graph and a whole dry-run never import it,
and torch is only in the train/tools extras."""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import yaml

from test_daemon_real import NMPC, _short_recording

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter: any import of torch (or a torch submodule) fails loudly.
NO_TORCH = """
import sys
class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("the daemon imported " + name)
sys.meta_path.insert(0, NoTorch())
import colpred_daemon.cli, colpred_daemon.runtime.daemon, colpred_daemon.runtime.assemble
import colpred_daemon.vehicle.autopilot, colpred_daemon.vehicle.ardupilot_link
import colpred_daemon.vehicle.mavsdk_link, colpred_daemon.perception.encoder
from colpred_daemon.cli import main
code = main(sys.argv[1:]) if len(sys.argv) > 1 else 0
assert not [m for m in sys.modules if m == "torch" or m.startswith("torch.")]
print("no torch; exit", code)
sys.exit(code)
"""


def _run(*args):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", NO_TORCH, *args], capture_output=True,
                          text=True, timeout=240, cwd=ROOT, env=env)


def test_daemon_modules_import_without_torch():
    res = _run()
    assert res.returncode == 0 and "no torch" in res.stdout, res.stderr[-2000:]


def test_check_config_and_dry_run_without_torch(tmp_path, tiny_model):
    rec = tmp_path / "flight.mcap"
    _short_recording(rec, seconds=1.0)
    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({"model": {"path": str(tiny_model), "device": "cpu"},
                                   "nmpc": NMPC, "log_level": "warning",
                                   "recording": {"path": str(tmp_path / "r.mcap")}}))
    res = _run("check-config", str(cfg), "--workdir", str(tmp_path))
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-2000:]
    res = _run("--config", str(cfg), "--dry-run", str(rec), "--fast", "--out",
               str(tmp_path / "out.mcap"))
    assert res.returncode == 0 and "no torch; exit 0" in res.stdout, res.stderr[-2000:]
    assert "dry-run summary" in res.stdout


def test_torch_only_in_the_extras():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = [d.split("=")[0].split(">")[0].split("<")[0].strip() for d in meta["dependencies"]]
    assert "torch" not in names and "comma-deps-acados" in names and "casadi==3.8.2" in \
        meta["dependencies"]
    assert any(d.startswith("torch") for d in meta["optional-dependencies"]["train"])
    assert any(d.startswith("torch") for d in meta["optional-dependencies"]["tools"])
    pins = (ROOT / "constraints.txt").read_text().splitlines()
    assert "casadi==3.8.2" in pins and not any(p.startswith("torch==") and "+" in p for p in pins)
