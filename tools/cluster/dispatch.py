"""Items to actors and results back: one actor per worker, lost workers' items retried elsewhere.

A *factory* (picklable, called once in each actor) builds the worker's callable, which keeps its
expensive state (compiled NMPC solver, warp renderer, loaded model) between items. The factory
goes into the object store once, so each node fetches it once (with any file bundle it holds).
Each item is run by exactly one surviving actor: an item whose actor dies (process killed, node
lost) goes back to the front of the queue and the actor is replaced; results are yielded as
``(index, result)`` in completion order, each index once. The caller orders them (rows by spec
index, images by image index), as the ``--workers N`` process pools do.
"""
from __future__ import annotations

import contextlib
import signal
from collections import deque
from typing import Any, Callable, Iterator, Sequence

from .connect import ClusterError

IN_FLIGHT_PER_ACTOR = 2  # one running, one queued: hides the round trip between items
WAIT_S = 0.5


class _Worker:
    """The actor body (wrapped by ray.remote in :func:`run_items`)."""

    def __init__(self, factory: Callable[[], Callable[[Any], Any]]) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C and kills us
        self.run_item = factory()

    def run(self, item: Any) -> Any:
        return self.run_item(item)


def _lost_errors(ray: Any) -> tuple[type, ...]:
    ex = ray.exceptions
    names = ("RayActorError", "ActorUnavailableError", "WorkerCrashedError", "ObjectLostError",
             "OwnerDiedError", "NodeDiedError")
    return tuple(getattr(ex, n) for n in names if hasattr(ex, n))


def run_items(ray: Any, factory: Callable[[], Callable[[Any], Any]], items: Sequence[Any],
              workers: int, max_losses: int | None = None,
              actor_options: dict[str, Any] | None = None) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, factory()(items[index]))`` for every item, each index exactly once.

    ``workers`` actors (1 CPU each) run the items. An exception raised by the work itself is
    re-raised here (as the process pools do); a lost actor's items are retried, up to
    ``max_losses`` lost actors in all (default ``2 * workers + 2``), then ClusterError. Closing the
    iterator (or Ctrl-C in it) kills the actors; what was yielded is kept by the caller.
    """
    if not items:
        return
    workers = max(1, min(int(workers), len(items)))
    max_losses = 2 * workers + 2 if max_losses is None else max_losses
    actor_cls = ray.remote(**{"num_cpus": 1, "max_restarts": 0, "max_task_retries": 0,
                              **(actor_options or {})})(_Worker)
    fref = ray.put(factory)
    lost_types = _lost_errors(ray)
    queue: deque[int] = deque(range(len(items)))
    actors: list[Any] = []
    inflight: dict[Any, tuple[Any, int]] = {}  # ref -> (actor, index)
    per_actor: dict[Any, int] = {}
    done: set[int] = set()
    losses = 0
    last_cause = ""

    def feed(actor: Any) -> None:
        while queue and per_actor[actor] < IN_FLIGHT_PER_ACTOR:
            i = queue.popleft()
            inflight[actor.run.remote(items[i])] = (actor, i)
            per_actor[actor] += 1

    def add_actor() -> None:
        a = actor_cls.remote(fref)
        actors.append(a)
        per_actor[a] = 0
        feed(a)

    def lose(actor: Any, cause: BaseException) -> None:
        nonlocal losses, last_cause
        if actor not in per_actor:
            return
        losses += 1
        last_cause = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
        del per_actor[actor]
        actors.remove(actor)
        back = sorted(i for ref, (a, i) in list(inflight.items()) if a is actor)
        for ref in [r for r, (a, _) in inflight.items() if a is actor]:
            del inflight[ref]
        queue.extendleft(reversed(back))
        with contextlib.suppress(Exception):
            ray.kill(actor, no_restart=True)
        if losses > max_losses:
            raise ClusterError(f"{losses} cluster workers lost, giving up (last: {last_cause})")
        add_actor()

    try:
        for _ in range(workers):
            add_actor()
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=WAIT_S)
            for ref in ready:
                if ref not in inflight:  # its actor was lost meanwhile; the item is queued again
                    continue
                actor, i = inflight.pop(ref)
                try:
                    result = ray.get(ref)
                except lost_types as e:
                    inflight[ref] = (actor, i)  # so that lose() queues it again with the others
                    lose(actor, e)
                    continue
                except ray.exceptions.RayTaskError as e:
                    raise e.as_instanceof_cause() from None
                per_actor[actor] -= 1
                if i not in done:
                    done.add(i)
                    yield i, result
                feed(actor)
    finally:
        for a in actors:
            with contextlib.suppress(Exception):
                ray.kill(a, no_restart=True)

