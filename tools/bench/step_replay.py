"""The NMPC step inside the daemon's loop against the same steps alone (issue 17: "the NMPC step
inside the loop is within 1.3x of tools.bench nmpc on the same machine").

``tools.bench nmpc`` times its own synthetic flight (one fixed latent, a pillar 3 m ahead); the
dry-run's steps solve other problems (the recording's images and states), so their times differ
for reasons that are not the loop's. Here the daemon's controller is wrapped in a :class:`StepLog`
that keeps, in order, every call that changes the solver's inputs (``set_image``,
``set_odometry``, ``set_goal``, ...) and times every ``step`` and ``prepare``. After the dry-run
:func:`replay_alone` builds a fresh controller (the cached solver) and makes the same calls on an
otherwise idle process: the same QPs from the same warm starts, so the ratio of the two is what
the loop's surroundings (threads, the GIL, caches, the other core) cost the step.

Steps are told apart as the solver did them: a *feedback* step follows a ``prepare`` with no
new image between (split RTI), every other step is a *full* SQP-RTI iteration (the solve on a
latent's arrival, or a tick after a new image).
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .pacing import Grid

# Calls that change what the next step solves; replayed in order.
INPUT_CALLS = ("set_image", "set_state", "set_odometry", "set_goal", "set_avoidance", "reset")
FEEDBACK, FULL = "feedback", "full"


@dataclass
class StepLog:
    """A controller proxy: every input call kept (arguments copied), steps and preparations
    timed (wall and thread CPU, ms) with their kind."""

    ctrl: Any
    calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = field(default_factory=list)
    steps: list[tuple[str, float, float]] = field(default_factory=list)  # (kind, wall, cpu)
    outputs: list[Any] | None = None  # a list: every step's command is kept there (tests)
    _prepared: bool = False

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.ctrl, name)
        if name in INPUT_CALLS:
            def call(*args: Any, **kw: Any) -> Any:
                self.calls.append((name, copy.deepcopy(args), copy.deepcopy(kw)))
                out = attr(*args, **kw)
                if name == "reset" or (name == "set_image" and out):
                    self._prepared = False  # a new image discards the preparation
                return out
            return call
        if name == "step":
            return self._step
        if name == "prepare":
            return self._prepare
        return attr

    def _step(self) -> Any:
        kind = FEEDBACK if self._prepared else FULL
        self.calls.append(("step", (), {}))
        c0, t0 = time.thread_time(), time.perf_counter()
        out = self.ctrl.step()
        self.steps.append((kind, (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3))
        self._prepared = False
        if self.outputs is not None:
            self.outputs.append(out)
        return out

    def _prepare(self) -> Any:
        self.calls.append(("prepare", (), {}))
        out = self.ctrl.prepare()
        self._prepared = bool(out)
        return out


def replay_alone(factory: Callable[[], Any], log: StepLog, outputs: list[Any] | None = None,
                 period_s: float = 0.0) -> list[tuple[str, float, float]]:
    """The logged calls again on a fresh controller from ``factory``, in this thread with nothing
    else running; returns (kind, wall ms, CPU ms) per step, in the same order as ``log.steps``.

    ``period_s`` > 0 paces the steps: each starts at the next instant of a grid with that period
    (sleeping between), as the loop's ticks do. Back to back (0), a step finds the previous one's
    code and data still in the caches and the core awake; at 100 Hz it finds neither, and that
    alone costs the step about as much as the loop does (docs/benchmarks.md "pipeline: pacing")."""
    fresh = StepLog(factory(), outputs=outputs)
    grid = Grid(period_s)
    for name, args, kw in log.calls:
        if name == "step":
            grid.wait()
        getattr(fresh, name)(*args, **kw)
    return fresh.steps


def compare(in_loop: list[tuple[str, float, float]], alone: list[tuple[str, float, float]],
            skip: int = 20) -> dict[str, Any]:
    """p50 / p99 of each kind of step in the loop and alone, and the ratio of the p50s (the
    first ``skip`` steps, solver warm-up, left out of both)."""
    out: dict[str, Any] = {}
    for kind in (FEEDBACK, FULL):
        a = np.array([s[1] for s in in_loop[skip:] if s[0] == kind])
        b = np.array([s[1] for s in alone[skip:] if s[0] == kind])
        if a.size == 0 or b.size == 0:
            out[kind] = {"n": 0}
            continue
        out[kind] = {"n": int(a.size),
                     "loop_p50_ms": float(np.percentile(a, 50)), "loop_p99_ms": float(np.percentile(a, 99)),
                     "alone_p50_ms": float(np.percentile(b, 50)), "alone_p99_ms": float(np.percentile(b, 99)),
                     "ratio_p50": float(np.percentile(a, 50) / np.percentile(b, 50))}
    return out
