"""--cluster (Ray): the same rows and bytes as --workers 1, a killed actor's episodes run once
elsewhere, bad cluster input is one line and exit 2, and without --cluster Ray is not imported."""
from __future__ import annotations

import hashlib
import importlib.abc
import json
import os
import socket
import subprocess
import sys
import textwrap
import types
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

from tools.cluster.connect import ClusterError, parse_address, version_mismatch_line  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# Wall-time figures: the only parts of a row that differ between two runs of the same spec.
TIMING = {"wall_s", "nmpc_p50_ms", "nmpc_p99_ms", "solve_times_ms", "nmpc_step_ms", "wall_s_per_episode"}


def _scene_file(tmp: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_sim_episode import short_corridor

    p = tmp / "short.yaml"
    short_corridor().save(p)
    return p


def _sim_argv(scene: Path, *extra: str) -> list[str]:
    # Odometry noise makes each seed a different episode; 2 seeds x 2 controllers = 4 items of
    # 4 s simulated time (the pillar is not reached yet).
    return ["--scene", str(scene), "--controller", "oracle,no-avoidance", "--episodes", "2",
            "--max-time", "4", "--odom-noise", "0.02", "--no-progress", *extra]


def _camera(tmp: Path) -> Path:
    p = tmp / "camera.yaml"
    p.write_text("width: 48\nheight: 27\nalpha_h: 0.785\nalpha_v: 0.442\nd_max: 5.0\n")
    return p


def _untimed(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _one_line_exit_2(capsys, rc: int) -> str:
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "Traceback" not in err, err
    return err


# -- without --cluster ------------------------------------------------------------------------------
def test_without_cluster_ray_is_never_imported(tmp_path):
    scene, cam = _scene_file(tmp_path), _camera(tmp_path)
    code = textwrap.dedent(f"""
        import sys
        from tools.sim.__main__ import main as sim
        from tools.dataset.__main__ import main as dataset
        assert sim(["--scene", {str(scene)!r}, "--controller", "oracle", "--max-time", "1",
                    "--no-progress"]) == 0
        assert dataset(["generate", "--out", {str(tmp_path / "d.h5")!r}, "--images", "2",
                        "--camera", {str(cam)!r}, "--no-progress"]) == 0
        print("RAY_IMPORTED", "ray" in sys.modules)
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert "RAY_IMPORTED False" in r.stdout


# -- bad cluster input -------------------------------------------------------------------------------
def test_bad_address_forms():
    assert parse_address("local").kind == "local" and parse_address("auto").ray_address == "auto"
    assert parse_address("ray://head.lan:10001").ray_address == "ray://head.lan:10001"
    for bad in ("", "remote", "head:10001", "ray://head", "ray://head:99999", "http://h:1"):
        with pytest.raises(ClusterError, match="local, auto or ray://HOST:PORT"):
            parse_address(bad)


class _NoRay(importlib.abc.MetaPathFinder):
    """An environment without the [cluster] extra: ``import ray`` fails."""

    def find_spec(self, name, path=None, target=None):
        if name == "ray" or name.startswith("ray."):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return None


def test_missing_extra_wrong_version_unreachable_one_line_exit_2(tmp_path, capsys, monkeypatch):
    from tools.dataset.__main__ import main as dataset
    from tools.sim.__main__ import main as sim

    scene, cam = _scene_file(tmp_path), _camera(tmp_path)
    sim_argv = ["--scene", str(scene), "--controller", "oracle", "--no-progress", "--cluster"]
    ds_argv = ["generate", "--out", str(tmp_path / "x.h5"), "--images", "2", "--camera", str(cam),
               "--no-progress", "--cluster"]
    assert "ray://HOST:PORT" in _one_line_exit_2(capsys, sim([*sim_argv, "head:1"]))
    assert "ray://HOST:PORT" in _one_line_exit_2(capsys, dataset([*ds_argv, "nowhere"]))

    with monkeypatch.context() as m:  # no [cluster] extra
        for name in [n for n in sys.modules if n == "ray" or n.startswith("ray.")]:
            m.delitem(sys.modules, name)
        m.setattr(sys, "meta_path", [_NoRay(), *sys.meta_path])
        assert "[cluster]" in _one_line_exit_2(capsys, sim([*sim_argv, "local"]))
        assert "[cluster]" in _one_line_exit_2(capsys, dataset([*ds_argv, "local"]))

    with monkeypatch.context() as m:  # a Ray the dispatch layer does not support
        m.setitem(sys.modules, "ray", types.SimpleNamespace(__version__="1.13.0"))
        err = _one_line_exit_2(capsys, sim([*sim_argv, "local"]))
        assert "Ray 1.13.0 is not supported" in err and "[cluster]" in err

    ray = pytest.importorskip("ray")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert "cannot reach the Ray cluster at ray://127.0.0.1:" in _one_line_exit_2(
        capsys, sim([*sim_argv, f"ray://127.0.0.1:{port}"]))
    assert "cannot reach" in _one_line_exit_2(capsys, dataset([*ds_argv, f"ray://127.0.0.1:{port}"]))

    # A cluster of another Ray / Python version: Ray's own check, as it words it, in one line.
    from ray._private.utils import check_version_info

    with pytest.raises(RuntimeError) as e:
        check_version_info({"ray_version": "2.9.3", "python_version": "3.10.4"}, "Ray Client")
    line = version_mismatch_line(str(e.value), parse_address("ray://head:10001"))
    assert line and "Ray 2.9.3 on Python 3.10.4" in line and f"Ray {ray.__version__}" in line

    def mismatch(*args, **kwargs):
        raise e.value

    with monkeypatch.context() as m:
        m.setenv("RAY_AUTH_MODE", "disabled")  # else connect() would turn token mode on for good
        m.setattr(ray, "init", mismatch)
        m.setattr(ray, "is_initialized", lambda: False)
        with socket.socket() as srv:  # reachable, so that connect() gets as far as ray.init
            srv.bind(("127.0.0.1", 0))
            srv.listen()
            err = _one_line_exit_2(capsys, sim([*sim_argv, f"ray://127.0.0.1:{srv.getsockname()[1]}"]))
    assert "the cluster runs Ray 2.9.3" in err


# -- on a local Ray instance (2 CPUs) ----------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_local():
    """One local instance for the module; ``--cluster local`` reuses it (and leaves it running)."""
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        import logging

        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sim_reference(tmp_path_factory):
    """(scene file, the --workers 1 batch JSON) of the short batch."""
    from tools.sim.__main__ import main as sim

    tmp = tmp_path_factory.mktemp("sim")
    scene = _scene_file(tmp)
    assert sim(_sim_argv(scene, "--workers", "1", "--json", str(tmp / "w1.json"))) == 0
    return scene, json.loads((tmp / "w1.json").read_text())


def test_sim_batch_same_json_rows_as_workers_1(ray_local, sim_reference, tmp_path):
    from tools.sim.__main__ import main as sim

    scene, a = sim_reference
    assert sim(_sim_argv(scene, "--cluster", "local", "--json", str(tmp_path / "cl.json"))) == 0
    b = json.loads((tmp_path / "cl.json").read_text())
    assert len(a["episodes"]) == len(b["episodes"]) == 4
    oracle = [r for r in a["episodes"] if r["controller"] == "oracle"]
    assert oracle[0]["path_length"] != oracle[1]["path_length"]  # the seeds differ
    assert json.dumps(_untimed(a["episodes"])) == json.dumps(_untimed(b["episodes"]))
    assert json.dumps(_untimed(a["aggregates"])) == json.dumps(_untimed(b["aggregates"]))


def test_dataset_same_file_bytes_as_workers_1(ray_local, tmp_path, capsys):
    from tools.dataset.__main__ import main as dataset

    cam = _camera(tmp_path)
    # 40 images: more than one commit (COMMIT_EVERY) and ten tasks spread over two actors
    common = ["--images", "40", "--seed", "4", "--camera", str(cam), "--no-progress", "--device", "cpu"]
    assert dataset(["generate", "--out", str(tmp_path / "w1.h5"), "--workers", "1", *common]) == 0
    assert dataset(["generate", "--out", str(tmp_path / "cl.h5"), "--cluster", "local", "--json", *common]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["complete"] and res["generated"] == 40 and res["cluster"] == "local"
    assert _sha(tmp_path / "w1.h5") == _sha(tmp_path / "cl.h5")


class KillOnce:
    """Factory of an episode worker whose process kills itself (SIGKILL) on one seed, the first
    time only (a marker file says it happened): a worker lost mid-batch."""

    def __init__(self, inner, marker: str, seed: int) -> None:
        self.inner, self.marker, self.seed = inner, marker, seed

    def __call__(self):
        run = self.inner()

        def go(spec):
            if spec.seed == self.seed and not os.path.exists(self.marker):
                Path(self.marker).write_text(str(os.getpid()))
                os.kill(os.getpid(), 9)
            return run(spec)

        return go


def test_killed_actor_mid_batch_every_row_exactly_once(ray_local, sim_reference):
    import functools

    from ray import cloudpickle

    from tools.cluster.dispatch import run_items
    from tools.cluster.files import FileBundle
    from tools.sim.__main__ import build_base_spec, controllers_of, parse_args
    from tools.sim.batch import EpisodeTask, episode_specs

    scene, reference = sim_reference
    a = parse_args(_sim_argv(scene))
    specs = episode_specs(build_base_spec(a), controllers_of(a.controller), a.episodes, a.seed)
    marker = scene.parent / "killed"
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import tests/
    factory = KillOnce(functools.partial(EpisodeTask, FileBundle.of([str(scene)]), None), str(marker), 1)
    got = list(run_items(ray_local, factory, specs, workers=2))
    assert marker.exists()  # an actor did die, holding a seed-1 episode (and maybe one queued)
    assert sorted(i for i, _ in got) == list(range(len(specs)))  # every row, exactly once
    rows = [r for _, r in sorted(got, key=lambda t: t[0])]
    assert _untimed(rows) == _untimed(reference["episodes"])
