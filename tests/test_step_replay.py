"""tools.bench.step_replay: the loop's NMPC steps replayed alone (issue 17's 1.3x line)."""
from __future__ import annotations

import numpy as np

from colpred_daemon.control import NeuralNMPC, NMPCConfig, SphereHead
from colpred_daemon.geometry import CameraMount, Pose
from tools.bench.step_replay import FEEDBACK, FULL, StepLog, compare, replay_alone


class FakeSolver:
    """Prepares successfully; the step returns what it was last given."""

    def __init__(self) -> None:
        self.x = None

    def set_state(self, x):
        self.x = x
        return True

    def set_image(self, z, pose):
        return bool(np.all(np.isfinite(z)))

    def prepare(self):
        return True

    def step(self):
        return None if self.x is None else float(self.x[0])


def test_steps_are_told_apart_and_inputs_are_copied():
    log = StepLog(FakeSolver(), outputs=[])
    x = np.array([1.0, 0.0])
    log.set_state(x)
    log.step()                       # no preparation yet: full
    log.prepare()
    x[0] = 2.0                       # the caller reuses its array: the log keeps the old value
    log.set_state(x)
    log.step()                       # after a preparation: feedback
    log.prepare()
    log.set_image(np.zeros(4), Pose.identity())
    log.step()                       # a new image discards the preparation: full
    log.prepare()
    log.set_image(np.full(4, np.nan), Pose.identity())  # rejected: the preparation stands
    log.step()
    assert [k for k, _, _ in log.steps] == [FULL, FEEDBACK, FULL, FEEDBACK]
    assert log.outputs == [1.0, 2.0, 2.0, 2.0]
    assert log.calls[0][1][0][0] == 1.0 and log.calls[3][1][0][0] == 2.0
    again: list = []
    kinds = [k for k, _, _ in replay_alone(FakeSolver, log, again)]
    assert kinds == [FULL, FEEDBACK, FULL, FEEDBACK] and again == log.outputs
    rows = compare(log.steps, replay_alone(FakeSolver, log), skip=0)
    assert rows[FULL]["n"] == 2 and rows[FEEDBACK]["n"] == 2 and rows[FULL]["ratio_p50"] > 0


def test_replay_solves_the_same_problems():
    def factory():
        return NeuralNMPC.from_config(NMPCConfig(backend="casadi"), SphereHead(), CameraMount())

    log = StepLog(factory(), outputs=[])
    x = np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0, 0.0, 0.0])
    log.set_state(x)
    log.set_goal(np.array([10.0, 0.0, 1.5]))
    log.set_image(np.array([4.0, 0.2, 1.5, 1.0]), Pose.identity())
    for _ in range(3):
        cmd = log.step()
        x[0] += 0.02  # the caller moves on (in place)
        log.set_state(x)
    again: list = []
    steps = replay_alone(factory, log, again)
    assert len(steps) == 3 and all(k == FULL for k, _, _ in steps)  # casadi: no split RTI
    for a, b in zip(log.outputs, again):
        assert a.ok and b.ok
        assert np.allclose(a.u_horizon, b.u_horizon, atol=1e-6)
    assert cmd is log.outputs[-1]


def test_paced_replay_starts_steps_on_the_grid():
    import time

    class Stamped(FakeSolver):
        def __init__(self) -> None:
            super().__init__()
            self.starts: list[float] = []

        def step(self):
            self.starts.append(time.perf_counter())
            return super().step()

    log = StepLog(FakeSolver(), outputs=[])
    log.set_state(np.array([1.0, 0.0]))
    for _ in range(6):
        log.step()
    made: list[Stamped] = []

    def factory():
        made.append(Stamped())
        return made[-1]

    again: list = []
    replay_alone(factory, log, again, period_s=0.02)
    gaps = np.diff(made[0].starts)
    assert again == log.outputs                      # pacing changes when, not what
    # One step per instant of a 20 ms grid: a late start (sleep overshoot) shortens the next gap
    # but does not move the grid. So the median gap, not the span: a late *first* start shortens
    # the span (95 ms for 5 gaps under a 2-worker batch on 2 cores).
    assert 0.0195 <= float(np.median(gaps)) < 0.03 and gaps.min() > 0.005
    assert made[0].starts[-1] - made[0].starts[0] < 5 * 0.03
