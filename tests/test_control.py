"""Neural NMPC without acados: model, heads, config, controller behaviour (CasADi backend)."""
from __future__ import annotations

import math
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import casadi as ca
import numpy as np
import pytest
import torch

from colpred_daemon.config import ConfigError, load_section, read_yaml
from colpred_daemon.control import (
    BoxObstacle,
    CylinderObstacle,
    NetworkHead,
    NeuralNMPC,
    NMPCConfig,
    ObstacleSetHead,
    SphereHead,
    SphereObstacle,
    obstacle_params,
)
from colpred_daemon.control.backend import SolveResult
from colpred_daemon.control.controller import stopping_distance, stopping_tail_weights
from colpred_daemon.control.dynamics import ca_rk4, rk4, rollout
from colpred_daemon.control.heads import obstacle_distance_np
from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler, quat_to_euler
from colpred_daemon.perception.head import HeadWeights

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
GOAL = np.array([12.0, 0.0, 1.0])
SPHERE = np.array([5.0, 0.3, 1.0, 1.0])  # slightly off the straight line: breaks the symmetry


def level_state(p=(0.0, 0.0, 1.0), yaw=0.0, v=1.0) -> np.ndarray:
    return np.concatenate([p, quat_from_euler(0.0, 0.0, yaw), [v]])


# -- model ------------------------------------------------------------------------------------

def test_rk4_numpy_matches_casadi_and_flies_forward():
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 3)
    f = ca.Function("f", [x, u], [ca_rk4(x, u, 0.4, 2)])
    x0 = np.concatenate([[1, 2, 3], quat_from_euler(0.1, -0.2, 0.7), [1.3]])
    u0 = np.array([0.5, 0.3, -0.4])
    np.testing.assert_allclose(rk4(x0, u0, 0.4, 2), np.asarray(f(x0, u0)).ravel(), atol=1e-12)
    # yaw 90 deg, level: flies along +y (ENU) at v
    xs = rollout(level_state(yaw=math.pi / 2, v=2.0), np.zeros((5, 3)), 0.1)
    np.testing.assert_allclose(xs[-1, :3], [0.0, 1.0, 1.0], atol=1e-9)
    # positive omega_z turns left (counter-clockwise seen from above)
    x1 = rk4(level_state(), np.array([0.0, 0.0, 0.5]), 1.0, 4)
    assert quat_to_euler(x1[3:7])[2] == pytest.approx(0.5, abs=1e-6)
    assert x1[1] > 0
    # positive omega_y pitches nose down (FLU y is left): the vehicle descends
    x2 = rk4(level_state(), np.array([0.0, 0.3, 0.0]), 1.0, 4)
    assert x2[2] < 1.0


# -- heads ------------------------------------------------------------------------------------

def _torch_head(seed: int = 0):
    from colpred_daemon.perception.network import CoordinateHead, NetworkConfig

    torch.manual_seed(seed)
    return CoordinateHead(NetworkConfig(n_z=128, n_lift=32, hidden=(64, 64, 64)))


def test_network_head_equals_torch():
    cam = CameraModel()
    th = _torch_head().double()
    head = NetworkHead(th.head_weights(), cam)
    rng = np.random.default_rng(1)
    z = rng.normal(size=128)
    theta = head.params(z)
    p_c0 = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-2, 2, 50), rng.uniform(0, 6, 50)])
    with torch.no_grad():
        a = torch.as_tensor(p_c0 * cam.scale)[None]
        ref = th(a, torch.as_tensor(z)[None])[0].numpy()
    ps = ca.SX.sym("p", 3)
    th_sym = ca.SX.sym("th", head.n_params)
    fn = ca.Function("g", [ps, th_sym], [head.logit(ps, ca.SX.zeros(3), ca.SX.eye(3), th_sym)])
    got = np.array([float(fn(p, theta)) for p in p_c0])
    np.testing.assert_allclose(got, ref, atol=1e-5)
    np.testing.assert_allclose(head.logit_np(p_c0, np.zeros(3), np.eye(3), theta), ref, atol=1e-5)
    # the numpy reference of the seam (HeadWeights.logit) agrees too
    np.testing.assert_allclose(head.weights.logit(p_c0 * cam.scale, z), ref, atol=1e-5)
    with pytest.raises(ValueError, match="128"):
        head.params(np.zeros(64))
    with pytest.raises(ValueError, match="non-finite"):
        head.params(np.full(128, np.nan))


def test_exp_and_sigmoid_forms_agree_on_the_boundary():
    head = SphereHead(k=3.0)
    theta = head.params(SPHERE)
    c, r = SPHERE[:3], SPHERE[3]
    dirs = np.random.default_rng(2).normal(size=(20, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for scale, inside in ((1.0, None), (0.98, True), (1.02, False)):
        pts = c + scale * r * dirs
        logit = head.logit_np(pts, np.zeros(3), np.eye(3), theta)
        sig = 1 / (1 + np.exp(-logit))
        expo = np.exp(logit) / 2
        if inside is None:  # on the sphere: both exactly 0.5
            np.testing.assert_allclose(sig, 0.5, atol=1e-12)
            np.testing.assert_allclose(expo, 0.5, atol=1e-12)
        else:
            assert np.all((sig > 0.5) == inside) and np.all((expo > 0.5) == inside)
    ls = np.linspace(-5, 5, 1001)
    assert np.array_equal(1 / (1 + np.exp(-ls)) <= 0.5, np.exp(ls) / 2 <= 0.5)


def test_obstacle_set_head_distances_and_params():
    obs = [SphereObstacle((5, 0, 1), 0.5), CylinderObstacle((3, 2, 1), 0.4, 2.0),
           BoxObstacle((0, -3, 1), (1.0, 0.5, 1.0), yaw=0.6)]
    head = ObstacleSetHead(max_obstacles=4, radius=0.3, k=8.0, beta=30.0)
    theta = head.params(obstacle_params(obs, 4))
    pts = np.array([[5, 0, 2.0], [3, 3, 1], [3, 2, 4.0], [0, -3 + 1.5, 1], [0, -3, 3.0]])
    exact = np.min([obstacle_distance_np(o, pts) for o in obs], axis=0)
    np.testing.assert_allclose(exact[[0, 1, 2, 4]], [0.5, 0.6, 1.0, 1.0], atol=1e-9)
    # box point: 1.5 m along world y from a box yawed 0.6 rad; check against the rotation by hand
    local = np.array([math.cos(0.6) * 0 + math.sin(0.6) * 1.5, -math.sin(0.6) * 0 + math.cos(0.6) * 1.5])
    q = np.abs(local) - [1.0, 0.5]
    assert exact[3] == pytest.approx(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0), abs=1e-9)
    soft = head.distance_np(pts, theta)
    assert np.all(soft <= exact + 1e-6) and np.all(soft > exact - 0.05)
    ps, th_sym = ca.SX.sym("p", 3), ca.SX.sym("t", head.n_params)
    fn = ca.Function("d", [ps, th_sym], [head.distance(ps, th_sym)])
    np.testing.assert_allclose([float(fn(p, theta)) for p in pts], soft, atol=1e-9)
    # nearest-M selection and padding
    many = [SphereObstacle((float(i), 0, 0), 0.1) for i in range(10)]
    rows = obstacle_params(many, 3, near=np.array([7.2, 0, 0])).reshape(3, -1)
    assert sorted(rows[:, 0].tolist()) == [6.0, 7.0, 8.0]
    with pytest.raises(ValueError, match="near"):
        obstacle_params(many, 3)
    assert obstacle_params(obs[:1], 3).reshape(3, -1)[2, 2] < -1e3


# -- config -----------------------------------------------------------------------------------

def test_nmpc_yaml_matches_defaults_and_rejects_bad_values():
    data = read_yaml(ROOT / "config" / "nmpc.yaml")["nmpc"]
    assert load_section(NMPCConfig, data, file="nmpc.yaml", prefix="nmpc") == NMPCConfig()
    with pytest.raises(ConfigError, match="nmpc.backend: must be one of acados, casadi"):
        load_section(NMPCConfig, {**data, "backend": "osqp"}, file="nmpc.yaml", prefix="nmpc")
    with pytest.raises(ConfigError, match="nmpc.horizon_s"):
        load_section(NMPCConfig, {"horizon_s": "four"}, file="nmpc.yaml", prefix="nmpc")
    with pytest.raises(ValueError, match="speed"):
        NMPCConfig(speed=5.0).validate()


# -- controller (CasADi backend: no code generation) -----------------------------------------

@pytest.fixture(scope="module")
def casadi_ctrl():
    return NeuralNMPC.from_config(NMPCConfig(backend="casadi"), SphereHead(), CameraMount())


def _fly(ctrl: NeuralNMPC, steps: int, avoid: bool, dt: float = 0.05, x0=None):
    ctrl.reset()
    x = level_state(v=0.5) if x0 is None else x0
    ctrl.set_state(x)
    ctrl.set_goal(GOAL)
    ctrl.set_avoidance(avoid)
    ctrl.set_image(SPHERE, Pose.identity())
    path, cmds = [x], []
    for _ in range(steps):
        ctrl.set_state(x)
        cmd = ctrl.step()
        assert cmd.ok, cmd.message
        cmds.append(cmd)
        x = rk4(x, cmd.u_horizon[0], dt)
        x[3:7] /= np.linalg.norm(x[3:7])
        path.append(x)
    return np.array(path), cmds


def _holds_until_state_goal_and_image_are_set(ctrl: NeuralNMPC):
    """Steps a controller that knows nothing: a zero hold per missing input, then a plan."""
    assert ctrl.step().status == "no_state"
    ctrl.set_state(level_state())
    assert ctrl.step().status == "no_goal"
    ctrl.set_goal(GOAL)
    cmd = ctrl.step()
    assert cmd.status == "no_image_hold" and not cmd.ok
    assert (cmd.forward, cmd.right, cmd.down, cmd.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
    ctrl.set_image(SPHERE, Pose.identity())
    return ctrl.step()


def test_holds_before_first_image_and_without_state_or_goal():
    ctrl = NeuralNMPC.from_config(NMPCConfig(backend="casadi"), SphereHead(), CameraMount())
    cmd = _holds_until_state_goal_and_image_are_set(ctrl)
    n = ctrl.cfg.nodes
    assert cmd.status == "ok" and cmd.x_horizon.shape == (n + 1, 8) and cmd.u_horizon.shape == (n, 3)
    assert cmd.scores.shape == (n + 1,) and cmd.forward > 0


def test_forget_inputs_holds_a_reused_controller_until_its_new_flight_sets_them(casadi_ctrl):
    # The simulator reuses one solver over episodes: a new episode must not fly the last image.
    ctrl = casadi_ctrl
    ctrl.set_state(level_state())
    ctrl.set_goal(GOAL, speed=1.0)
    ctrl.set_avoidance(False)
    ctrl.set_image(SPHERE, Pose.identity())
    assert ctrl.step().ok
    ctrl.reset()
    ctrl.forget_inputs()
    assert ctrl.avoidance == ctrl.cfg.avoidance and ctrl.image_field() is None
    assert _holds_until_state_goal_and_image_are_set(ctrl).ok


def test_bad_inputs_give_a_safe_zero_command(casadi_ctrl):
    ctrl = casadi_ctrl
    ctrl.set_state(level_state())
    ctrl.set_goal(GOAL)
    ctrl.set_image(SPHERE, Pose.identity())
    assert ctrl.step().ok
    bad_q = level_state()
    bad_q[3] += 0.01
    cases = [
        (lambda: ctrl.set_state(np.full(8, np.nan)), "non-finite"),
        (lambda: ctrl.set_state(bad_q), "quaternion norm"),
        (lambda: ctrl.set_state(np.zeros(5)), "8 values"),
        (lambda: ctrl.set_image(np.array([1, 2, 3, np.inf]), Pose.identity()), "non-finite"),
        (lambda: ctrl.set_image(np.zeros(7), Pose.identity()), "4 values"),
        (lambda: ctrl.set_goal([np.nan, 0, 0]), "goal"),
        (lambda: ctrl.set_goal(GOAL, speed=99.0), "speed"),
    ]
    for bad, msg in cases:
        assert bad() is False
        cmd = ctrl.step()
        assert cmd.status == "invalid_input" and msg in cmd.message
        assert (cmd.forward, cmd.right, cmd.down, cmd.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
        # a valid value of the same kind clears the error
        ctrl.set_state(level_state())
        ctrl.set_goal(GOAL)
        ctrl.set_image(SPHERE, Pose.identity())
        assert ctrl.step().ok


def test_construction_errors_are_clear():
    with pytest.raises(ValueError, match="backend must be one of"):
        NeuralNMPC.from_config(NMPCConfig(backend="qpoases"), SphereHead(), CameraMount())
    with pytest.raises(ValueError, match="LoadedModel or a CollisionHead"):
        NeuralNMPC.from_config(NMPCConfig(backend="casadi"), object(), CameraMount())

    class FakeModel:  # a LoadedModel-like object trained for another airframe
        head = _torch_head().head_weights()
        camera = CameraModel()
        n_z = 128
        drone_radius = 0.4

    with pytest.raises(ValueError, match="drone_radius"):
        NeuralNMPC.from_config(NMPCConfig(backend="casadi"), FakeModel(), CameraMount())


def test_solver_failure_returns_zero_and_resets_warm_start(casadi_ctrl):
    ctrl = casadi_ctrl
    ctrl.set_state(level_state())
    ctrl.set_goal(GOAL)
    ctrl.set_image(SPHERE, Pose.identity())
    real_solve, resets = ctrl.backend.solve, []
    real_reset = ctrl.backend.reset

    def failing(x0, params, **kw):
        return SolveResult(False, 4, "qp_failure", np.full((13, 8), np.nan), np.zeros((12, 3)), 1, 0.0)

    ctrl.backend.solve = failing
    ctrl.backend.reset = lambda: resets.append(1) or real_reset()
    try:
        cmd = ctrl.step()
        assert cmd.status == "solver_failed" and not cmd.ok and resets
        assert (cmd.forward, cmd.down, cmd.yaw_rate) == (0.0, 0.0, 0.0)

        def raising(x0, params, **kw):
            raise RuntimeError("boom")

        ctrl.backend.solve = raising
        cmd = ctrl.step()  # never raises
        assert cmd.status == "internal_error" and "boom" in cmd.message
    finally:
        ctrl.backend.solve, ctrl.backend.reset = real_solve, real_reset
    assert ctrl.step().ok


def test_set_odometry_builds_the_motion_frame_and_rejects_a_bad_attitude(casadi_ctrl):
    ctrl = casadi_ctrl
    # accelerating forward: body pitched nose-down 0.2 rad and rolled, flying level at 1.5 m/s
    q_body = quat_from_euler(0.1, 0.2, 0.7)
    assert ctrl.set_odometry([1.0, 2.0, 1.5], q_body, 1.5 * np.array([math.cos(0.7), math.sin(0.7), 0.0]))
    roll, pitch, yaw = quat_to_euler(ctrl._x[3:7])
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and yaw == pytest.approx(0.7)
    assert ctrl._x[7] == pytest.approx(1.5)
    assert not ctrl.set_odometry([0, 0, 1], 1.01 * q_body, np.zeros(3))
    ctrl.set_goal(GOAL)
    ctrl.set_image(SPHERE, Pose.identity())
    assert ctrl.step().status == "invalid_input"
    assert ctrl.set_odometry([0, 0, 1], q_body, np.zeros(3)) and ctrl.step().ok


def test_first_failure_reseeds_from_last_good_solution_second_goes_cold(casadi_ctrl):
    ctrl = casadi_ctrl
    ctrl.reset()
    ctrl.set_state(level_state())
    ctrl.set_goal(GOAL)
    ctrl.set_image(SPHERE, Pose.identity())
    good = ctrl.step()
    assert good.ok
    real_solve, real_guess = ctrl.backend.solve, ctrl.backend.set_guess
    guesses = []

    def failing(x0, params, **kw):
        return SolveResult(False, 4, "qp_failure", np.full((13, 8), np.nan), np.zeros((12, 3)), 1, 0.0)

    ctrl.backend.solve = failing
    ctrl.backend.set_guess = lambda xs, us: guesses.append((xs.copy(), us.copy())) or real_guess(xs, us)
    try:
        x_new = level_state(p=(0.01, 0.0, 1.0))
        ctrl.set_state(x_new)
        assert ctrl.step().status == "solver_failed"
        assert len(guesses) == 1  # re-seeded: the last good plan, node 0 the new state
        np.testing.assert_allclose(guesses[0][0][0], x_new)
        np.testing.assert_allclose(guesses[0][0][1:], good.x_horizon[1:])
        np.testing.assert_allclose(guesses[0][1], good.u_horizon)
        assert ctrl.step().status == "solver_failed"
        assert len(guesses) == 1  # a second failure in a row: cold start, no re-seed
    finally:
        ctrl.backend.solve, ctrl.backend.set_guess = real_solve, real_guess
    assert ctrl.step().ok


def test_casadi_avoidance_respects_constraint_and_changes_path(casadi_ctrl):
    path_on, cmds_on = _fly(casadi_ctrl, 60, avoid=True, dt=0.1)
    path_off, cmds_off = _fly(casadi_ctrl, 60, avoid=False, dt=0.1)
    # every planned node (1..N) satisfies exp(logit)/2 <= 0.5 (sigmoid <= 0.5), every step
    worst = max(float(np.max(c.scores[1:])) for c in cmds_on)
    assert worst <= 0.5 + 1e-6
    # the camera never enters the sphere with avoidance; without it the vehicle flies straight
    cam = lambda p: p[:, :3] + np.array([0.1, 0, 0])  # noqa: E731  (level flight along +x)
    d_on = np.linalg.norm(cam(path_on) - SPHERE[:3], axis=1).min()
    d_off = np.linalg.norm(cam(path_off) - SPHERE[:3], axis=1).min()
    assert d_on >= SPHERE[3] - 0.02
    assert d_off < SPHERE[3] - 0.5
    assert np.abs(path_off[:, 1]).max() < 1e-6  # "off" goes straight at the goal
    assert np.abs(path_on[:, 1]).max() > 0.5  # "on" swerves
    assert path_on[-1, 0] > 6.0  # and gets past the obstacle


def test_setpoint_mapping_signs(casadi_ctrl):
    ctrl = casadi_ctrl
    ctrl.reset()
    ctrl.set_image(SPHERE, Pose.identity())
    ctrl.set_avoidance(False)
    # goal ahead-left and slower than the cruise: accelerate, turn left, no vertical motion
    ctrl.set_state(level_state(p=(0, 0, 1), v=0.5))
    ctrl.set_goal([10.0, 10.0, 1.0])
    cmd = ctrl.step()
    u0 = cmd.u_horizon[0]
    assert u0[0] > 0 and u0[2] > 0  # a_x > 0, omega_z > 0 (left, ENU)
    assert math.hypot(cmd.forward, cmd.right) == pytest.approx(
        0.5 + u0[0] * ctrl.cfg.setpoint_lookahead_s, rel=1e-3, abs=1e-3)
    assert cmd.yaw_rate == pytest.approx(-u0[2], rel=1e-6)  # FRD: yaw about down
    assert cmd.right < 0 and abs(cmd.down) < 1e-3  # the turn's lead points left (FRD right < 0)
    # goal below: pitch down (omega_y > 0 in FLU) -> down > 0 (FRD)
    ctrl.reset()
    ctrl.set_state(level_state(p=(0, 0, 3), v=1.0))
    ctrl.set_goal([10.0, 0.0, 0.0])
    cmd = ctrl.step()
    assert cmd.u_horizon[0][1] > 0 and cmd.down > 0


def test_state_from_odometry_uses_motion_frame():
    from colpred_daemon.control.dynamics import state_from_odometry

    # a multirotor tilted forward (pitch 0.2) while climbing at 1 m/s vertical, 1 m/s forward
    q_att = quat_from_euler(0.1, 0.2, 0.5)
    v = np.array([math.cos(0.5), math.sin(0.5), 1.0])
    x = state_from_odometry(np.zeros(3), q_att, v)
    roll, pitch, yaw = quat_to_euler(x[3:7])
    assert yaw == pytest.approx(0.5) and roll == pytest.approx(0.0, abs=1e-12)
    assert pitch == pytest.approx(-math.pi / 4)  # climbing: nose up = negative FLU pitch
    assert x[7] == pytest.approx(math.sqrt(2.0))
    # hovering: level, zero speed
    x = state_from_odometry(np.zeros(3), q_att, np.zeros(3))
    assert quat_to_euler(x[3:7])[1] == 0.0 and x[7] == 0.0


def test_sx_and_mx_descriptions_agree():
    from colpred_daemon.control.ocp import build_ocp

    head = NetworkHead(_torch_head(3).head_weights(), CameraModel())
    z = np.random.default_rng(4).normal(size=128)
    x = np.concatenate([[0.3, -0.2, 1.1], quat_from_euler(0.05, -0.1, 0.4), [1.2]])
    u = np.array([0.2, -0.1, 0.3])
    c0 = Pose(np.array([-0.5, 0.1, 1.0]), quat_from_euler(0.0, 0.1, 0.2))
    vals = []
    for symbolics in ("SX", "MX"):
        ocp = build_ocp(NMPCConfig(symbolics=symbolics), head, CameraMount())
        par = ocp.layout.pack(head.params(z), c0, np.array([1.0, 0.5, 0.0]), 1.0, 1.0)
        f = ca.Function("f", [ocp.x, ocp.u, ocp.p],
                        [ocp.y, ocp.h, ocp.f_disc, ca.jacobian(ocp.h, ocp.x)])
        vals.append([np.asarray(v) for v in f(x, u, par)])
    for a, b in zip(*vals):
        np.testing.assert_allclose(a, b, atol=1e-10)


def test_range_limited_keeps_the_ray_and_caps_the_depth():
    from colpred_daemon.control.ocp import range_limited

    pts = np.array([[0.0, 0.0, 6.0], [1.0, -0.5, 9.0], [0.3, 0.2, 2.0], [0.5, 0.0, -1.0]])
    out = range_limited(pts, 4.5)
    assert abs(out[0, 2] - 4.5) < 0.01 and abs(out[1, 2] - 4.5) < 1e-3
    # same pixel: x/z and y/z unchanged
    assert np.allclose(out[:2, :2] / out[:2, 2:3], pts[:2, :2] / pts[:2, 2:3])
    assert np.allclose(out[2:], pts[2:], atol=1e-4)  # near and behind: unchanged
    assert np.all(np.diff(range_limited(np.c_[np.zeros((50, 2)), np.linspace(2, 8, 50)], 4.5)[:, 2]) > 0)
    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [range_limited(x, 4.5)])
    for p in pts:
        assert np.allclose(np.array(f(p)).ravel(), range_limited(p[None], 4.5)[0], atol=1e-9)


def test_lateral_lead_turns_the_setpoint_with_the_planned_yaw():
    """With setpoint_lateral_lead the horizontal setpoint is the lead-off one turned by the
    heading change over the lookahead (left turn -> FRD right < 0), same magnitude."""
    cfgs = [NMPCConfig(backend="casadi", setpoint_lateral_lead=lead, setpoint_lookahead_s=0.35)
            for lead in (False, True)]
    cmds = []
    for cfg in cfgs:
        ctrl = NeuralNMPC.from_config(cfg, SphereHead(), CameraMount())
        ctrl.set_image(SPHERE, Pose.identity())
        ctrl.set_avoidance(False)
        ctrl.set_state(level_state(p=(0, 0, 1), v=1.0))
        ctrl.set_goal([0.0, 10.0, 1.0])  # 90 deg to the left
        cmds.append(ctrl.step())
    off, on = cmds
    assert off.ok and on.ok and off.right == 0.0
    w_z = on.u_horizon[0][2]
    assert w_z > 0.1  # turning left (ENU)
    assert on.right < 0
    assert math.hypot(on.forward, on.right) == pytest.approx(off.forward, rel=1e-6)
    assert math.atan2(-on.right, on.forward) == pytest.approx(w_z * 0.35, rel=1e-3)


def test_speed_aware_horizon_and_terminal_braking():
    cfg = NMPCConfig(backend="casadi", horizon_m=4.5, speed=3.0, v_max=3.6)
    assert cfg.resolved().horizon_s == pytest.approx(1.5)
    assert cfg.resolved().resolved() == cfg.resolved()
    assert NMPCConfig(horizon_m=4.5, speed=1.0).resolved().horizon_s == 4.0  # capped by horizon_s
    assert NMPCConfig(horizon_m=0.0, speed=3.0, v_max=3.6).resolved().horizon_s == 4.0
    with pytest.raises(ValueError, match="terminal_speed_max"):
        NMPCConfig(terminal_speed_max=5.0).validate()
    with pytest.raises(ValueError, match="horizon_m"):
        NMPCConfig(horizon_m=-1.0).validate()
    ctrl = NeuralNMPC.from_config(
        NMPCConfig(backend="casadi", horizon_m=4.5, nodes=10, qp_cond_nodes=10, speed=3.0, v_max=3.6, accel_min=-3.5,
                   terminal_braking=True, terminal_speed_max=0.5), SphereHead(), CameraMount())
    assert ctrl.cfg.horizon_s == pytest.approx(1.5) and ctrl.cfg.dt == pytest.approx(0.15)
    ctrl.set_image(SPHERE, Pose.identity())
    ctrl.set_avoidance(False)
    ctrl.set_state(level_state(p=(0, 0, 1), v=3.0))
    ctrl.set_goal(GOAL)
    cmd = ctrl.step()
    assert cmd.ok
    assert cmd.x_horizon[-1][7] <= 0.5 + 1e-4  # the plan ends braked
    assert cmd.x_horizon[2][7] > 2.0            # but it does not brake at once


def test_stopping_tail_weights_follow_the_stopping_distance():
    cfg = NMPCConfig(horizon_m=3.5, nodes=12, qp_cond_nodes=12, speed=3.0, v_max=3.6,
                     stopping_tail_weight=0.1, stopping_margin_m=0.5).resolved()
    d = stopping_distance(cfg, 3.0)
    assert d == pytest.approx(3.0 * 0.35 + 9.0 / 7.0 + 0.5)
    assert stopping_distance(cfg, -1.0) == pytest.approx(0.5)  # backwards counts as at rest
    w = stopping_tail_weights(cfg, 3.0, None)  # no plan yet: the current speed times each node's time
    s = 3.0 * cfg.dt * np.arange(1, 13)
    assert w.shape == (12,)
    np.testing.assert_array_equal(w, np.where(s > d, 0.1, 1.0))
    assert w[0] == 1.0 and w[-1] == 0.1 and np.all(np.diff(w) <= 0)  # one boundary, nearest nodes full
    # Along a plan: a plan that brakes keeps every node inside the stopping distance.
    braking = np.zeros((13, 3))
    braking[:, 0] = np.linspace(0.0, 1.0, 13)
    assert np.all(stopping_tail_weights(cfg, 3.0, braking) == 1.0)
    fast = np.zeros((13, 3))
    fast[:, 0] = np.linspace(0.0, 6.0, 13)  # 0.5 m per node
    np.testing.assert_array_equal(stopping_tail_weights(cfg, 3.0, fast),
                                  np.where(0.5 * np.arange(1, 13) > d, 0.1, 1.0))
    with pytest.raises(ValueError, match="stopping_tail_weight"):
        NMPCConfig(stopping_tail_weight=1.5).validate()
    with pytest.raises(ValueError, match="stopping_margin_m"):
        NMPCConfig(stopping_margin_m=-0.1).validate()


def test_stopping_tail_reaches_the_solver_parameters():
    ctrl = NeuralNMPC.from_config(
        NMPCConfig(backend="casadi", horizon_m=3.5, nodes=12, qp_cond_nodes=12, speed=3.0, v_max=3.6,
                   stopping_tail_weight=0.2), SphereHead(), CameraMount())
    ctrl.set_image(SPHERE, Pose.identity())
    ctrl.set_state(level_state(p=(0, 0, 1), v=3.0))
    ctrl.set_goal(GOAL)
    assert ctrl.step().ok
    avoid = ctrl._params[:, ctrl.ocp.layout.avoid]
    assert avoid[0] == 0.0 and avoid[1] == 1.0 and avoid[-1] == pytest.approx(0.2)
    ctrl.set_avoidance(False)
    ctrl.step()
    assert np.all(ctrl._params[:, ctrl.ocp.layout.avoid] == 0.0)
