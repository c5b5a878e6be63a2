"""ROS 1 / ROS 2 bags (written with rosbags) -> import -> dry-run -> evaluate; bad bags exit 2."""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from colpred_daemon import cli
from colpred_daemon.recording import RecordingReader
from colpred_daemon.recording import schemas as S
from tools.dataset.__main__ import main as dataset_main
from tools.evaluate.__main__ import main as evaluate_main
from tools.import_bag.__main__ import main as import_main
from tools.import_bag.synthetic import MOUNT, BagSpec, body_pose, write_bag

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "config" / "mission_dryrun.yaml"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    return {1: write_bag(d / "rs1.bag", BagSpec(), 1), 2: write_bag(d / "rs2", BagSpec(encoding="32FC1"), 2),
            "2-mcap": write_bag(d / "rs2m", BagSpec(), 2, storage="mcap")}


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: " in err[0], err
    return err[0]


@pytest.mark.parametrize("ros", [1, 2, "2-mcap"])
def test_import_dry_run_evaluate(bags, ros, tmp_path, capsys):
    rec = tmp_path / "rec.mcap"
    assert import_main([str(bags[ros]), "--out", str(rec), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "5 depth frames" in out and "/tf_static camera_pose_frame -> camera_depth_optical_frame" in out
    with RecordingReader(rec) as r:
        assert r.counts[S.TOPIC_DEPTH] == 5 and r.counts[S.TOPIC_POSE] >= 20
        assert r.metadata["source"]["depth_topic"] == "/camera/depth/image_rect_raw"
    # The dataset made from it has the bag's true camera poses and metric depth.
    ds = tmp_path / "rec.h5"
    assert dataset_main(["from-recording", str(rec), "--out", str(ds), "--no-progress"]) == 0
    import h5py

    with h5py.File(ds, "r") as f:
        pose = f["pose"][2]
        depth = f["depth"][2] / 65535.0 * 5.0
    spec = BagSpec()
    want = body_pose(spec, 2 / spec.fps).compose(MOUNT.pose)
    assert np.allclose(pose[:3], want.p, atol=1e-6)
    assert abs(abs(float(np.dot(pose[3:], want.q))) - 1.0) < 1e-9
    # Straight ahead the wall is 6 m - x_cam away: beyond d_max (5 m) at t = 0.13 s -> 1.
    assert depth[135, 240] == pytest.approx(5.0, abs=1e-3)
    assert cli.main(["--config", str(MISSION), "--dry-run", str(rec), "--fast",
                     "--out", str(tmp_path / "dry.mcap")]) == 0
    assert evaluate_main(["--model", str(REPO / "models" / "default"), "--data", str(rec),
                          "--points-per-image", "256", "--json", str(tmp_path / "m.json")]) == 0
    table = capsys.readouterr().out
    assert "Paper, real images" in table and "image-based labels" in table
    if ros == 1:  # fine-tuning on the team's data, end to end; the model says where it came from
        from tools.train.__main__ import main as train_main

        ft = tmp_path / "ft"
        assert train_main(["--data", str(ds), "--out", str(ft), "--init-from", str(REPO / "models" / "default"),
                           "--epochs", "1", "--points-per-image", "256", "--batch", "2", "--threads", "1",
                           "--workers", "0", "--val-fraction", "0.2", "--input-pool", "2"]) == 0
        import json

        meta = json.loads((ft / "model.json").read_text())["training"]["data_meta"]
        assert meta["labels"] == "image" and meta["source"]["bag"] == str(bags[1])


def test_mavros_pose_and_velocity(tmp_path, capsys):
    bag = write_bag(tmp_path / "mavros", BagSpec(mavros=True), 2)
    rec, ds = tmp_path / "rec.mcap", tmp_path / "rec.h5"
    assert import_main([str(bag), "--out", str(rec), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "/mavros/local_position/velocity_local" in out and "base_link -> camera_depth_optical_frame" in out
    with RecordingReader(rec) as r:
        v = [m.data["velocity"] for m in r.messages([S.TOPIC_POSE])]
    assert np.allclose(v, [[1.0, 0.0, 0.0]] * len(v))
    assert dataset_main(["from-recording", str(rec), "--out", str(ds), "--no-progress"]) == 0
    import h5py

    with h5py.File(ds, "r") as f:
        pose = f["pose"][3]
    spec = BagSpec()
    assert np.allclose(pose[:3], body_pose(spec, 3 / spec.fps).compose(MOUNT.pose).p, atol=1e-6)


def test_bag_without_odometry_is_for_evaluation_only(tmp_path, capsys):
    bag = write_bag(tmp_path / "noodom.bag", BagSpec(odometry=False, tf_static=False), 1)
    rec = tmp_path / "rec.mcap"
    assert import_main([str(bag), "--out", str(rec), "--no-progress"]) == 0
    assert "refused by colpred-daemon --dry-run" in capsys.readouterr().out
    assert cli.main(["--config", str(MISSION), "--dry-run", str(rec), "--fast",
                     "--out", str(tmp_path / "dry.mcap")]) == 2
    assert "needs poses" in _one_line_error(capsys)
    assert import_main([str(bag), "--out", str(rec), "--require-odometry", "--no-progress"]) == 2
    assert "no odometry topic" in _one_line_error(capsys)


@pytest.mark.parametrize("case, spec, args, match", [
    ("flag names no topic", BagSpec(), ["--depth-topic", "/nonexistent"], "no topic '/nonexistent'"),
    ("depth topic of an unknown encoding", BagSpec(encoding="8UC3"), [], "encoding '8UC3'"),
    ("two depth topics", BagSpec(extra_depth=True), [], "2 candidate depth topics"),
    ("unknown encoding", BagSpec(encoding="8UC3"), ["--depth-topic", "/camera/depth/image_rect_raw"],
     "encoding '8UC3'"),
    ("no mount", BagSpec(tf_static=False), [], "pass --mount"),
])
def test_bad_bags_one_line_exit_2(tmp_path, capsys, case, spec, args, match):
    bag = write_bag(tmp_path / "bad.bag", spec, 1)
    assert import_main([str(bag), "--out", str(tmp_path / "r.mcap"), "--no-progress", *args]) == 2
    assert match in _one_line_error(capsys)


def test_no_image_topic_at_all(tmp_path, capsys):
    bag = write_bag(tmp_path / "none.bag", BagSpec(frames=0), 1)
    assert import_main([str(bag), "--out", str(tmp_path / "r.mcap"), "--no-progress"]) == 2
    assert "no depth topic" in _one_line_error(capsys)


@pytest.mark.parametrize("ros", [1, 2, "2-mcap"])
def test_truncated_bag(bags, ros, tmp_path, capsys):
    raw = Path(bags[ros]).read_bytes()
    cut = tmp_path / ("cut" + Path(bags[ros]).suffix)
    cut.write_bytes(raw[: len(raw) // 2])
    assert import_main([str(cut), "--out", str(tmp_path / "r.mcap"), "--no-progress"]) == 2
    line = _one_line_error(capsys)
    assert "truncated" in line or "corrupt" in line


def test_pose_track_interpolates_only_within_the_max_gap():
    from colpred_daemon.geometry import PoseSample, quat_from_euler
    from tools.import_bag.sync import PoseTrack

    q0, q1 = quat_from_euler(0, 0, 0.0), quat_from_euler(0, 0, 0.2)
    track = PoseTrack([PoseSample(1.0, np.zeros(3), q0, np.zeros(3)),
                       PoseSample(1.05, np.array([1.0, 0, 0]), q1, np.ones(3)),
                       PoseSample(1.5, np.array([2.0, 0, 0]), q1, np.ones(3))])
    s = track.at(1.025, max_gap=0.1)
    assert np.allclose(s.p, [0.5, 0, 0]) and np.allclose(s.q, quat_from_euler(0, 0, 0.1))
    assert track.at(1.2, max_gap=0.1) is None  # 0.45 s gap
    assert track.at(1.2, max_gap=0.5) is not None
    assert track.at(0.9) is None and track.at(1.6) is None  # never extrapolated


def test_mount_flag_replaces_tf_static(tmp_path, capsys):
    bag = write_bag(tmp_path / "nomount.bag", BagSpec(tf_static=False), 1)
    rec, ds = tmp_path / "rec.mcap", tmp_path / "rec.h5"
    x, y, z = MOUNT.position
    assert import_main([str(bag), "--out", str(rec), "--no-progress", "--mount", f"{x},{y},{z},{MOUNT.pitch}"]) == 0
    assert "--mount" in capsys.readouterr().out
    assert dataset_main(["from-recording", str(rec), "--out", str(ds), "--no-progress"]) == 0
    import h5py

    with h5py.File(ds, "r") as f:
        pose = f["pose"][1]
    spec = BagSpec()
    assert np.allclose(pose[:3], body_pose(spec, 1 / spec.fps).compose(MOUNT.pose).p, atol=1e-6)


def test_rep117_32fc1_pixels():
    # NaN (invalid) and -Inf (too close) are no data; +Inf (no return within range) stays and is
    # recorded as beyond range, read back beyond any d_max
    from types import SimpleNamespace

    from colpred_daemon.recording.writer import BEYOND_RANGE_MM, to_mm
    from tools.import_bag.bag import depth_metres

    px = np.array([[np.nan, -np.inf, np.inf, 2.0, -1.0]], "<f4")
    msg = SimpleNamespace(encoding="32FC1", height=1, width=5, step=20, is_bigendian=0,
                          data=np.frombuffer(px.tobytes(), np.uint8),
                          header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0)))
    stamp, d = depth_metres(msg)
    assert stamp == 1.0 and d.tolist() == [[0.0, 0.0, np.inf, 2.0, 0.0]]
    assert to_mm(d).tolist() == [[0, 0, BEYOND_RANGE_MM, 2000, 0]]

