"""Closed-loop episodes: the real daemon in lockstep (oracle succeeds, no-avoidance collides),
determinism, the direct engine, the CLI's bad-input handling and the demo's wiring."""
from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from colpred_daemon.geometry import Pose, quat_from_euler  # noqa: E402
from tools.sim.episode import EpisodeSpec, run_episode  # noqa: E402
from tools.sim.lockstep import run_daemon_episode  # noqa: E402
from tools.worlds.scene import Cylinder, Scene, Wall  # noqa: E402


def short_corridor() -> Scene:
    """8 m corridor, one pillar on the straight line to the goal (Fig. 3 in miniature)."""
    obs = (
        Wall([0.0, -1.6], [6.0, -1.6], 0.0, 3.0, 0.2),
        Wall([0.0, 1.6], [6.0, 1.6], 0.0, 3.0, 0.2),
        Cylinder([3.0, 0.05, 1.5], 0.25, 1.5, "z"),
    )
    return Scene(obs, Pose(np.array([-1.0, 0.0, 1.5]), quat_from_euler(0, 0, 0)),
                 np.array([7.0, 0.0, 1.5]), "short-corridor")


SPEC = EpisodeSpec(scenario="short", seed=0, speed=1.5, max_time=20.0)


@pytest.fixture(scope="module")
def oracle_and_blind():
    from dataclasses import replace

    scene = short_corridor()
    a = run_daemon_episode(replace(SPEC, controller="oracle"), scene)
    b = run_daemon_episode(replace(SPEC, controller="no-avoidance"), scene)
    return a, b


def test_oracle_succeeds_and_no_avoidance_collides(oracle_and_blind):
    oracle, blind = oracle_and_blind
    assert oracle.outcome == "success", oracle.detail
    assert oracle.min_clearance > 0.0
    assert oracle.time_to_goal is not None and oracle.time_to_goal < 15.0
    # had to go around the pillar: sideways by more than pillar + drone radius - its offset
    assert np.abs(np.asarray(oracle.log.p)[:, 1]).max() > 0.25 + 0.215 - 0.05
    assert oracle.path_length > 7.5
    assert blind.outcome == "collision", blind.detail
    # it hit the pillar, on the way there at about the reference speed
    assert 1.5 < blind.t_end < 6.0
    hit = np.asarray(blind.log.p[-1])
    assert abs(hit[0] - 3.0) < 0.6
    # the daemon really flew it: 100 Hz NMPC steps, the goal anchored, setpoint stream
    assert oracle.n_steps > 80 * oracle.t_end * 0.8
    assert np.isfinite(np.percentile(oracle.solve_times_s, 99))


def test_lockstep_episode_is_deterministic(oracle_and_blind):
    from dataclasses import replace

    oracle, _ = oracle_and_blind
    again = run_daemon_episode(replace(SPEC, controller="oracle"), short_corridor())
    assert again.outcome == oracle.outcome and again.t_end == oracle.t_end
    np.testing.assert_array_equal(np.asarray(again.log.p), np.asarray(oracle.log.p))


def test_direct_engine_agrees_on_the_outcome(oracle_and_blind):
    from dataclasses import replace

    oracle, blind = oracle_and_blind
    a = run_episode(replace(SPEC, controller="oracle"), scene=short_corridor())
    b = run_episode(replace(SPEC, controller="no-avoidance"), scene=short_corridor())
    assert (a.outcome, b.outcome) == (oracle.outcome, blind.outcome)
    # The direct engine flies its first command at once; the daemon streams setpoints for its
    # lead-in (failsafe.stream_before_offboard_s, 1 s) before the autopilot takes them.
    assert a.t_engaged == 0.0 and a.flight_speed == a.mean_speed
    assert 1.0 <= oracle.t_engaged <= 1.2
    assert oracle.flight_speed == pytest.approx(oracle.path_length / (oracle.t_end - oracle.t_engaged))
    assert oracle.summary()["flight_speed"] > oracle.summary()["mean_speed"]


def test_noisy_sensors_are_seeded():
    """Seeded odometry noise and camera dropouts: same seed, same trajectory."""
    from dataclasses import replace

    from tools.sim.camera import SimCameraParams
    from tools.sim.sensing import FrameDrops, OdometryNoise
    from tools.sim.vehicle import OdometryParams

    noise = (OdometryNoise(pos_std=0.02, att_std=0.005),)
    spec = replace(SPEC, controller="oracle", max_time=3.0,
                   odometry=OdometryParams(effects=noise, seed=5),
                   camera=SimCameraParams(effects=(FrameDrops(0.2),), seed=5))
    a = run_daemon_episode(spec, short_corridor())
    b = run_daemon_episode(spec, short_corridor())
    np.testing.assert_array_equal(np.asarray(a.log.p), np.asarray(b.log.p))
    c = run_daemon_episode(replace(spec, odometry=OdometryParams(effects=noise, seed=6)),
                           short_corridor())
    assert not np.array_equal(np.asarray(a.log.p), np.asarray(c.log.p))


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "moon"], "unknown scenario 'moon'"),
    (["--controller", "pilot"], "unknown controller 'pilot'"),
    (["--scene", "/nonexistent/w.yaml"], "cannot read scene file"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--controller", "nmpc", "--model", "/nonexistent/model"], "model directory not found"),
])
def test_cli_bad_input_one_line_exit_2(argv, message, capsys):
    from tools.sim.__main__ import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_cli_scene_with_goal_inside_or_start_in_collision(tmp_path, capsys):
    from tools.sim.__main__ import main

    sc = short_corridor()
    bad_goal = Scene(sc.obstacles, sc.start, np.array([3.0, 0.05, 1.5]))
    bad_goal.save(tmp_path / "goal.yaml")
    assert main(["--scene", str(tmp_path / "goal.yaml"), "--controller", "oracle"]) == 2
    assert "goal [3.0, 0.05, 1.5] is in collision: inside an obstacle" in capsys.readouterr().err
    bad_start = Scene(sc.obstacles, Pose(np.array([2.9, 0.0, 1.5]), quat_from_euler(0, 0, 0)), sc.goal)
    bad_start.save(tmp_path / "start.yaml")
    assert main(["--scene", str(tmp_path / "start.yaml"), "--controller", "oracle"]) == 2
    assert "start [2.9, 0.0, 1.5] is in collision" in capsys.readouterr().err
    (tmp_path / "junk.yaml").write_text("obstacles: [{type: box, center: [1, 2]}]\n")
    assert main(["--scene", str(tmp_path / "junk.yaml")]) == 2
    assert "junk.yaml" in capsys.readouterr().err


def test_cli_bad_nmpc_file_names_file_and_key(tmp_path, capsys):
    from tools.sim.__main__ import main

    f = tmp_path / "n.yaml"
    f.write_text("nmpc: {w_colision: 1.0}\n")
    assert main(["--controller", "oracle", "--nmpc", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f}: nmpc.w_colision: unknown key" in err and len(err.splitlines()) == 1
    assert main(["--controller", "oracle", "--nmpc", str(tmp_path / "none.yaml")]) == 2
    assert "cannot read file" in capsys.readouterr().err
    f.write_text("nmpc: {collision_bound: 0.01}\n")  # valid for the daemon, too small for the oracle
    assert main(["--controller", "oracle", "--nmpc", str(f)]) == 2
    err = capsys.readouterr().err
    assert "collision_bound 0.01 is too small for the oracle" in err and len(err.splitlines()) == 1


def test_cli_scene_file_batch_json_csv_plots(tmp_path, capsys):
    import json

    from tools.sim.__main__ import main

    short_corridor().save(tmp_path / "w.yaml")
    out = tmp_path / "out.json"
    rc = main(["--scene", str(tmp_path / "w.yaml"), "--controller", "oracle,no-avoidance",
               "--json", str(out), "--csv", str(tmp_path / "out.csv"), "--plots", str(tmp_path / "p"),
               "--no-progress", "--max-time", "20"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "oracle" in table and "no-avoidance" in table and "success [95% CI]" in table
    data = json.loads(out.read_text())
    outcomes = {r["controller"]: r["outcome"] for r in data["episodes"]}
    assert outcomes == {"oracle": "success", "no-avoidance": "collision"}
    agg = {g["controller"]: g for g in data["aggregates"]}
    assert agg["oracle"]["success"]["count"] == 1 and agg["oracle"]["success"]["ci95"][0] > 0.1
    assert (tmp_path / "out.csv").read_text().count("\n") == 3
    pngs = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert "summary.png" in pngs and sum(n.endswith("_fig3_topview.png") for n in pngs) == 2
    assert all((tmp_path / "p" / n).stat().st_size > 10_000 for n in pngs)


@pytest.mark.slow
def test_realtime_udp_mode_gives_the_same_outcome_as_lockstep(oracle_and_blind):
    """Integration mode: the daemon over MAVLink/UDP (MAVSDK) to the fake PX4 with the quadrotor,
    wall clock. On this easy world the outcome class matches the lockstep run of the same seed."""
    from dataclasses import replace

    from tools.sim.realtime import run_realtime_episode

    oracle, _ = oracle_and_blind
    rt = run_realtime_episode(replace(SPEC, controller="oracle"), short_corridor())
    assert rt.outcome == oracle.outcome == "success", rt.detail
    assert rt.n_steps > 200  # the daemon's 100 Hz loop really ran against the stub
    assert abs(rt.t_end - oracle.t_end) < 3.0  # same flight, give or take link start-up


@pytest.mark.slow
def test_realtime_episode_against_the_ardupilot_fake_succeeds(oracle_and_blind):
    """The same closed-loop episode flown through the ArduPilot link (auto-detected from the
    HEARTBEAT) to the fake ArduCopter in GUIDED: same outcome as lockstep."""
    from dataclasses import replace

    from tools.sim.realtime import run_realtime_episode

    oracle, _ = oracle_and_blind
    rt = run_realtime_episode(replace(SPEC, controller="oracle"), short_corridor(),
                              autopilot="ardupilot")
    assert rt.outcome == oracle.outcome == "success", rt.detail
    assert rt.n_steps > 200
    assert abs(rt.t_end - oracle.t_end) < 3.0



@pytest.mark.parametrize("bound", [0.5, 0.1, 0.05])
def test_oracle_constraint_sits_at_its_clearance_whatever_the_bound(bound):
    from colpred_daemon.control.config import NMPCConfig
    from colpred_daemon.control.heads import obstacle_params
    from tools.sim.controllers import ORACLE_SLOTS, oracle_head, oracle_obstacles

    scene = Scene((Cylinder([3.0, 0.0, 1.5], 0.25, 1.5, "z"),), Pose.identity(), np.zeros(3), "one")
    head = oracle_head(SPEC, NMPCConfig(collision_bound=bound))
    theta = obstacle_params(oracle_obstacles(scene), ORACLE_SLOTS, near=np.zeros(3))
    clearance = SPEC.drone_radius + float(np.linalg.norm(SPEC.mount.position)) + 0.05  # 0.365 m
    # points at that clearance from the pillar's surface, and 2 cm either side of it
    pts = np.array([[3.0 - 0.25 - clearance + dx, 0.0, 1.5] for dx in (-0.02, 0.0, 0.02)])
    h = np.exp(head.logit_np(pts, np.zeros(3), np.eye(3), theta)) / 2  # the constraint's value
    assert h[0] < bound < h[2]
    assert h[1] == pytest.approx(bound, rel=1e-3)
    with pytest.raises(ValueError, match="collision_bound 0.01 is too small"):
        oracle_head(SPEC, NMPCConfig(collision_bound=0.01))


def test_violation_bound_follows_the_configured_collision_bound():
    from colpred_daemon.control.config import NMPCConfig
    from tools.sim.episode import score_bound

    assert score_bound(NMPCConfig(collision_bound=0.5)) == pytest.approx(0.5)  # the paper's
    # exp(logit)/2 <= 0.1 <=> logit <= ln 0.2 <=> sigmoid <= 0.2 / 1.2
    assert score_bound(NMPCConfig(collision_bound=0.1)) == pytest.approx(1 / 6)


def test_a_batch_worker_caps_blas_at_one_thread():
    # numpy's OpenBLAS is loaded before the worker starts, so OMP_NUM_THREADS set there came
    # too late: it ran one thread per core and spin-waited on the other for each small call
    import subprocess
    import sys

    code = ("import numpy, tools.sim.batch as b; b._init_worker(); "
            "from threadpoolctl import threadpool_info; "
            "print(max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'))")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",
                                                              "OPENBLAS_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "1", out.stdout + out.stderr
