"""`make demo` wiring: the Makefile target, the demo's outputs, its bad-input exit code, and the
nmpc path (camera -> daemon perception with a model -> NMPC) on a tiny untrained model."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]


def test_make_demo_runs_tools_demo():
    mk = (ROOT / "Makefile").read_text()
    m = re.search(r"^demo:.*\n((?:\t.*\n)+)", mk, re.M)
    assert m is not None, "no demo target"
    assert "-m tools.demo" in m.group(1)


def test_demo_bad_model_exit_2(capsys, tmp_path):
    from tools.demo import main

    assert main(["--model", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "model directory not found" in err


def _check_outputs(out: Path, controller: str) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == controller and summary["scenario"] == "corridor"
    assert summary["outcome"] in ("success", "collision", "timeout", "solver_failure", "failsafe_stop")
    for f in ("corridor_fig3_topview.png", "corridor_fig4_scores.png"):
        assert (out / f).stat().st_size > 10_000
    return summary


def test_demo_tiny_oracle(tmp_path, capsys):
    from tools.demo import main

    assert main(["--tiny", "--controller", "oracle", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "outcome: timeout" in text and "pictures:" in text and str(tmp_path) in text
    s = _check_outputs(tmp_path, "oracle")
    assert s["n_steps"] > 150  # the daemon's 100 Hz loop flew ~2 s of the 3 s slice


MAKE_TINY = """
import sys, torch
torch.manual_seed(0)
torch.set_num_threads(1)
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.model_file import save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig
net = CollisionNet(NetworkConfig(n_z=8, n_lift=8, hidden=(8, 8, 8), channels=(4, 8, 8),
                                 stem_channels=4)).eval()
save_model(net, sys.argv[1], CameraModel(), drone_radius=0.25, safe_radius=0.05,
           training={"note": "untrained, demo wiring test"})
"""


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    # In a fresh process: torch's ONNX export segfaults in a process that already loaded
    # warp + an acados solver (seen with torch 2.13 CPU), as earlier tests here do.
    import subprocess
    import sys

    path = tmp_path_factory.mktemp("demo_model") / "tiny"
    subprocess.run([sys.executable, "-c", MAKE_TINY, str(path)], check=True, cwd=ROOT,
                   env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True)
    return path


@pytest.mark.slow
def test_demo_tiny_nmpc_with_a_model(tmp_path, tiny_model, capsys):
    from tools.demo import main

    assert main(["--tiny", "--model", str(tiny_model), "--out", str(tmp_path)]) == 0
    s = _check_outputs(tmp_path, "nmpc")
    # the camera rendered and the daemon encoded at ~30 Hz, and the NMPC stepped on those latents
    assert 80 <= s["frames"] <= 95
    assert s["n_steps"] > 100 and s["nmpc_p50_ms"] is not None


@pytest.mark.slow
def test_direct_episodes_do_not_depend_on_the_episode_flown_before(tiny_model):
    # One solver serves a process's episodes: each must start as if it were the first (no
    # image, state or goal of the last world), so a batch's rows do not depend on their order.
    from dataclasses import replace

    import numpy as np

    from tools.sim.episode import EpisodeSpec, run_episode
    from tools.sim.profile import flight_settings
    from tools.sim.sensing import preset

    sensing = preset("d455")
    spec = EpisodeSpec(scenario="corridor", seed=1, speed=3.0, model_dir=str(tiny_model), max_time=1.5,
                       engine="direct", **flight_settings(3.0, sensing)).with_sensing(sensing)
    first = run_episode(spec)
    run_episode(replace(spec, seed=2))
    again = run_episode(spec)
    assert first.n_steps > 50 and again.n_steps == first.n_steps
    np.testing.assert_array_equal(np.asarray(again.log.p), np.asarray(first.log.p))


def test_demo_tiny_oracle_with_d455_sensing(tmp_path, capsys):
    from tools.demo import main

    assert main(["--tiny", "--controller", "oracle", "--sensing", "d455", "--out", str(tmp_path)]) == 0
    assert "sensing d455" in capsys.readouterr().out
    s = _check_outputs(tmp_path, "oracle")
    assert s["sensing"] == "d455"
    assert main(["--tiny", "--sensing", "d435", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown sensing preset 'd435'" in err and len(err.splitlines()) == 1


def test_fast_flights_use_the_fast_profile_and_a_stereo_camera_its_preprocessing():
    from tools.sim.profile import FAST4_NMPC, FAST_NMPC, flight_settings
    from tools.sim.sensing import preset

    assert flight_settings(1.5, preset("d455")) == {}  # the defaults, as the 1.5 m/s benchmark rows
    fast = flight_settings(3.0, preset("d455"))
    assert fast["nmpc_file"] == str(FAST_NMPC) and fast["hole_rule"] == "open"
    assert fast["stereo_baseline_m"] == pytest.approx(0.095)  # the simulated D455's baseline
    assert flight_settings(3.0, preset("ideal")) == {"nmpc_file": str(FAST_NMPC)}  # no holes
    assert flight_settings(3.5, preset("ideal")) == {"nmpc_file": str(FAST_NMPC)}
    fast4 = flight_settings(4.0, preset("d455"))  # the 4 m/s band, with the same preprocessing
    assert fast4 == {**fast, "nmpc_file": str(FAST4_NMPC)}
    assert flight_settings(5.0, preset("ideal")) == {"nmpc_file": str(FAST4_NMPC)}


def test_the_fast_profile_is_the_defaults_with_its_four_documented_changes():
    from dataclasses import asdict

    from colpred_daemon.control.config import NMPCConfig
    from tools.sim.controllers import load_nmpc_config

    base = asdict(load_nmpc_config(NMPCConfig, str(ROOT / "config" / "nmpc.yaml")))
    fast = asdict(load_nmpc_config(NMPCConfig, str(ROOT / "config" / "nmpc_fast.yaml")))
    changed = {k: (base[k], fast[k]) for k in base if base[k] != fast[k]}
    assert changed == {"accel_max": (2.5, 3.5), "collision_bound": (0.1, 0.13),
                       "stopping_tail_weight": (1.0, 0.1), "stopping_margin_m": (0.5, 0.0)}


def test_the_4ms_profile_is_the_fast_profile_with_its_two_documented_changes():
    from dataclasses import asdict

    from colpred_daemon.control.config import NMPCConfig
    from tools.sim.controllers import load_nmpc_config

    fast = asdict(load_nmpc_config(NMPCConfig, str(ROOT / "config" / "nmpc_fast.yaml")))
    fast4 = asdict(load_nmpc_config(NMPCConfig, str(ROOT / "config" / "nmpc_fast4.yaml")))
    changed = {k: (fast[k], fast4[k]) for k in fast if fast[k] != fast4[k]}
    assert changed == {"horizon_m": (3.5, 4.5), "range_limit": (0.6, 0.8)}
    # ... and says only those: everything else, guidance included, is read from the fast profile
    from colpred_daemon.config import read_yaml

    assert read_yaml(ROOT / "config" / "nmpc_fast4.yaml") == {
        "extends": "nmpc_fast.yaml", "nmpc": {"horizon_m": 4.5, "range_limit": 0.8}}


def test_a_cluster_node_gets_the_4ms_profile_merged_as_one_file(tmp_path):
    from dataclasses import asdict

    from colpred_daemon.control.config import NMPCConfig
    from colpred_daemon.control.guidance import GuidanceConfig
    from tools.cluster.files import FileBundle
    from tools.sim.__main__ import build_base_spec, parse_args
    from tools.sim.batch import flat_nmpc_files
    from tools.sim.controllers import guidance_config, load_nmpc_config

    fast, fast4 = (str(ROOT / "config" / n) for n in ("nmpc_fast.yaml", "nmpc_fast4.yaml"))
    specs = [build_base_spec(parse_args(["--nmpc", f, "--guidance"])) for f in (fast, fast4)]
    flat = flat_nmpc_files(specs)
    assert list(flat) == [fast4]  # the file without extends: travels as it is
    # unpacked alone in a directory of its own (no nmpc_fast.yaml beside it), it still loads
    local = FileBundle.of([fast, fast4], contents=flat).local_paths(tmp_path)[fast4]
    assert Path(local).parent != Path(fast4).parent and Path(local).name == "nmpc_fast4.yaml"
    assert asdict(load_nmpc_config(NMPCConfig, local)) == asdict(load_nmpc_config(NMPCConfig, fast4))
    on_node = guidance_config(build_base_spec(parse_args(["--nmpc", local, "--guidance"])))
    assert on_node == guidance_config(specs[1]) and on_node != GuidanceConfig(enabled=True)


def test_the_speed_profiles_step_the_detour_layer_in_sooner_and_only_when_it_is_on():
    from dataclasses import asdict

    from colpred_daemon.control.guidance import GuidanceConfig
    from tools.sim.__main__ import build_base_spec, parse_args
    from tools.sim.controllers import guidance_config

    defaults = asdict(GuidanceConfig())
    for name in ("nmpc_fast.yaml", "nmpc_fast4.yaml"):
        nmpc = str(ROOT / "config" / name)
        on = guidance_config(build_base_spec(parse_args(["--nmpc", nmpc, "--guidance"])))
        changed = {k: (defaults[k], v) for k, v in asdict(on).items() if defaults[k] != v}
        assert changed == {"enabled": (defaults["enabled"], True), "intervene_speed": (0.2, 0.5),
                           "intervene_s": (1.0, 0.3), "field": ("network", "depth"),
                           "map_depth_m": (0.0, 4.5)}, name
        assert not guidance_config(build_base_spec(parse_args(["--nmpc", nmpc]))).enabled
    assert guidance_config(build_base_spec(parse_args(["--guidance"]))).intervene_speed == 0.2


def test_an_nmpc_file_may_extend_a_profile_bare_or_sectioned(tmp_path):
    from colpred_daemon.config import ConfigError
    from colpred_daemon.control.config import NMPCConfig
    from tools.sim.__main__ import build_base_spec, parse_args
    from tools.sim.controllers import guidance_config, load_nmpc_config

    fast = ROOT / "config" / "nmpc_fast.yaml"
    bare = tmp_path / "bare.yaml"  # a bare nmpc section over a sectioned file: its keys are nmpc's
    bare.write_text(f"extends: {fast}\naccel_max: 3.0\n")
    cfg = load_nmpc_config(NMPCConfig, str(bare))
    assert cfg.accel_max == 3.0 and cfg.collision_bound == 0.13 and cfg.stopping_tail_weight == 0.1
    assert guidance_config(build_base_spec(parse_args(["--nmpc", str(bare)]))).intervene_s == 0.3
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: bare.yaml\nnmpc: {accel_max: -1.0}\n")
    with pytest.raises(ConfigError) as ei:
        load_nmpc_config(NMPCConfig, str(bad))
    assert str(ei.value).startswith(f"{bad}: nmpc.accel_max: ")
    bad.write_text("extends: bare.yaml\nguidance: {intervene_s: -1.0}\n")
    with pytest.raises(ConfigError) as ei:
        guidance_config(build_base_spec(parse_args(["--nmpc", str(bad), "--guidance"])))
    assert str(ei.value).startswith(f"{bad}: guidance.intervene_s: ")
    bad.write_text("extends: bare.yaml\nguidance: {intervene_s: 0.5}\n")  # guidance alone
    assert guidance_config(build_base_spec(parse_args(["--nmpc", str(bad)]))).intervene_s == 0.5
    assert load_nmpc_config(NMPCConfig, str(bad)) == cfg
    bad.write_text("extends: bare.yaml\nguidance: {intervene_s: 0.5}\naccel_max: 2.0\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: accel_max: an nmpc key at top level"):
        load_nmpc_config(NMPCConfig, str(bad))
