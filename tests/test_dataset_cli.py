"""python -m tools.dataset: determinism, resume, info/preview, bad input (one line, exit 2)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import h5py
import numpy as np
import pytest

from tools.dataset.__main__ import main

REPO = Path(__file__).resolve().parents[1]
KEYS = ("depth", "collision", "pose", "done")


@pytest.fixture(scope="module")
def camera_file(tmp_path_factory) -> Path:
    """A small camera with the D455 FOV, so that tests render quickly."""
    p = tmp_path_factory.mktemp("cam") / "camera.yaml"
    p.write_text("width: 48\nheight: 27\nalpha_h: 0.785\nalpha_v: 0.442\nd_max: 5.0\n")
    return p


def gen(out, n, seed, cam, *extra) -> int:
    return main(["generate", "--out", str(out), "--images", str(n), "--seed", str(seed),
                 "--camera", str(cam), "--no-progress", *extra])


def arrays(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][:] for k in KEYS}


def same(a, b) -> bool:
    return all(np.array_equal(a[k], b[k]) for k in KEYS)


def test_same_seed_same_bytes_and_layout(tmp_path, camera_file):
    assert gen(tmp_path / "a.h5", 8, 5, camera_file) == 0
    assert gen(tmp_path / "b.h5", 8, 5, camera_file) == 0
    a, b = arrays(tmp_path / "a.h5"), arrays(tmp_path / "b.h5")
    assert same(a, b)
    assert gen(tmp_path / "c.h5", 8, 6, camera_file) == 0
    assert not np.array_equal(a["depth"], arrays(tmp_path / "c.h5")["depth"])
    with h5py.File(tmp_path / "a.h5", "r") as f:
        for k in ("depth", "collision"):
            assert f[k].dtype == np.uint16 and f[k].shape == (8, 27, 48)
            assert f[k].chunks == (1, 27, 48) and f[k].compression == "gzip"
        assert f["pose"].dtype == np.float64 and f["pose"].shape == (8, 7)
        assert f["done"][:].all()
        meta = json.loads(f.attrs["meta"])
    assert meta["seed"] == 5 and meta["n_images"] == 8 and meta["drone_radius"] == 0.25
    assert meta["generator"]["name"] == "clutter" and meta["generator"]["params"]["n_objects"] == 20
    q = a["pose"][:, 3:]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    # Collision image never behind the raw depth; images are not trivial.
    assert np.all(a["collision"] <= a["depth"]) and a["depth"].std() > 1000


def test_workers_give_the_same_bytes(tmp_path, camera_file):
    assert gen(tmp_path / "w1.h5", 10, 2, camera_file, "--workers", "1") == 0
    assert gen(tmp_path / "w2.h5", 10, 2, camera_file, "--workers", "2") == 0
    assert same(arrays(tmp_path / "w1.h5"), arrays(tmp_path / "w2.h5"))


def test_resume_completes_to_identical_file(tmp_path, camera_file, capsys):
    full = tmp_path / "full.h5"
    part = tmp_path / "part.h5"
    assert gen(full, 8, 3, camera_file) == 0
    assert gen(part, 8, 3, camera_file) == 0
    with h5py.File(part, "r+") as f:  # as if interrupted after image 2
        f["done"][3:] = False
        f["depth"][3:] = 0
        f["collision"][3:] = 0
    capsys.readouterr()
    assert gen(part, 8, 3, camera_file, "--json") == 0
    res = json.loads(capsys.readouterr().out)
    assert res["generated"] == 5 and res["resumed"] and res["complete"]
    assert same(arrays(full), arrays(part))


@pytest.mark.parametrize("sig, rc", [(signal.SIGTERM, 130), (signal.SIGKILL, -9)])
def test_interrupted_run_is_readable_and_resumes(tmp_path, camera_file, sig, rc):
    out = tmp_path / "int.h5"
    cmd = [sys.executable, "-m", "tools.dataset", "generate", "--out", str(out), "--images", "20000",
           "--seed", "1", "--camera", str(camera_file), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        n_done = 0
        while time.time() < deadline and n_done < 5:
            time.sleep(1.0)
            r = subprocess.run([sys.executable, "-m", "tools.dataset", "info", str(out), "--json"],
                               cwd=REPO, capture_output=True, text=True)
            if r.returncode == 0:  # readable while being written (SWMR)
                n_done = json.loads(r.stdout)["n_done"]
        assert n_done >= 5, "generation did not progress"
    finally:
        proc.send_signal(sig)
        proc.communicate(timeout=60)
    assert proc.returncode == rc
    r = subprocess.run([sys.executable, "-m", "tools.dataset", "info", str(out), "--json"],
                       cwd=REPO, capture_output=True, text=True)
    info = json.loads(r.stdout)
    assert r.returncode == 0 and not info["complete"] and 5 <= info["n_done"] < 20000
    # Reopening for writing works (a killed SWMR writer's status flags are cleared under the lock).
    from colpred_daemon.config import CameraConfig, load_file
    from tools.dataset import h5io
    from tools.dataset.config import load_dataset_config
    from tools.dataset.generate import PairMaker, PairSpec, _writer_lock, build_meta

    cam = load_file(CameraConfig, camera_file).model()
    with _writer_lock(out):
        h5io.open_resume(out, build_meta(load_dataset_config(), cam, 1, 20000)).close()
    # Every image flagged done is really there: equal to a fresh render of (seed, i).
    maker = PairMaker(PairSpec(cam, load_dataset_config(), 1))
    with h5py.File(out, "r") as f:
        done = np.nonzero(f["done"][:])[0]
        for i in (done[0], done[len(done) // 2], done[-1]):
            _, depth, coll, pose = maker.make(int(i))
            assert np.array_equal(f["depth"][i], depth) and np.array_equal(f["collision"][i], coll)
            assert np.array_equal(f["pose"][i], pose)
    # And the same command completes it (resume), here after shrinking the job: a new count is a
    # different dataset, so resuming must be refused rather than mixing.
    r = subprocess.run(cmd[:7] + ["10"] + cmd[8:], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and "n_images" in r.stderr


def test_info_json_and_text(tmp_path, camera_file, capsys):
    out = tmp_path / "i.h5"
    assert gen(out, 4, 1, camera_file) == 0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_images"] == 4 and info["n_done"] == 4 and info["complete"] is True
    m = info["meta"]
    assert m["camera"]["width"] == 48 and m["safe_radius"] == 0.1 and m["seed"] == 1
    assert m["code_version"] and m["format"] == "colpred-dataset/1"
    assert main(["info", str(out)]) == 0
    assert "4/4 images" in capsys.readouterr().out


def test_preview_png(tmp_path, camera_file):
    out = tmp_path / "p.h5"
    assert gen(out, 3, 1, camera_file) == 0
    png = tmp_path / "p.png"
    assert main(["preview", str(out), "--out", str(png), "--count", "3"]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def _bad(capsys, argv) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        sys.exit(main(argv))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "Traceback" not in err
    return err


def test_bad_inputs(tmp_path, camera_file, capsys):
    cam = ["--camera", str(camera_file)]
    ok = tmp_path / "ok.h5"
    assert gen(ok, 2, 1, camera_file) == 0
    assert "generator" in _bad(capsys, ["generate", "--out", str(tmp_path / "x.h5"), "--images", "2", "--generator", "maze", *cam])
    assert "images" in _bad(capsys, ["generate", "--out", str(tmp_path / "x.h5"), "--images", "-1", *cam])
    assert "workers" in _bad(capsys, ["generate", "--out", str(tmp_path / "x.h5"), "--images", "2", "--workers", "0", *cam])
    assert "seed" in _bad(capsys, ["generate", "--out", str(tmp_path / "x.h5"), "--images", "2", "--seed", "-3", *cam])
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    assert "cannot create" in _bad(capsys, ["generate", "--out", str(blocker / "x.h5"), "--images", "2", *cam])
    assert "directory" in _bad(capsys, ["generate", "--out", str(tmp_path), "--images", "2", *cam])
    assert "different seed" in _bad(capsys, ["generate", "--out", str(ok), "--images", "2", "--seed", "9", *cam])
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(os.urandom(4096))
    assert "HDF5" in _bad(capsys, ["info", str(corrupt)])
    assert "HDF5" in _bad(capsys, ["generate", "--out", str(corrupt), "--images", "2", *cam])
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    assert "not a colpred dataset" in _bad(capsys, ["info", str(foreign)])
    assert "not a colpred dataset" in _bad(capsys, ["preview", str(foreign), "--out", str(tmp_path / "f.png")])
    assert "no such file" in _bad(capsys, ["info", str(tmp_path / "missing.h5")])
    badcfg = tmp_path / "bad.yaml"
    badcfg.write_text("clutter:\n  n_objects: -2\n")
    assert "bad.yaml" in _bad(capsys, ["generate", "--out", str(tmp_path / "y.h5"), "--images", "2", "--config", str(badcfg), *cam])
    badcfg.write_text("drone_radius: fat\n")
    assert "drone_radius" in _bad(capsys, ["generate", "--out", str(tmp_path / "y.h5"), "--images", "2", "--config", str(badcfg), *cam])
    badcam = tmp_path / "cam.yaml"
    badcam.write_text("alpha_h: 3.0\n")
    assert "alpha_h" in _bad(capsys, ["generate", "--out", str(tmp_path / "y.h5"), "--images", "2", "--camera", str(badcam)])
    assert "count" in _bad(capsys, ["preview", str(ok), "--out", str(tmp_path / "q.png"), "--count", "0"])
    assert "cannot write" in _bad(capsys, ["preview", str(ok), "--out", str(blocker / "q.png")])
    assert _bad(capsys, ["generate", "--images", "2"])  # argparse: missing --out


def test_force_overwrites(tmp_path, camera_file):
    out = tmp_path / "f.h5"
    assert gen(out, 2, 1, camera_file) == 0
    assert gen(out, 3, 2, camera_file, "--force") == 0
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["meta"])["seed"] == 2 and f["done"].shape == (3,)


def test_h5clear_checksum_and_flags(tmp_path):
    from tools.dataset.h5clear import clear_status_flags, lookup3

    assert lookup3(b"") == 0xDEADBEEF  # lookup3.c driver test vectors
    assert lookup3(b"Four score and seven years ago") == 0x17770551
    p = tmp_path / "x.h5"
    with h5py.File(p, "w", libver="latest") as f:
        f["a"] = np.arange(3)
    assert clear_status_flags(p) is False  # a cleanly closed file: flags clear, checksum verified
    raw = bytearray(p.read_bytes())
    raw[20] ^= 0xFF  # corrupt a superblock address byte
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="checksum"):
        clear_status_flags(p)


def test_second_writer_refused(tmp_path, camera_file, capsys):
    from tools.dataset.generate import _writer_lock

    out = tmp_path / "busy.h5"
    with _writer_lock(out):
        assert "another generate" in _bad(capsys, ["generate", "--out", str(out), "--images", "2",
                                                   "--camera", str(camera_file)])


def test_shards_merge_to_the_full_file(tmp_path, camera_file, capsys):
    full, a, b, m = (tmp_path / n for n in ("full.h5", "s0.h5", "s1.h5", "m.h5"))
    assert gen(full, 7, 4, camera_file) == 0
    assert gen(a, 7, 4, camera_file, "--shard", "0/2") == 0
    assert gen(b, 7, 4, camera_file, "--shard", "1/2") == 0
    assert arrays(a)["done"].tolist() == [True, False, True, False, True, False, True]
    capsys.readouterr()
    assert main(["merge", str(a), str(b), "--out", str(m), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["complete"] is True
    assert same(arrays(full), arrays(m))
    other = tmp_path / "other.h5"
    assert gen(other, 7, 5, camera_file) == 0
    assert "seed" in _bad(capsys, ["merge", str(a), str(other), "--out", str(tmp_path / "x.h5")])
    assert "exists" in _bad(capsys, ["merge", str(a), str(b), "--out", str(m)])
    assert "shard" in _bad(capsys, ["generate", "--out", str(tmp_path / "y.h5"), "--images", "2", "--shard", "2/2",
                                    "--camera", str(camera_file)])
    assert "shard" in _bad(capsys, ["generate", "--out", str(tmp_path / "y.h5"), "--images", "2", "--shard", "x",
                                    "--camera", str(camera_file)])


def test_concat_joins_different_datasets_image_for_image(tmp_path, camera_file, capsys):
    a, b, c = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "c.h5"
    assert gen(a, 3, 1, camera_file) == 0
    assert gen(b, 4, 2, camera_file) == 0
    assert main(["concat", str(a), str(b), "--out", str(c)]) == 0
    ra, rb, rc = arrays(a), arrays(b), arrays(c)
    for k in ("depth", "collision", "pose"):
        assert np.array_equal(rc[k], np.concatenate([ra[k], rb[k]]))
    assert rc["done"].all() and rc["done"].size == 7
    with h5py.File(c, "r") as f:
        meta = json.loads(f.attrs["meta"])
    assert [s["seed"] for s in meta["sources"]] == [1, 2]
    assert [(s["first"], s["count"]) for s in meta["sources"]] == [(0, 3), (3, 4)]
    from tools.train.data import read_info

    assert read_info(c).n_total == 7  # the training reader takes it
    other_cam = tmp_path / "cam2.yaml"
    other_cam.write_text("width: 48\nheight: 27\nalpha_h: 0.7\nalpha_v: 0.442\nd_max: 5.0\n")
    d = tmp_path / "d.h5"
    assert gen(d, 2, 1, other_cam) == 0
    capsys.readouterr()
    assert "camera" in _bad(capsys, ["concat", str(a), str(d), "--out", str(tmp_path / "x.h5")])
    assert "exists" in _bad(capsys, ["concat", str(a), str(b), "--out", str(c)])
