"""Closed loop with the guidance layer (issue 12): a small behind-wall world, the real daemon in
lockstep with the oracle (exact-geometry field): it succeeds with guidance, stalls without."""
from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from colpred_daemon.geometry import Pose, quat_from_euler  # noqa: E402
from tools.sim.episode import EpisodeSpec  # noqa: E402
from tools.sim.lockstep import run_daemon_episode  # noqa: E402
from tools.worlds.scene import Scene, Wall  # noqa: E402


def small_behind_wall() -> Scene:
    """The goal 2 m behind a 3 m wall centred on the line 4 m ahead (the oracle alone stops at
    y = 0 in front of it: its barrier and the goal reference cancel out)."""
    return Scene((Wall([4.0, -1.5], [4.0, 1.5], 0.0, 3.0, 0.2),),
                 Pose(np.array([0.0, 0.0, 1.5]), quat_from_euler(0, 0, 0)),
                 np.array([6.0, 0.0, 1.5]), "small-behind-wall")


SPEC = EpisodeSpec(scenario="small", seed=0, speed=1.5, controller="oracle", max_time=25.0,
                   guidance=True)


@pytest.fixture(scope="module")
def with_and_without():
    return (run_daemon_episode(SPEC, small_behind_wall()),
            run_daemon_episode(replace(SPEC, guidance=False), small_behind_wall()))


def test_guidance_gets_around_the_wall_and_records_events(with_and_without):
    guided, plain = with_and_without
    assert guided.outcome == "success", guided.detail
    assert guided.min_clearance > 0.0
    assert np.abs(np.asarray(guided.log.p)[:, 1]).max() > 1.0  # went around an end of the wall
    kinds = {e["kind"] for e in guided.events}
    assert kinds, "the daemon recorded no guidance event"
    assert all(len(e["p"]) == 3 and e["t"] <= guided.t_end for e in guided.events)
    assert plain.outcome != "success"  # the NMPC alone stops in front of the wall
    assert np.asarray(plain.log.p)[:, 0].max() < 4.0
    assert plain.events == []


def test_fig3_marks_the_events(with_and_without, tmp_path):
    from tools.sim.plots import fig3

    guided, _ = with_and_without
    out = fig3(guided, tmp_path / "f.png")
    assert out.stat().st_size > 10_000
