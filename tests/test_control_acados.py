"""acados backend: build + cache, RTI vs the converged CasADi reference, closed-loop avoidance.

One solver (SphereHead) is generated and compiled per test session into a temporary cache.
"""
from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

pytest.importorskip("acados")

from colpred_daemon.control import NeuralNMPC, NMPCConfig, SphereHead
from colpred_daemon.control.acados_backend import AcadosBackend, solver_hash
from colpred_daemon.control.casadi_backend import CasadiBackend
from colpred_daemon.control.dynamics import rk4
from colpred_daemon.control.ocp import build_ocp, velocity_reference
from colpred_daemon.geometry import CameraMount, Pose

GOAL = np.array([12.0, 0.0, 1.0])
SPHERE = np.array([5.0, 0.3, 1.0, 1.0])
CFG = NMPCConfig(backend="acados")


@pytest.fixture(scope="session")
def acados_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("acados_cache")


@pytest.fixture(scope="session")
def acados_ctrl(acados_cache):
    t0 = time.perf_counter()
    ctrl = NeuralNMPC.from_config(CFG, SphereHead(), CameraMount(), cache_root=str(acados_cache))
    ctrl.build_time_s = time.perf_counter() - t0
    return ctrl


def _params(ocp, x0, avoid=1.0):
    lay = ocp.layout
    row = lay.pack(ocp.head.params(SPHERE), Pose.identity(),
                   velocity_reference(x0[:3], GOAL, 1.5, 1.0), GOAL[2], avoid)
    par = np.repeat(row[None], ocp.cfg.nodes + 1, axis=0)
    par[0, lay.avoid] = 0.0
    return par


def test_build_then_cached_start(acados_ctrl, acados_cache):
    be = acados_ctrl.backend
    assert isinstance(be, AcadosBackend) and not be.cached and be.compile_s > 0
    assert be.cache_dir.parent == acados_cache  # generated code never lands in the repository
    t0 = time.perf_counter()
    again = NeuralNMPC.from_config(CFG, SphereHead(), CameraMount(), cache_root=str(acados_cache))
    assert again.backend.cached and again.backend.hash == be.hash
    assert time.perf_counter() - t0 < acados_ctrl.build_time_s / 3
    # runtime-only options share the compiled solver; a different head does not
    other = NMPCConfig(backend="acados", speed=CFG.speed, setpoint_lookahead_s=0.1, arrival_radius=2.0)
    assert solver_hash(build_ocp(other, SphereHead(), CameraMount())) == be.hash
    # the nominal speed sets the speed-aware horizon, so it reaches the generated code
    faster = NMPCConfig(backend="acados", speed=CFG.speed * 1.5, v_max=CFG.speed * 2)
    assert solver_hash(build_ocp(faster, SphereHead(), CameraMount())) != be.hash
    assert solver_hash(build_ocp(CFG, SphereHead(k=2.0), CameraMount())) != be.hash


def test_rti_stays_close_to_converged_reference(acados_ctrl):
    ocp = acados_ctrl.ocp
    ref = CasadiBackend(ocp)
    be = acados_ctrl.backend
    x0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    par = _params(ocp, x0)
    be.reset()
    for _ in range(30):  # RTI iterations on the fixed problem converge to the NLP solution
        res = be.solve(x0, par)
    conv = ref.solve(x0, par)
    assert conv.ok and res.ok
    np.testing.assert_allclose(res.x, conv.x, atol=2e-3)
    np.testing.assert_allclose(res.u, conv.u, atol=2e-3)
    # the real-time case: the state moved (one 10 ms step with a disturbance); ONE RTI
    # iteration from the warm start vs the converged solution of the new problem
    x1 = rk4(x0, conv.u[0], 0.01)
    x1[1] += 0.02
    x1[7] += 0.05
    par1 = _params(ocp, x1)
    one = be.solve(x1, par1)
    conv1 = ref.solve(x1, par1)
    assert one.ok and conv1.ok
    assert np.abs(one.x[:, :3] - conv1.x[:, :3]).max() < 0.02  # metres over the 4 s horizon
    assert np.abs(one.u - conv1.u).max() < 0.05


def test_acados_closed_loop_avoids_and_off_goes_straight(acados_ctrl):
    ctrl = acados_ctrl
    paths, worst = {}, {}
    for avoid in (True, False):
        ctrl.reset()
        x = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.5])
        ctrl.set_state(x)
        ctrl.set_goal(GOAL)
        ctrl.set_avoidance(avoid)
        ctrl.set_image(SPHERE, Pose.identity())
        path, w = [x], 0.0
        for k in range(500):  # 5 s at 100 Hz
            ctrl.set_state(x)
            cmd = ctrl.step()
            assert cmd.ok, cmd.message
            if k >= 10:  # the cold start plans through the ball; RTI repairs it in a few steps
                w = max(w, float(cmd.scores[1:].max()))
            x = rk4(x, cmd.u_horizon[0], 0.01)
            x[3:7] /= np.linalg.norm(x[3:7])
            path.append(x)
        paths[avoid], worst[avoid] = np.array(path), w
    cam = paths[True][:, :3] + [0.1, 0, 0]
    assert np.linalg.norm(cam - SPHERE[:3], axis=1).min() >= SPHERE[3] - 0.03
    assert worst[True] <= 0.5 + 0.02  # RTI: at most a marginal predicted violation
    assert np.abs(paths[False][:, 1]).max() < 1e-6
    assert np.abs(paths[True][:, 1]).max() > 0.5
    assert paths[True][-1, 0] > 5.5


def test_split_rti_matches_full_rti(acados_ctrl):
    """prepare() after each command + feedback-only step() == one full RTI per step."""
    ctrl = acados_ctrl
    paths = []
    for split in (False, True):
        ctrl.reset()
        x = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.5])
        ctrl.set_state(x)
        ctrl.set_goal(GOAL)
        ctrl.set_avoidance(True)
        ctrl.set_image(SPHERE, Pose.identity())
        path = []
        for _ in range(300):
            ctrl.set_state(x)
            cmd = ctrl.step()
            assert cmd.ok, cmd.message
            if split:
                assert ctrl.prepare()
            x = rk4(x, cmd.u_horizon[0], 0.01)
            x[3:7] /= np.linalg.norm(x[3:7])
            path.append(x)
        paths.append(np.array(path))
    # the preparation uses the parameters of the previous step (position 1.5 cm older): tiny drift
    assert np.abs(paths[0][:, :3] - paths[1][:, :3]).max() < 0.05
    assert not ctrl.prepare() or ctrl.step().ok  # prepare/step pairing stays consistent


def test_new_image_discards_the_preparation(acados_ctrl):
    """prepare(), then a new image: the next step is a full iteration with that image (the same
    command as without the preparation), never a feedback step on the old linearisation."""
    ctrl = acados_ctrl
    x = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.8])
    moved = np.array([2.0, 0.4, 1.0, 0.6])  # the ball 2 m closer and off-centre
    cmds = []
    for prepare_first in (False, True):
        ctrl.reset()
        ctrl.set_state(x)
        ctrl.set_goal(GOAL)
        ctrl.set_avoidance(True)
        ctrl.set_image(SPHERE, Pose.identity())
        for _ in range(20):
            assert ctrl.step().ok
        if prepare_first:
            assert ctrl.prepare() and ctrl.backend.prepared
        ctrl.set_image(moved, Pose.identity())
        assert not ctrl.backend.prepared
        cmd = ctrl.step()
        assert cmd.ok, cmd.message
        cmds.append(np.array([cmd.forward, cmd.down, cmd.yaw_rate]))
    assert np.allclose(cmds[0], cmds[1], atol=1e-9)
